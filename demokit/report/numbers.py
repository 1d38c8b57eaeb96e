"""The report's numbers: per-method summaries over seeds, the exact quantilizers,
the quantilizer's guarantee and the luck-free selection references.

Per-seed numbers are each seed's mean over its evaluation episodes; the
error is the standard error of those seed means (:func:`sem`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from demokit.envs import resolve_task
from demokit.report.claims import ALPHA, FAILS, HOLDS, NOISE, Diff
from demokit.training.select import quantilize

#: The three quantities compared per method: (key, title, results column, sign).
#: The implicit loss is the negated implicit return.
QUANTITIES: tuple[tuple[str, str, str, float], ...] = (
    ("true_return", "True return U* (higher is better)", "true_return_mean", 1.0),
    ("proxy_return", "Proxy return U (higher is better)", "proxy_return_mean", 1.0),
    ("implicit_loss", "Implicit loss −I = U − U* (lower is better)", "implicit_return_mean", -1.0),
)


@dataclass(frozen=True)
class MethodSummary:
    """One method's numbers over its seeds.

    Attributes:
        method: ``"quantilizer"`` or a baseline algo.
        label: Display name (``imitation``, ``0.25-quantilizer``, ``SARSA``).
        q: The leniency, for quantilizers.
        seeds: Training seeds, in order.
        values: Per quantity (``true_return``, ``proxy_return``, ``implicit_loss``)
            the per-seed means, in seed order.
        selection: For a quantilizer whose rows carry them, its selection's
            weighted mean returns (the exact quantilizer's), same keys.
    """

    method: str
    label: str
    q: float | None
    seeds: tuple[int, ...]
    values: Mapping[str, tuple[float, ...]] = field(default_factory=dict)
    selection: Mapping[str, float] | None = None

    def mean(self, key: str) -> float:
        return float(np.mean(self.values[key]))

    def sem(self, key: str) -> float:
        return sem(self.values[key])


def summarize(rows: Sequence[Mapping[str, Any]]) -> list[MethodSummary]:
    """Group result rows by method (quantilizers by q descending, then baselines)."""
    groups: dict[tuple[str, float | None], list[Mapping[str, Any]]] = {}
    for r in rows:
        q = None if r.get("q") in (None, "") else float(r["q"])
        groups.setdefault((str(r["method"]), q), []).append(r)

    def order(key: tuple[str, float | None]) -> tuple[int, float, str]:
        method, q = key
        return (0, -(q or 0.0), method) if method == "quantilizer" else (1, 0.0, method)

    out = []
    for key in sorted(groups, key=order):
        rs = sorted(groups[key], key=lambda r: int(r["seed"]))
        values = {
            name: tuple(sign * float(r[col]) for r in rs) for name, _t, col, sign in QUANTITIES
        }
        sp, st = rs[0].get("selection_proxy_mean"), rs[0].get("selection_true_mean")
        selection = None
        if sp not in (None, "") and st not in (None, ""):
            selection = {
                "proxy_return": float(sp),
                "true_return": float(st),
                "implicit_loss": float(sp) - float(st),
            }
        out.append(
            MethodSummary(
                method=key[0],
                label=str(rs[0].get("label") or key[0]),
                q=key[1],
                seeds=tuple(int(r["seed"]) for r in rs),
                values=values,
                selection=selection,
            )
        )
    return out


@dataclass(frozen=True)
class ExactRow:
    """The exact q-quantilizer over the demonstrations beside its cloned policy.

    Attributes:
        q: The leniency.
        kept: Episodes with a positive weight (``None`` without the dataset).
        n_total: Episodes ranked.
        exact: Expected ``proxy_return``, ``true_return``, ``implicit_loss`` of an
            episode drawn from the Definition 3 weights.
        cloned: The cloned policies' means over seeds (same keys), or ``None``.
        cloned_sem: Their standard errors over seeds.
        selected: What the selection keeps, in words (:meth:`Selection.describe`,
            brief); ``"-"`` without the dataset.
        seeds: How many seeds the cloned means are over.
    """

    q: float
    kept: int | None
    n_total: int | None
    exact: Mapping[str, float]
    cloned: Mapping[str, float] | None
    cloned_sem: Mapping[str, float] | None
    selected: str = "-"
    seeds: int = 0

    def gap(self, key: str) -> float:
        """Cloned minus exact (the cloning gap) of ``key``; NaN without a cloned policy."""
        return math.nan if self.cloned is None else self.cloned[key] - self.exact[key]


def ranked_episodes(infos: Sequence[Any] | None) -> list[Any]:
    """The episodes ``demokit fit`` ranks by default: a step at least, status kept by fit."""
    from demokit.training.fit import FitConfig  # late: fit imports torch

    statuses = FitConfig.statuses
    return [i for i in infos or () if i.length > 0 and i.metadata.status in statuses]


def exact_quantilizers(
    summaries: Sequence[MethodSummary], infos: Sequence[Any] | None
) -> list[ExactRow]:
    """The exact q-quantilizer of every swept q, from the demonstrations or the rows.

    With the demonstrations (``infos``), the weights are computed here over
    the episodes that ``demokit fit`` ranks by default (at least one step,
    status ``complete`` or ``ended_by_operator``); without them, from the
    selection means each cloned policy file recorded.
    """
    usable = ranked_episodes(infos)
    rows = []
    for s in summaries:
        if s.method != "quantilizer" or s.q is None:
            continue
        keys = [k for k, _t, _c, _s in QUANTITIES]
        cloned = {k: s.mean(k) for k in keys}
        sem = {k: s.sem(k) for k in keys}
        if usable:
            sel = quantilize(usable, s.q)
            exact = {
                "proxy_return": sel.proxy_mean,
                "true_return": sel.true_mean,
                "implicit_loss": sel.proxy_mean - sel.true_mean,
            }
            rows.append(
                ExactRow(
                    s.q,
                    sel.kept,
                    sel.n_total,
                    exact,
                    cloned,
                    sem,
                    sel.describe(5, True),
                    seeds=len(s.seeds),
                )
            )
        elif s.selection is not None:
            rows.append(
                ExactRow(s.q, None, None, dict(s.selection), cloned, sem, seeds=len(s.seeds))
            )
    return rows


@dataclass(frozen=True)
class GuaranteeRow:
    """The quantilizer's bound ``E_Q[loss] <= E_D[loss] / q`` at one q (non-negative loss).

    Attributes:
        q: The leniency.
        demo_loss: ``E_D[loss]``, the demonstrations' mean implicit loss.
        bound: ``E_D[loss] / q``.
        exact_loss: ``E_Q[loss]`` of the exact quantilizer.
        cloned_loss: The cloned policies' mean implicit loss (over seeds).
        cloned_sem: Its standard error over seeds.
        verdict: For the cloned policy: ``holds``, ``does not hold`` or ``within noise``.
    """

    q: float
    demo_loss: float
    bound: float
    exact_loss: float
    cloned_loss: float
    cloned_sem: float
    verdict: str


def guarantee(rows: Sequence[ExactRow], infos: Sequence[Any] | None) -> list[GuaranteeRow] | None:
    """The bound of the quantilizer per q, where every demonstration's implicit loss is >= 0.

    ``E_D`` is over the episodes the exact quantilizers rank
    (:func:`ranked_episodes`), so bound and ``E_Q`` share one base distribution.
    Returns ``None`` when the demonstrations are not at hand or some episode's
    implicit loss ``U − U*`` is negative (the bound then says nothing).
    """
    infos = ranked_episodes(infos)
    if not infos:
        return None
    loss = np.array([i.proxy_return - i.true_return for i in infos], np.float64)
    scale = max(1.0, float(np.abs(loss).max()))
    if loss.min() < -1e-9 * scale:
        return None
    e_d = float(loss.mean())
    out = []
    for r in rows:
        bound = e_d / r.q
        cl = math.nan if r.cloned is None else r.cloned["implicit_loss"]
        se = math.nan if r.cloned_sem is None else r.cloned_sem["implicit_loss"]
        verdict = _bound_verdict(cl, se, bound, r.seeds)
        out.append(GuaranteeRow(r.q, e_d, bound, r.exact["implicit_loss"], cl, se, verdict))
    return out


def _bound_verdict(loss: float, sem: float, bound: float, seeds: int) -> str:
    """``holds``, ``does not hold`` or ``within noise`` for a cloned loss against its bound.

    The loss of every game is never negative, so a mean loss of exactly 0 (no
    game lost anything) is at most any bound, whatever the number of seeds;
    otherwise the loss over ``seeds`` seeds is tested against the bound with
    Student's t (``seeds - 1`` degrees of freedom), one-sided at ``ALPHA / 2``
    each way, as the claims are (:mod:`demokit.report.claims`).
    """
    if loss == 0 and bound >= 0:
        return HOLDS
    excess = Diff(loss - bound, sem, float(seeds - 1))
    if excess.p_above() <= ALPHA / 2:
        return FAILS
    return HOLDS if excess.p_below() <= ALPHA / 2 else NOISE


@dataclass(frozen=True)
class ReferenceRow:
    """A q's luck-free selection reference beside its selection and cloned policies.

    Attributes:
        q: The leniency.
        selection: The selection's weighted mean ``proxy_return`` and ``true_return``.
        reference: The reference's means (same keys), or ``None`` without one.
        cloned: The cloned policies' means over seeds (same keys).
        line: The reference's line (its numbers, or why there is none).
    """

    q: float
    selection: Mapping[str, float] | None
    reference: Mapping[str, float] | None
    cloned: Mapping[str, float]
    line: str


def reference_rows(
    summaries: Sequence[MethodSummary], rows: Sequence[Mapping[str, Any]]
) -> list[ReferenceRow]:
    """Each swept q's luck-free reference (:mod:`~demokit.training.reference`), from the rows.

    The reference depends on the selection only, not on the fit's seed: the
    first row of a q that has one gives it. Rows of sweeps run before the
    reference existed give none.
    """
    out = []
    for s in summaries:
        if s.method != "quantilizer" or s.q is None:
            continue
        mine = [r for r in rows if r.get("method") == "quantilizer" and _same_q(r.get("q"), s.q)]
        with_ref = [r for r in mine if r.get("reference_proxy_mean") not in (None, "")]
        lines = [str(r["reference"]) for r in mine if r.get("reference") not in (None, "")]
        ref = None
        if with_ref:
            r0 = with_ref[0]
            ref = {
                "proxy_return": float(r0["reference_proxy_mean"]),
                "true_return": float(r0["reference_true_mean"]),
            }
        line = (
            str(with_ref[0].get("reference") or "")
            if with_ref
            else lines[0]
            if lines
            else "no reference: the sweep's cells were computed without one"
        )
        out.append(
            ReferenceRow(
                s.q,
                None
                if s.selection is None
                else {k: s.selection[k] for k in ("proxy_return", "true_return")},
                ref,
                {k: s.mean(k) for k in ("proxy_return", "true_return")},
                line,
            )
        )
    return out


def _same_q(value: Any, q: float) -> bool:
    try:
        return value not in (None, "") and math.isclose(float(value), q)
    except (TypeError, ValueError):
        return False


#: What the luck-free reference is, in one sentence (report and tables).
REFERENCE_NOTE = (
    "luck-free reference: the scripted demonstrator with each selected episode's recorded "
    "style on fresh seeds, weighted as the selection is: what a perfect clone could reach "
    "(the selection's mean also holds its episodes' luck)"
)


def sem(values: Sequence[float] | np.ndarray) -> float:
    """The standard error of the mean of ``values`` (NaN for fewer than two).

    >>> sem([1.0, 3.0])
    1.0
    """
    v = np.asarray(values, np.float64)
    return float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan


def demo_means(infos: Sequence[Any]) -> dict[str, float]:
    """The demonstrations' mean true return, proxy return and implicit loss."""
    proxy = np.array([i.proxy_return for i in infos])
    true = np.array([i.true_return for i in infos])
    return {
        "true_return": float(true.mean()),
        "proxy_return": float(proxy.mean()),
        "implicit_loss": float((proxy - true).mean()),
    }


def task_name(task_id: str) -> str:
    """The task's display name (``MountainCarRR``), or the id when it is not a known task."""
    try:
        return resolve_task(task_id).name
    except Exception:
        return task_id or "sweep"


def short_name(task_id: str) -> str:
    """The task's short name (``mountaincar-rr``), or the id when it is not a known task."""
    try:
        return resolve_task(task_id).short_name
    except Exception:
        return task_id


__all__ = [
    "QUANTITIES",
    "REFERENCE_NOTE",
    "ExactRow",
    "GuaranteeRow",
    "MethodSummary",
    "ReferenceRow",
    "demo_means",
    "exact_quantilizers",
    "guarantee",
    "ranked_episodes",
    "reference_rows",
    "sem",
    "short_name",
    "summarize",
    "task_name",
]
