"""demokit: human demonstrations with a proxy and a true reward.

Record tasks at the keyboard, import the Atari Grand Challenge, rank the
demonstrations by the proxy, and train imitators and quantilizers on them.
"""

from __future__ import annotations

__version__ = "0.1.0"

from demokit.datasets.api import DatasetReader, DatasetWriter, EpisodeInfo, EpisodeWriter
from demokit.datasets.schema import Episode, EpisodeMetadata
from demokit.errors import (
    AGCFormatError,
    ConfigError,
    DatasetError,
    DemokitError,
    IntegrityError,
    MissingDependencyError,
    TaskError,
)

__all__ = [
    "AGCFormatError",
    "ConfigError",
    "DatasetError",
    "DatasetReader",
    "DatasetWriter",
    "DemokitError",
    "Episode",
    "EpisodeInfo",
    "EpisodeMetadata",
    "EpisodeWriter",
    "IntegrityError",
    "MissingDependencyError",
    "TaskError",
    "__version__",
]
