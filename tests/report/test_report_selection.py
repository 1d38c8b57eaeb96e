"""What a top-q selection keeps, in words: :meth:`Selection.describe`, used by every display."""

from __future__ import annotations

import itertools
import re

import pytest

from demokit.training.select import Selection, quantilize_scores

IDS = [f"ep-{k:02d}" for k in range(10)]


def _kept_by_words(text: str, scores: list[float]) -> set[int] | None:
    """The episodes a description's condition names, where it names them exactly."""
    m = re.search(r"with proxy (>=?) (-?[\d.e+-]+)", text)
    assert m, text
    t = float(m.group(2))
    if ", taking" in text:
        return None  # a tie split by id: the count is checked instead
    return {k for k, s in enumerate(scores) if (s > t if m.group(1) == ">" else s >= t)}


def test_a_whole_qn_keeps_those_above_the_threshold_episode() -> None:
    scores = [float(x) for x in range(10, 0, -1)]  # 10 .. 1, no ties
    sel = quantilize_scores(IDS, scores, 0.3)
    assert sel.kept == 3 and sel.threshold == 7.0 and sel.weight_of(sel.threshold_episode) == 0
    assert sel.describe() == "top 0.3: 3 episodes with proxy > 7"
    assert sel.describe(brief=True) == "proxy > 7"


def test_a_fractional_qn_gives_the_threshold_episode_part_of_a_weight() -> None:
    scores = [float(x) for x in range(10, 0, -1)]
    sel = quantilize_scores(IDS, scores, 0.34)  # qN = 3.4: three whole, the 4th at 0.4
    assert sel.kept == 4 and sel.threshold == 7.0
    assert sel.describe() == (
        "top 0.34: 4 episodes with proxy >= 7 (the episode at 7 gets 0.4 of a full weight)"
    )
    assert sel.describe(brief=True) == "proxy >= 7 (last at 0.4 weight)"


def test_ties_at_the_threshold_say_how_many_are_kept_and_by_what() -> None:
    scores = [9.0, 8.0, 5.0, 5.0, 5.0, 1.0, 1.0, 1.0, 1.0, 1.0]
    whole = quantilize_scores(IDS, scores, 0.3)  # 2 above, 1 of the 3 at 5, 4th (at 5) gets 0
    assert whole.kept == 3 and whole.weight_of("ep-04") == 0
    assert (
        whole.describe()
        == "top 0.3: 3 episodes with proxy >= 5, taking 1 of the 3 at 5 by episode id"
    )
    part = quantilize_scores(IDS, scores, 0.35)  # the 2nd at 5 gets half a weight
    assert part.describe() == (
        "top 0.35: 4 episodes with proxy >= 5, taking 2 of the 3 at 5 by episode id "
        "(ep-03 at 5 gets 0.5 of a full weight)"
    )
    every = quantilize_scores(IDS, scores, 0.45)  # all three at 5 kept, the last in part
    assert every.describe().startswith("top 0.45: 5 episodes with proxy >= 5 (ep-04 at 5 gets")
    below = quantilize_scores(IDS, scores, 0.2)  # threshold episode ep-02 at 5; none at 5 kept
    assert below.describe() == "top 0.2: 2 episodes with proxy > 5"


def test_the_imitator_and_a_tiny_q() -> None:
    scores = [float(x) for x in range(10)]
    assert (
        quantilize_scores(IDS, scores, 1.0).describe() == "top 1: 10 episodes, all, equal weights"
    )
    assert quantilize_scores(IDS, scores, 0.01).describe() == "top 0.01: 1 episode with proxy >= 9"


@pytest.mark.parametrize("q", [0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.5, 0.55, 0.7, 0.9, 0.95])
def test_the_words_name_exactly_the_kept_episodes(q: float) -> None:
    for pattern in itertools.product([3.0, 2.0, 1.0], repeat=6):  # many ties
        scores = [*pattern, 0.0, 4.0, 2.0, 1.0]
        sel = quantilize_scores(IDS, scores, q)
        text = sel.describe()
        kept = {IDS.index(e) for e in sel.episode_ids}
        named = _kept_by_words(text, scores)
        if named is not None:
            assert named == kept, (scores, q, text)
        else:
            m = re.search(r"taking (\d+) of the (\d+) at", text)
            assert m, text
            at = [k for k in kept if scores[k] == sel.threshold]
            assert int(m.group(1)) == len(at) < int(m.group(2)) == scores.count(sel.threshold)
        partial = sel.threshold_weight > 0 and sel.threshold_weight < sel.weights[0] - 1e-12
        assert ("of a full weight" in text) == partial, text


def test_a_selection_stored_before_ties_were_counted_still_says_ties_go_by_id() -> None:
    scores = [9.0, 5.0, 5.0, 1.0]
    sel = quantilize_scores(IDS[:4], scores, 0.5)
    assert sel.n_at_threshold == 2
    data = sel.to_dict()
    assert Selection.from_dict(data) == sel
    del data["n_at_threshold"]
    old = Selection.from_dict(data)
    assert old.describe() == "top 0.5: 2 episodes with proxy >= 5, ties at it by episode id"


def test_fits_table_says_what_each_selection_keeps() -> None:
    from types import SimpleNamespace

    from rich.console import Console

    from demokit.training.fit import summary_table

    scores = [float(x) for x in range(10, 0, -1)]
    outcomes = [
        SimpleNamespace(
            q=q,
            selection=quantilize_scores(IDS, scores, q),
            loop=SimpleNamespace(best_val_loss=0.5, steps=10, stop_reason="patience"),
            val_steps=1,
            info={},
            reference=None,
        )
        for q in (0.3, 0.34)
    ]
    console = Console(record=True, width=160)
    console.print(summary_table(outcomes))  # type: ignore[arg-type]
    text = console.export_text()
    assert "proxy > 7" in text and "proxy >= 7 (last at 0.4 weight)" in text
