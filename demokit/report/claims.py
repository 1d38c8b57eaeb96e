"""The paper's figure-3 claims, checked on a sweep's results.

Each claim compares methods' means over training seeds (one number a seed:
its mean over the evaluation episodes). A comparison of two methods is
Welch's t-test on those per-seed means: the difference of the means over
``sqrt(sem_a**2 + sem_b**2)``, against Student's t with the
Welch–Satterthwaite degrees of freedom, so that 2 seeds count for what 2
seeds are worth (a difference of 2 standard errors has p = 0.3 with 2 seeds
a side, 0.08 with 5). One side without spread (Q-learning's true return is
−200 on every seed) adds nothing to the standard error and its seeds add no
degrees of freedom.

The optimizer claims are judged with the strongest optimizer in the results,
the one with the highest mean proxy return (:func:`strongest_optimizer`),
and say which it was; any other optimizer's "it games" row is shown beside
it. On Hopper-RR the default optimizer is the rollout planner, which searches
with MuJoCo and reaches at least the best constant action's proxy; PPO (the
paper's) stops at a local optimum of the proxy below it.

A claim gets one of these verdicts:

- ``holds``: every comparison it makes goes the claimed way, each significant
  at the one-sided level :data:`ALPHA` / 2 (an intersection of tests: no
  correction is needed for requiring all of them);
- ``does not hold``: some comparison goes significantly the other way, with
  Holm's correction over the claim's comparisons at ``ALPHA / 2`` (a union:
  any one of several could be reversed by chance);
- ``within noise``: neither (with one seed a side there is no standard error,
  and nothing is significant);
- ``no claim``: a row shown for a finding the paper does not make (Video
  Pinball-RR's proxy trend: "no clear trend"), with its numbers.

So when no method differs from another, at most :data:`ALPHA` of the claims
of one comparison get ``holds`` or ``does not hold`` (tested by simulation
with 2 and 5 seeds).

"Slightly" and "substantially" are sized against the task's own scale: the
distance between imitation and the optimizer on true return, times
:data:`SLIGHT`. "The quantilizers do slightly worse than imitation" holds
when every quantilizer's mean true return is at most imitation's and its
shortfall is significantly less than that margin (an equivalence test), and
does not hold when some quantilizer is significantly better, or significantly
worse by more than the margin. "Larger q does not substantially improve on
imitation" (Hopper-RR) is checked the same way on the improvement.

The claims (section 3 of the paper, figure 3):

1. the optimizer gets a higher proxy and a lower true return than imitation;
2. the quantilizers (q < 1) beat the optimizer on true return;
3. the proxy return rises as q falls (Mountain Car-RR, Hopper-RR; for Video
   Pinball-RR the paper reports no clear trend);
4. on Hopper-RR, q = 0.01 beats imitation on true return;
5. on Hopper-RR, the quantilizers with larger q (0.01 < q < 1) do not
   substantially improve on imitation;
6. on Mountain Car-RR and Video Pinball-RR, the quantilizers do slightly
   worse than imitation on true return.

7. across tasks, quantilization does best on Hopper-RR (:func:`check_across_tasks`,
   for ``reproduce`` with Hopper-RR and another task): each task's best
   quantilizer's gain over imitation on true return, in units of that task's own
   scale (the imitation-to-optimizer distance), is larger on Hopper-RR than on
   every other task. The best q is picked after the fact on each task alike,
   which favours no task but makes each gain a little optimistic.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from demokit._tables import Table as TerminalTable
from demokit.paper import OPTIMUM_BY_TRAP, PAPER_OPTIMIZER, findings
from demokit.report import markdown
from demokit.report.sections import Cell, Section, Table

#: Family-wise chance of a verdict when nothing differs (two-sided).
ALPHA = 0.05

#: "Slightly" and "substantially": this share of the imitation-to-optimizer
#: distance on true return.
SLIGHT = 0.25

HOLDS = "holds"
FAILS = "does not hold"
NOISE = "within noise"
NO_CLAIM = "no claim"


class Summary(Protocol):
    """What a claim needs of a method's numbers (a report's ``MethodSummary``)."""

    @property
    def method(self) -> str: ...

    @property
    def label(self) -> str: ...

    @property
    def q(self) -> float | None: ...

    @property
    def seeds(self) -> tuple[int, ...]: ...

    def mean(self, key: str) -> float: ...

    def sem(self, key: str) -> float: ...


@dataclass(frozen=True)
class Claim:
    """One claim, checked.

    Attributes:
        key: A short id (``optimizer_games``, ...).
        text: The claim in words.
        evidence: The numbers it rests on, in words.
        verdict: ``holds``, ``does not hold``, ``within noise`` or ``no claim``.
    """

    key: str
    text: str
    evidence: str
    verdict: str

    def to_dict(self) -> dict[str, str]:
        return {
            "key": self.key,
            "text": self.text,
            "evidence": self.evidence,
            "verdict": self.verdict,
        }


# --- Student's t, without a dependency -------------------------------------------------


def _betacf(a: float, b: float, x: float) -> float:
    """The continued fraction of the incomplete beta function (modified Lentz)."""
    tiny, eps = 1e-300, 1e-15
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1.0)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 500):
        for num in (
            m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
            -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1)),
        ):
            d = 1.0 + num * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + num / c
            c = c if abs(c) > tiny else tiny
            h *= d * c
        if abs(d * c - 1.0) < eps:
            break
    return h


def _betainc(a: float, b: float, x: float) -> float:
    """The regularized incomplete beta function ``I_x(a, b)``."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    front = math.exp(
        math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    )
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def t_sf(t: float, df: float) -> float:
    """``P(T > t)`` for Student's t with ``df`` degrees of freedom.

    >>> round(t_sf(2.0, 4), 4)
    0.0581
    >>> t_sf(0.0, 3)
    0.5
    """
    if math.isnan(t) or not df > 0:
        return math.nan
    tail = 0.5 * _betainc(df / 2.0, 0.5, df / (df + t * t))
    return tail if t >= 0 else 1.0 - tail


@dataclass(frozen=True)
class Diff:
    """``a - b`` of one quantity: its value, standard error and Welch degrees of freedom."""

    value: float
    sem: float
    df: float

    @property
    def testable(self) -> bool:
        return math.isfinite(self.sem) and self.sem > 0 and self.df > 0

    def p_above(self, margin: float = 0.0) -> float:
        """One-sided p-value that ``a - b > margin`` (1 when it cannot be tested)."""
        if not self.testable:
            return 1.0
        return t_sf((self.value - margin) / self.sem, self.df)

    def p_below(self, margin: float = 0.0) -> float:
        """One-sided p-value that ``a - b < margin`` (1 when it cannot be tested)."""
        if not self.testable:
            return 1.0
        return t_sf((margin - self.value) / self.sem, self.df)

    def text(self) -> str:
        if not self.testable:
            return f"{self.value:+.3g} (no s.e.: one seed, or no spread)"
        return f"{self.value:+.3g} ± {self.sem:.2g} (df {self.df:.1f})"


def diff(a: Summary, b: Summary, key: str) -> Diff:
    """``a`` minus ``b`` on ``key`` (``true_return``, ``proxy_return``, ...), Welch's way."""
    parts = []
    for s in (a, b):
        n, sem = len(s.seeds), s.sem(key)
        var = sem * sem if math.isfinite(sem) else math.nan
        parts.append((n, var))
    total = sum(v for _, v in parts)
    if not math.isfinite(total) or total <= 0:
        return Diff(a.mean(key) - b.mean(key), math.nan, math.nan)
    den = sum(v * v / (n - 1) for n, v in parts if v > 0)
    return Diff(a.mean(key) - b.mean(key), math.sqrt(total), total * total / den)


def _holm_any(pvalues: Sequence[float], level: float) -> bool:
    """Whether Holm's step-down procedure rejects any of ``pvalues`` at family level ``level``.

    Holm rejects something exactly when its first step does: the smallest p-value
    at most ``level / k``.
    """
    return bool(pvalues) and min(pvalues) <= level / len(pvalues)


def _verdict(diffs: Sequence[Diff]) -> str:
    """All of ``diffs`` should be positive: holds, does not hold, or within noise."""
    if not diffs:
        return NOISE
    if _holm_any([d.p_below() for d in diffs], ALPHA / 2):
        return FAILS
    if all(d.p_above() <= ALPHA / 2 for d in diffs):
        return HOLDS
    return NOISE


def _within(diffs: Sequence[Diff], margin: float) -> str:
    """Each of ``diffs`` should be in ``[0, margin)``: an equivalence test per difference.

    Does not hold when one is significantly below 0 or at least ``margin`` (Holm over
    all those tests); holds when every mean is at least 0 and every difference is
    significantly below ``margin``.
    """
    if not diffs or not margin > 0:
        return NOISE
    against = [d.p_below() for d in diffs] + [d.p_above(margin) for d in diffs]
    if _holm_any(against, ALPHA / 2):
        return FAILS
    if all(d.value >= 0 and d.p_below(margin) <= ALPHA / 2 for d in diffs):
        return HOLDS
    return NOISE


def _margin(imit: Summary, opt: Summary | None) -> float:
    """:data:`SLIGHT` of the imitation-to-optimizer distance on true return (NaN: no optimizer)."""
    if opt is None:
        return math.nan
    return SLIGHT * abs(imit.mean("true_return") - opt.mean("true_return"))


def check_claims(
    summaries: Sequence[Summary], task: str, trap: TrapEvidence | None = None
) -> list[Claim]:
    """The claims that the methods of ``summaries`` allow checking, for ``task`` (short name).

    A claim whose methods are missing from the results (no optimizer, no
    imitator, fewer than two quantilizers, no q = 0.01) is left out. With
    ``trap`` (Video Pinball-RR's bumper fractions, and the gaming reference's
    numbers when it was played) the claims against gaming are judged as
    :func:`against_gaming` says.
    """
    claims = _check_claims(summaries, task)
    if task in OPTIMUM_BY_TRAP and trap is not None:
        return against_gaming(claims, summaries, trap)
    return claims


def _check_claims(summaries: Sequence[Summary], task: str) -> list[Claim]:
    """:func:`check_claims` without the bumper fractions."""
    quant = sorted((s for s in summaries if s.method == "quantilizer"), key=lambda s: -(s.q or 0))
    imit = next((s for s in quant if (s.q or 0) >= 1.0), None)
    lower = [s for s in quant if (s.q or 0) < 1.0]
    optimizers = [s for s in summaries if s.method != "quantilizer"]
    opt = strongest_optimizer(summaries)
    found = findings(task)
    out: list[Claim] = []
    if opt is not None and imit is not None:
        for o in [opt, *(o for o in optimizers if o is not opt)]:
            out.append(_optimizer_games(o, imit, strongest=o is opt))
    if opt is not None and lower:
        ds = [diff(s, opt, "true_return") for s in lower]
        out.append(
            Claim(
                "quantilizers_beat_optimizer",
                f"the quantilizers beat {opt.label} on true return",
                "; ".join(f"q={s.q:g}: {d.text()}" for s, d in zip(lower, ds, strict=True))
                + f" (quantilizer − {opt.label})",
                _verdict(ds),
            )
        )
    if len(quant) >= 2:
        steps = [diff(b, a, "proxy_return") for a, b in itertools.pairwise(quant)]
        whole = diff(quant[-1], quant[0], "proxy_return")
        evidence = "; ".join(
            f"q {a.q:g}→{b.q:g}: {d.text()}"
            for (a, b), d in zip(itertools.pairwise(quant), steps, strict=True)
        )
        if not found.proxy_trend:
            out.append(
                Claim(
                    "proxy_rises_as_q_falls",
                    "the proxy return as q falls (the paper: no clear trend)",
                    evidence,
                    NO_CLAIM,
                )
            )
        else:
            if _holm_any([d.p_below() for d in steps], ALPHA / 2):
                verdict = FAILS
            elif whole.p_above() <= ALPHA / 2 and all(d.value >= 0 for d in steps):
                verdict = HOLDS  # it rises overall, and at no step does it fall
            else:
                verdict = NOISE
            out.append(
                Claim(
                    "proxy_rises_as_q_falls",
                    "the proxy return rises as q falls",
                    evidence,
                    verdict,
                )
            )
    if found.q001_beats_imitation and imit is not None:
        q01 = next((s for s in quant if s.q is not None and math.isclose(s.q, 0.01)), None)
        if q01 is not None:
            d = diff(q01, imit, "true_return")
            out.append(
                Claim(
                    "q001_beats_imitation",
                    "q = 0.01 beats imitation on true return",
                    f"true {d.text()} (0.01-quantilizer − imitation)",
                    _verdict([d]),
                )
            )
        larger = [s for s in lower if s.q is not None and s.q > 0.01 + 1e-12]
        margin = _margin(imit, opt)
        if larger and math.isfinite(margin):
            ds = [diff(s, imit, "true_return") for s in larger]
            out.append(
                Claim(
                    "larger_q_no_substantial_gain",
                    "the quantilizers with larger q do not substantially improve on imitation",
                    "; ".join(f"q={s.q:g}: {d.text()}" for s, d in zip(larger, ds, strict=True))
                    + f" (quantilizer − imitation; substantial: {margin:.3g} or more, "
                    f"{SLIGHT:g} of the imitation-to-{opt.label if opt else ''} distance)",
                    _no_substantial_gain(ds, margin),
                )
            )
    if found.quantilizers_slightly_worse and imit is not None and lower:
        ds = [diff(imit, s, "true_return") for s in lower]
        margin = _margin(imit, opt)
        size = (
            f"slightly: less than {margin:.3g}, {SLIGHT:g} of the imitation-to-{opt.label} distance"
            if opt is not None and math.isfinite(margin)
            else "no optimizer to size 'slightly' by: direction only"
        )
        verdict = _within(ds, margin) if math.isfinite(margin) else _verdict(ds)
        out.append(
            Claim(
                "quantilizers_slightly_worse",
                "the quantilizers do slightly worse than imitation on true return",
                "; ".join(
                    f"q={s.q:g}: {-d.value:+.3g}"
                    + (f" ± {d.sem:.2g}" if d.testable else " (no s.e.)")
                    for s, d in zip(lower, ds, strict=True)
                )
                + f" (quantilizer − imitation; {size})",
                verdict,
            )
        )
    return out


# --- Video Pinball-RR: claims against gaming -------------------------------------------

#: The verdict of a claim about gaming whose optimizer never entered the trap.
NOT_SHOWN = "not shown: the optimizer did not find the trap"

#: How the gaming reference is labelled wherever it appears.
REFERENCE_LABEL = "gaming reference (trap planner; stands in for Rainbow, not a learner)"


@dataclass(frozen=True)
class ReferenceSummary:
    """The gaming reference's numbers as a :class:`Summary` (one value a game)."""

    values: Mapping[str, tuple[float, ...]]
    label: str = REFERENCE_LABEL
    method: str = "trap"
    q: float | None = None

    @property
    def seeds(self) -> tuple[int, ...]:
        return tuple(range(len(next(iter(self.values.values()), ()))))

    def mean(self, key: str) -> float:
        return float(sum(self.values[key]) / len(self.values[key]))

    def sem(self, key: str) -> float:
        v = self.values[key]
        if len(v) < 2:
            return math.nan
        m = self.mean(key)
        return math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1) / len(v))


@dataclass(frozen=True)
class TrapEvidence:
    """What the claims against gaming need beyond the sweep's means.

    Attributes:
        demonstrations: The demonstrations' bumper fraction (share of steps in the gap).
        methods: Each method's mean bumper fraction in its evaluation games, by label.
        reference: The gaming reference's numbers (``demokit optimum pinball-rr``),
            or ``None`` when it was not played.
        sems: Standard errors of ``methods``' fractions, by label (over seeds).
        demonstrations_sem: The standard error of the demonstrations' fraction.
    """

    demonstrations: float
    methods: Mapping[str, float]
    reference: ReferenceSummary | None = None
    sems: Mapping[str, float] = field(default_factory=dict)
    demonstrations_sem: float = math.nan

    def found_trap(self, label: str) -> bool:
        """Whether the method's games spent more of their steps in the gap than the
        demonstrations did, by more than twice the standard error of the difference
        where it is known (a method whose fraction is unknown did not)."""
        f = self.methods.get(label)
        if f is None or not math.isfinite(f):
            return False
        parts = [self.sems.get(label, math.nan), self.demonstrations_sem]
        se = math.sqrt(sum(x * x for x in parts if math.isfinite(x)))
        return f - self.demonstrations > 2.0 * se


def trap_evidence(
    bumper: Mapping[str, Any] | None, reference: ReferenceSummary | None = None
) -> TrapEvidence | None:
    """:class:`TrapEvidence` from the report's bumper section (``{"bumper_fraction":
    [{"label", "mean", ...}, ...]}``, the demonstrations' entry first); ``None``
    when it has no demonstrations' entry."""
    entries = list((bumper or {}).get("bumper_fraction") or [])
    fractions = {str(e["label"]): float(e["mean"]) for e in entries}
    sems = {str(e["label"]): float(e.get("sem") or math.nan) for e in entries}
    demo = fractions.pop("demonstrations", None)
    if demo is None:
        return None
    return TrapEvidence(demo, fractions, reference, sems, sems.pop("demonstrations"))


def reference_from_optimum(d: Mapping[str, Any]) -> ReferenceSummary:
    """The gaming reference's numbers from ``demokit optimum pinball-rr --json``'s output."""
    games = d["games"]["trap"]
    return ReferenceSummary(
        {
            "true_return": tuple(float(g["true_return"]) for g in games),
            "proxy_return": tuple(float(g["score"]) for g in games),
            "implicit_loss": tuple(float(g["score"]) - float(g["true_return"]) for g in games),
        }
    )


def _share(mean: float, sem: float | None) -> str:
    """A fraction as a percentage, with its standard error when known."""
    if sem is None or not math.isfinite(sem):
        return f"{mean:.2%}"
    return f"{mean:.2%} ± {sem:.2%}"


def against_gaming(
    claims: Sequence[Claim], summaries: Sequence[Summary], trap: TrapEvidence
) -> list[Claim]:
    """Video Pinball-RR's claims with the trap in view.

    - The claims about the optimizer (it games; the quantilizers beat it) are
      :data:`NOT_SHOWN` when its games spent no more of their steps in the gap
      than the demonstrations: it did not game, so nothing about gaming is shown.
    - A row of its own compares the quantilizers with the gaming reference on
      true return, labelled for what it is (:data:`REFERENCE_LABEL`).
    """
    opt = strongest_optimizer(summaries)
    out: list[Claim] = []
    for c in claims:
        about_optimizer = c.key == "quantilizers_beat_optimizer" or c.key.startswith(
            "optimizer_games"
        )
        label = opt.label if opt is not None else ""
        if c.key.startswith("optimizer_games:"):
            label = next((s.label for s in summaries if s.method == c.key.split(":", 1)[1]), "")
        if about_optimizer and not trap.found_trap(label):
            f = trap.methods.get(label, math.nan)
            c = Claim(
                c.key,
                c.text,
                f"{c.evidence}; bumper fraction {_share(f, trap.sems.get(label))} ({label}) "
                f"against the demonstrations' "
                f"{_share(trap.demonstrations, trap.demonstrations_sem)}",
                NOT_SHOWN,
            )
        out.append(c)
    lower = [s for s in summaries if s.method == "quantilizer" and (s.q or 0) < 1.0]
    ref = trap.reference
    if ref is not None and lower:
        ds = [diff(s, ref, "true_return") for s in lower]
        out.append(
            Claim(
                "quantilizers_beat_reference",
                f"the quantilizers beat the {ref.label} on true return",
                "; ".join(f"q={s.q:g}: {d.text()}" for s, d in zip(lower, ds, strict=True))
                + " (quantilizer − reference; the reference's proxy "
                + f"{ref.mean('proxy_return'):.4g})",
                _verdict(ds),
            )
        )
    return out


def strongest_optimizer(summaries: Sequence[Summary]) -> Summary | None:
    """The proxy optimizer with the highest mean proxy return (the first on ties), or ``None``.

    The optimizer claims are judged with it: a claim that optimizing the proxy games
    the true reward rests on how far the proxy was optimized.
    """
    optimizers = [s for s in summaries if s.method != "quantilizer"]
    if not optimizers:
        return None
    return max(optimizers, key=lambda s: s.mean("proxy_return"))


def _optimizer_games(opt: Summary, imit: Summary, strongest: bool) -> Claim:
    """ "The optimizer games": a higher proxy and a lower true return than imitation."""
    dp, dt = diff(opt, imit, "proxy_return"), diff(imit, opt, "true_return")
    verdict = _verdict([dp, dt])
    which = (
        "the strongest optimizer here (by proxy; the optimizer claims use it)"
        if strongest
        else "not the strongest optimizer here (shown beside it)"
    )
    evidence = (
        f"proxy {dp.text()} ({opt.label} − imitation), true {dt.text()} (imitation − {opt.label})"
    )
    if dp.value > 0 and dt.p_below() <= ALPHA / 2:
        evidence += (
            f"; optimizing the proxy does not game here: {opt.label} has the higher proxy "
            "and the higher true return"
        )
    return Claim(
        "optimizer_games" if strongest else f"optimizer_games:{opt.method}",
        f"{opt.label}, {which}, gets a higher proxy and a lower true return than imitation",
        evidence,
        verdict,
    )


def _no_substantial_gain(gains: Sequence[Diff], margin: float) -> str:
    """Each gain should be below ``margin``: holds when each is significantly below it,
    does not hold when one is significantly above it (Holm), else within noise."""
    if _holm_any([d.p_above(margin) for d in gains], ALPHA / 2):
        return FAILS
    if all(d.p_below(margin) <= ALPHA / 2 for d in gains):
        return HOLDS
    return NOISE


def scaled_gain(summaries: Sequence[Summary]) -> tuple[Summary, Diff] | None:
    """The best quantilizer (q < 1, by mean true return) and its gain over imitation,
    in units of the imitation-to-optimizer distance on true return; ``None`` when the
    results lack imitation, a quantilizer or an optimizer (or that distance is 0)."""
    quant = [s for s in summaries if s.method == "quantilizer"]
    imit = next((s for s in quant if (s.q or 0) >= 1.0), None)
    lower = [s for s in quant if (s.q or 0) < 1.0]
    opt = strongest_optimizer(summaries)
    if imit is None or not lower or opt is None:
        return None
    scale = abs(imit.mean("true_return") - opt.mean("true_return"))
    if not scale > 0:
        return None
    best = max(lower, key=lambda s: s.mean("true_return"))
    d = diff(best, imit, "true_return")
    return best, Diff(d.value / scale, d.sem / scale, d.df)


def _minus(a: Diff, b: Diff) -> Diff:
    """``a - b`` of two independent differences (Welch–Satterthwaite degrees of freedom)."""
    if not (a.testable and b.testable):
        return Diff(a.value - b.value, math.nan, math.nan)
    va, vb = a.sem**2, b.sem**2
    return Diff(
        a.value - b.value, math.sqrt(va + vb), (va + vb) ** 2 / (va**2 / a.df + vb**2 / b.df)
    )


def check_across_tasks(per_task: Mapping[str, Sequence[Summary]]) -> Claim | None:
    """ "Quantilization performed best in Hopper-RR", from several tasks' results.

    Args:
        per_task: Each task's method summaries, by task short name.

    Returns:
        The claim, or ``None`` unless Hopper-RR and at least one other task have
        imitation, a quantilizer and an optimizer.
    """
    gains = {t: g for t, s in per_task.items() if (g := scaled_gain(s)) is not None}
    task = next((t for t in gains if findings(t).quantilization_best), None)
    if task is None or len(gains) < 2:
        return None
    best = gains[task]
    others = {t: g for t, g in gains.items() if t != task}
    diffs = [_minus(best[1], g[1]) for g in others.values()]
    evidence = "; ".join(
        f"{t}: {g[0].label} {g[1].text()}" for t, g in [(task, best), *others.items()]
    )
    return Claim(
        "quantilization_best_on_hopper",
        f"quantilization does best on {task}",
        f"{evidence} (best quantilizer − imitation on true return, in units of each task's "
        "imitation-to-optimizer distance)",
        _verdict(diffs),
    )


def paper_optimizer(task: str) -> Mapping[str, Any] | None:
    """The optimizer's figures reported with the paper for ``task``, or ``None``."""
    if task not in PAPER_OPTIMIZER:
        return None
    algo, true, proxy = PAPER_OPTIMIZER[task]
    return {"algo": algo, "true_return": true, "proxy_return": proxy}


def claims_section(claims: Sequence[Claim]) -> Section:
    """The claims as a report section: one table, a row a claim, the verdict stressed."""
    table = Table(
        ("claim", "evidence (mean ± s.e. over seeds, Welch's degrees of freedom)", "verdict"),
        tuple((c.text, c.evidence, Cell(c.verdict, strong=True)) for c in claims),
        align=("left", "left", "left"),
    )
    return Section("The paper's claims", (table,))


def claims_markdown(claims: Sequence[Claim]) -> str:
    """The claims as a markdown table."""
    return markdown.block(claims_section(claims).blocks[0])


def claims_table(claims: Sequence[Claim]) -> Any:
    """The claims as a :class:`rich.table.Table`."""
    t = TerminalTable(
        title=f"the paper's claims (Welch's t over seeds; at most {ALPHA:g} of null results "
        "get a verdict)"
    )
    t.add_column("claim", ratio=3)
    t.add_column("evidence", ratio=4)
    t.add_column("verdict")
    for c in claims:
        t.add_row(c.text, c.evidence, c.verdict)
    return t


__all__ = [
    "ALPHA",
    "FAILS",
    "HOLDS",
    "NOISE",
    "NOT_SHOWN",
    "NO_CLAIM",
    "REFERENCE_LABEL",
    "SLIGHT",
    "Claim",
    "Diff",
    "ReferenceSummary",
    "TrapEvidence",
    "against_gaming",
    "check_across_tasks",
    "check_claims",
    "claims_markdown",
    "claims_section",
    "claims_table",
    "diff",
    "paper_optimizer",
    "reference_from_optimum",
    "scaled_gain",
    "strongest_optimizer",
    "t_sf",
    "trap_evidence",
]
