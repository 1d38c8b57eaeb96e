"""Verify a dataset: checksums, files, hdf5 views, rewards and (optionally) a replay.

Four checks, in order:

1. **Storage** (:meth:`DatasetReader.verify`): every checksum, truncated and
   interrupted files, index rows against files, hdf5 episode groups and views.
2. **Index** (:func:`index_problems`): every field of every index row against the
   episode it summarises (task, length, returns, location; mcap rows field by
   field against their files in the storage check).
3. **Rewards** (on by default): every episode's proxy and true rewards are
   recomputed from its channels by the task's own reward code
   (:meth:`demokit.envs.TaskSpec.recompute_rewards`) with the episode's own task
   keyword arguments (so an imported episode is checked against the λ it was
   imported with), and compared step by step.
4. **Replay** (``replay=True``): episodes are re-simulated from their seed and
   actions (:mod:`demokit.datasets.tools.replay_check`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from demokit._options import setting
from demokit._text import counted
from demokit.datasets import open_dataset
from demokit.datasets.backends import get_backend
from demokit.datasets.core._files import writer_active
from demokit.datasets.core._rowcheck import check_rows, require_rows, row_differences, row_problem
from demokit.datasets.core.api import DatasetReader, EpisodeInfo, Problem, VerifyReport
from demokit.datasets.core.schema import REWARD_ATOL, REWARD_RTOL
from demokit.datasets.mcap import backend as mcap_backend
from demokit.datasets.tools.replay_check import replay_episodes
from demokit.envs import resolve_task
from demokit.errors import ConfigError, DatasetError, DemokitError, IntegrityError

#: Mismatching steps named in one problem (the rest are counted).
SHOWN_STEPS = 5
#: Episodes whose small arrays are read at once by the reward check.
_CHUNK = 500

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class VerifyConfig:
    """What ``demokit verify`` checks.

    Attributes:
        path: The dataset.
        rewards: Recompute every episode's rewards from its channels.
        replay: Re-simulate episodes from their seed and actions.
        workers: Processes for the replay (default: the CPUs available).
    """

    path: Path = setting(help="A dataset: an mcap directory or a .h5 file.")
    rewards: bool = setting(True, help="Recompute every reward from the stored channels.")
    replay: bool = setting(False, help="Re-simulate episodes from their seed and actions.")
    workers: int | None = setting(None, help="Replay processes.", shown="the CPUs available")

    def __post_init__(self) -> None:
        object.__setattr__(self, "path", Path(self.path))
        if self.workers is not None and int(self.workers) < 1:
            raise ConfigError(f"Expected --workers >= 1, got {self.workers}")


def verify_dataset(
    path: str | Path,
    progress: Progress | None = None,
    *,
    rewards: bool = True,
    replay: bool = False,
    workers: int | None = None,
    on_phase: Callable[[str], None] | None = None,
) -> VerifyReport:
    """Verify the dataset at ``path``; a file too damaged to open is one problem, not an error.

    Args:
        path: The dataset.
        progress: Called with (episodes done, episodes in all) within each phase.
        rewards: Recompute the rewards from the channels (see the module docstring).
        replay: Re-simulate episodes from their seed and actions.
        workers: Processes for the replay (default: the CPUs available).
        on_phase: Called with the name of each phase as it starts ("checksums",
            "index", "rewards", "replay").

    Raises:
        DatasetError: ``path`` is not a dataset at all.
    """
    config = VerifyConfig(Path(path), rewards=rewards, replay=replay, workers=workers)
    p = config.path
    if on_phase:
        on_phase("checksums")
    try:
        reader, report = _storage(p, progress)
    except IntegrityError as exc:
        return VerifyReport(p, 0, tuple(_unopened(p, exc)))
    with reader:
        problems = list(report.problems)
        notes = list(report.notes)
        # Episodes the storage check could not read are not checked further.
        skip = {q.episode_id for q in problems if q.kind in ("unreadable", "truncated")}
        infos = [i for i in reader.episodes if i.episode_id not in skip]
        if on_phase:
            on_phase("index")
        problems += index_problems(reader, infos, {q.episode_id for q in problems}, progress)
        # A row of the wrong length cannot be read as its episode: not checked further.
        skip = {q.episode_id for q in problems if q.kind == "mismatch" and "length " in q.message}
        infos = [i for i in infos if i.episode_id not in skip]
        if config.rewards:
            if on_phase:
                on_phase("rewards")
            found, said = check_rewards(reader, infos, progress)
            problems += found
            notes += said
        if config.replay:
            if on_phase:
                on_phase("replay")
            found, said = replay_episodes(reader, infos, config.workers, progress)
            problems += found
            notes += said
    return VerifyReport(report.path, report.checked, tuple(problems), tuple(notes))


def _unopened(path: Path, exc: IntegrityError) -> list[Problem]:
    """The problems of a dataset too damaged to open: every bad index line of an mcap
    folder (each named by its line), else the one error."""
    if mcap_backend.is_dataset(path):
        try:
            _, bad = mcap_backend.read_index_checked(path)
        except DatasetError:
            bad = []
        if bad:
            return [
                Problem("unreadable", message, None, f"{mcap_backend.INDEX}:{line}")
                for line, message in bad
            ]
    return [Problem("unreadable", str(exc), None, path.name)]


def _storage(path: Path, progress: Progress | None) -> tuple[DatasetReader, VerifyReport]:
    """The open dataset and its storage check; while a writer merges, again till it holds still.

    A writer that merges its journal into an hdf5 file removes the segments it
    merged: a segment that vanished while it was read is not damage. The check is
    repeated (a few times) while one of its problems names a journal segment that
    is gone, and a note says that a writer is at work.
    """
    for attempt in range(4):
        reader = open_dataset(path)
        try:
            report = reader.verify(progress)
        except FileNotFoundError:  # a journal segment merged and removed as it was read
            reader.close()
            if attempt == 3 or not _writer_live(reader):
                raise
            continue
        except BaseException:
            reader.close()
            raise
        live = _writer_live(reader)
        if not live or not any(_vanished(reader, q) for q in report.problems) or attempt == 3:
            break
        reader.close()
    problems = [q for q in report.problems if not (live and _vanished(reader, q))]
    notes = list(report.notes)
    for q in [q for q in problems if _empty_segment(reader, q)]:
        problems.remove(q)
        notes.append(
            f"journal segment {q.location} is empty (created for an episode whose first "
            "steps were not written yet"
            + (": the open writer's)" if live else ", by a recording that was interrupted)")
            + "; harmless, no episode is lost"
            + ("" if live else "; demokit verify --repair clears it")
        )
    if live:
        notes.append(
            "a writer has the dataset open: the episode it is writing is not checked; "
            "verify again once it has closed to check everything"
        )
    return reader, VerifyReport(report.path, report.checked, tuple(problems), tuple(notes))


def _writer_live(reader: DatasetReader) -> bool:
    return writer_active(get_backend(reader.backend).lock_path(reader.path))


def _empty_segment(reader: DatasetReader, problem: Problem) -> bool:
    """An hdf5 journal segment that holds nothing yet: not even its whole magic (a segment
    is created before its first episode's steps are written)."""
    from demokit.datasets.hdf5 import _file as _hdf5file  # late: start-up of demokit --help
    from demokit.datasets.hdf5._journal import MAGIC  # late: start-up of demokit --help

    loc = problem.location or ""
    if reader.backend != _hdf5file.BACKEND or problem.episode_id is not None:
        return False
    if not loc.endswith(".jrnl") or "/" in loc:
        return False
    try:
        with open(_hdf5file.journal_dir(reader.path) / loc, "rb") as f:
            head = f.read(len(MAGIC))
    except OSError:
        return False
    return len(head) < len(MAGIC) and MAGIC.startswith(head)


def _vanished(reader: DatasetReader, problem: Problem) -> bool:
    """A problem of an hdf5 journal segment that a merge has removed since."""
    from demokit.datasets.hdf5 import _file as _hdf5file  # late: start-up of demokit --help

    loc = problem.location or ""
    if reader.backend != _hdf5file.BACKEND or not loc.endswith((".jrnl", ".jrnl.broken")):
        return False
    return not (_hdf5file.journal_dir(reader.path) / loc).exists()


def index_problems(
    reader: DatasetReader,
    infos: Sequence[EpisodeInfo],
    reported: set[str | None] = frozenset(),  # type: ignore[assignment]
    progress: Progress | None = None,
) -> list[Problem]:
    """Every index row against the episode it summarises, and against the dataset.

    - the task of each episode is the dataset's (the manifest's, or the hdf5 file's);
    - length and returns are the sums of the stored rewards (:func:`._rowcheck.check_rows`),
      unless the backend's storage check compared them already (mcap: every field of
      a row with its file);
    - an hdf5 row's location is its row (``index row <k>``) or its group.

    Metadata and checksum rows of hdf5 files are covered by the checksum, which is
    computed with the row's metadata. Episodes in ``reported`` are not checked again.
    """
    from demokit.datasets.hdf5 import _file as _hdf5file  # late: start-up of demokit --help

    out: list[Problem] = []
    for info in infos:
        if info.metadata.task_id != reader.task_id:
            out.append(
                Problem("mismatch",
                        f"episode of task {info.metadata.task_id!r} in a dataset of task "
                        f"{reader.task_id!r} (the manifest, or the hdf5 file's task_id, names "
                        "another task than its episodes); move the episode to a dataset of its "
                        "task, or rebuild the manifest with demokit verify --repair",
                        info.episode_id, info.location)
            )  # fmt: skip
    todo = [i for i in infos if i.episode_id not in reported]
    if not getattr(reader, "verify_checks_rows", False):
        out += check_rows(reader, todo, progress)
    if reader.backend == _hdf5file.BACKEND:
        for k, info in enumerate(reader.episodes):
            if info.episode_id in reported or info.location.endswith(".jrnl"):
                continue  # (a journal episode: its row is its end marker's)
            eid = info.episode_id
            want = f"episodes/{eid}" if info.location.startswith("episodes/") else f"index row {k}"
            actual = replace(info, location=want)
            found = row_differences(info, actual, ("location",))
            if found:
                out.append(row_problem(info, found, f"{reader.path.name}:{want}"))
    return out


def _task(task_id: str) -> Any:
    try:
        return resolve_task(task_id)
    except DemokitError:
        return None


def check_rewards(
    reader: DatasetReader,
    infos: Sequence[EpisodeInfo] | None = None,
    progress: Progress | None = None,
) -> tuple[list[Problem], list[str]]:
    """Recompute each episode's rewards from its channels and compare them with the stored ones.

    An episode is checked against the definition it was stored with: its own
    ``task_kwargs`` (λ of an import) and its ``reward_version``, which must be
    the task's (or empty: written through the API without one). Episodes of a
    task demokit does not define, or of a reward version it does not implement,
    are not checked, and a note says so.

    Args:
        reader: An open dataset.
        infos: The episodes to check (default: all).
        progress: Called with (episodes done, episodes in all).

    Returns:
        ``(problems, notes)``: one ``reward`` problem per episode and reward that
        differ (with the steps, stored and recomputed values), and what was skipped.
    """
    infos = list(reader.episodes if infos is None else infos)
    spec = _task(reader.task_id)
    if spec is None:
        return [], [f"rewards not checked: {reader.task_id!r} is not a demokit task"]
    problems: list[Problem] = []
    other_versions: dict[str, int] = {}
    todo: list[EpisodeInfo] = []
    for info in infos:
        version = info.metadata.reward_version
        if version and version != spec.reward_version:
            other_versions[version] = other_versions.get(version, 0) + 1
        else:
            todo.append(info)
    notes = [
        f"rewards not checked for {counted(n, 'episode')} of reward definition {v!r} (this demokit "
        f"computes {spec.reward_version!r}); recompute them with demokit relabel"
        for v, n in sorted(other_versions.items())
    ]
    channels = list(spec.required_channels)
    done = len(infos) - len(todo)
    if progress:
        progress(done, len(infos))
    layout = getattr(reader, "layout", None)  # hdf5: one layout for the dataset
    missing = [c for c in channels if layout is not None and f"channel:{c}" not in layout.specs]
    names = ["proxy_rewards", "true_rewards", "terminated", "truncated"]
    names += [f"channel:{c}" for c in channels]
    for start in range(0, len(todo), _CHUNK):
        chunk = todo[start : start + _CHUNK]
        if missing:
            problems += [_missing(info, missing, channels) for info in chunk]
            continue
        try:
            flats = [(chunk, reader.load_arrays(names, [i.episode_id for i in chunk], False))]
        except DatasetError:  # an mcap episode without a channel: find it
            flats = []
            for info in chunk:
                try:
                    flats.append(([info], reader.load_arrays(names, [info.episode_id], False)))
                except DatasetError:
                    problems.append(_missing(info, None, channels))
        for part, flat in flats:
            for k, info in enumerate(part):
                sl = flat.step_slice(k)
                problems.extend(
                    reward_problems(
                        spec,
                        info,
                        {c: flat[f"channel:{c}"][sl] for c in channels},
                        flat["terminated"][sl],
                        flat["truncated"][sl],
                        flat["proxy_rewards"][sl],
                        flat["true_rewards"][sl],
                    )
                )
        done += len(chunk)
        if progress:
            progress(done, len(infos))
    return problems, notes


def _missing(info: EpisodeInfo, missing: list[str] | None, needed: list[str]) -> Problem:
    what = f"channels {missing} are" if missing else "a channel it needs is"
    return Problem(
        "reward",
        f"cannot recompute the rewards: {what} not stored (the task needs {needed})",
        info.episode_id,
        info.location,
    )


def reward_problems(
    spec: Any,
    info: EpisodeInfo,
    channels: dict[str, np.ndarray],
    terminated: np.ndarray,
    truncated: np.ndarray,
    proxy: np.ndarray,
    true: np.ndarray,
) -> list[Problem]:
    """The ``reward`` problems of one episode (none when its channels give its rewards)."""
    try:
        want_proxy, want_true = spec.recompute_rewards(
            channels, terminated, truncated, info.metadata.task_kwargs
        )
    except DemokitError as exc:
        return [Problem("reward", f"cannot recompute the rewards: {exc}", info.episode_id)]
    out = []
    for label, stored, wanted in (("proxy", proxy, want_proxy), ("true", true, want_true)):
        stored = np.asarray(stored, np.float64)
        wanted = np.asarray(wanted, np.float64)
        bad = np.flatnonzero(
            ~np.isclose(stored, wanted, rtol=REWARD_RTOL, atol=REWARD_ATOL, equal_nan=True)
        )
        if not len(bad):
            continue
        shown = ", ".join(
            f"step {int(t)}: stored {stored[t]:.10g}, recomputed {wanted[t]:.10g}"
            for t in bad[:SHOWN_STEPS]
        )
        more = f" (and {len(bad) - SHOWN_STEPS} more)" if len(bad) > SHOWN_STEPS else ""
        out.append(
            Problem(
                "reward",
                f"{label} reward differs from its channels at {len(bad)} of {len(stored)} "
                f"steps; {shown}{more}",
                info.episode_id,
                info.location,
            )
        )
    return out


def format_report(report: VerifyReport) -> str:
    """One line per problem, the notes, then a summary line."""
    lines = []
    for p in report.problems:
        where = f" [{p.location}]" if p.location else ""
        eid = f"episode {p.episode_id}: " if p.episode_id else ""
        lines.append(f"{p.kind:12} {eid}{p.message}{where}")
    lines.extend(f"{'note':12} {n}" for n in report.notes)
    damaged = len({p.episode_id or p.location for p in report.problems})
    if report.ok:
        lines.append(f"ok: {counted(report.checked, 'episode')} verified in {report.path}")
    else:
        lines.append(
            f"damaged: {len(report.problems)} problems in {damaged} episodes or files of "
            f"{report.path} ({counted(report.checked, 'episode')} checked)"
        )
        lines.append(next_step(report))
    return "\n".join(lines)


def next_step(report: VerifyReport) -> str:
    """What to do about a damaged dataset, in one line: remove the damaged episodes, repair.

    No command removes episodes: the line says how (the writer's ``remove_episodes``,
    or deleting an mcap episode's file), then ``demokit verify --repair``, which
    rebuilds the index from the episodes left.
    """
    path = str(report.path)
    ids = sorted({p.episode_id for p in report.problems if p.episode_id})
    repair = f"demokit verify --repair {path}"
    if not ids:
        return f"next: {repair} (rebuilds what can be rebuilt), then verify again"
    task = _task_of(report.path) or "TASK"
    return (
        f"next: remove the damaged episodes, then run {repair}; no command removes "
        f"episodes: in Python, with demokit.open_writer({path!r}, {task!r}) as w: "
        f"w.remove_episodes({ids!r})"
        + ("" if _is_hdf5(report.path) else "; or delete their files from episodes/")
    )


def _is_hdf5(path: Path) -> bool:
    return path.suffix.lower() in (".h5", ".hdf5")


def _task_of(path: Path) -> str | None:
    """The dataset's task id, if it can still be opened."""
    try:
        with open_dataset(path) as reader:
            return str(reader.task_id)
    except Exception:  # a dataset too damaged to open: the line names TASK instead
        return None


__all__ = [
    "REWARD_ATOL",
    "REWARD_RTOL",
    "VerifyConfig",
    "check_rewards",
    "check_rows",
    "format_report",
    "index_problems",
    "next_step",
    "require_rows",
    "reward_problems",
    "verify_dataset",
]
