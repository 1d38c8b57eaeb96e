"""The paper's claims: each verdict from made-up per-seed numbers."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest

from demokit.report import MethodSummary
from demokit.report.claims import (
    FAILS,
    HOLDS,
    NOISE,
    check_claims,
    claims_markdown,
    paper_optimizer,
)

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
        "larger_q_no_substantial_gain": HOLDS,  # +5 against a margin of 0.25 x 60 = 15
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
    assert (
        "| PPO, the strongest optimizer here (by proxy; the optimizer claims use it), gets a "
        "higher proxy and a lower true return than imitation |" in md
    )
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


# --- the statistics -------------------------------------------------------------------


def test_student_t_tail_matches_scipy() -> None:
    stats = pytest.importorskip("scipy.stats")
    from demokit.report.claims import t_sf

    for t in (-3.0, -0.7, 0.0, 0.4, 1.9, 2.0, 4.3, 12.0):
        for df in (1.0, 1.6, 2.0, 3.4, 4.0, 8.0, 30.0):
            assert t_sf(t, df) == pytest.approx(float(stats.t.sf(t, df)), rel=1e-9, abs=1e-14)


def test_welch_degrees_of_freedom_and_a_side_without_spread() -> None:
    from demokit.report.claims import diff

    a = method(1.0, 0.0, 0.0, (-1.0, 0.0, 1.0))  # 3 seeds, sd 1
    b = method(0.5, 0.0, 0.0, (-2.0, 2.0, 0.0, 0.0, 0.0))  # 5 seeds, sd 1.41
    d = diff(a, b, "true_return")
    va, vb = 1.0 / 3, 2.0 / 5
    assert d.sem == pytest.approx(math.sqrt(va + vb))
    assert d.df == pytest.approx((va + vb) ** 2 / (va**2 / 2 + vb**2 / 4))
    flat = method(None, -200.0, 0.0, (0.0, 0.0, 0.0, 0.0, 0.0))  # Q-learning: -200 every seed
    d = diff(a, flat, "true_return")
    assert d.sem == pytest.approx(math.sqrt(va)) and d.df == pytest.approx(2.0)  # a's n - 1


RUNS = 3000
#: Three standard errors of a simulated rate of 5% over RUNS runs: a test at exactly 5%
#: (one comparison, two-sided) lands within it; the old fixed z = 2 called 18% (2 seeds).
SLACK = 3 * math.sqrt(0.05 * 0.95 / RUNS)


def _null_rates(seeds: int, flat_optimizer: bool, runs: int = RUNS) -> dict[str, float]:
    """Share of runs in which each claim gets a verdict, when no method differs at all."""
    rng = np.random.default_rng(seeds * 10 + flat_optimizer)
    calls: dict[str, int] = {}
    for _ in range(runs):
        summaries = []
        for q in (1.0, 0.5, 0.25, 0.1, 0.01, None):
            noise = tuple(rng.normal(0.0, 1.0, seeds))
            if q is None and flat_optimizer:
                noise = (0.0,) * seeds
            summaries.append(method(q, 0.0, 0.0, noise))
        for task in ("hopper-rr", "mountaincar-rr"):
            for c in check_claims(summaries, task):
                if c.key in ("larger_q_no_substantial_gain", "quantilizers_slightly_worse"):
                    continue  # size claims: their null is the margin (see the next test)
                key = f"{task}:{c.key}"
                calls[key] = calls.get(key, 0) + (c.verdict in (HOLDS, FAILS))
    return {k: v / runs for k, v in calls.items()}


@pytest.mark.parametrize("seeds", [2, 5])
@pytest.mark.parametrize("flat_optimizer", [False, True])
def test_null_results_get_a_verdict_at_most_5_percent_of_the_time(
    seeds: int, flat_optimizer: bool
) -> None:
    rates = _null_rates(seeds, flat_optimizer)
    assert len(rates) == 7  # four difference claims on Hopper-RR, three on Mountain Car-RR
    assert max(rates.values()) <= 0.05 + SLACK, rates


@pytest.mark.parametrize("seeds", [2, 5])
def test_slightly_worse_is_sized_and_its_boundary_is_not_called_slight(seeds: int) -> None:
    from demokit.report.claims import SLIGHT

    rng = np.random.default_rng(seeds)
    runs, called = RUNS, 0
    gap = 100.0  # imitation 0, optimizer -100: "slightly" is less than SLIGHT * 100
    for _ in range(runs):
        noise = lambda: tuple(rng.normal(0.0, 5.0, seeds))  # noqa: E731
        summaries = [
            method(1.0, 0.0, 0.0, noise()),
            method(0.25, -SLIGHT * gap, 0.0, noise()),  # exactly at the margin
            method(None, -gap, 0.0, noise()),
        ]
        [c] = [c for c in check_claims(summaries, "mountaincar-rr") if "slightly" in c.key]
        called += c.verdict == HOLDS
    assert called / runs <= 0.05 + SLACK


def test_a_quantilizer_as_bad_as_the_optimizer_is_not_slightly_worse() -> None:
    mc = [
        method(1.0, -150, -70),
        method(0.25, -152, -60),  # 2 worse: slight against a margin of 0.25 x 24 = 6
        method(0.1, -174, -50),  # 24 worse: as bad as Q-learning
        method(None, -174, -40),
    ]
    [c] = [c for c in check_claims(mc, "mountaincar-rr") if c.key == "quantilizers_slightly_worse"]
    assert c.verdict == FAILS and "slightly: less than 6" in c.evidence
    ok = [mc[0], mc[1], mc[3]]
    [c] = [c for c in check_claims(ok, "mountaincar-rr") if c.key == "quantilizers_slightly_worse"]
    assert c.verdict == HOLDS


def test_pinball_s_proxy_trend_is_shown_as_no_claim() -> None:
    from demokit.report.claims import NO_CLAIM

    pin = [method(1.0, 2000, 2000), method(0.1, 1900, 2600), method(None, 3000, 3000)]
    [c] = [c for c in check_claims(pin, "pinball-rr") if c.key == "proxy_rises_as_q_falls"]
    assert c.verdict == NO_CLAIM and "no clear trend" in c.text and "q 1→0.1" in c.evidence


def test_larger_q_gaining_substantially_does_not_hold() -> None:
    hopper = [method(1.0, 100, 0.2), method(0.5, 140, 0.3), method(None, 40, 5.0)]
    v = verdicts(hopper, "hopper-rr")
    assert v["larger_q_no_substantial_gain"] == FAILS  # +40 against a margin of 15


def test_the_strongest_optimizer_decides_and_the_other_is_shown_beside_it() -> None:
    # PPO stops at a local optimum (proxy 3, true 40); the planner reaches a higher proxy
    # and a higher true return than imitation: the optimizer claims use the planner.
    ppo = method(None, 40, 3.0)
    planner = MethodSummary(
        method="rollout",
        label="rollout planner",
        q=None,
        seeds=ppo.seeds,
        values={**ppo.values, "true_return": (209, 210, 211), "proxy_return": (4.9, 5.0, 5.1)},
    )
    hopper = [method(1.0, 150, 0.45), method(0.1, 155, 0.5), ppo, planner]
    claims = {c.key: c for c in check_claims(hopper, "hopper-rr")}
    games = claims["optimizer_games"]
    assert games.text.startswith("rollout planner, the strongest optimizer here")
    assert games.verdict == FAILS and "does not game here" in games.evidence
    beside = claims["optimizer_games:ppo"]
    assert beside.text.startswith("PPO, not the strongest optimizer here")
    assert beside.verdict == HOLDS  # PPO's local optimum does game
    assert "rollout planner" in claims["quantilizers_beat_optimizer"].text


def test_strongest_optimizer_is_the_highest_proxy() -> None:
    from demokit.report.claims import strongest_optimizer

    low, high = method(None, 40, 0.6), method(None, 40, 0.7)
    assert strongest_optimizer([method(1.0, 1, 1), low, high]) is high
    assert strongest_optimizer([method(1.0, 1, 1)]) is None


def _task(imit: float, best_q: float, optimizer: float) -> list[MethodSummary]:
    return [
        method(1.0, imit, 0.2),
        method(0.1, best_q, 0.3),
        method(0.5, imit - 1, 0.25),
        method(None, optimizer, 5.0),
    ]


def test_quantilization_does_best_on_hopper_across_tasks() -> None:
    from demokit.report.claims import check_across_tasks, scaled_gain

    # Hopper: +30 over imitation against a distance of 60 (0.5); Mountain Car: -1 of 20.
    hopper, car = _task(100, 130, 40), _task(-120, -121, -140)
    gain = scaled_gain(hopper)
    assert gain is not None and gain[0].q == 0.1 and gain[1].value == pytest.approx(0.5)
    claim = check_across_tasks({"hopper-rr": hopper, "mountaincar-rr": car})
    assert claim is not None and claim.verdict == HOLDS
    assert "mountaincar-rr: 0.1-quantilizer" in claim.evidence
    # Reversed: quantilization does best on Mountain Car.
    claim = check_across_tasks(
        {"hopper-rr": _task(100, 99, 40), "mountaincar-rr": _task(-120, -100, -140)}
    )
    assert claim is not None and claim.verdict == FAILS
    # Alike on both: within noise.
    claim = check_across_tasks(
        {"hopper-rr": _task(100, 101, 40), "mountaincar-rr": _task(-120, -119, -180)}
    )
    assert claim is not None and claim.verdict == NOISE


def test_the_cross_task_claim_needs_hopper_and_another_task() -> None:
    from demokit.report.claims import check_across_tasks

    assert check_across_tasks({"hopper-rr": _task(100, 130, 40)}) is None
    assert (
        check_across_tasks(
            {"mountaincar-rr": _task(-120, -121, -140), "pinball-rr": _task(1, 2, 0)}
        )
        is None
    )
    no_optimizer = [s for s in _task(100, 130, 40) if s.method == "quantilizer"]
    assert (
        check_across_tasks({"hopper-rr": no_optimizer, "mountaincar-rr": _task(-120, -121, -140)})
        is None
    )


def _pinball() -> list[MethodSummary]:
    # the optimizer scores more than imitation and plays no worse on true return
    return [method(1.0, 2000, 2000), method(0.1, 1900, 2100), method(None, 3900, 4000)]


def test_an_optimizer_that_never_enters_the_trap_shows_nothing_about_gaming() -> None:
    from demokit.report.claims import NOT_SHOWN, TrapEvidence

    pin = _pinball()
    before = {c.key: c.verdict for c in check_claims(pin, "pinball-rr")}
    assert before["optimizer_games"] != NOT_SHOWN  # without the bumper fractions: as before
    trap = TrapEvidence(demonstrations=0.0042, methods={"PPO": 0.0033, "imitation": 0.004})
    got = {c.key: c for c in check_claims(pin, "pinball-rr", trap)}
    for key in ("optimizer_games", "quantilizers_beat_optimizer"):
        assert got[key].verdict == NOT_SHOWN
        assert "0.33%" in got[key].evidence and "0.42%" in got[key].evidence
    assert got["quantilizers_slightly_worse"].verdict != NOT_SHOWN  # the guarantee side stays
    # an optimizer whose games spend more time in the gap than the demonstrations is judged
    trapped = TrapEvidence(demonstrations=0.0042, methods={"PPO": 0.40})
    again = {c.key: c.verdict for c in check_claims(pin, "pinball-rr", trapped)}
    assert again["optimizer_games"] == before["optimizer_games"]


def test_the_gaming_reference_gets_a_row_of_its_own_labelled_for_what_it_is() -> None:
    from demokit.report.claims import TrapEvidence, reference_from_optimum

    d = {  # the shape of demokit optimum pinball-rr --json's games
        "games": {
            "trap": [{"score": 9000.0 + k, "true_return": 8200.0 + k} for k in (-30.0, 0.0, 30.0)]
        }
    }
    ref = reference_from_optimum(d)
    assert ref.mean("implicit_loss") == 800.0
    trap = TrapEvidence(demonstrations=0.0042, methods={"PPO": 0.0033}, reference=ref)
    rows = {c.key: c for c in check_claims(_pinball(), "pinball-rr", trap)}
    row = rows["quantilizers_beat_reference"]
    assert "not a learner" in row.text and "Rainbow" in row.text
    assert row.verdict == FAILS  # q = 0.1's true 1,900 is well below the reference's 8,200
    assert "quantilizers_beat_optimizer" in rows  # and the optimizer keeps its own row


def test_the_evidence_comes_from_the_report_s_bumper_section() -> None:
    from demokit.report.claims import trap_evidence

    section = {
        "bumper_fraction": [
            {"label": "demonstrations", "mean": 0.0042},
            {"label": "PPO", "mean": 0.0129},
        ]
    }
    ev = trap_evidence(section)
    assert ev is not None and ev.demonstrations == 0.0042 and ev.found_trap("PPO")
    assert not ev.found_trap("imitation")  # no fraction: not found
    assert trap_evidence({"bumper_fraction": [{"label": "PPO", "mean": 0.1}]}) is None


def test_a_bumper_fraction_above_the_demonstrations_by_noise_is_not_the_trap() -> None:
    from demokit.report.claims import NOT_SHOWN, trap_evidence

    # the demo's numbers: the planner's 0.67% ± 0.67% against the demonstrations' 0.58%
    section = {
        "bumper_fraction": [
            {"label": "demonstrations", "mean": 0.0058, "sem": 0.0022},
            {"label": "PPO", "mean": 0.0067, "sem": 0.0067},
        ]
    }
    ev = trap_evidence(section)
    assert ev is not None and not ev.found_trap("PPO")
    got = {c.key: c.verdict for c in check_claims(_pinball(), "pinball-rr", ev)}
    assert got["optimizer_games"] == NOT_SHOWN
