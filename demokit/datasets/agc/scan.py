"""The scan phase of an Atari Grand Challenge import: what to import, checked.

:func:`scan` finds the release folders of a game (:func:`find_sources`),
reads and checks every trajectory file
(:func:`~demokit.datasets.agc.parse.read_trajectory`), checks that its screens
are present (:func:`~demokit.datasets.agc.screens.list_screens`) and that its
``db traj id`` is not a duplicate, applies the filters, and compares each
trajectory with the copy already in the dataset, if any. It returns the
trajectories to import and records the others in the report.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from demokit._atomic import to_jsonable
from demokit.datasets.agc.games import SCORE_REWARD_VERSION, GameInfo, action_table
from demokit.datasets.agc.job import ImportConfig, ImportReport, ReportRow
from demokit.datasets.agc.parse import AGCProblemError, Trajectory, read_trajectory
from demokit.datasets.agc.screens import list_screens
from demokit.envs import resolve_task
from demokit.envs.pinball import DEFAULT_BUMPER_PENALTY, PLAY_KWARGS
from demokit.errors import AGCFormatError


@dataclass(frozen=True)
class Source:
    """One release folder's trajectories and screens of the game."""

    label: str
    root: Path
    trajectories: Path
    screens: Path


@dataclass
class Planned:
    source: Source
    trajectory: Trajectory
    screens: list[Path]
    episode_id: str
    rows_total: int
    row_label: str
    replaces: str = ""  # why the copy already in the dataset is replaced ("" when none)


def find_sources(root: Path, game: str) -> list[Source]:
    """The release folders under ``root`` that hold ``game`` (see :class:`ImportConfig`).

    Raises:
        AGCFormatError: Nothing of the game is found.
    """
    root = Path(root)
    if not root.exists():
        raise AGCFormatError(
            f"Expected ROOT to be an Atari Grand Challenge release folder, got {str(root)!r}, "
            "which does not exist; point ROOT at the unpacked release (trajectories/, screens/)"
        )
    if not root.is_dir():
        raise AGCFormatError(
            f"Expected ROOT to be an Atari Grand Challenge release folder, got {str(root)!r}, "
            "which is a file, not a folder; unpack the release and point ROOT at its folder"
        )

    def release(r: Path) -> Source | None:
        t, s = r / "trajectories" / game, r / "screens" / game
        if t.is_dir():
            return Source(r.name or str(r), r, t, s)
        t, s = r / "trajectories", r / "screens"
        if t.is_dir() and any(p.suffix == ".txt" for p in t.iterdir()):
            return Source(r.name or str(r), r, t, s)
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


def relative(path: Path, root: Path) -> str:
    try:
        return path.relative_to(root.parent).as_posix()
    except ValueError:
        return path.name


def task_settings(config: ImportConfig, game: GameInfo) -> tuple[dict[str, Any], str]:
    """The task kwargs and reward version an import stores with every episode."""
    kwargs: dict[str, Any] = {"frameskip": 1, "repeat_action_probability": 0.0}
    if game.is_task:
        kwargs = dict(PLAY_KWARGS)  # human play at 60 Hz, as the dataset was recorded
        lam = config.bumper_penalty
        kwargs["bumper_penalty"] = float(DEFAULT_BUMPER_PENALTY if lam is None else lam)
        return kwargs, str(resolve_task(game.task_id).reward_version)
    kwargs["full_action_space"] = False
    return kwargs, SCORE_REWARD_VERSION


def difference(info: Any, traj: Trajectory, n: int, config: ImportConfig, game: GameInfo) -> str:
    """Why the stored copy of a trajectory is not the one this import would write ("" if it is).

    A copy is present when it is complete (not salvaged, closed with its screens'
    digest), has the rows asked for, comes from the same file (its SHA-256) and was
    imported with the same palette, action table, task settings and reward version.
    """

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
    if extra.get("full_to_minimal") != action_table(game).tolist():
        return "replaced a copy imported with another full-to-minimal action table"
    if to_jsonable(meta.task_kwargs) != to_jsonable(kwargs) or meta.reward_version != version:
        return "replaced a copy with other task settings or reward version"
    return ""


def row_order(row: ReportRow) -> tuple[str, str, int, str]:
    release, _, rest = row.trajectory.partition("/")
    game, _, stem = rest.partition("/")
    return (release, game, int(stem) if stem.isdigit() else -1, stem)


def scan(
    config: ImportConfig, game: GameInfo, existing: dict[str, Any], report: ImportReport
) -> list[Planned]:
    planned: list[Planned] = []
    accepted = 0
    for source in find_sources(config.root, game.folder):
        if config.limit is not None and accepted >= config.limit:
            break
        first_db: dict[tuple[str, int], str] = {}
        for traj_id, path in _trajectory_files(source.trajectories):
            if config.limit is not None and accepted >= config.limit:
                break
            label = f"{source.label}/{game.folder}/{path.stem}"
            rel = relative(path, source.root)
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
                problem = relocate(exc, path, rel, source)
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
                replaces = difference(existing[eid], traj, n, config, game)
                if not replaces:
                    report.rows.append(
                        ReportRow(label, "present", "already in the dataset", rel, n, eid)
                    )
                    continue
            planned.append(Planned(source, traj, screens[:n], eid, rows_total, label, replaces))
    # Ids must be unique across sources too (two copies of one release).
    seen: set[str] = set()
    unique: list[Planned] = []
    for p in planned:
        if p.episode_id in seen:
            report.rows.append(
                ReportRow(p.row_label, "present", "same release and id in another folder",
                          relative(Path(p.trajectory.source), p.source.root), len(p.screens),
                          p.episode_id)
            )  # fmt: skip
            continue
        seen.add(p.episode_id)
        unique.append(p)
    return unique


def relocate(exc: AGCProblemError, path: Path, rel: str, source: Source) -> AGCProblemError:
    """The problem with its file named relative to the release's parent folder."""
    file = exc.file
    file = rel if file in (str(path), rel) and rel else relative(Path(file), source.root)
    return AGCProblemError(exc.kind, file, exc.line, exc.detail)


__all__ = [
    "episode_id_for",
    "find_sources",
    "row_order",
    "scan",
    "task_settings",
]
