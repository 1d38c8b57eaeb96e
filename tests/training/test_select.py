"""Selection: Definition 3 and Lemma 4, checked against a plain reference."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from demokit.datasets.core.api import EpisodeInfo
from demokit.datasets.core.schema import EpisodeMetadata
from demokit.errors import ConfigError
from demokit.training.select import Selection, quantile_weights, quantilize, quantilize_scores


def reference_weights(scores: list[float], ids: list[str], q: float) -> dict[str, float]:
    """Definition 3, written as plainly as possible (a bucket of size q, filled best first)."""
    n = len(scores)
    ranked = sorted(zip(scores, ids, strict=True), key=lambda p: (-p[0], p[1]))
    out: dict[str, float] = {}
    filled = 0.0
    for _score, eid in ranked:
        take = min(1.0 / n, max(0.0, q - filled))
        filled += 1.0 / n
        out[eid] = take / q
    return out


def literal_definition3(scores: list[float], q: float) -> list[float]:
    """Definition 3 as printed, for distinct scores: threshold M_q, then D/q above it."""
    n = len(scores)
    d = 1.0 / n
    if q == 1:
        return [d] * n
    candidates = sorted(scores)
    m_q = min(m for m in candidates if sum(d for s in scores if s > m) <= q + 1e-12)
    above = sum(d / q for s in scores if s > m_q)
    return [d / q if s > m_q else (1 - above if s == m_q else 0.0) for s in scores]


def _infos(scores: list[float], true: list[float] | None = None) -> list[EpisodeInfo]:
    true = scores if true is None else true
    return [
        EpisodeInfo(
            metadata=EpisodeMetadata(episode_id=f"ep-{i:04d}", task_id="t"),
            length=10,
            proxy_return=s,
            true_return=t,
            checksum="x",
        )
        for i, (s, t) in enumerate(zip(scores, true, strict=True))
    ]


returns = st.lists(
    st.floats(min_value=-1e3, max_value=1e3, allow_nan=False).map(lambda x: round(x, 1)),
    min_size=1,
    max_size=60,
)
leniency = st.floats(min_value=1e-3, max_value=1.0)


@settings(max_examples=300, deadline=None)
@given(returns, leniency)
def test_matches_reference_and_lemma4(scores: list[float], q: float) -> None:
    ids = [f"ep-{i:04d}" for i in range(len(scores))]
    sel = quantilize_scores(ids, scores, q)
    ref = reference_weights(scores, ids, q)
    n = len(scores)
    assert math.isclose(sum(sel.weights), 1.0, rel_tol=0, abs_tol=1e-9)
    for eid in ids:
        assert sel.weight_of(eid) == pytest.approx(ref[eid], abs=1e-6)
        assert sel.weight_of(eid) <= (1.0 / n) / q + 1e-9  # Lemma 4
    assert sel.kept >= 1
    assert all(w > 0 for w in sel.weights)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(-10_000, 10_000), min_size=1, max_size=40, unique=True), leniency)
def test_matches_definition3_as_printed(scores: list[int], q: float) -> None:
    fs = [float(s) for s in scores]
    ids = [f"ep-{i:04d}" for i in range(len(fs))]
    sel = quantilize_scores(ids, fs, q)
    lit = literal_definition3(fs, q)
    for eid, w in zip(ids, lit, strict=True):
        assert sel.weight_of(eid) == pytest.approx(w, abs=1e-6)


@settings(max_examples=100, deadline=None)
@given(returns)
def test_q1_is_the_imitator(scores: list[float]) -> None:
    sel = quantilize(_infos(scores), 1.0)
    assert sel.kept == len(scores)
    assert all(w == pytest.approx(1 / len(scores)) for w in sel.weights)
    assert sel.threshold == min(scores)


@settings(max_examples=150, deadline=None)
@given(returns, st.lists(leniency, min_size=2, max_size=6))
def test_monotone_in_q(scores: list[float], qs: list[float]) -> None:
    infos = _infos(scores)
    sels = [quantilize(infos, q) for q in sorted(qs, reverse=True)]
    for hi, lo in itertools.pairwise(sels):
        assert set(lo.episode_ids) <= set(hi.episode_ids)  # kept set shrinks as q falls
        assert lo.proxy_mean >= hi.proxy_mean - 1e-6 * (1 + abs(hi.proxy_mean))


@settings(max_examples=100, deadline=None)
@given(returns, leniency, st.randoms(use_true_random=False))
def test_independent_of_input_order(scores: list[float], q: float, rnd) -> None:  # type: ignore[no-untyped-def]
    infos = _infos(scores)
    shuffled = list(infos)
    rnd.shuffle(shuffled)
    assert quantilize(infos, q).as_dict() == quantilize(shuffled, q).as_dict()


def test_small_q_keeps_the_best_episode() -> None:
    sel = quantilize(_infos([1.0, 5.0, 3.0]), 0.01)
    assert sel.episode_ids == ("ep-0001",)
    assert sel.weights == (1.0,)


def test_ties_broken_by_episode_id() -> None:
    sel = quantilize(_infos([2.0, 7.0, 7.0, 7.0]), 0.5)  # qN = 2 of three tied 7s
    assert sel.episode_ids == ("ep-0001", "ep-0002")
    assert sel.threshold == 7.0
    assert sel.threshold_episode == "ep-0003"
    assert sel.threshold_weight == 0.0


def test_threshold_episode_gets_the_remainder() -> None:
    sel = quantilize(_infos([0.0, 1.0, 2.0, 3.0]), 0.3)  # qN = 1.2
    assert sel.episode_ids == ("ep-0003", "ep-0002")
    assert sel.weights[0] == pytest.approx(1 / 1.2)
    assert sel.weights[1] == pytest.approx(1 - 1 / 1.2)
    assert sel.threshold == 2.0


def test_rank_by_true() -> None:
    sel = quantilize(_infos([3.0, 2.0, 1.0], true=[-5.0, 0.0, 9.0]), 0.3, rank_by="true")
    assert sel.episode_ids == ("ep-0002",)
    assert sel.proxy_mean == 1.0
    assert sel.true_mean == 9.0


def test_roundtrip_dict() -> None:
    sel = quantilize(_infos([0.5, 1.5, -2.0, 4.0]), 0.6)
    assert Selection.from_dict(sel.to_dict()) == sel


@pytest.mark.parametrize("q", [0, -0.1, 1.5, math.nan, "x"])
def test_bad_q(q: object) -> None:
    with pytest.raises(ConfigError, match="0 < q <= 1"):
        quantile_weights(3, q)  # type: ignore[arg-type]


def test_bad_inputs() -> None:
    with pytest.raises(ConfigError, match="empty"):
        quantilize([], 0.5)
    with pytest.raises(ConfigError, match="rank_by"):
        quantilize(_infos([1.0]), 0.5, rank_by="implicit")
    with pytest.raises(ConfigError, match="finite"):
        quantilize(_infos([1.0, math.nan]), 0.5)


@pytest.mark.parametrize(("q", "n", "kept"), [(0.07, 100, 7), (0.3, 10, 3), (0.29, 100, 29)])
def test_a_rounding_remainder_selects_no_extra_episode(q: float, n: int, kept: int) -> None:
    # 0.07 * 100 is 7.000000000000001: an 8th episode would get weight ~1e-16.
    sel = quantilize(_infos([float(i) for i in range(n)]), q)
    assert sel.kept == kept and min(sel.weights) == pytest.approx(1 / kept)
    assert sel.threshold_weight == 0.0
