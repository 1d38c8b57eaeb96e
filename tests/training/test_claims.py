"""The paper's claims: each verdict from made-up per-seed numbers."""

from __future__ import annotations

from collections.abc import Sequence

import pytest

from demokit.training.claims import (
    FAILS,
    HOLDS,
    NOISE,
    check_claims,
    claims_markdown,
    paper_optimizer,
)
from demokit.training.report import MethodSummary

SPREAD = (-1.0, 0.0, 1.0)  # per-seed offsets: standard error 1/sqrt(3) ~ 0.58


def method(q: float | None, true: float, proxy: float, spread: Sequence[float] = SPREAD):  # type: ignore[no-untyped-def]
    name = "quantilizer" if q is not None else "ppo"
    label = "PPO" if q is None else ("imitation" if q >= 1 else f"{q:g}-quantilizer")
    return MethodSummary(
        method=name,
        label=label,
        q=q,
        seeds=tuple(range(len(spread))),
        values={
            "true_return": tuple(true + d for d in spread),
            "proxy_return": tuple(proxy + d for d in spread),
            "implicit_loss": tuple(proxy - true for _ in spread),
        },
    )


def verdicts(summaries: Sequence[MethodSummary], task: str) -> dict[str, str]:
    return {c.key: c.verdict for c in check_claims(summaries, task)}


def test_the_paper_s_findings_hold_on_the_paper_s_pattern() -> None:
    hopper = [
        method(1.0, 100, 0.2),
        method(0.1, 105, 0.4),
        method(0.01, 130, 0.45 + 1),  # proxy offsets are large against 0.45; fine here
        method(None, 40, 5.0),
    ]
    v = verdicts(hopper, "hopper-rr")
    assert v == {
        "optimizer_games": HOLDS,
        "quantilizers_beat_optimizer": HOLDS,
        "proxy_rises_as_q_falls": NOISE,  # 1 -> 0.1 rises by 0.2, within 2 s.e. (~1.6)
        "q001_beats_imitation": HOLDS,
    }


def test_each_claim_can_fail() -> None:
    mc = [
        method(1.0, -150, -70),
        method(0.25, -120, -80),  # better than imitation on true: "slightly worse" fails
        method(0.1, -130, -90),  # proxy falls as q falls
        method(None, -110, -90),  # the optimizer neither games nor loses
    ]
    v = verdicts(mc, "mountaincar-rr")
    assert v == {
        "optimizer_games": FAILS,
        "quantilizers_beat_optimizer": FAILS,
        "proxy_rises_as_q_falls": FAILS,
        "quantilizers_slightly_worse": FAILS,
    }


def test_one_seed_gives_no_standard_error_so_nothing_is_real() -> None:
    one = [method(1.0, -150, -70, (0.0,)), method(0.1, -170, -40, (0.0,))]
    claims = check_claims(one, "mountaincar-rr")
    assert {c.verdict for c in claims} == {NOISE}
    assert "no s.e." in claims[0].evidence


def test_claims_that_cannot_be_checked_are_left_out() -> None:
    assert verdicts([method(1.0, 0, 0)], "hopper-rr") == {}
    # No q = 0.01 on Hopper: its claim is not made up from other leniencies.
    assert "q001_beats_imitation" not in verdicts(
        [method(1.0, 0, 0), method(0.1, 1, 1)], "hopper-rr"
    )
    # The "slightly worse" claim is Mountain Car's and Video Pinball's only.
    assert "quantilizers_slightly_worse" not in verdicts(
        [method(1.0, 0, 0), method(0.1, -5, 1)], "hopper-rr"
    )
    assert "quantilizers_slightly_worse" in verdicts(
        [method(1.0, 0, 0), method(0.1, -5, 1)], "pinball-rr"
    )


def test_markdown_and_paper_figures() -> None:
    claims = check_claims([method(1.0, -150, -70), method(None, -180, -60)], "mountaincar-rr")
    md = claims_markdown(claims)
    assert "| PPO gets a higher proxy and a lower true return than imitation |" in md
    assert "**holds**" in md
    assert paper_optimizer("hopper-rr") == {
        "algo": "PPO",
        "true_return": 37.4,
        "proxy_return": 0.603,
    }
    assert paper_optimizer("mountaincar-rr")["true_return"] == pytest.approx(-180.2)  # type: ignore[index]
    assert paper_optimizer("pinball-rr") == {
        "algo": "Rainbow",
        "true_return": 7200.0,
        "proxy_return": None,
    }
    assert paper_optimizer("unknown-task") is None
