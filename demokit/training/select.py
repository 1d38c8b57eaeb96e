"""Ranking and top-q selection: the q-quantilizer of Definition 3.

The demonstrations' empirical distribution gives each of the ``N`` episodes
weight ``1/N``. Ranked by return (the proxy by default), a q-quantilizer keeps
the episodes above the threshold with weight ``1/(qN)`` each and gives the
episode at the threshold whatever is left, so the weights sum to 1. Hence:

- ``q = 1`` is the imitator: every episode, weight ``1/N``;
- no episode ever gets more than ``(1/N)/q`` (Lemma 4);
- when ``qN < 1`` the best episode alone is kept, with weight 1 (never nothing);
- the kept episodes are always a prefix of the ranking, ``ceil(qN)`` long, where a
  ``qN`` within 1e-9 of a whole number counts as that number (``0.07 * 100`` is
  ``7.000000000000001``: 7 episodes, not an 8th with weight 1e-16).

Equivalently, walking down the ranking and filling a bucket of size ``q``
with each episode's mass ``1/N``, episode ``i`` (0-based) gets
``clip(q - i/N, 0, 1/N) / q``.

Ties are broken deterministically: episodes are ranked by score, highest
first, and among equal scores by episode id in ascending (lexicographic) order,
so the episode with the smaller id ranks higher. The result never depends on
the order of the input.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from demokit.datasets.core.api import DatasetReader, EpisodeInfo
from demokit.datasets.tools.verify import require_rows
from demokit.errors import ConfigError, DatasetError

RankBy = Literal["proxy", "true"]
RANK_BY: tuple[str, ...] = ("proxy", "true")

#: Slack when counting how many whole episodes fit in ``qN``: ``0.3 * 10`` is
#: ``3.0000000000000004`` and ``0.29 * 100`` is ``28.999999999999996``; both mean
#: a whole number of episodes.
_EPS = 1e-9


@dataclass(frozen=True)
class Selection:
    """The episodes a q-quantilizer keeps, and their weights.

    Attributes:
        q: The leniency.
        rank_by: ``"proxy"`` or ``"true"``: which return ranked the episodes.
        n_total: Episodes ranked (``N``).
        episode_ids: Kept episodes, best first.
        weights: Their weights (sum 1), same order.
        scores: Their returns under ``rank_by``, same order.
        threshold: ``M_q`` of Definition 3: the return of the threshold
            episode (for ``q = 1``, the lowest return).
        threshold_episode: The id of the threshold episode. When ``qN`` is a
            whole number it gets weight 0 and is not among the kept episodes.
        threshold_weight: The threshold episode's weight (``1 - k/(qN)``).
        proxy_returns: Proxy returns of the kept episodes, same order.
        true_returns: True returns of the kept episodes, same order.
        n_at_threshold: Ranked episodes whose return equals the threshold, kept
            or not (0: not known, a selection stored before it was counted).
    """

    q: float
    rank_by: str
    n_total: int
    episode_ids: tuple[str, ...]
    weights: tuple[float, ...]
    scores: tuple[float, ...]
    threshold: float
    threshold_episode: str
    threshold_weight: float
    proxy_returns: tuple[float, ...] = ()
    true_returns: tuple[float, ...] = ()
    n_at_threshold: int = 0

    @property
    def kept(self) -> int:
        """Number of episodes with a positive weight."""
        return len(self.episode_ids)

    def weight_of(self, episode_id: str) -> float:
        """The weight of an episode (0 for one that is not kept)."""
        return dict(zip(self.episode_ids, self.weights, strict=True)).get(episode_id, 0.0)

    def as_dict(self) -> dict[str, float]:
        """Episode id to weight, kept episodes only."""
        return dict(zip(self.episode_ids, self.weights, strict=True))

    def weighted_mean(self, values: Sequence[float]) -> float:
        """The weighted mean of per-kept-episode ``values`` (same order as ``episode_ids``)."""
        return float(np.dot(np.asarray(self.weights), np.asarray(values, np.float64)))

    @property
    def proxy_mean(self) -> float:
        """Expected proxy return of an episode drawn from the selection."""
        return self.weighted_mean(self.proxy_returns)

    @property
    def true_mean(self) -> float:
        """Expected true return of an episode drawn from the selection."""
        return self.weighted_mean(self.true_returns)

    def to_dict(self) -> dict[str, Any]:
        """Plain types, for policy files and JSON."""
        return {
            "q": self.q,
            "rank_by": self.rank_by,
            "n_total": self.n_total,
            "episode_ids": list(self.episode_ids),
            "weights": list(self.weights),
            "scores": list(self.scores),
            "threshold": self.threshold,
            "threshold_episode": self.threshold_episode,
            "threshold_weight": self.threshold_weight,
            "proxy_returns": list(self.proxy_returns),
            "true_returns": list(self.true_returns),
            "n_at_threshold": self.n_at_threshold,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Selection:
        """Inverse of :meth:`to_dict`."""
        return cls(
            q=float(data["q"]),
            rank_by=str(data["rank_by"]),
            n_total=int(data["n_total"]),
            episode_ids=tuple(str(e) for e in data["episode_ids"]),
            weights=tuple(float(w) for w in data["weights"]),
            scores=tuple(float(s) for s in data["scores"]),
            threshold=float(data["threshold"]),
            threshold_episode=str(data["threshold_episode"]),
            threshold_weight=float(data["threshold_weight"]),
            proxy_returns=tuple(float(s) for s in data.get("proxy_returns", ())),
            true_returns=tuple(float(s) for s in data.get("true_returns", ())),
            n_at_threshold=int(data.get("n_at_threshold", 0)),
        )

    def describe(self, digits: int = 6, brief: bool = False) -> str:
        """What the selection keeps, in words every display shows (legends, tables, reports).

        The threshold episode of a whole ``qN`` gets weight 0, so the kept
        episodes are then those strictly above the threshold; a fractional
        ``qN`` keeps the threshold episode with part of a full weight. Ties at
        the threshold go by episode id, and the words say so.

        Args:
            digits: Significant digits of the threshold.
            brief: Only the condition and a short note, for a table cell.

        >>> s = quantilize_scores(["a", "b", "c", "d"], [4.0, 3.0, 2.0, 1.0], 0.5)
        >>> s.describe()
        'top 0.5: 2 episodes with proxy > 2'
        >>> quantilize_scores(["a", "b", "c", "d"], [4.0, 3.0, 2.0, 1.0], 0.6).describe()
        'top 0.6: 3 episodes with proxy >= 2 (the episode at 2 gets 0.4 of a full weight)'
        >>> quantilize_scores(["a", "b", "c", "d"], [4.0, 4.0, 3.0, 1.0], 0.25).describe()
        'top 0.25: 1 episode with proxy >= 4, taking 1 of the 2 at 4 by episode id'
        >>> s.describe(brief=True)
        'proxy > 2'
        """
        t = f"{self.threshold:.{digits}g}"
        what = self.rank_by
        n = self.kept
        head = f"top {self.q:g}: {n} episode{'' if n == 1 else 's'}"
        if n == self.n_total and max(self.weights) - min(self.weights) <= _EPS * max(self.weights):
            return f"{what} >= {t}, all" if brief else f"{head}, all, equal weights"
        at = sum(1 for x in self.scores if x == self.threshold)
        if at == 0:
            cond = f"{what} > {t}"
        elif self.n_at_threshold == at:
            cond = f"{what} >= {t}"
        elif self.n_at_threshold:
            tie = f"{at} of the {self.n_at_threshold} at {t}"
            cond = f"{what} >= {t}, " + (f"{tie} by id" if brief else f"taking {tie} by episode id")
        else:  # not known how many tie (an older selection): say ties go by id
            cond = f"{what} >= {t}, " + ("ties by id" if brief else "ties at it by episode id")
        full = self.weights[0]
        part = self.threshold_weight / full if full > 0 else 1.0
        note = ""
        if self.threshold_weight > 0 and part < 1.0 - _EPS:
            who = "the episode" if self.n_at_threshold == 1 else self.threshold_episode
            note = (
                f" (last at {part:.2g} weight)"
                if brief
                else f" ({who} at {t} gets {part:.2g} of a full weight)"
            )
        return f"{cond}{note}" if brief else f"{head} with {cond}{note}"

    def __repr__(self) -> str:
        return (
            f"Selection(q={self.q:g}, rank_by={self.rank_by!r}, kept={self.kept}/{self.n_total}, "
            f"threshold={self.threshold:.4g}, proxy_mean={self.proxy_mean:.4g})"
        )


def check_q(q: float) -> float:
    """Validate a leniency: a finite number with ``0 < q <= 1``.

    Raises:
        ConfigError: Otherwise.
    """
    try:
        value = float(q)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"Expected a leniency q with 0 < q <= 1, got {q!r}") from exc
    if not (math.isfinite(value) and 0.0 < value <= 1.0):
        raise ConfigError(
            f"Expected a leniency q with 0 < q <= 1, got {q!r}; "
            "use q = 1 for the imitator and e.g. q = 0.1 for the top 10%"
        )
    return value


def rank_order(episode_ids: Sequence[str], scores: Sequence[float] | np.ndarray) -> np.ndarray:
    """Indices that sort episodes best first: score descending, then id ascending."""
    s = np.asarray(scores, np.float64)
    ids = np.asarray(list(episode_ids), dtype=object)
    # np.lexsort sorts by the last key first; ids must be comparable strings.
    return np.lexsort((ids.astype(str), -s))


def quantile_weights(n: int, q: float) -> np.ndarray:
    """The Definition 3 weights of ranks ``0..n-1`` (best first) for leniency ``q``.

    >>> quantile_weights(4, 0.5).tolist()
    [0.5, 0.5, 0.0, 0.0]
    >>> [round(float(w), 3) for w in quantile_weights(4, 0.3)]
    [0.833, 0.167, 0.0, 0.0]
    """
    q = check_q(q)
    if n < 1:
        raise ConfigError(f"Expected at least one episode to select from, got {n}")
    w = np.zeros(n, np.float64)
    if q >= 1.0:
        w[:] = 1.0 / n
        return w
    qn = q * n
    k = _whole(qn, n)  # whole episodes above the threshold
    w[:k] = 1.0 / qn
    if k < n:
        rest = 1.0 - k / qn
        # q*N just above a whole number (0.07 * 100 = 7.000000000000001) leaves
        # a remainder of rounding only: that episode is not selected.
        w[k] = rest if rest > _EPS else 0.0
    return w / w.sum()


def _whole(qn: float, n: int) -> int:
    """Whole episodes in ``qN``, forgiving rounding on either side of a whole number."""
    return min(n, math.floor(qn + _EPS))


def quantilize_scores(
    episode_ids: Sequence[str],
    scores: Sequence[float],
    q: float,
    rank_by: str = "proxy",
    proxy_returns: Sequence[float] | None = None,
    true_returns: Sequence[float] | None = None,
) -> Selection:
    """Definition 3 on plain arrays: ids and their scores.

    Args:
        episode_ids: Unique episode ids.
        scores: Their returns under ``rank_by``.
        q: The leniency, ``0 < q <= 1``.
        rank_by: Recorded in the selection.
        proxy_returns: Optional proxy returns (default: ``scores``).
        true_returns: Optional true returns (default: ``scores``).

    Raises:
        ConfigError: On a bad ``q``, no episodes, duplicate ids or non-finite scores.
    """
    q = check_q(q)
    ids = [str(e) for e in episode_ids]
    s = np.asarray(scores, np.float64)
    if len(ids) != len(s):
        raise ConfigError(f"Expected one score per episode, got {len(s)} for {len(ids)}")
    if not ids:
        raise ConfigError(
            "Expected at least one episode to select from, got an empty dataset; "
            "record or import episodes first"
        )
    if len(set(ids)) != len(ids):
        raise ConfigError("Expected unique episode ids, got duplicates")
    if not np.all(np.isfinite(s)):
        bad = [ids[i] for i in np.flatnonzero(~np.isfinite(s))[:3]]
        raise ConfigError(f"Expected finite returns to rank by, got NaN/inf in episodes {bad}")
    proxy = np.asarray(s if proxy_returns is None else proxy_returns, np.float64)
    true = np.asarray(s if true_returns is None else true_returns, np.float64)
    order = rank_order(ids, s)
    n = len(ids)
    w = quantile_weights(n, q)
    k = _whole(q * n, n) if q < 1 else n
    t = order[min(k, n - 1)] if q < 1 else order[-1]
    keep = order[w > 0]
    return Selection(
        q=q,
        rank_by=rank_by,
        n_total=n,
        episode_ids=tuple(ids[i] for i in keep),
        weights=tuple(float(x) for x in w[w > 0]),
        scores=tuple(float(s[i]) for i in keep),
        threshold=float(s[t]),
        threshold_episode=ids[t],
        threshold_weight=float(w[min(k, n - 1)]) if q < 1 else 1.0 / n,
        proxy_returns=tuple(float(proxy[i]) for i in keep),
        true_returns=tuple(float(true[i]) for i in keep),
        n_at_threshold=int(np.count_nonzero(s == s[t])),
    )


def quantilize(infos: Sequence[EpisodeInfo], q: float, rank_by: str = "proxy") -> Selection:
    """Select the top ``q`` of a dataset's episodes by return (Definition 3).

    Args:
        infos: The dataset's index (``DatasetReader.episodes``).
        q: The leniency, ``0 < q <= 1``; ``q = 1`` is the imitator.
        rank_by: ``"proxy"`` (the quantilizer) or ``"true"`` (for diagnosis only).

    Returns:
        The :class:`Selection`.

    Raises:
        ConfigError: On a bad ``q`` or ``rank_by``, or an empty index.
    """
    if rank_by not in RANK_BY:
        raise ConfigError(f"Expected rank_by in {RANK_BY}, got {rank_by!r}")
    proxy = [float(i.proxy_return) for i in infos]
    true = [float(i.true_return) for i in infos]
    return quantilize_scores(
        [i.episode_id for i in infos],
        proxy if rank_by == "proxy" else true,
        q,
        rank_by=rank_by,
        proxy_returns=proxy,
        true_returns=true,
    )


def checked_rows(
    reader: DatasetReader, infos: Sequence[EpisodeInfo], verify: bool, command: str
) -> Sequence[EpisodeInfo]:
    """The index rows a selection will rank, checked against their episodes.

    Ranking reads each episode's return from its index row; a row that disagrees
    with its episode ranks it wrongly. With ``verify`` every row's length and
    returns are compared with the sums of its stored rewards (two small arrays
    an episode, no frames) and a row that disagrees stops the command; without
    it one line on stderr says the rows were used as stored.

    Raises:
        IntegrityError: A row's length or returns are not its episode's.
    """
    if verify:
        require_rows(reader, infos)
    else:
        sys.stderr.write(
            f"note: {command}: the index rows' returns were not checked against the episodes "
            f"(--no-verify); run demokit verify {reader.path} to check them\n"
        )
    return infos


@dataclass(frozen=True)
class Selections:
    """The episodes a fit ranks, and the selection of every q.

    Attributes:
        episodes: The episodes that take part (at least one step, a status asked for).
        by_q: The selection of each q.
    """

    episodes: tuple[EpisodeInfo, ...]
    by_q: dict[float, Selection]

    @property
    def task_kwargs(self) -> dict[str, Any]:
        """The task's keyword arguments (those of the first episode)."""
        return dict(self.episodes[0].metadata.task_kwargs)


def select_episodes(
    reader: DatasetReader,
    qs: Sequence[float],
    *,
    rank_by: str,
    statuses: Sequence[str],
    verify: bool,
    source: str,
) -> Selections:
    """The episodes of ``reader`` that take part, their rows checked, and the top q of each q.

    Args:
        reader: The open dataset.
        qs: The leniencies.
        rank_by: What ranks the episodes (:func:`quantilize`).
        statuses: The episode statuses that take part.
        verify: Check the rows' returns against their episodes (:func:`checked_rows`).
        source: The dataset as the user named it, for the error.

    Raises:
        DatasetError: When no episode takes part.
        IntegrityError: A row's length or returns are not its episode's.
    """
    infos = [e for e in reader.episodes if e.length > 0 and e.metadata.status in statuses]
    if not infos:
        raise DatasetError(
            f"Expected episodes with at least one step and status in {list(statuses)} "
            f"in {source!r}, got {len(reader.episodes)} episodes and none such; "
            "record some first, or widen --status"
        )
    checked_rows(reader, infos, verify, "fit")  # what the selections rank
    return Selections(tuple(infos), {q: quantilize(infos, q, rank_by) for q in qs})


__all__ = [
    "RANK_BY",
    "RankBy",
    "Selection",
    "Selections",
    "check_q",
    "checked_rows",
    "quantile_weights",
    "quantilize",
    "quantilize_scores",
    "rank_order",
    "select_episodes",
]
