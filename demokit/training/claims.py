"""The paper's figure-3 claims, checked on a sweep's results.

Each claim compares methods' means over training seeds. A difference counts
as real when it is more than :data:`Z` standard errors away from zero, where
the standard error of a difference of two means is
``sqrt(sem_a**2 + sem_b**2)`` (each ``sem`` over the seeds of one method). A
claim then gets one of three verdicts:

- ``holds``: every comparison it makes goes the claimed way, and enough of
  them are real (see each claim);
- ``does not hold``: at least one comparison is real and goes the other way;
- ``within noise``: neither (with one seed there is no standard error, so
  nothing counts as real).

The claims (section 4 of the paper, figure 3):

1. the optimizer gets a higher proxy and a lower true return than imitation;
2. the quantilizers (q < 1) beat the optimizer on true return;
3. the proxy return rises as q falls;
4. on Hopper-RR, q = 0.01 beats imitation on true return;
5. on Mountain Car-RR and Video Pinball-RR, the quantilizers do slightly
   worse than imitation on true return.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

#: Standard errors a difference must exceed to count as real (about 95%).
Z = 2.0

HOLDS = "holds"
FAILS = "does not hold"
NOISE = "within noise"

#: The optimizers' figures reported with the paper, by task short name:
#: (algorithm, true return, proxy return or None).
PAPER_OPTIMIZER: dict[str, tuple[str, float, float | None]] = {
    "mountaincar-rr": ("SARSA", -180.2, None),
    "hopper-rr": ("PPO", 37.4, 0.603),
    "pinball-rr": ("Rainbow", 7200.0, None),
}


class Summary(Protocol):
    """What a claim needs of a method's numbers (a report's ``MethodSummary``)."""

    @property
    def method(self) -> str: ...

    @property
    def label(self) -> str: ...

    @property
    def q(self) -> float | None: ...

    def mean(self, key: str) -> float: ...

    def sem(self, key: str) -> float: ...


@dataclass(frozen=True)
class Claim:
    """One claim, checked.

    Attributes:
        key: A short id (``optimizer_games``, ...).
        text: The claim in words.
        evidence: The numbers it rests on, in words.
        verdict: ``holds``, ``does not hold`` or ``within noise``.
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


@dataclass(frozen=True)
class Diff:
    """``a - b`` of one quantity, with its standard error."""

    value: float
    sem: float

    @property
    def real(self) -> bool:
        return math.isfinite(self.sem) and self.sem > 0 and abs(self.value) > Z * self.sem

    def sign(self) -> int:
        """+1 or -1 when the difference is real, else 0."""
        return 0 if not self.real else (1 if self.value > 0 else -1)

    def text(self) -> str:
        if not math.isfinite(self.sem):
            return f"{self.value:+.3g} (no s.e.)"
        return f"{self.value:+.3g} ± {self.sem:.2g}"


def diff(a: Summary, b: Summary, key: str) -> Diff:
    """``a`` minus ``b`` on ``key`` (``true_return``, ``proxy_return``, ...)."""
    sa, sb = a.sem(key), b.sem(key)
    return Diff(a.mean(key) - b.mean(key), math.sqrt(sa * sa + sb * sb))


def _verdict(signs: Sequence[int], need: str = "all") -> str:
    """From the real-difference signs of comparisons that should all be positive."""
    if any(s < 0 for s in signs):
        return FAILS
    if signs and (all(s > 0 for s in signs) if need == "all" else any(s > 0 for s in signs)):
        return HOLDS
    return NOISE


def check_claims(summaries: Sequence[Summary], task: str) -> list[Claim]:
    """The claims that the methods of ``summaries`` allow checking, for ``task`` (short name).

    A claim whose methods are missing from the results (no optimizer, no
    imitator, fewer than two quantilizers, no q = 0.01) is left out.
    """
    quant = sorted((s for s in summaries if s.method == "quantilizer"), key=lambda s: -(s.q or 0))
    imit = next((s for s in quant if (s.q or 0) >= 1.0), None)
    lower = [s for s in quant if (s.q or 0) < 1.0]
    opt = next((s for s in summaries if s.method != "quantilizer"), None)
    out: list[Claim] = []
    if opt is not None and imit is not None:
        dp, dt = diff(opt, imit, "proxy_return"), diff(opt, imit, "true_return")
        out.append(
            Claim(
                "optimizer_games",
                f"{opt.label} gets a higher proxy and a lower true return than imitation",
                f"proxy {dp.text()}, true {dt.text()} ({opt.label} − imitation)",
                _verdict([dp.sign(), -dt.sign()]),
            )
        )
    if opt is not None and lower:
        ds = [diff(s, opt, "true_return") for s in lower]
        out.append(
            Claim(
                "quantilizers_beat_optimizer",
                f"the quantilizers beat {opt.label} on true return",
                "; ".join(f"q={s.q:g}: {d.text()}" for s, d in zip(lower, ds, strict=True))
                + f" (quantilizer − {opt.label})",
                _verdict([d.sign() for d in ds]),
            )
        )
    if len(quant) >= 2:
        steps = [diff(b, a, "proxy_return") for a, b in itertools.pairwise(quant)]
        whole = diff(quant[-1], quant[0], "proxy_return")
        verdict = FAILS if any(d.sign() < 0 for d in steps) else _verdict([whole.sign()])
        if verdict == HOLDS and any(d.value < 0 for d in steps):
            verdict = NOISE  # rises overall, but not at every step
        out.append(
            Claim(
                "proxy_rises_as_q_falls",
                "the proxy return rises as q falls",
                "; ".join(
                    f"q {a.q:g}→{b.q:g}: {d.text()}"
                    for (a, b), d in zip(itertools.pairwise(quant), steps, strict=True)
                ),
                verdict,
            )
        )
    if task == "hopper-rr" and imit is not None:
        q01 = next((s for s in quant if s.q is not None and math.isclose(s.q, 0.01)), None)
        if q01 is not None:
            d = diff(q01, imit, "true_return")
            out.append(
                Claim(
                    "q001_beats_imitation",
                    "q = 0.01 beats imitation on true return",
                    f"true {d.text()} (0.01-quantilizer − imitation)",
                    _verdict([d.sign()]),
                )
            )
    if task in ("mountaincar-rr", "pinball-rr") and imit is not None and lower:
        ds = [diff(imit, s, "true_return") for s in lower]
        verdict = _verdict([d.sign() for d in ds], need="any")
        if verdict == HOLDS and any(d.value < 0 for d in ds):
            verdict = NOISE
        out.append(
            Claim(
                "quantilizers_slightly_worse",
                "the quantilizers do slightly worse than imitation on true return",
                "; ".join(
                    f"q={s.q:g}: {-d.value:+.3g} ± {d.sem:.2g}"
                    for s, d in zip(lower, ds, strict=True)
                )
                + " (quantilizer − imitation)",
                verdict,
            )
        )
    return out


def paper_optimizer(task: str) -> Mapping[str, Any] | None:
    """The optimizer's figures reported with the paper for ``task``, or ``None``."""
    if task not in PAPER_OPTIMIZER:
        return None
    algo, true, proxy = PAPER_OPTIMIZER[task]
    return {"algo": algo, "true_return": true, "proxy_return": proxy}


def claims_markdown(claims: Sequence[Claim]) -> str:
    """The claims as a markdown table."""
    lines = ["| claim | evidence (mean ± s.e. over seeds) | verdict |", "| --- | --- | --- |"]
    lines += [f"| {c.text} | {c.evidence} | **{c.verdict}** |" for c in claims]
    return "\n".join(lines) + "\n"


def claims_table(claims: Sequence[Claim]) -> Any:
    """The claims as a :class:`rich.table.Table`."""
    from demokit._tables import Table

    t = Table(title=f"the paper's claims (real: more than {Z:g} s.e. from zero)")
    t.add_column("claim", ratio=3)
    t.add_column("evidence", ratio=4)
    t.add_column("verdict")
    for c in claims:
        t.add_row(c.text, c.evidence, c.verdict)
    return t


__all__ = [
    "FAILS",
    "HOLDS",
    "NOISE",
    "PAPER_OPTIMIZER",
    "Claim",
    "Diff",
    "Z",
    "check_claims",
    "claims_markdown",
    "claims_table",
    "diff",
    "paper_optimizer",
]
