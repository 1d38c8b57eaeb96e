"""demokit's error hierarchy.

Every error a user can cause is a :class:`DemokitError` whose message says what
failed, the value seen, and what to do. The CLI prints the message on one line
and exits with status 1; library callers can catch the base class.
"""

from __future__ import annotations


class DemokitError(Exception):
    """Base class of every error demokit raises on purpose."""


class ConfigError(DemokitError, ValueError):
    """A setting, argument or config file has a bad value."""


class TaskError(ConfigError):
    """A task name or task argument is unknown or invalid."""


class DatasetError(DemokitError):
    """A dataset cannot be opened, written or read as asked."""


class IntegrityError(DatasetError):
    """Stored data is damaged: a checksum mismatch, truncation, or arrays that disagree."""


class AGCFormatError(DemokitError):
    """An Atari Grand Challenge file does not follow the documented format."""


class MissingDependencyError(DemokitError, ImportError):
    """An optional dependency is not installed; the message names the extra to install."""


__all__ = [
    "AGCFormatError",
    "ConfigError",
    "DatasetError",
    "DemokitError",
    "IntegrityError",
    "MissingDependencyError",
    "TaskError",
]
