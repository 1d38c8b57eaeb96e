"""Importing Atari Grand Challenge trajectories into a demokit dataset.

:func:`import_agc` runs in two phases. The *scan* reads every trajectory file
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

import shutil
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from demokit._paths import check_output
from demokit.datasets.agc.games import (
    SCORE_REWARD_VERSION,
    GameInfo,
    action_table,
    game_info,
)
from demokit.datasets.agc.parse import AGCProblemError, Trajectory, read_trajectory
from demokit.datasets.agc.screens import (
    DEFAULT_BATCH,
    DecodeSpec,
    Job,
    ScreenPipeline,
    available_cores,
    list_screens,
)
from demokit.errors import AGCFormatError, ConfigError

#: Frame rate of the recordings (one row per emulator frame).
AGC_FPS = 60.0
#: Row statuses of an :class:`ImportReport`.
ROW_STATUSES: tuple[str, ...] = ("imported", "present", "filtered", "skipped")

#: Progress callback: (frames done, frames to do).
ProgressFn = Callable[[int, int], None]


@dataclass
class ImportConfig:
    """What :func:`import_agc` imports, and how.

    Attributes:
        root: A release folder (with ``trajectories/`` and ``screens/``), a
            folder holding release folders, a game's ``trajectories/<game>``
            folder, or a folder with ``trajectories/`` and ``screens/`` of one game.
        game: The game to import (folder name, e.g. ``pinball``).
        out: The dataset to write (default ``agc-<game>`` in the current folder);
            a ``.h5`` path selects the hdf5 backend.
        strict: Stop at the first problem instead of skipping the trajectory.
        max_frames: Keep at most this many rows (and screens) of each trajectory.
        min_score: Import only trajectories whose final score is at least this.
        only_terminal: Import only trajectories whose last row is terminal.
        palette: ``"ale"`` maps screen colours to the emulator's; ``"keep"``
            stores them unchanged. Default: ``ale`` for Video Pinball, else ``keep``.
        workers: Processes decoding screens (default: the cores available; 1 =
            decode in this process).
        bumper_penalty: λ of Video Pinball's true reward (default: the task's).
        backend: ``"mcap"`` or ``"hdf5"`` (default: from ``out``).
        batch_size: Screens per decoding batch.
        limit: Import only the first N trajectories (in release-folder and id order)
            that pass the checks and filters; those already present count too, so a
            re-run with a larger N imports the next ones.
    """

    root: Path
    game: str = "pinball"
    out: Path | None = None
    strict: bool = False
    max_frames: int | None = None
    min_score: float | None = None
    only_terminal: bool = False
    palette: str | None = None
    workers: int | None = None
    bumper_penalty: float | None = None
    backend: str | None = None
    batch_size: int = DEFAULT_BATCH
    limit: int | None = None

    def __post_init__(self) -> None:
        self.root = Path(self.root)
        info = game_info(self.game)
        self.game = info.folder
        if self.out is None:
            self.out = Path(f"agc-{self.game}")
        self.out = Path(self.out)
        if self.palette is None:
            self.palette = "ale" if self.game == "pinball" else "keep"
        if self.palette not in ("ale", "keep"):
            raise ConfigError(f"Expected palette 'ale' or 'keep', got {self.palette!r}")
        if self.max_frames is not None and int(self.max_frames) < 2:
            raise ConfigError(
                f"Expected max_frames >= 2 (an episode needs two screens), got {self.max_frames!r}"
            )
        if self.min_score is not None and not np.isfinite(float(self.min_score)):
            raise ConfigError(f"Expected a finite min_score, got {self.min_score!r}")
        if self.workers is None:
            self.workers = available_cores()
        if int(self.workers) < 1:
            raise ConfigError(f"Expected workers >= 1, got {self.workers!r}")
        if self.bumper_penalty is not None:
            if self.game != "pinball":
                raise ConfigError(
                    f"Expected --bumper-penalty only for pinball, got it for {self.game!r}"
                )
            lam = float(self.bumper_penalty)
            if not (np.isfinite(lam) and lam >= 0):
                raise ConfigError(f"Expected bumper_penalty >= 0, got {self.bumper_penalty!r}")
        if int(self.batch_size) < 1:
            raise ConfigError(f"Expected batch_size >= 1, got {self.batch_size!r}")
        if self.limit is not None and int(self.limit) < 1:
            raise ConfigError(f"Expected --limit >= 1 (trajectories to import), got {self.limit!r}")


@dataclass(frozen=True)
class ReportRow:
    """What happened to one trajectory.

    Attributes:
        trajectory: ``<release folder>/<game>/<id>``.
        status: One of :data:`ROW_STATUSES`.
        reason: Why it was skipped or filtered ("" when imported).
        location: ``file:line`` or the file where the problem was found.
        frames: Rows imported (or that would have been).
        episode_id: The episode it is stored as, when imported or present.
        kind: The problem kind for skipped rows (see :class:`AGCProblemError`).
    """

    trajectory: str
    status: str
    reason: str = ""
    location: str = ""
    frames: int = 0
    episode_id: str | None = None
    kind: str = ""


@dataclass
class ImportReport:
    """The outcome of :func:`import_agc`: one row per trajectory file found."""

    out: Path
    game: str
    task_id: str
    rows: list[ReportRow] = field(default_factory=list)
    seconds: float = 0.0

    def by_status(self, status: str) -> list[ReportRow]:
        """The rows with one status."""
        return [r for r in self.rows if r.status == status]

    @property
    def imported(self) -> list[ReportRow]:
        return self.by_status("imported")

    @property
    def skipped(self) -> list[ReportRow]:
        return self.by_status("skipped")

    @property
    def replaced(self) -> list[ReportRow]:
        """Imported rows that replaced an incomplete or different copy of themselves."""
        return [r for r in self.imported if r.reason.startswith("replaced")]

    @property
    def ok(self) -> bool:
        """Whether the output holds any of the trajectories asked for (imported or present)."""
        return bool(self.imported or self.by_status("present"))

    def to_dict(self) -> dict[str, Any]:
        """The report as JSON-serialisable data: counts, frames, speed and every row."""
        return {
            "out": str(self.out),
            "game": self.game,
            "task_id": self.task_id,
            "ok": self.ok,
            "counts": {s: len(self.by_status(s)) for s in ROW_STATUSES},
            "replaced": len(self.replaced),
            "frames_imported": self.frames_imported,
            "seconds": round(self.seconds, 3),
            "frames_per_second": round(self.frames_per_second, 1),
            "rows": [
                {
                    "trajectory": r.trajectory,
                    "status": r.status,
                    "reason": r.reason,
                    "location": r.location,
                    "frames": r.frames,
                    "episode_id": r.episode_id,
                    "kind": r.kind,
                }
                for r in self.rows
            ],
        }

    @property
    def frames_imported(self) -> int:
        return sum(r.frames for r in self.imported)

    @property
    def frames_per_second(self) -> float:
        return self.frames_imported / self.seconds if self.seconds > 0 else 0.0

    def summary(self) -> str:
        """One line: counts per status, frames and speed."""
        counts = ", ".join(f"{len(self.by_status(s))} {s}" for s in ROW_STATUSES)
        if self.replaced:
            counts += f" ({len(self.replaced)} replacing incomplete or different copies)"
        return (
            f"{self.game} -> {self.out} ({self.task_id}): {counts}; "
            f"{self.frames_imported} frames in {self.seconds:.1f} s "
            f"({self.frames_per_second:.0f} frames/s)"
        )

    def table(self, all_rows: bool = False) -> Any:
        """A :class:`rich.table.Table` of the trajectories (by default: not imported ones,
        plus a count of the imported)."""
        from rich.table import Table

        table = Table(title=self.summary(), title_justify="left")
        for col in ("trajectory", "status", "frames", "why", "where"):
            table.add_column(col, overflow="fold")
        for row in self.rows:
            if row.status == "imported" and not all_rows:
                continue
            table.add_row(row.trajectory, row.status, str(row.frames), row.reason, row.location)
        if not all_rows and self.imported:
            table.add_row(
                f"({len(self.imported)} trajectories)",
                "imported",
                str(self.frames_imported),
                "",
                "",
            )
        return table


@dataclass(frozen=True)
class _Source:
    """One release folder's trajectories and screens of the game."""

    label: str
    root: Path
    trajectories: Path
    screens: Path


@dataclass
class _Planned:
    source: _Source
    trajectory: Trajectory
    screens: list[Path]
    episode_id: str
    rows_total: int
    row_label: str
    replaces: str = ""  # why the copy already in the dataset is replaced ("" when none)


def find_sources(root: Path, game: str) -> list[_Source]:
    """The release folders under ``root`` that hold ``game`` (see :class:`ImportConfig`).

    Raises:
        AGCFormatError: Nothing of the game is found.
    """
    root = Path(root)

    def release(r: Path) -> _Source | None:
        t, s = r / "trajectories" / game, r / "screens" / game
        if t.is_dir():
            return _Source(r.name or str(r), r, t, s)
        t, s = r / "trajectories", r / "screens"
        if t.is_dir() and any(p.suffix == ".txt" for p in t.iterdir()):
            return _Source(r.name or str(r), r, t, s)
        return None

    if root.name == game and root.parent.name in ("trajectories", "screens"):
        found = release(root.parent.parent)
        if found:
            return [found]
    own = release(root)
    if own:
        return [own]
    if root.is_dir():
        subs = [release(p) for p in sorted(root.iterdir()) if p.is_dir()]
        found_subs = [s for s in subs if s is not None]
        if found_subs:
            return found_subs
    raise AGCFormatError(
        f"Expected {root} to hold trajectories/{game}/ and screens/{game}/ (a release folder) "
        f"or release folders that do, got neither; point ROOT at the unpacked release"
    )


def _trajectory_files(folder: Path) -> list[tuple[int | None, Path]]:
    files = [p for p in folder.iterdir() if p.suffix == ".txt" and p.is_file()]
    numbered = [(int(p.stem) if p.stem.isdigit() else None, p) for p in files]
    return sorted(numbered, key=lambda x: (x[0] is None, x[0] or 0, x[1].name))


def episode_id_for(release: str, game: str, traj_id: int) -> str:
    """The episode id of a trajectory, e.g. ``agc-v2-pinball-000123``."""
    return f"agc-{release}-{game}-{traj_id:06d}"


def _relative(path: Path, root: Path) -> str:
    try:
        return path.relative_to(root.parent).as_posix()
    except ValueError:
        return path.name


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
    from demokit.datasets import open_writer

    t0 = time.perf_counter()
    game = game_info(config.game)
    assert config.out is not None and config.workers is not None
    out = check_output(config.out, "--out")
    report = ImportReport(out=out, game=game.folder, task_id=game.task_id)

    existing: dict[str, Any] = {}
    if out.exists():
        from demokit.datasets import open_dataset

        with open_dataset(out) as reader:
            existing = {info.episode_id: info for info in reader.episodes}
    planned = _scan(config, game, existing, report)

    if not planned:
        report.seconds = time.perf_counter() - t0
        report.rows.sort(key=_row_order)
        return report
    parent = out.parent if str(out.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    ours = [out, out.with_name(out.name + ".journal"), out.with_name(out.name + ".lock")]
    before = {p for p in ours if p.exists() or p.is_symlink()}
    ok = False
    try:
        with open_writer(out, game.task_id, backend=config.backend) as writer:
            writer.remove_episodes(p.episode_id for p in planned if p.replaces)
            _import_planned(config, game, planned, writer, report, progress)
        ok = True
    finally:
        if not report.imported and out not in before:
            # Nothing was imported: leave no trace of the dataset this run created.
            for p in ours:
                if p not in before and (p.exists() or p.is_symlink()):
                    shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
        if ok:
            report.seconds = time.perf_counter() - t0
    report.rows.sort(key=_row_order)
    return report


def task_settings(config: ImportConfig, game: GameInfo) -> tuple[dict[str, Any], str]:
    """The task kwargs and reward version an import stores with every episode."""
    kwargs: dict[str, Any] = {"frameskip": 1, "repeat_action_probability": 0.0}
    if game.is_task:
        from demokit.envs import resolve_task
        from demokit.envs.pinball import DEFAULT_BUMPER_PENALTY, PLAY_KWARGS

        kwargs = dict(PLAY_KWARGS)  # human play at 60 Hz, as the dataset was recorded
        lam = config.bumper_penalty
        kwargs["bumper_penalty"] = float(DEFAULT_BUMPER_PENALTY if lam is None else lam)
        return kwargs, str(resolve_task(game.task_id).reward_version)
    kwargs["full_action_space"] = False
    return kwargs, SCORE_REWARD_VERSION


def _difference(info: Any, traj: Trajectory, n: int, config: ImportConfig, game: GameInfo) -> str:
    """Why the stored copy of a trajectory is not the one this import would write ("" if it is).

    A copy is present when it is complete (not salvaged, closed with its screens'
    digest), has the rows asked for, comes from the same file (its SHA-256) and was
    imported with the same palette, task settings and reward version.
    """
    from demokit._atomic import to_jsonable

    meta = info.metadata
    extra = meta.extra
    kwargs, version = task_settings(config, game)
    if meta.status == "salvaged" or "screens_sha256" not in extra:
        return f"replaced an interrupted copy ({info.length} of {n - 1} steps)"
    if info.length != n - 1 or extra.get("rows") != n:
        return f"replaced a copy of {extra.get('rows')} rows by {n} rows"
    if extra.get("source_sha256") != traj.sha256:
        return "replaced a copy of another version of the trajectory file (SHA-256 differs)"
    if extra.get("palette") != config.palette:
        return f"replaced a copy with palette {extra.get('palette')!r} by {config.palette!r}"
    if to_jsonable(meta.task_kwargs) != to_jsonable(kwargs) or meta.reward_version != version:
        return "replaced a copy with other task settings or reward version"
    return ""


def _row_order(row: ReportRow) -> tuple[str, str, int, str]:
    release, _, rest = row.trajectory.partition("/")
    game, _, stem = rest.partition("/")
    return (release, game, int(stem) if stem.isdigit() else -1, stem)


def _scan(
    config: ImportConfig, game: GameInfo, existing: dict[str, Any], report: ImportReport
) -> list[_Planned]:
    planned: list[_Planned] = []
    accepted = 0
    for source in find_sources(config.root, game.folder):
        if config.limit is not None and accepted >= config.limit:
            break
        first_db: dict[tuple[str, int], str] = {}
        for traj_id, path in _trajectory_files(source.trajectories):
            if config.limit is not None and accepted >= config.limit:
                break
            label = f"{source.label}/{game.folder}/{path.stem}"
            rel = _relative(path, source.root)
            try:
                if traj_id is None:
                    raise AGCProblemError(
                        "name", rel, None, "expected a trajectory file named <id>.txt"
                    )
                traj = read_trajectory(path, game=game.folder)
                if traj.num_rows < 2:
                    raise AGCProblemError(
                        "empty", rel, 3, "expected at least 2 rows (an episode needs 2 screens)"
                    )
                key = (traj.release, traj.db_traj_id)
                if key in first_db:
                    raise AGCProblemError(
                        "duplicate",
                        rel,
                        1,
                        f"duplicate db traj id {traj.db_traj_id}: first seen in {first_db[key]}",
                    )
                first_db[key] = rel
                screens = list_screens(source.screens / str(traj_id), traj.num_rows)
            except AGCProblemError as exc:
                problem = _relocate(exc, path, rel, source)
                if config.strict:
                    raise AGCFormatError(
                        f"{problem} (stopped by --strict; nothing was imported)"
                    ) from None
                report.rows.append(
                    ReportRow(label, "skipped", problem.detail, problem.location, kind=problem.kind)
                )
                continue
            rows_total = traj.num_rows
            n = rows_total if config.max_frames is None else min(rows_total, config.max_frames)
            eid = episode_id_for(traj.release, game.folder, traj.traj_id)
            if config.only_terminal and not traj.ends_terminal:
                report.rows.append(
                    ReportRow(label, "filtered", "last row is not terminal", rel, n, kind="filter")
                )
                continue
            if config.min_score is not None and traj.final_score < config.min_score:
                report.rows.append(
                    ReportRow(
                        label,
                        "filtered",
                        f"final score {traj.final_score} < {config.min_score:g}",
                        rel,
                        n,
                        kind="filter",
                    )
                )
                continue
            accepted += 1
            replaces = ""
            if eid in existing:
                replaces = _difference(existing[eid], traj, n, config, game)
                if not replaces:
                    report.rows.append(
                        ReportRow(label, "present", "already in the dataset", rel, n, eid)
                    )
                    continue
            planned.append(_Planned(source, traj, screens[:n], eid, rows_total, label, replaces))
    # Ids must be unique across sources too (two copies of one release).
    seen: set[str] = set()
    unique: list[_Planned] = []
    for p in planned:
        if p.episode_id in seen:
            report.rows.append(
                ReportRow(p.row_label, "present", "same release and id in another folder",
                          _relative(Path(p.trajectory.source), p.source.root), len(p.screens),
                          p.episode_id)
            )  # fmt: skip
            continue
        seen.add(p.episode_id)
        unique.append(p)
    return unique


def _relocate(exc: AGCProblemError, path: Path, rel: str, source: _Source) -> AGCProblemError:
    """The problem with its file named relative to the release's parent folder."""
    file = exc.file
    file = rel if file in (str(path), rel) and rel else _relative(Path(file), source.root)
    return AGCProblemError(exc.kind, file, exc.line, exc.detail)


class _Episode:
    """Streams one planned trajectory into the writer, batch by batch."""

    def __init__(self, config: ImportConfig, game: GameInfo, plan: _Planned, table: np.ndarray):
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
        self.digests: list[str] = []
        kwargs, self.reward_version = task_settings(config, game)
        if game.is_task:
            from demokit.envs import resolve_task

            self.task: Any = resolve_task(game.task_id)
        else:
            self.task = None
        self.task_kwargs = kwargs

    def metadata(self, extra_after: dict[str, Any] | None = None) -> Any:
        from demokit import __version__
        from demokit.datasets import EpisodeMetadata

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
            "source_file": _relative(Path(traj.source), plan.source.root),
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
        import hashlib

        digest = hashlib.sha256("".join(self.digests).encode()).hexdigest()
        final = self.metadata(
            {
                "screens_sha256": digest,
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
    planned: list[_Planned],
    dataset: Any,
    report: ImportReport,
    progress: ProgressFn | None,
) -> None:
    table = action_table(game)
    spec = DecodeSpec(
        palette_game=game.folder if config.palette == "ale" else None,
        bumper=game.is_task,
    )
    total = sum(len(p.screens) for p in planned)
    done = 0
    if progress:
        progress(0, total)
    by_key = {i: p for i, p in enumerate(planned)}

    def jobs() -> Iterator[Job]:
        for i, p in by_key.items():
            yield Job(i, p.screens, spec)

    current: _Episode | None = None
    failed: set[int] = set()
    pipeline = ScreenPipeline(int(config.workers or 1), batch_size=config.batch_size)
    try:
        with pipeline:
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
                    problem = _relocate(result, Path(plan.trajectory.source), "", plan.source)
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
                current.digests.append(result.sha256)
                current.unmapped |= result.unmapped
                current.ambiguous |= result.ambiguous
                done += len(result.frames)
                if progress:
                    progress(done, total)
                if batch.last:
                    current.finish()
                    report.rows.append(
                        ReportRow(plan.row_label, "imported", plan.replaces, _relative(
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
