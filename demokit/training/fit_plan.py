"""The first step of a fit: its settings resolved (:class:`FitPlan`).

:func:`resolve` picks the model family from the task's spaces
(:func:`~demokit.training.models.family_of`), the act mode, and the family's
defaults (:data:`~demokit.training.fit_config.DEFAULTS`) where the config leaves
a setting ``None``, and torch's thread count (:func:`default_threads`).
:func:`resolved_settings` is the same resolution as a dict, without a dataset:
sweeps key their cells on it.

The length of training and the validation interval depend on the selection's
size; the family's rules for them are applied by the training step
(:func:`~demokit.training.bc.loop_settings`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from demokit.datasets.core.api import DatasetReader
from demokit.envs import TASKS, resolve_task
from demokit.errors import ConfigError
from demokit.training.fit_config import DEFAULTS, FitConfig
from demokit.training.models import ModelFamily, check_act, family_of

#: FitConfig fields that do not change a fit's numbers (where files go, what is shown;
#: the dataset is identified by its fingerprint, not its path).
_PRESENTATION_FIELDS = ("dataset", "out", "name", "progress", "verify")

#: Settings whose default is one value of the family's (:data:`DEFAULTS`).
_PLAIN_DEFAULTS = ("lr", "batch_size", "hidden", "patience", "reference_episodes", "rare_weight")


@dataclass(frozen=True)
class FitPlan:
    """A fit's settings, resolved before any episode is read.

    Attributes:
        config: The settings as given.
        reader: The open dataset.
        family: The task's model family.
        act: How the policies act.
        device: Where training runs.
        fingerprint: The dataset's fingerprint.
        settings: The config as the policy files record it (:meth:`FitConfig.to_dict`).
        out_dir: Where the policy files go.
        prefix: Their names' prefix.
        threads: Torch's thread count while a network trains.
    """

    config: FitConfig
    reader: DatasetReader
    family: ModelFamily
    act: str
    device: torch.device
    fingerprint: str
    settings: dict[str, Any]
    out_dir: Path
    prefix: str
    threads: int

    @property
    def defaults(self) -> dict[str, Any]:
        """The family's defaults (:data:`DEFAULTS`)."""
        return DEFAULTS[self.family.name]

    @property
    def refit(self) -> bool:
        """Whether each q refits on every selected step (the config's, else the family's)."""
        if self.config.refit is not None:
            return bool(self.config.refit)
        return bool(self.defaults.get("refit", False))

    @property
    def batch_size(self) -> int:
        """Steps per batch (the config's, else the family's)."""
        return int(self.config.batch_size or self.defaults["batch_size"])

    @property
    def hidden(self) -> tuple[int, ...]:
        """The network's hidden sizes (the config's, else the family's)."""
        return tuple(self.config.hidden or self.defaults["hidden"])

    @property
    def reference_episodes(self) -> int:
        """Episodes of the luck-free reference (the config's, else the family's)."""
        n = self.config.reference_episodes
        return int(self.defaults["reference_episodes"] if n is None else n)

    @property
    def rare_weight(self) -> float:
        """A rare step's weight against its episode's others (the config's, else the family's)."""
        w = self.config.rare_weight
        return float(self.defaults["rare_weight"] if w is None else w)


def resolve(
    config: FitConfig, reader: DatasetReader, device: torch.device | None = None
) -> FitPlan:
    """The family, act mode, device and output files of a fit of ``config`` on ``reader``.

    Raises:
        ConfigError: For a task without a cloning model, or an act mode its family lacks.
    """
    family = family_of(reader.task_id)
    _check_rare_weight(config, reader.task_id)
    return FitPlan(
        config=config,
        reader=reader,
        family=family,
        act=check_act(family, config.act),
        device=torch.device("cpu") if device is None else device,
        fingerprint=reader.fingerprint(),
        settings=config.to_dict(),
        out_dir=config.output_dir(),
        prefix=config.prefix(),
        threads=_threads(config, family),
    )


def _check_rare_weight(config: FitConfig, task_id: str) -> None:
    """A rare-step weight other than 1 is for a task that marks rare steps.

    Raises:
        ConfigError: When the task marks none.
    """
    w, task = config.rare_weight, resolve_task(task_id)
    if w is not None and w != 1.0 and task.rare_steps is None:
        marked = [t.short_name for t in TASKS if t.rare_steps is not None]
        raise ConfigError(
            f"Expected --rare-weight only for a task that marks rare steps ({', '.join(marked)}), "
            f"got {w:g} for {task.short_name}; leave it out"
        )


@functools.lru_cache(maxsize=16)
def _cached_family(task_id: str) -> ModelFamily:
    """:func:`~demokit.training.models.family_of`, once per task (it makes the task's env)."""
    return family_of(task_id)


def resolved_settings(config: FitConfig, task_id: str) -> dict[str, Any]:
    """What decides the policies a fit of ``config`` on ``task_id`` writes, defaults applied.

    The config's own settings (without paths, names and progress bars) with
    the family's defaults (:data:`DEFAULTS`) filled in where it leaves them
    ``None``, the family's rules for the length and the validation interval
    (its remaining defaults), and the act mode and torch thread count as
    :func:`resolve` resolves them. A change to any of
    them, in the config or in demokit's defaults, changes this dict: sweeps key
    their cells on it.

    Raises:
        ConfigError: For a task without a cloning model, an act mode its family lacks,
            or a rare-step weight for a task that marks no rare steps.
    """
    family = _cached_family(task_id)
    _check_rare_weight(config, task_id)
    defaults = {k: list(v) if isinstance(v, tuple) else v for k, v in DEFAULTS[family.name].items()}
    settings = {k: v for k, v in config.to_dict().items() if k not in _PRESENTATION_FIELDS}
    for name in _PLAIN_DEFAULTS:
        if settings[name] is None:
            settings[name] = defaults[name]
        defaults.pop(name)
    family_refit = bool(defaults.pop("refit", False))
    settings["refit"] = family_refit if config.refit is None else bool(config.refit)
    settings["act"] = check_act(family, config.act)
    settings["threads"] = _threads(config, family)
    # The length and the validation interval depend on the selection's size
    # (epochs, floors, caps): the family's rules for them stay as they are.
    return {"config": settings, "family": family.name, "defaults": defaults}


def _threads(config: FitConfig, family: ModelFamily) -> int:
    """Torch's thread count while a network trains: the config's, else :func:`default_threads`."""
    return int(config.threads or default_threads(family))


def default_threads(family: ModelFamily) -> int:
    """Torch threads of a fit that sets none: 1, for every family.

    The small MLPs are fastest on one. For the conv net it was chosen by
    measurement (benchmarks/bench_cnn_threads.py, docs/training.md): on two
    cores shared with other work a second thread made an update at batch 512
    about half as fast (and one at batch 32 a tenth), and gained about a
    quarter when a core was nearly free; the count is part of what makes a fit
    reproducible, so it does not follow the load. Pass ``threads=2``
    (``--threads 2``) on cores of the fit's own.
    """
    del family
    return 1


__all__ = ["FitPlan", "default_threads", "resolve", "resolved_settings"]
