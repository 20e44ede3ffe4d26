"""Studies that compose the search and the retrains: the ranking study of issue 25 (:mod:`.ranking`).

They sit above :mod:`autonav.search` and :mod:`autonav.retrain` (a study trains architectures alone and
scores them through finished searches) and below the commands.
"""
