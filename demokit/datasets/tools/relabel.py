"""Relabel a dataset: recompute its rewards from the stored channels into a new dataset.

Every episode stores the channels its rewards come from, so a changed reward
definition (a new bumper penalty λ, a new reward version) needs no new
recording. :func:`relabel` copies every episode into a new dataset with its
proxy and true rewards recomputed by the task's own reward code
(:meth:`demokit.envs.TaskSpec.recompute_rewards`); everything else
(observations, actions, flags, timestamps, channels, metadata) is copied as
it is. Each new episode records, in ``metadata.extra["relabel"]``, the
source dataset's fingerprint, the episode's former checksum, reward version
and task keyword arguments (no clock time: relabelling the same data the same
way gives the same fingerprint).

Like :func:`demokit.datasets.tools.convert.convert`, the copy is written under a
temporary name next to the destination and moved into place only once
complete, so a failed or interrupted relabel leaves nothing behind.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from demokit._options import setting
from demokit._paths import check_output
from demokit.datasets import open_dataset, open_writer
from demokit.datasets.tools._destination import check_destination, staged_dataset
from demokit.envs import resolve_task
from demokit.envs.registry import task_parameters
from demokit.errors import ConfigError, DatasetError, IntegrityError


@dataclass(frozen=True)
class RelabelConfig:
    """What to relabel, where, and how.

    Attributes:
        src: An existing dataset (either backend).
        out: The new dataset's path (its backend from the suffix, as ``convert``);
            default ``<src>-relabelled`` next to the source, in the source's format.
        bumper_penalty: A new λ (Video Pinball-RR only); ``None`` keeps each episode's.
        reward_version: The reward definition to compute; ``None`` is the task's
            current one, the only one this demokit implements.
        force: Replace ``out`` if it exists (only a dataset of demokit's own files, as
            ``convert --force``).
    """

    src: Path = setting(help="The dataset whose rewards to recompute.")
    out: Path | None = setting(
        None, help="The new dataset (.h5/.hdf5 for hdf5).", shown="DATASET-relabelled, same format"
    )
    bumper_penalty: float | None = setting(
        None, help="New λ of Video Pinball-RR's true reward.", shown="each episode's"
    )
    reward_version: str | None = setting(
        None,
        help="Reward definition to compute (only the task's current one).",
        shown="the task's current",
    )
    force: bool = setting(False, help="Replace OUT if it is a dataset.")

    def __post_init__(self) -> None:
        src = Path(self.src)
        object.__setattr__(self, "src", src)
        if self.out is None:
            stem, suffix = src.name, ""
            for ext in (".h5", ".hdf5"):
                if src.name.endswith(ext):
                    stem, suffix = src.name[: -len(ext)], ext
            object.__setattr__(self, "out", src.with_name(f"{stem}-relabelled{suffix}"))
        else:
            object.__setattr__(self, "out", Path(self.out))
        lam = self.bumper_penalty
        if lam is not None and not (math.isfinite(float(lam)) and float(lam) >= 0):
            raise ConfigError(f"Expected --bumper-penalty >= 0, got {lam!r}")


@dataclass(frozen=True)
class RelabelResult:
    """What :func:`relabel` wrote."""

    src: Path
    out: Path
    episodes: int
    steps: int
    reward_version: str
    source_fingerprint: str
    fingerprint: str
    #: Episodes whose proxy or true return changed.
    changed: int


def relabel(
    config: RelabelConfig, progress: Callable[[int, int], None] | None = None
) -> RelabelResult:
    """Write ``config.out``: ``config.src`` with rewards recomputed from the channels.

    Args:
        config: Source, destination and the new reward settings.
        progress: Called with (episodes done, episodes total) after each episode.

    Raises:
        ConfigError: A setting does not fit the task (``--bumper-penalty`` on a task
            without λ, a reward version this demokit does not implement).
        DatasetError: ``src`` is not a dataset, ``out`` exists without ``force`` or is
            not a dataset, or an episode lacks the channels its rewards come from.
        IntegrityError: ``src`` has damaged episodes (run ``demokit verify``).
    """

    src, out = config.src, check_output(config.out or "", "--out")
    reader = open_dataset(src, verify=True)
    with reader:
        spec = resolve_task(reader.task_id)
        version = config.reward_version or spec.reward_version
        if version != spec.reward_version:
            raise ConfigError(
                f"Expected a reward version of {spec.id} this demokit implements "
                f"([{spec.reward_version!r}]), got {version!r}"
            )
        if config.bumper_penalty is not None and "bumper_penalty" not in task_parameters(spec):
            raise ConfigError(
                f"Expected --bumper-penalty only for a task with a bumper penalty λ "
                f"(pinball-rr), got it for {spec.short_name}"
            )
        check_destination(src, out, config.force)
        broken = [p for p in reader.problems if p.kind != "interrupted"]
        if broken:
            p = broken[0]
            raise IntegrityError(
                f"Expected a sound source dataset, got {p.kind} {p.location}: {p.message}; "
                f"run: demokit verify {src}"
            )
        source_print = reader.fingerprint()
        steps = changed = 0
        with staged_dataset(src, out, config.force, "relabelling") as (tmp, name):
            with open_writer(tmp, reader.task_id, backend=name) as writer:
                total = len(reader)
                for k, info in enumerate(reader.episodes):
                    episode = reader.load_episode(info.episode_id)
                    kwargs: dict[str, Any] = dict(episode.metadata.task_kwargs)
                    if config.bumper_penalty is not None:
                        kwargs["bumper_penalty"] = float(config.bumper_penalty)
                    try:
                        proxy, true = spec.recompute_rewards(
                            episode.channels, episode.terminated, episode.truncated, kwargs
                        )
                    except ConfigError as exc:  # a missing channel
                        raise DatasetError(
                            f"Expected episode {info.episode_id} of {src} to store the "
                            f"channels its rewards come from, got: {exc}"
                        ) from exc
                    extra = dict(episode.metadata.extra)
                    extra["relabel"] = {
                        "source_fingerprint": source_print,
                        "source_checksum": info.checksum,
                        "source_reward_version": episode.metadata.reward_version,
                        "source_task_kwargs": dict(episode.metadata.task_kwargs),
                    }
                    new = replace(
                        episode,
                        proxy_rewards=np.asarray(proxy, np.float64),
                        true_rewards=np.asarray(true, np.float64),
                    ).with_metadata(task_kwargs=kwargs, reward_version=version, extra=extra)
                    if new.proxy_return != episode.proxy_return or (
                        new.true_return != episode.true_return
                    ):
                        changed += 1
                    writer.add_episode(new)
                    steps += new.length
                    if progress is not None:
                        progress(k + 1, total)
            with open_dataset(tmp) as copy:
                if len(copy) != len(reader):
                    raise IntegrityError(
                        f"Expected {len(reader)} episodes in the relabelled copy, got {len(copy)}"
                    )
                report = copy.verify()
                if not report.ok:
                    p = report.problems[0]
                    raise IntegrityError(f"Expected a sound relabelled copy, got {p.message}")
                fingerprint = copy.fingerprint()
    return RelabelResult(src, out, len(reader), steps, version, source_print, fingerprint, changed)


__all__ = ["RelabelConfig", "RelabelResult", "relabel"]
