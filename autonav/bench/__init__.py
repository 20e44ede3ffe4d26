"""What the scripts of ``benchmarks/`` share, and what the tests check of them.

The scripts are entry points (``python benchmarks/<folder>/<name>.py``, indexed in ``benchmarks/README.md``)
and import nothing from each other or from ``tests/``: a runner two scripts drive, or one a test checks,
lives here. Modules: :mod:`~autonav.bench.compare` (agents x seeds x stages, retrained and scored alike),
:mod:`~autonav.bench.repeat_search` (one search per seed, then agreement), :mod:`~autonav.bench.search_evidence`
(a finished search against random architectures), :mod:`~autonav.bench.faults` (killing a Ray worker
mid-trial), :mod:`~autonav.bench.render_rate` (the renderer's bare frame rate). The CLI tail every script
ends with is :mod:`autonav.utils.bench`.
"""
