"""Importing Atari Grand Challenge trajectories into a demokit dataset.

:func:`import_agc` runs in two phases. The *scan*
(:func:`~demokit.datasets.agc.scan.scan`) reads every trajectory file
of the game, checks it (:func:`~demokit.datasets.agc.parse.read_trajectory`),
checks that its screens are present (:func:`~demokit.datasets.agc.screens.list_screens`)
and that its ``db traj id`` is not a duplicate, and applies the filters. The
*import* decodes the screens of the trajectories that passed in worker
processes (:class:`~demokit.datasets.agc.screens.ScreenPipeline`) and streams
them into the dataset one episode at a time, so memory stays flat whatever
the trajectory length. A screen that fails to decode discards its episode:
nothing half-imported stays in the dataset.

Episode layout (``N`` rows, ``N`` screens): the observations are the ``N``
screens, so an episode has ``T = N - 1`` steps. Step ``t`` takes row ``t``'s
action and leads to screen ``t + 1``; its proxy reward is row ``t + 1``'s
``reward`` (the score change that the frame shows) and its bumper flag is read
from screen ``t + 1``. Row 0's reward is zero in both releases after the
reset-row rule, so the proxy return is the trajectory's final score. The last
step is ``terminated`` when the last row is terminal and ``truncated``
otherwise (the player quit, status ``ended_by_operator``, or ``--max-frames``
cut it).
"""

from __future__ import annotations

import hashlib
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from demokit._paths import check_output
from demokit._version import __version__
from demokit.datasets import EpisodeMetadata, open_dataset, open_writer
from demokit.datasets.agc.games import GameInfo, action_table, game_info
from demokit.datasets.agc.job import (
    AGC_FPS,
    ROW_STATUSES,
    ImportConfig,
    ImportReport,
    ProgressFn,
    ReportRow,
)
from demokit.datasets.agc.palette import PaletteMap, colour_of
from demokit.datasets.agc.parse import AGCProblemError
from demokit.datasets.agc.scan import (
    Planned,
    episode_id_for,
    find_sources,
    relative,
    relocate,
    row_order,
    scan,
    task_settings,
)
from demokit.datasets.agc.screens import DecodeSpec, Job, ScreenPipeline
from demokit.envs import resolve_task
from demokit.errors import AGCFormatError


def import_agc(config: ImportConfig, progress: ProgressFn | None = None) -> ImportReport:
    """Import one game of the Atari Grand Challenge into a dataset (see the module doc).

    Args:
        config: What to import and how.
        progress: Called with (frames done, frames to do) as screens are stored.

    Returns:
        The :class:`ImportReport`, one row per trajectory file.

    Raises:
        AGCFormatError: ``config.strict`` and a trajectory has a problem (the
            message names the file and line), or ROOT holds nothing of the game.
        DatasetError: The output is a dataset of another task.
    """
    t0 = time.perf_counter()
    game = game_info(config.game)
    assert config.out is not None and config.workers is not None
    out = check_output(config.out, "--out")
    report = ImportReport(
        out=out,
        game=game.folder,
        task_id=game.task_id,
        action_table=action_table(game).tolist(),
        minimal_actions=list(game.minimal_actions),
    )

    # The decoding workers start up (imports, tables) while the trajectories are scanned.
    with ScreenPipeline(int(config.workers or 1), batch_size=config.batch_size) as pipeline:
        existing: dict[str, Any] = {}
        if out.exists():
            with open_dataset(out) as reader:
                existing = {info.episode_id: info for info in reader.episodes}
        planned = scan(config, game, existing, report)
        if planned:
            _import_all(config, game, out, planned, pipeline, report, progress)
    report.seconds = time.perf_counter() - t0
    report.rows.sort(key=row_order)
    return report


def _import_all(
    config: ImportConfig,
    game: GameInfo,
    out: Path,
    planned: list[Planned],
    pipeline: ScreenPipeline,
    report: ImportReport,
    progress: ProgressFn | None,
) -> None:
    """Write the planned trajectories into ``out``; a dataset this run created and
    nothing was imported into is removed again."""

    parent = out.parent if str(out.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    ours = [out, out.with_name(out.name + ".journal"), out.with_name(out.name + ".lock")]
    before = {p for p in ours if p.exists() or p.is_symlink()}
    try:
        with open_writer(out, game.task_id, backend=config.backend) as writer:
            writer.remove_episodes(p.episode_id for p in planned if p.replaces)
            _import_planned(config, game, planned, writer, report, progress, pipeline)
    finally:
        if not report.imported and out not in before:
            # Nothing was imported: leave no trace of the dataset this run created.
            for p in ours:
                if p not in before and (p.exists() or p.is_symlink()):
                    shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()


class _Episode:
    """Streams one planned trajectory into the writer, batch by batch."""

    def __init__(self, config: ImportConfig, game: GameInfo, plan: Planned, table: np.ndarray):
        self.plan = plan
        traj = plan.trajectory
        n = len(plan.screens)
        self.n = n
        self.minimal = table[traj.actions[:n].astype(np.int64)]
        self.full = traj.actions[:n].astype(np.int64)
        self.rewards = traj.rewards[:n].astype(np.float64)
        self.scores = traj.scores[:n].astype(np.int64)
        self.terminal_last = bool(traj.terminal[n - 1]) and n == traj.num_rows
        self.game = game
        self.config = config
        self.writer: Any = None
        self.unmapped: set[int] = set()
        self.ambiguous: set[int] = set()
        self.digest = hashlib.sha256()  # of the screens' own SHA-256s, in frame order
        kwargs, self.reward_version = task_settings(config, game)
        if game.is_task:
            self.task: Any = resolve_task(game.task_id)
        else:
            self.task = None
        self.task_kwargs = kwargs

    def metadata(self, extra_after: dict[str, Any] | None = None) -> Any:

        traj, plan = self.plan.trajectory, self.plan
        status = (
            "complete" if self.terminal_last or self.n < plan.rows_total else "ended_by_operator"
        )
        extra: dict[str, Any] = {
            "release": traj.release,
            "release_folder": plan.source.label,
            "game": self.game.folder,
            "trajectory_id": traj.traj_id,
            "db_traj_id": traj.db_traj_id,
            "source_file": relative(Path(traj.source), plan.source.root),
            "source_sha256": traj.sha256,
            "rows": self.n,
            "rows_in_file": plan.rows_total,
            "final_score": traj.final_score,
            "ends_terminal": traj.ends_terminal,
            "palette": self.config.palette,
            "stray_spaces": traj.stray_spaces,
            "score_wraps": traj.score_wraps,
            "reset_rows_zeroed": traj.reset_rows_zeroed,
            "minimal_actions": list(self.game.minimal_actions),
            "full_to_minimal": action_table(self.game).tolist(),
            "observations": "one per row's screen; T = rows - 1 steps",
        }
        if extra_after:
            extra.update(extra_after)
        return EpisodeMetadata(
            episode_id=plan.episode_id,
            task_id=self.game.task_id,
            task_kwargs=self.task_kwargs,
            reward_version=self.reward_version,
            seed=None,
            operator="agc",
            source=f"agc-{traj.release}",
            target_fps=AGC_FPS,
            achieved_fps=AGC_FPS,
            status=status,
            versions={"demokit": __version__},
            extra=extra,
        )

    def add_batch(
        self, dataset: Any, start: int, frames: np.ndarray, bumper: np.ndarray | None
    ) -> None:
        m = len(frames)
        first = 0
        if start == 0:
            self.writer = dataset.begin_episode(self.metadata(), frames[0].copy())
            first = 1
        g = np.arange(start + first, start + m)  # row index of each step's screen
        if not len(g):
            return
        proxy = self.rewards[g]
        channels_arr: dict[str, np.ndarray] = {
            "ale_action": self.full[g - 1],
            "score_delta": proxy,
            "score": self.scores[g],
        }
        if self.task is not None:
            assert bumper is not None
            channels_arr["bumper"] = np.asarray(bumper[first:], bool)
        term = np.zeros(len(g), bool)
        trunc = np.zeros(len(g), bool)
        if g[-1] == self.n - 1:
            term[-1] = self.terminal_last
            trunc[-1] = not self.terminal_last
        if self.task is not None:
            _, true = self.task.recompute_rewards(channels_arr, term, trunc, self.task_kwargs)
        else:
            true = proxy
        actions = self.minimal[g - 1].tolist()
        names = list(channels_arr)
        cols = [channels_arr[k].tolist() for k in names]
        proxy_l, true_l = proxy.tolist(), np.asarray(true, np.float64).tolist()
        term_l, trunc_l = term.tolist(), trunc.tolist()
        stamps = (g / AGC_FPS).tolist()
        step = self.writer.step
        for j in range(len(g)):
            step(
                actions[j],
                frames[first + j],
                proxy_l[j],
                true_l[j],
                term_l[j],
                trunc_l[j],
                {k: c[j] for k, c in zip(names, cols, strict=True)},
                stamps[j],
            )

    def finish(self) -> Any:
        final = self.metadata(
            {
                "screens_sha256": self.digest.hexdigest(),
                "palette_unmapped": sorted(f"#{c:06x}" for c in self.unmapped),
                "palette_ambiguous": sorted(f"#{c:06x}" for c in self.ambiguous),
            }
        )
        return self.writer.finish(status=final.status, extra=dict(final.extra))

    def discard(self) -> None:
        if self.writer is not None and not self.writer.closed:
            self.writer.discard()


def _import_planned(
    config: ImportConfig,
    game: GameInfo,
    planned: list[Planned],
    dataset: Any,
    report: ImportReport,
    progress: ProgressFn | None,
    pipeline: ScreenPipeline,
) -> None:
    table = action_table(game)
    spec = DecodeSpec(
        palette_game=game.folder if config.palette == "ale" else None,
        bumper=game.is_task,
    )
    total = sum(len(p.screens) for p in planned)
    palette = PaletteMap.for_game(game.folder, spec.max_distance) if spec.palette_game else None
    done = 0
    if progress:
        progress(0, total)
    by_key = {i: p for i, p in enumerate(planned)}

    def jobs() -> Iterator[Job]:
        for i, p in by_key.items():
            yield Job(i, p.screens, spec)

    current: _Episode | None = None
    failed: set[int] = set()
    try:
        for batch in pipeline.run(jobs()):
            plan = by_key[batch.key]
            if batch.key in failed:
                continue
            if batch.start == 0:
                current = _Episode(config, game, plan, table)
            assert current is not None
            result = batch.result
            if isinstance(result, AGCProblemError):
                current.discard()
                failed.add(batch.key)
                problem = relocate(result, Path(plan.trajectory.source), "", plan.source)
                if config.strict:
                    raise AGCFormatError(
                        f"{problem} (stopped by --strict; {len(report.imported)} "
                        "trajectories imported before it are complete in the output)"
                    ) from None
                removed = (
                    f"; its earlier copy was removed ({plan.replaces})" if plan.replaces else ""
                )
                report.rows.append(
                    ReportRow(
                        plan.row_label,
                        "skipped",
                        problem.detail + removed,
                        problem.location,
                        len(plan.screens),
                        kind=problem.kind,
                    )
                )
                done += len(plan.screens) - batch.start
                if progress:
                    progress(done, total)
                current = None
                continue
            current.add_batch(dataset, batch.start, result.frames, result.bumper)
            current.digest.update(result.digests)
            current.unmapped |= result.unmapped
            current.ambiguous |= result.ambiguous
            done += len(result.frames)
            if progress:
                progress(done, total)
            if batch.last:
                current.finish()
                report.add_actions(current.full[: current.n - 1])
                if palette is not None:
                    flagged = sorted(current.unmapped | current.ambiguous)
                    report.add_colours([palette.match(colour_of(c)) for c in flagged])
                report.rows.append(
                    ReportRow(plan.row_label, "imported", plan.replaces, relative(
                        Path(plan.trajectory.source), plan.source.root),
                        len(plan.screens), plan.episode_id)
                )  # fmt: skip
                current = None
    except BaseException:
        if current is not None:
            current.discard()
        raise


__all__ = [
    "AGC_FPS",
    "ROW_STATUSES",
    "ImportConfig",
    "ImportReport",
    "ReportRow",
    "episode_id_for",
    "find_sources",
    "import_agc",
]
