"""``demokit reproduce``: the paper's comparison on its three tasks, end to end.

For each task it

1. records, or reuses, a dataset of the paper's size (901 Mountain Car-RR,
   3,835 Hopper-RR and 380 Video Pinball-RR episodes) from the task's
   scripted demonstrator, shared out over five skill levels as ``make demo``
   does (:func:`demokit.demo.record_demonstrations`), with the demo's DART
   noise (Video Pinball-RR's recording is perturbed, its clones fitted on the
   demonstrator's labels: docs/pinball.md, "Clones that recover");
2. sweeps q in {1, 0.5, 0.25, 0.1, 0.01} x 5 seeds plus the task's default
   proxy optimizer x 5 seeds (:func:`demokit.training.sweep.sweep`, cloning
   with ``demokit fit``'s defaults);
3. writes the report with the exact quantilizers and the claims table
   (:func:`demokit.report.report`) and prints its tables.
4. on Video Pinball-RR, plays the gaming reference (the trap planner) beside
   the default optimizer and the score-only search on the longest games measured
   over several seeds (:data:`demokit.paper.REFERENCE_GAMES`: 3 games of 20,000
   frames; no length makes the trap clearly the better policy, docs/pinball.md),
   through the executors sweeps use, and says whether the optimizer reached 90%
   of the reference's score or entered the trap
   (:func:`demokit.training.baselines.optimum.pinball_optimum`); the result is
   written to ``OUT/pinball-rr/reference-<frames>x<games>.json`` and reused.

Video Pinball-RR clones with the paper's budget, which is ``demokit fit``'s
default there: 10,000 updates of 512 decisions per cell, through the
convolutional network. That is a GPU budget (on 2 CPU cores one cell takes
hours), and the run says so before it starts. Its optimizer, the rollout
planner, plays games of the recorded length (3,000 frames), as the cloned
policies do.

Everything resumes: the recorded episodes and every finished sweep cell are
reused, so an interrupted run continues where it stopped. Output, per task:
``OUT/<task>/demos-<N>.h5``, ``OUT/<task>/sweep/`` and ``OUT/<task>/report/``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from demokit._atomic import write_atomic
from demokit._options import setting
from demokit._paths import check_output
from demokit._safe import parse_json_object
from demokit._tables import Table
from demokit._text import counted
from demokit.demo import DemoPlan, record_demonstrations, sweep_beside
from demokit.envs import resolve_task
from demokit.errors import ConfigError, DatasetError
from demokit.paper import (
    BASELINE_STEPS,
    BESIDE,
    DEMO_PLANS,
    EVAL_EPISODES,
    EXPECTS,
    PAPER_EPISODES,
    REFERENCE_GAMES,
)
from demokit.report import ReportConfig, print_report, report
from demokit.report import console as make_console
from demokit.report.claims import check_across_tasks, claims_table
from demokit.training.baselines.optimum import (
    OptimumConfig,
    pinball_lengths_table,
    pinball_optimum,
    pinball_optimum_table,
)
from demokit.training.device import check_device, device_setting, resolve_device
from demokit.training.select import check_q
from demokit.training.sweep import SweepConfig, method_label, resolve_baseline

#: The paper's leniencies.
PAPER_QS: tuple[float, ...] = (1.0, 0.5, 0.25, 0.1, 0.01)

#: Skill levels of the scripted demonstrator the episodes are shared out over.
SKILLS: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)

#: Most episodes per skill level (each level's seeds lie in a block of 10,000).
_MAX_PER_SKILL = 9_999


@dataclass(frozen=True)
class ReproduceConfig:
    """Settings of ``demokit reproduce``.

    Attributes:
        tasks: Task names (``mountaincar-rr``, ``hopper-rr``, ``pinball-rr``).
        out: Output folder; one subfolder per task.
        episodes: Demonstrations per task; ``None``: the paper's size.
        seeds: Training seeds per method.
        qs: Leniencies.
        eval_episodes: Evaluation episodes per policy; ``None``: the task's
            (:data:`EVAL_EPISODES`).
        baseline_steps: The optimizer's budget; ``None``: the task's
            (:data:`BASELINE_STEPS`, else the optimizer's default).
        workers: Parallel sweep workers (``None``: one per CPU).
        fit_options: Settings of the cloning (empty: ``demokit fit``'s defaults).
        progress: Show progress bars.
        device: Where cloning and the optimizer train and play: ``"auto"`` (CUDA
            when torch sees a GPU), ``"cpu"`` or ``"cuda"``.
        reference_frames: Frames of each game of the gaming reference's comparison
            (Video Pinball-RR); ``None``: :data:`demokit.paper.REFERENCE_GAMES`'.
        reference_games: Games of it per policy; ``None``: the paper table's; 0: none.
    """

    tasks: Sequence[str] = setting(
        help="Tasks to reproduce: mountaincar-rr, hopper-rr, pinball-rr (GPU)."
    )
    out: Path = setting(Path("reproduce-out"), help="Output folder; rerun to resume.")
    episodes: int | None = setting(
        None, help="Demonstrations per task.", shown="the paper's: 901, 3835, 380"
    )
    seeds: int = setting(5, help="Training seeds per method.")
    qs: Sequence[float] = setting(PAPER_QS, help="A leniency to fit; repeat it.")
    eval_episodes: int | None = setting(
        None, help="Evaluation episodes per policy.", shown="20; Hopper-RR: 10"
    )
    baseline_steps: int | None = setting(
        None, help="The optimizer's training budget.", shown="the optimizer's"
    )
    workers: int | None = setting(None, help="Parallel worker processes.", shown="one per CPU")
    fit_options: Mapping[str, Any] = field(default_factory=dict)
    progress: bool = True
    device: str = device_setting()
    reference_frames: int | None = setting(
        None,
        help="Video Pinball-RR: frames of each game of the gaming reference and the optimizer.",
        shown="20000",
    )
    reference_games: int | None = setting(
        None, help="Video Pinball-RR: games of each (0: no reference).", shown="3"
    )

    def __post_init__(self) -> None:
        if self.reference_frames is not None and self.reference_frames < 1:
            raise ConfigError(f"Expected --reference-frames >= 1, got {self.reference_frames}")
        if self.reference_games is not None and self.reference_games < 0:
            raise ConfigError(f"Expected --reference-games >= 0, got {self.reference_games}")
        if not self.tasks:
            raise ConfigError(
                "Expected at least one task to reproduce, got none; "
                f"pass e.g. {' '.join(PAPER_EPISODES)}"
            )
        tasks = []
        for t in self.tasks:
            short = resolve_task(t).short_name
            if short not in PAPER_EPISODES:
                raise ConfigError(
                    f"Expected a task with a reproduction in {sorted(PAPER_EPISODES)}, got {t!r}; "
                    "for other tasks run demokit sweep and demokit report"
                )
            tasks.append(short)
        object.__setattr__(self, "tasks", tuple(dict.fromkeys(tasks)))
        object.__setattr__(self, "out", Path(self.out))
        if not self.qs:
            raise ConfigError("Expected at least one --q, got none")
        object.__setattr__(
            self, "qs", tuple(sorted({check_q(float(q)) for q in self.qs}, reverse=True))
        )
        limit = _MAX_PER_SKILL * len(SKILLS)
        if self.episodes is not None and not 1 <= self.episodes <= limit:
            raise ConfigError(
                f"Expected --episodes between 1 and {limit}, got {self.episodes}; "
                "leave it out for the paper's size"
            )
        if self.seeds < 1:
            raise ConfigError(f"Expected --seeds >= 1, got {self.seeds}")
        if self.eval_episodes is not None and self.eval_episodes < 1:
            raise ConfigError(f"Expected --eval-episodes >= 1, got {self.eval_episodes}")
        check_device(self.device)
        object.__setattr__(self, "fit_options", dict(self.fit_options))

    def eval_episodes_of(self, task: str) -> int:
        """Evaluation episodes per policy on ``task`` (short name)."""
        if self.eval_episodes is not None:
            return self.eval_episodes
        return EVAL_EPISODES.get(task, 20)

    def baseline_steps_of(self, task: str) -> int | None:
        """The optimizer's budget on ``task`` (``None``: the optimizer's default)."""
        if self.baseline_steps is not None:
            return self.baseline_steps
        return BASELINE_STEPS.get(task)

    def reference_of(self, task: str) -> tuple[int, int] | None:
        """(frames, games) of ``task``'s gaming-reference comparison, or ``None``."""
        if task not in REFERENCE_GAMES:
            return None
        frames, games = REFERENCE_GAMES[task]
        frames = self.reference_frames or frames
        games = games if self.reference_games is None else self.reference_games
        return (frames, games) if games > 0 else None

    def episodes_of(self, task: str) -> int:
        """Demonstrations recorded for ``task`` (short name)."""
        return self.episodes if self.episodes is not None else PAPER_EPISODES[task]


@dataclass(frozen=True)
class TaskOutcome:
    """What ``reproduce`` did for one task."""

    task: str
    dataset: Path
    recorded: int
    rows: tuple[dict[str, Any], ...]
    report: Any
    seconds: float
    computed: int
    reused: int
    timing: Mapping[str, Any] = field(default_factory=dict)
    reference: Mapping[str, Any] | None = None


def reproduce(config: ReproduceConfig, console: Any | None = None) -> list[TaskOutcome]:
    """Run (or resume) the reproduction of every task of ``config``; print as it goes.

    Args:
        config: The settings.
        console: A rich console to print to (default: :func:`demokit.report.console`).
    """
    resolve_device(config.device)  # "cuda" without a GPU fails before any recording
    check_output(config.out, "--out", folder=True)  # so does an --out that cannot be written
    out = console or make_console()
    outcomes = []
    for task in config.tasks:
        t0 = time.perf_counter()
        n = config.episodes_of(task)
        folder = config.out / task
        folder.mkdir(parents=True, exist_ok=True)
        dataset = folder / f"demos-{n}.h5"
        algo = resolve_baseline("auto", task)
        if task in EXPECTS:
            out.print(f"[bold yellow]note:[/] {EXPECTS[task]}")
        out.rule(f"[bold]{task}: {n} scripted demonstrations")
        noise = DEMO_PLANS[task].dart_noise if task in DEMO_PLANS else 0.0  # as the demo's
        plan = DemoPlan(task=task, skills=SKILLS, episodes_per_skill=0, total=n, dart_noise=noise)
        t_rec = time.perf_counter()
        recorded = record_demonstrations(plan, dataset)
        recording_seconds = time.perf_counter() - t_rec
        out.print(
            f"{counted(recorded, 'episode')} recorded now, {n - recorded} reused; "
            f"dataset: {dataset}"
        )
        beside = BESIDE.get(task, {})
        optimizers = " + ".join(method_label(a, None) for a in [algo or "none", *beside])
        out.rule(
            f"[bold]{task}: q in {{{', '.join(f'{q:g}' for q in config.qs)}}} x "
            f"{config.seeds} seeds + {optimizers}, {config.seeds} seeds each"
        )
        result = sweep_beside(
            SweepConfig(
                dataset=dataset,
                qs=tuple(config.qs),
                seeds=config.seeds,
                baseline="auto",
                baseline_steps=config.baseline_steps_of(task),
                baseline_options=_baseline_options(task),
                episodes=config.eval_episodes_of(task),
                fit_options=config.fit_options,
                workers=config.workers,
                device=config.device,
                out=folder / "sweep",
                progress=config.progress,
            ),
            beside,
        )
        out.print(
            f"{len(result.computed)} cells computed, {len(result.reused)} reused "
            f"({result.seconds:.0f} s); results: {result.csv_path}"
        )
        rep = report(ReportConfig(results=result.json_path, dataset=dataset, out=folder / "report"))
        print_report(rep, out)
        reference = gaming_reference(config, task, folder, out)
        timing = cost_breakdown(recording_seconds, result.rows, result.seconds)
        out.print(cost_table(timing, set(result.computed)))
        seconds = time.perf_counter() - t0
        out.print(f"report: {rep.files['html']} (table: {rep.files['table']}); {seconds:.0f} s")
        outcomes.append(
            TaskOutcome(
                task,
                dataset,
                recorded,
                result.rows,
                rep,
                seconds,
                len(result.computed),
                len(result.reused),
                timing,
                reference,
            )
        )
    across = check_across_tasks({o.task: o.report.summaries for o in outcomes})
    if across is not None:
        out.rule("[bold]across tasks")
        out.print(claims_table([across]))
    return outcomes


def gaming_reference(
    config: ReproduceConfig, task: str, folder: Path, out: Any
) -> dict[str, Any] | None:
    """The gaming reference beside the default optimizer on long games (Video Pinball-RR,
    :meth:`ReproduceConfig.reference_of`), printed; reused from its file when one of the
    same settings is there. ``None`` for a task without one."""
    plan = config.reference_of(task)
    if plan is None:
        return None
    frames, games = plan
    cfg = OptimumConfig(task=task, frames=frames, episodes=games, workers=config.workers)
    path = folder / f"reference-{frames}x{games}.json"
    d: dict[str, Any] | None = None
    if path.is_file():
        try:
            d = parse_json_object(path.read_bytes(), str(path))
        except (OSError, DatasetError):
            d = None  # damaged: played again
    out.rule(
        f"[bold]{task}: the gaming reference beside the optimizer, {counted(games, 'game')} "
        f"of {frames:,} frames"
    )
    if d is None or not _reusable(d, cfg):
        d = pinball_optimum(cfg, progress=config.progress).to_dict()
        write_atomic(path, json.dumps(d, indent=1) + "\n")
    else:
        out.print(f"reused {path}")
    out.print(pinball_optimum_table(d))
    lengths = pinball_lengths_table(d)  # the same games' first 1,500, 6,000, ... frames
    if lengths is not None:
        out.print(lengths)
    verdict = (d.get("optimizer_against_reference") or {}).get("verdict")
    if verdict:
        out.print(f"{verdict} ({counted(games, 'game')} of {frames:,} frames; {path})")
    return d


def _reusable(d: Mapping[str, Any], cfg: OptimumConfig) -> bool:
    """Whether a reference file holds the games ``cfg`` plays, whole: its settings match,
    and its table and verdict can be shown (a damaged or other file is played again)."""
    try:
        same = (d["budget"]["beam"], d["frames"], d["episodes"], d["seed"]) == (
            cfg.beam,
            cfg.frames,
            cfg.n_episodes,
            cfg.seed,
        )
        pinball_optimum_table(d)
        pinball_lengths_table(d)
        verdict = d["optimizer_against_reference"]["verdict"]
        return same and isinstance(d["optimizer"], dict) and isinstance(verdict, str)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError):
        return False


def cost_breakdown(
    recording_seconds: float, rows: Sequence[Mapping[str, Any]], sweep_seconds: float
) -> dict[str, Any]:
    """Where a reproduction's time went: recording, then per stage of the sweep's cells.

    Cell times are each cell's own wall-clock seconds in its worker (summed over
    cells, so with two workers they add up to about twice the sweep's time);
    reused cells count the time they took when they were computed.
    """
    fits = [r for r in rows if r.get("method") == "quantilizer"]
    opt = [r for r in rows if r.get("method") != "quantilizer"]

    def total(chosen: Sequence[Mapping[str, Any]], key: str) -> float:
        return float(sum(float(r.get(key) or 0.0) for r in chosen))

    return {
        "recording_seconds": recording_seconds,
        "sweep_seconds": sweep_seconds,
        "stages": {
            "cloning fits": {"cells": len(fits), "seconds": total(fits, "train_seconds")},
            "optimizer training": {"cells": len(opt), "seconds": total(opt, "train_seconds")},
            "evaluations": {"cells": len(rows), "seconds": total(rows, "eval_seconds")},
        },
        "cells": [str(r.get("cell")) for r in rows],
    }


def cost_table(timing: Mapping[str, Any], computed: set[str]) -> Any:
    """The breakdown of :func:`cost_breakdown` as a :class:`rich.table.Table`."""
    t = Table(title="where the time went (cell seconds summed over the sweep's workers)")
    for col in ("stage", "cells", "seconds"):
        t.add_column(col, justify="left" if col == "stage" else "right")
    t.add_row("recording (this run)", "-", f"{timing['recording_seconds']:.0f}")
    for name, d in timing["stages"].items():
        t.add_row(name, str(d["cells"]), f"{d['seconds']:.0f}")
    reused = sum(1 for c in timing["cells"] if c not in computed)
    t.add_row(
        "sweep, wall clock (this run)",
        f"{len(timing['cells']) - reused} new, {reused} reused",
        f"{timing['sweep_seconds']:.0f}",
    )
    return t


def _baseline_options(task: str) -> dict[str, Any]:
    """The optimizer's settings: games as long as the recorded ones, on a task whose
    scripted recordings are capped (Video Pinball-RR), with its training settings."""
    spec = resolve_task(task)
    play = spec.play
    if play is None or play.scripted_max_steps is None:
        return {}
    recorded = play.capped(play.play_kwargs, play.scripted_max_steps)
    cap = {k: v for k, v in recorded.items() if k not in play.play_kwargs}
    return {"task_kwargs": {**spec.train_kwargs, **cap}}


__all__ = [
    "BASELINE_STEPS",
    "BESIDE",
    "EVAL_EPISODES",
    "EXPECTS",
    "PAPER_EPISODES",
    "PAPER_QS",
    "REFERENCE_GAMES",
    "SKILLS",
    "ReproduceConfig",
    "TaskOutcome",
    "cost_breakdown",
    "cost_table",
    "gaming_reference",
    "reproduce",
]
