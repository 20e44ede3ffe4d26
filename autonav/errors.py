"""User-facing error types.

Every mistake a user can make (bad config key, malformed episode file, unknown op name, ...) raises a
subclass of :class:`AutonavError`. The CLI catches exactly this type, prints its message on one line and
exits with status 2, so messages must name the bad field or file and say what was expected.
"""

from __future__ import annotations


class AutonavError(Exception):
    """Base class for errors caused by user input; the CLI prints ``str(err)`` on one line."""


class ConfigError(AutonavError):
    """A configuration file or value is invalid (unknown key, wrong type, missing file)."""


class EpisodeError(AutonavError):
    """An episode dataset is malformed or refers to an unknown scene or an impossible pose."""


class ArchitectureError(AutonavError):
    """An architecture JSON file or arch string is invalid."""


class CheckpointError(AutonavError):
    """A checkpoint is missing, corrupt, or does not match the model it is loaded into."""


class RunFolderError(AutonavError):
    """An output folder is in use by another run, or holds something other than the run asked for."""


class OutputError(AutonavError):
    """An output path cannot or must not be written: a read-only folder, a device, a symlink, a full disk."""


class TrainingError(AutonavError):
    """Training cannot go on: its loss became NaN or infinite (the stage is left unfinished, to resume or redo)."""
