"""Index rows checked against the episodes they summarise.

An index row (:class:`~demokit.datasets.core.api.EpisodeInfo`) repeats what its
episode holds: its metadata, its length, its returns (the sums of its reward
arrays), its checksum and where it is stored. Ranking reads the returns from
the index alone, so a row that disagrees with its episode ranks the episode
wrongly without a word. :func:`row_differences` names every field that
differs; :func:`check_rows` compares the rows' lengths and returns with the
stored rewards (small arrays, no frames), which is what a read that selects by
return needs, and :func:`require_rows` raises on the first row that disagrees.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence

import numpy as np

from demokit._safe import short
from demokit.datasets.core.api import DatasetReader, EpisodeInfo, Problem
from demokit.errors import DatasetError, IntegrityError

#: Every field of an index row, in the order differences are named.
FIELDS: tuple[str, ...] = (
    "metadata",
    "length",
    "proxy_return",
    "true_return",
    "checksum",
    "location",
)
#: The fields :func:`check_rows` compares (what ranking and step counts read).
RANKED_FIELDS: tuple[str, ...] = ("length", "proxy_return", "true_return")
#: Episodes whose rewards are read at once.
_CHUNK = 500


def episode_return(rewards: np.ndarray) -> float:
    """A return as the writers compute it (:attr:`demokit.datasets.Episode.proxy_return`)."""
    return float(np.sum(rewards, dtype=np.float64))


def _same(a: object, b: object) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


def row_differences(
    row: EpisodeInfo, actual: EpisodeInfo, fields: Sequence[str] = FIELDS
) -> list[str]:
    """What differs between an index row and the row its episode gives, one phrase a field.

    Returns are compared exactly: the writers store the very float the rewards sum to.

    >>> from demokit.datasets import EpisodeMetadata
    >>> meta = EpisodeMetadata("ep-1", "demokit/MountainCarRR-v0")
    >>> a = EpisodeInfo(meta, 120, -98.0, -90.0, "abc", "ep-1.mcap")
    >>> row_differences(a, EpisodeInfo(meta, 120, -18.0, -90.0, "abc", "ep-1.mcap"))
    ['proxy_return -98.0 in the index, -18.0 in the episode']
    """
    out = []
    for name in fields:
        if name == "metadata":
            mine, theirs = row.metadata.to_dict(), actual.metadata.to_dict()
            for key in sorted(set(mine) | set(theirs)):
                if not _same(mine.get(key), theirs.get(key)):
                    out.append(
                        f"metadata {key} {short(mine.get(key))} in the index, "
                        f"{short(theirs.get(key))} in the episode"
                    )
            continue
        a, b = getattr(row, name), getattr(actual, name)
        if not _same(a, b):
            out.append(f"{name} {short(a)} in the index, {short(b)} in the episode")
    return out


def row_problem(row: EpisodeInfo, differences: Sequence[str], where: str) -> Problem:
    """The ``mismatch`` problem of an index row that disagrees with its episode."""
    return Problem(
        "mismatch",
        f"{where}: the index row disagrees with the episode: {'; '.join(differences)} "
        "(demokit verify --repair rebuilds the row)",
        row.episode_id,
        where,
    )


def check_rows(
    reader: DatasetReader,
    infos: Sequence[EpisodeInfo] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[Problem]:
    """Compare each row's length and returns with its episode's stored rewards.

    Reads only the two reward arrays of each episode (never frames).

    Args:
        reader: An open dataset.
        infos: The rows to check (default: all).
        progress: Called with (rows done, rows in all).

    Returns:
        One ``mismatch`` problem per row that disagrees (naming the fields and both
        values), or ``unreadable`` for an episode whose rewards cannot be read.
    """
    problems = []
    for info, found in _compare(reader, infos, progress, strict=False):
        where = info.location or reader.path.name
        if isinstance(found, str):
            problems.append(Problem("unreadable", found, info.episode_id, where))
        else:
            problems.append(row_problem(info, found, where))
    return problems


def require_rows(reader: DatasetReader, infos: Sequence[EpisodeInfo] | None = None) -> None:
    """:func:`check_rows`, raising on the first row that disagrees with its episode.

    Raises:
        IntegrityError: A row's length or returns are not its episode's; the message
            names the episode, the field and both values, and how to rebuild the row.
        DatasetError: An episode's rewards cannot be read.
    """
    for info, found in _compare(reader, infos, None, strict=True):
        raise IntegrityError(
            f"Expected the index row of episode {info.episode_id} to match the episode, got "
            f"{'; '.join(found)}; rebuild the index with: demokit verify --repair {reader.path}"
        )


def _compare(
    reader: DatasetReader,
    infos: Sequence[EpisodeInfo] | None,
    progress: Callable[[int, int], None] | None,
    strict: bool,
) -> Iterator[tuple[EpisodeInfo, list[str] | str]]:
    """``(row, differences)`` per row that disagrees, or ``(row, error)`` (not ``strict``)."""
    rows = list(reader.episodes if infos is None else infos)
    names = ["proxy_rewards", "true_rewards"]
    for start in range(0, len(rows), _CHUNK):
        chunk = rows[start : start + _CHUNK]
        try:
            parts = [(chunk, reader.load_arrays(names, [i.episode_id for i in chunk], False))]
        except DatasetError:  # find the episode that cannot be read
            if strict and len(chunk) == 1:
                raise
            parts = []
            for info in chunk:
                try:
                    parts.append(([info], reader.load_arrays(names, [info.episode_id], False)))
                except DatasetError as exc:
                    if strict:
                        raise
                    yield info, str(exc)
        for part, flat in parts:
            for k, info in enumerate(part):
                sl = flat.step_slice(k)
                actual = EpisodeInfo(
                    info.metadata,
                    sl.stop - sl.start,
                    episode_return(flat["proxy_rewards"][sl]),
                    episode_return(flat["true_rewards"][sl]),
                    info.checksum,
                    info.location,
                )
                found = row_differences(info, actual, RANKED_FIELDS)
                if found:
                    yield info, found
        if progress:
            progress(min(start + _CHUNK, len(rows)), len(rows))


__all__ = [
    "FIELDS",
    "RANKED_FIELDS",
    "check_rows",
    "episode_return",
    "require_rows",
    "row_differences",
    "row_problem",
]
