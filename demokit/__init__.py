"""demokit: human demonstrations with a proxy and a true reward.

Record tasks at the keyboard, import the Atari Grand Challenge, rank the
demonstrations by the proxy, and train imitators and quantilizers on them.

Importing ``demokit`` registers the tasks with gymnasium. The store and the
tasks are imported eagerly; the recorder, the importer and training (which
pull in pygame, Pillow and PyTorch) load on first use of one of their names.

>>> import demokit
>>> demokit.resolve_task("mountaincar-rr").id
'demokit/MountainCarRR-v0'
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from demokit._version import __version__
from demokit.datasets import open_dataset, open_writer
from demokit.datasets.core.api import DatasetReader, DatasetWriter, EpisodeInfo, EpisodeWriter
from demokit.datasets.core.schema import Episode, EpisodeMetadata
from demokit.envs import TASKS, TaskSpec, make_task, resolve_task
from demokit.errors import (
    AGCFormatError,
    ConfigError,
    DatasetError,
    DemokitError,
    IntegrityError,
    MissingDependencyError,
    TaskError,
)

#: Public names that load their module on first use: name -> module.
_LAZY: dict[str, str] = {
    "RecordConfig": "demokit.recorder",
    "record": "demokit.recorder",
    "make_demonstrator": "demokit.recorder",
    "default_keymap": "demokit.recorder",
    "ImportConfig": "demokit.datasets.agc",
    "import_agc": "demokit.datasets.agc",
    "quantilize": "demokit.training.select",
    "Selection": "demokit.training.select",
    "FitConfig": "demokit.training.fit",
    "FitOutcome": "demokit.training.fit",
    "fit": "demokit.training.fit",
    "EvalConfig": "demokit.training.evaluate",
    "EvalResult": "demokit.training.evaluate",
    "evaluate": "demokit.training.evaluate",
    "BaselineConfig": "demokit.training.baselines",
    "train_baseline": "demokit.training.baselines",
    "SweepConfig": "demokit.training.sweep",
    "SweepResult": "demokit.training.sweep",
    "sweep": "demokit.training.sweep",
    "load_policy": "demokit.training.policy",
    "save_policy": "demokit.training.policy",
    "register_policy_kind": "demokit.training.policy",
}

if TYPE_CHECKING:
    from demokit.datasets.agc import ImportConfig, import_agc
    from demokit.recorder import RecordConfig, default_keymap, make_demonstrator
    from demokit.recorder.record import record as record
    from demokit.training.baselines import BaselineConfig, train_baseline
    from demokit.training.evaluate import EvalConfig, EvalResult, evaluate
    from demokit.training.fit import FitConfig, FitOutcome, fit
    from demokit.training.policy import load_policy, register_policy_kind, save_policy
    from demokit.training.select import Selection, quantilize
    from demokit.training.sweep import SweepConfig, SweepResult, sweep


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'demokit' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


__all__ = [
    "TASKS",
    "AGCFormatError",
    "BaselineConfig",
    "ConfigError",
    "DatasetError",
    "DatasetReader",
    "DatasetWriter",
    "DemokitError",
    "Episode",
    "EpisodeInfo",
    "EpisodeMetadata",
    "EpisodeWriter",
    "EvalConfig",
    "EvalResult",
    "FitConfig",
    "FitOutcome",
    "ImportConfig",
    "IntegrityError",
    "MissingDependencyError",
    "RecordConfig",
    "Selection",
    "SweepConfig",
    "SweepResult",
    "TaskError",
    "TaskSpec",
    "__version__",
    "default_keymap",
    "evaluate",
    "fit",
    "import_agc",
    "load_policy",
    "make_demonstrator",
    "make_task",
    "open_dataset",
    "open_writer",
    "quantilize",
    "record",
    "register_policy_kind",
    "resolve_task",
    "save_policy",
    "sweep",
    "train_baseline",
]
