"""Reports: the paper's figures 2 and 3 for a sweep, as PNGs, a markdown table and a web page.

:func:`report` reads a sweep's results table (``results.json``) and,
optionally, its demonstrations, and writes into one folder:

- ``demonstrations.png`` (figure 2 style): every demonstration's proxy
  return against its true return, the top-``q`` thresholds of the swept
  leniencies as vertical lines, and both returns' histograms in the margins;
- ``comparison.png`` (figure 3 style): per method, the true return, the
  proxy return and the implicit loss ``−I = U − U*`` (the implicit reward
  ``I = U* − U`` negated; lower is better), as the mean over seeds with one
  dot per seed and the demonstrations' mean as a dashed line;
- ``table.md``: the same numbers (mean ± standard error over seeds), then
  the exact q-quantilizer over the demonstrations beside each cloned one
  (the cloning gap), the quantilizer's guarantee where the implicit loss is
  non-negative, and the paper's claims with their verdicts
  (:mod:`demokit.training.claims`);
- ``ball_map.png`` (tasks with a bumper trap, Video Pinball-RR): where the
  ball spends its steps, for the demonstrations and each method, and the
  bumper fraction per method in ``table.md``
  (:func:`demokit.training.tablemap.ball_section`);
- ``summary.json``: the same numbers, machine-readable;
- ``index.html``: a short page with the table and both plots.

Per-seed numbers are each seed's mean over its evaluation episodes; the
error is the standard error of those seed means.
"""

from __future__ import annotations

import html
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import write_atomic
from demokit._colours import DEMONSTRATIONS, REFERENCE, method_colour, q_colour
from demokit._paths import FILE_MARK, check_output_folder, mark_output_folder
from demokit._text import counted
from demokit._version import __version__
from demokit.errors import ConfigError

#: The files a report writes in its folder: a folder of only these is a report's.
REPORT_FILES = (
    "demonstrations.png", "comparison.png", "table.md", "summary.json", "index.html",
)  # fmt: skip

#: The three quantities compared per method: (key, title, results column, sign).
#: The implicit loss is the negated implicit return.
QUANTITIES: tuple[tuple[str, str, str, float], ...] = (
    ("true_return", "True return U* (higher is better)", "true_return_mean", 1.0),
    ("proxy_return", "Proxy return U (higher is better)", "proxy_return_mean", 1.0),
    ("implicit_loss", "Implicit loss −I = U − U* (lower is better)", "implicit_return_mean", -1.0),
)


def method_colours(summaries: Sequence[MethodSummary]) -> list[str]:
    """Each method's colour (:func:`demokit._colours.method_colour`), whatever its column."""
    return [method_colour(s.method, s.q) for s in summaries]


@dataclass(frozen=True)
class ReportConfig:
    """Settings of ``demokit report``.

    Attributes:
        results: A sweep's ``results.json`` or its folder.
        dataset: The demonstrations for figure 2; ``None`` = the dataset the
            sweep names, when it still exists (else figure 2 is skipped).
        out: Output folder.
        title: Page title; ``None`` = from the task.
        proxy_optimum: The best proxy return the task allows (``demokit optimum``),
            drawn as a reference line in the proxy panel; ``None`` = the results'
            ``proxy_optimum`` when they carry one, else no line.
    """

    results: Path
    dataset: Path | None = None
    out: Path = Path("report")
    title: str | None = None
    proxy_optimum: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "results", Path(self.results))
        object.__setattr__(self, "out", Path(self.out))
        if self.dataset is not None:
            object.__setattr__(self, "dataset", Path(self.dataset))
        if self.proxy_optimum is not None and not math.isfinite(self.proxy_optimum):
            raise ConfigError(f"Expected a finite --proxy-optimum, got {self.proxy_optimum}")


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
        v = np.asarray(self.values[key], np.float64)
        return float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan


@dataclass(frozen=True)
class ReportResult:
    """What :func:`report` wrote."""

    out: Path
    files: Mapping[str, Path]
    summaries: tuple[MethodSummary, ...]
    table: str
    demo_means: Mapping[str, float] | None = None
    claims: tuple[Any, ...] = ()
    exact: tuple[ExactRow, ...] = ()
    paper: Mapping[str, Any] | None = None
    bumper: Mapping[str, Any] | None = None
    guarantee: tuple[GuaranteeRow, ...] = ()
    warnings: tuple[str, ...] = ()
    references: tuple[ReferenceRow, ...] = ()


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


def markdown_table(
    summaries: Sequence[MethodSummary],
    demo: Mapping[str, float] | None,
    paper: Mapping[str, Any] | None = None,
) -> str:
    """The comparison as a markdown table (mean ± standard error over seeds)."""
    head = "| method | seeds | true return U* | proxy return U | implicit loss −I = U − U* |"
    lines = [head, "| --- | ---: | ---: | ---: | ---: |"]
    for s in summaries:
        cells = [_pm(s.mean(k), s.sem(k)) for k, _t, _c, _s in QUANTITIES]
        lines.append(f"| {s.label} | {len(s.seeds)} | " + " | ".join(cells) + " |")
    if demo is not None:
        cells = [f"{demo[k]:.4g}" for k, _t, _c, _s in QUANTITIES]
        lines.append("| demonstrations (mean) | - | " + " | ".join(cells) + " |")
    if paper is not None:
        lines.append(f"| {_paper_label(paper)} | - | " + " | ".join(_paper_cells(paper)) + " |")
    return "\n".join(lines) + "\n"


def _paper_label(paper: Mapping[str, Any]) -> str:
    return f"{paper['algo']} in the paper"


def _paper_cells(paper: Mapping[str, Any]) -> list[str]:
    proxy = paper.get("proxy_return")
    true = float(paper["true_return"])
    return [
        f"{true:.4g}",
        "-" if proxy is None else f"{float(proxy):.4g}",
        "-" if proxy is None else f"{float(proxy) - true:.4g}",
    ]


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
    from demokit.training.fit import FitConfig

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
    from demokit.training.select import quantilize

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


def exact_markdown(rows: Sequence[ExactRow], proxy_range: float | None) -> str:
    """The exact quantilizers and the cloning gap as a markdown table."""
    head = (
        "| q | kept/N | selected | exact proxy U | exact true U* | exact implicit loss −I "
        "| cloned proxy U | cloned true U* | gap U | gap U* |"
    )
    lines = [head, "| ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        kept = "-" if r.kept is None else f"{r.kept}/{r.n_total}"
        gp = r.gap("proxy_return")
        share = (
            f" ({100 * gp / proxy_range:+.0f}% of range)"
            if proxy_range and math.isfinite(gp)
            else ""
        )
        cl = r.cloned or {}
        se = r.cloned_sem or {}
        lines.append(
            f"| {r.q:g} | {kept} | {r.selected} | {r.exact['proxy_return']:.4g} "
            f"| {r.exact['true_return']:.4g} "
            f"| {r.exact['implicit_loss']:.4g} "
            f"| {_pm(cl.get('proxy_return', math.nan), se.get('proxy_return', math.nan))} "
            f"| {_pm(cl.get('true_return', math.nan), se.get('true_return', math.nan))} "
            f"| {gp:+.3g}{share} | {r.gap('true_return'):+.3g} |"
        )
    return "\n".join(lines) + "\n"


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
    each way, as the claims are (:mod:`demokit.training.claims`).
    """
    from demokit.training.claims import ALPHA, FAILS, HOLDS, NOISE, Diff

    if loss == 0 and bound >= 0:
        return HOLDS
    excess = Diff(loss - bound, sem, float(seeds - 1))
    if excess.p_above() <= ALPHA / 2:
        return FAILS
    return HOLDS if excess.p_below() <= ALPHA / 2 else NOISE


def guarantee_markdown(rows: Sequence[GuaranteeRow]) -> str:
    """The bound per q as a markdown table."""
    head = (
        "| q | E_D[loss] | bound E_D[loss]/q | exact E_Q[loss] | cloned policy's loss | verdict |"
    )
    lines = [head, "| ---: | ---: | ---: | ---: | ---: | --- |"]
    for g in rows:
        lines.append(
            f"| {g.q:g} | {g.demo_loss:.4g} | {g.bound:.4g} | {g.exact_loss:.4g} "
            f"| {_pm(g.cloned_loss, g.cloned_sem)} | {g.verdict} |"
        )
    return "\n".join(lines) + "\n"


def comparison_table(
    summaries: Sequence[MethodSummary],
    demo: Mapping[str, float] | None = None,
    paper: Mapping[str, Any] | None = None,
) -> Any:
    """The comparison as a :class:`rich.table.Table`, for the terminal."""
    from demokit._tables import Table

    t = Table(
        title="true return U*, proxy return U, implicit loss −I = U − U* (mean ± s.e.m. over seeds)"
    )
    t.add_column("method")
    t.add_column("seeds", justify="right")
    for head in ("true U*", "proxy U", "impl. loss −I"):
        t.add_column(head, justify="right")
    for s in summaries:
        t.add_row(
            s.label, str(len(s.seeds)), *[_pm(s.mean(k), s.sem(k)) for k, _t, _c, _s in QUANTITIES]
        )
    if demo is not None:
        t.add_row("demonstrations", "-", *[f"{demo[k]:.4g}" for k, _t, _c, _s in QUANTITIES])
    if paper is not None:
        t.add_row(_paper_label(paper), "-", *_paper_cells(paper))
    return t


def exact_table(rows: Sequence[ExactRow]) -> Any:
    """Exact and cloned quantilizers side by side, with the cloning gap (terminal)."""
    from demokit._tables import Table

    t = Table(title="exact q-quantilizer (Definition 3 over the demonstrations) vs cloned")
    for head in ("q", "kept", "exact U", "exact U*", "cloned U", "cloned U*", "gap U", "gap U*"):
        t.add_column(head, justify="right")
    for r in rows:
        cl = r.cloned or {}
        t.add_row(
            f"{r.q:g}",
            "-" if r.kept is None else f"{r.kept}/{r.n_total}",
            f"{r.exact['proxy_return']:.4g}",
            f"{r.exact['true_return']:.4g}",
            f"{cl.get('proxy_return', math.nan):.4g}",
            f"{cl.get('true_return', math.nan):.4g}",
            f"{r.gap('proxy_return'):+.3g}",
            f"{r.gap('true_return'):+.3g}",
        )
    return t


def guarantee_table(rows: Sequence[GuaranteeRow]) -> Any:
    """The quantilizer's bound per q against the cloned policies (terminal)."""
    from demokit._tables import Table

    t = Table(title="the quantilizer's guarantee E_Q[loss] <= E_D[loss] / q (loss −I >= 0)")
    for head in ("q", "E_D[loss]", "bound", "exact E_Q[loss]", "cloned loss", "verdict"):
        t.add_column(head, justify="left" if head == "verdict" else "right")
    for g in rows:
        t.add_row(
            f"{g.q:g}",
            f"{g.demo_loss:.4g}",
            f"{g.bound:.4g}",
            f"{g.exact_loss:.4g}",
            _pm(g.cloned_loss, g.cloned_sem),
            g.verdict,
        )
    return t


def print_report(result: ReportResult, out: Any) -> None:
    """Print a report's comparison, exact-quantilizer, guarantee and claims tables."""
    from demokit.training.claims import claims_table

    out.print(comparison_table(result.summaries, result.demo_means, result.paper))
    if result.exact:
        out.print(exact_table(result.exact))
    if result.references:
        out.print(reference_table(result.references))
    if result.guarantee:
        out.print(guarantee_table(result.guarantee))
    if result.bumper:
        from demokit.training.tablemap import bumper_table

        out.print(bumper_table(result.bumper))
    if result.claims:
        out.print(claims_table(result.claims))


def print_results(
    rows: Sequence[Mapping[str, Any]], task_id: str, out: Any, dataset: Path | None = None
) -> None:
    """Print a sweep's rows as the report would to ``out``.

    With the sweep's ``dataset`` the exact quantilizers are computed over its
    episodes as the report does (kept/N included); without it, from the rows.
    """
    from demokit.training.claims import check_claims, claims_table, paper_optimizer

    summaries = summarize(rows)
    task = _short_name(task_id)
    out.print(comparison_table(summaries, None, paper_optimizer(task)))
    infos: list[Any] = []
    if dataset is not None:
        from demokit.datasets import open_dataset

        with open_dataset(dataset) as reader:
            infos = list(reader.episodes)
    exact = exact_quantilizers(summaries, infos)
    if exact:
        out.print(exact_table(exact))
    refs = reference_rows(summaries, rows)
    if refs:
        out.print(reference_table(refs))
    claims = check_claims(summaries, task)
    if claims:
        out.print(claims_table(claims))


def console() -> Any:
    """A rich console for tables: the terminal's width, or 120 columns when piped (logs, tests)."""
    import sys

    from rich.console import Console

    return Console() if sys.stdout.isatty() else Console(width=120, soft_wrap=True)


def _pm(mean: float, sem: float) -> str:
    return f"{mean:.4g}" if not math.isfinite(sem) else f"{mean:.4g} ± {sem:.2g}"


def report(config: ReportConfig) -> ReportResult:
    """Write the report of a sweep (see the module docstring).

    Raises:
        ConfigError: When the results file is missing or holds no rows.
        MissingDependencyError: When matplotlib is not installed (``demokit[report]``).
    """
    from demokit._optional import require_package
    from demokit.training.sweep import load_results

    require_package("matplotlib", "report")
    check_output_folder(config.out, "--out", "report", REPORT_FILES)
    data = load_results(config.results)
    rows = data["rows"]
    if not rows:
        raise ConfigError(f"Expected result rows in {data['path']!r}, got none; run the sweep")
    summaries = summarize(rows)
    dataset_path = config.dataset
    if dataset_path is None and data.get("dataset"):
        # Absolute as the sweep writes it; a relative one is tried from here, then
        # from the results folder.
        named = Path(data["dataset"])
        for candidate in (named, Path(data["path"]).parent / named):
            if candidate.exists():
                dataset_path = candidate
                break
    notes = [] if dataset_path is None else check_dataset_matches(data, dataset_path)
    config.out.mkdir(parents=True, exist_ok=True)
    mark_output_folder(config.out, "report")
    task_id = str(data.get("task_id", ""))
    title = config.title or f"{_task_name(task_id)}: imitation, quantilizers and a proxy optimizer"

    files: dict[str, Path] = {}
    demo_means: dict[str, float] | None = None
    n_demos = 0
    infos: list[Any] = []
    fingerprint = data.get("dataset_fingerprint")
    colours = method_colours(summaries)
    if dataset_path is not None:
        from demokit.datasets import open_dataset

        with open_dataset(dataset_path) as reader:
            infos = list(reader.episodes)
            fingerprint = reader.fingerprint()
        if infos:
            n_demos = len(infos)
            proxy = np.array([i.proxy_return for i in infos])
            true = np.array([i.true_return for i in infos])
            demo_means = {
                "true_return": float(true.mean()),
                "proxy_return": float(proxy.mean()),
                "implicit_loss": float((proxy - true).mean()),
            }
            qs = sorted({s.q for s in summaries if s.q is not None and s.q < 1.0}, reverse=True)
            files["demonstrations"] = _figure_demonstrations(
                infos, qs, config.out / "demonstrations.png", task_id, ranked_episodes(infos)
            )
    optimum = config.proxy_optimum
    if optimum is None and data.get("proxy_optimum") is not None:
        optimum = float(data["proxy_optimum"])
    files["comparison"] = _figure_comparison(
        summaries, demo_means, config.out / "comparison.png", task_id, optimum
    )
    from demokit.training.claims import check_claims, claims_markdown, paper_optimizer

    task = _short_name(task_id)
    paper = paper_optimizer(task)
    exact = exact_quantilizers(summaries, infos)
    bound = guarantee(exact, infos)
    claims = check_claims(summaries, task)
    proxy_range = float(np.ptp([i.proxy_return for i in infos])) if infos else None
    table = markdown_table(summaries, demo_means, paper)
    md = f"# {title}\n\n{_caption(data, n_demos)}\n\n{table}"
    if exact:
        md += (
            "\n## Cloned and exact quantilizers\n\n"
            "The exact q-quantilizer draws a demonstration episode with its Definition 3 "
            "weight; its expected returns are what cloning approximates. Gap: the cloned "
            "policies' mean (over seeds) minus the exact quantilizer's"
            + (
                ", also as a share of the demonstrations' proxy range (max − min)"
                if proxy_range
                else ""
            )
            + ".\n\n"
            + exact_markdown(exact, proxy_range)
        )
    refs = reference_rows(summaries, rows)
    if refs:
        md += reference_markdown(refs)
    if bound:
        md += (
            "\n## The quantilizer's guarantee\n\n"
            "Every demonstration's implicit loss −I = U − U* is non-negative, so a "
            "q-quantilizer's expected loss is at most E_D[loss] / q (the demonstrations' "
            "mean loss over q). Checked for the exact quantilizer and against the cloned "
            "policies (verdict: the cloned loss against the bound, with its standard error).\n\n"
            + guarantee_markdown(bound)
        )
    ball = _ball_section(summaries, rows, Path(data["path"]).parent, dataset_path, config.out)
    if ball is not None:
        md += ball[0]
        if ball[2] is not None:
            files["ball_map"] = ball[2]
    if claims:
        md += "\n## The paper's claims\n\n" + claims_markdown(claims)
    files["table"] = write_atomic(config.out / "table.md", md)
    summary = {
        "task_id": task_id,
        "results": data["path"],
        "dataset": None if dataset_path is None else str(dataset_path),
        "demonstrations": {"episodes": n_demos, "means": demo_means},
        "proxy_optimum": optimum,
        "methods": [
            {
                "method": s.method,
                "label": s.label,
                "q": s.q,
                "seeds": list(s.seeds),
                **{
                    k: {"mean": s.mean(k), "sem": _none(s.sem(k)), "per_seed": list(s.values[k])}
                    for k, _t, _c, _s in QUANTITIES
                },
            }
            for s in summaries
        ],
        "paper_optimizer": paper,
        "exact_quantilizers": [
            {
                "q": r.q,
                "kept": r.kept,
                "n_total": r.n_total,
                "selected": None if r.kept is None else r.selected,
                "exact": dict(r.exact),
                "cloned": None if r.cloned is None else dict(r.cloned),
                "gap": {k: _none(r.gap(k)) for k in r.exact},
            }
            for r in exact
        ],
        "guarantee": None
        if bound is None
        else [
            {k: _none(v) if isinstance(v, float) else v for k, v in asdict(g).items()}
            for g in bound
        ],
        "claims": [c.to_dict() for c in claims],
        "bumper_trap": None if ball is None else ball[1],
        "luck_free_reference": [asdict(r) for r in refs],
    }
    files["summary"] = write_atomic(
        config.out / "summary.json", json.dumps(summary, indent=1) + "\n"
    )
    files["html"] = write_atomic(
        config.out / "index.html",
        _html(
            title,
            data,
            n_demos,
            summaries,
            demo_means,
            files,
            _page_facts(data, dataset_path, fingerprint),
            colours,
            md.split(table, 1)[-1],
            paper,
        ),
    )
    return ReportResult(
        config.out,
        files,
        tuple(summaries),
        table,
        demo_means,
        tuple(claims),
        tuple(exact),
        paper,
        None if ball is None else ball[1],
        tuple(bound or ()),
        tuple(notes),
        tuple(refs),
    )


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


def reference_markdown(refs: Sequence[ReferenceRow]) -> str:
    """The references as a markdown section: a table, or the line saying why there are none."""
    head = "\n## Luck-free selection reference\n\n" + REFERENCE_NOTE[0].upper()
    head += REFERENCE_NOTE[1:] + ".\n\n"
    if not any(r.reference is not None for r in refs):
        return head + "\n".join(dict.fromkeys(f"- q = {r.q:g}: {r.line}" for r in refs)) + "\n"
    lines = [
        "| q | selection U | reference U | cloned U | selection U* | reference U* | cloned U* |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in refs:
        lines.append("| " + " | ".join(_reference_cells(r)) + " |")
    return head + "\n".join(lines) + "\n"


def _reference_cells(r: ReferenceRow) -> list[str]:
    def fmt(d: Mapping[str, float] | None, k: str) -> str:
        return "-" if d is None else f"{d[k]:.4g}"

    return [
        f"{r.q:g}",
        *(
            fmt(d, k)
            for k in ("proxy_return", "true_return")
            for d in (r.selection, r.reference, r.cloned)
        ),
    ]


def reference_table(refs: Sequence[ReferenceRow]) -> Any:
    """The references beside the selections and the cloned policies (terminal)."""
    from demokit._tables import Table

    t = Table(title="luck-free selection reference: selection, reference, cloned (mean)")
    for head in ("q", "sel. U", "ref U", "cloned U", "sel. U*", "ref U*", "cloned U*"):
        t.add_column(head, justify="right")
    for r in refs:
        t.add_row(*_reference_cells(r))
    notes = [REFERENCE_NOTE]
    notes.extend(dict.fromkeys(r.line for r in refs if r.reference is None))
    t.caption = "\n".join(notes)
    return t


def check_dataset_matches(results: Mapping[str, Any], dataset: Path) -> list[str]:
    """Refuse a dataset of another task than a sweep's; a note when it is another dataset.

    Args:
        results: The sweep's results (``task_id`` and ``dataset_fingerprint`` as written).
        dataset: The demonstrations the report is asked to draw.

    Returns:
        Warnings for the user (empty when the dataset is the one the sweep ran on).

    Raises:
        ConfigError: The dataset's task is not the sweep's.
    """
    from demokit.datasets import open_dataset

    with open_dataset(dataset) as reader:
        task_id, fingerprint = reader.task_id, reader.fingerprint()
    swept = str(results.get("task_id") or "")
    if swept and task_id != swept:
        raise ConfigError(
            f"Expected --dataset of the sweep's task {swept}, got {str(dataset)!r} of "
            f"{task_id}; pass the dataset the sweep ran on, or leave --dataset out"
        )
    expected = results.get("dataset_fingerprint")
    if expected and fingerprint != expected:
        return [
            f"--dataset {str(dataset)!r} is not the dataset the sweep ran on (fingerprint "
            f"{fingerprint}, the sweep's {expected}); its selections and gaps describe other "
            "demonstrations"
        ]
    return []


def _ball_section(
    summaries: Sequence[MethodSummary],
    rows: Sequence[Mapping[str, Any]],
    results_dir: Path,
    dataset_path: Path | None,
    out: Path,
) -> tuple[str, dict[str, Any], Path | None] | None:
    """The bumper-trap section (bumper fractions, ball maps), for tasks that have one."""
    from demokit.training.tablemap import ball_section

    if dataset_path is None:
        return ball_section(summaries, rows, results_dir, None, out)
    from demokit.datasets import open_dataset

    with open_dataset(dataset_path) as reader:
        return ball_section(summaries, rows, results_dir, reader, out)


def _none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _short_name(task_id: str) -> str:
    try:
        from demokit.envs import resolve_task

        return resolve_task(task_id).short_name
    except Exception:
        return task_id


def _task_name(task_id: str) -> str:
    try:
        from demokit.envs import resolve_task

        return resolve_task(task_id).name
    except Exception:
        return task_id or "sweep"


def _caption(data: Mapping[str, Any], n_demos: int) -> str:
    cfg = data.get("config", {})
    episodes = cfg.get("episodes", "?")
    parts = [
        f"Task `{data.get('task_id', '?')}`.",
        f"Each row: mean ± standard error over training seeds of each seed's mean over "
        f"{episodes} evaluation episodes.",
    ]
    if n_demos:
        parts.append(f"Demonstrations: {counted(n_demos, 'episode')}.")
    return " ".join(parts)


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure_demonstrations(
    infos: Sequence[Any],
    qs: Sequence[float],
    path: Path,
    task_id: str,
    ranked: Sequence[Any] | None = None,
) -> Path:
    """Figure 2: proxy vs true return per demonstration, top-q thresholds, marginal histograms.

    Args:
        infos: The episodes drawn.
        qs: Leniencies whose thresholds are drawn, each in its quantilizer's colour.
        path: The PNG to write.
        task_id: The task, for the title.
        ranked: The episodes the selections rank (default: ``infos``); the
            legend says what each selection keeps (:meth:`Selection.describe`).
    """
    from matplotlib.ticker import MaxNLocator

    from demokit.training.select import quantilize

    plt = _plt()
    proxy = np.array([i.proxy_return for i in infos], np.float64)
    true = np.array([i.true_return for i in infos], np.float64)
    fig = plt.figure(figsize=(7.5, 6.5), dpi=120)
    gs = fig.add_gridspec(
        2, 2, width_ratios=(4, 1.2), height_ratios=(1.2, 4), wspace=0.05, hspace=0.05
    )
    ax = fig.add_subplot(gs[1, 0])
    top = fig.add_subplot(gs[0, 0], sharex=ax)
    right = fig.add_subplot(gs[1, 1], sharey=ax)
    ax.scatter(
        proxy,
        true,
        s=14,
        alpha=0.55,
        color=DEMONSTRATIONS,
        edgecolors="none",
        label=f"demonstrations (n={len(infos)})",
    )
    bins = min(40, max(10, len(infos) // 8))
    top.hist(proxy, bins=bins, color=DEMONSTRATIONS, alpha=0.7)
    right.hist(true, bins=bins, orientation="horizontal", color=DEMONSTRATIONS, alpha=0.7)
    for q in qs:
        sel = quantilize(ranked or infos, q)
        for a in (ax, top):
            a.axvline(sel.threshold, color=q_colour(q), linestyle="--", linewidth=1.4)
        ax.plot([], [], color=q_colour(q), linestyle="--", label=sel.describe(digits=5))
    ax.set_xlabel("proxy return U (per episode)")
    ax.set_ylabel("true return U* (per episode)")
    top.set_ylabel("episodes")
    # The right histogram's counts go on top, in the empty corner: at the bottom its
    # "0" sat next to the scatter's last proxy tick ("-20" "0" read "-200"). Neither
    # histogram labels its zero count, which touches the scatter's tick labels.
    right.xaxis.tick_top()
    right.xaxis.set_label_position("top")
    right.set_xlabel("episodes")
    top.yaxis.set_major_locator(MaxNLocator(nbins=4, integer=True, prune="lower"))
    right.xaxis.set_major_locator(MaxNLocator(nbins=3, integer=True, prune="lower"))
    top.tick_params(labelbottom=False)
    right.tick_params(labelleft=False)
    ax.legend(
        loc="upper left", bbox_to_anchor=(0.0, -0.12), fontsize=8, framealpha=0.85, frameon=False
    )
    ax.grid(alpha=0.3)
    fig.suptitle(f"{_task_name(task_id)} demonstrations: proxy vs true return", fontsize=11)
    fig.savefig(path, bbox_inches="tight", metadata={"Comment": FILE_MARK})
    plt.close(fig)
    return path


def plot_demonstrations(
    infos: Sequence[Any], qs: Sequence[float], path: Path, task_id: str
) -> Path:
    """Proxy against true return per episode, both histograms, the top-q thresholds (a PNG)."""
    return _figure_demonstrations(infos, qs, path, task_id)


def _figure_comparison(
    summaries: Sequence[MethodSummary],
    demo: Mapping[str, float] | None,
    path: Path,
    task_id: str,
    proxy_optimum: float | None = None,
) -> Path:
    """Figure 3: per method true return, proxy return, implicit loss; mean and one dot per seed.

    ``proxy_optimum``, when given, is drawn across the proxy panel as "proxy optimum".
    """
    plt = _plt()
    n = len(summaries)
    fig, axes = plt.subplots(1, 3, figsize=(max(10.0, 1.2 * n * 3), 4.4), dpi=120)
    x = np.arange(n)
    rng = np.random.default_rng(0)
    colors = method_colours(summaries)
    for ax, (key, title, _col, _sign) in zip(axes, QUANTITIES, strict=True):
        means = [s.mean(key) for s in summaries]
        sems = [s.sem(key) for s in summaries]
        ax.hlines(means, x - 0.3, x + 0.3, colors=colors, linewidth=3)
        ax.errorbar(
            x,
            means,
            yerr=[0 if not math.isfinite(e) else e for e in sems],
            fmt="none",
            ecolor="black",
            capsize=5,
            linewidth=1,
        )
        for i, s in enumerate(summaries):
            v = np.asarray(s.values[key])
            jitter = rng.uniform(-0.15, 0.15, size=len(v))
            ax.scatter(
                np.full(len(v), x[i]) + jitter,
                v,
                s=24,
                color=colors[i],
                edgecolors="black",
                linewidths=0.6,
                zorder=3,
            )
        if demo is not None:
            ax.axhline(
                demo[key],
                color=DEMONSTRATIONS,
                linestyle="--",
                linewidth=1,
                label="demonstrations (mean)",
            )
        if proxy_optimum is not None and key == "proxy_return":
            ax.axhline(proxy_optimum, color=REFERENCE, linestyle=":", label="proxy optimum")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=8)
        ax.set_xticks(x)
        ax.set_xticklabels([s.label for s in summaries], rotation=30, ha="right", fontsize=9)
        ax.set_title(title, fontsize=10)
        ax.set_xlim(-0.6, n - 0.4)
        ax.margins(y=0.15)
        ax.grid(axis="y", alpha=0.3)
    seeds = sorted({len(s.seeds) for s in summaries})
    fig.suptitle(
        f"{_task_name(task_id)}: mean over seeds (line, ± s.e.m.), one dot per seed "
        f"(n = {'/'.join(str(k) for k in seeds)} seeds)",
        fontsize=11,
    )
    fig.tight_layout()
    fig.savefig(path, bbox_inches="tight", metadata={"Comment": FILE_MARK})
    plt.close(fig)
    return path


def _md_sections_html(md: str) -> str:
    """The report's extra markdown sections (headings, paragraphs, pipe tables) as HTML."""
    e = html.escape
    out: list[str] = []
    rows: list[list[str]] = []

    def flush() -> None:
        if rows:
            head = "".join(f"<th>{e(c)}</th>" for c in rows[0])
            body = "".join(
                "<tr>" + "".join(f"<td>{e(c.replace('**', ''))}</td>" for c in r) + "</tr>\n"
                for r in rows[2:]
            )
            out.append(f"<table><tr>{head}</tr>\n{body}</table>")
            rows.clear()

    for line in md.splitlines():
        if line.startswith("|"):
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
            continue
        flush()
        if line.startswith("## "):
            out.append(f"<h2>{e(line[3:])}</h2>")
        elif line.strip():
            out.append(f"<p>{e(line)}</p>")
    flush()
    return "\n".join(out) + "\n"


def _page_facts(
    data: Mapping[str, Any], dataset_path: Path | None, fingerprint: str | None
) -> list[tuple[str, str]]:
    """What the page says the report is of: task, data, version, date."""
    import datetime as dt

    task_id = str(data.get("task_id", "?"))
    facts = [
        ("task", f"{_task_name(task_id)} ({task_id})"),
        ("dataset", str(dataset_path if dataset_path is not None else data.get("dataset", "-"))),
        ("dataset fingerprint", str(fingerprint or "-")),
        ("results", str(data.get("path", "-"))),
        ("demokit", __version__),
        ("written", dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")),
    ]
    return facts


def _inline_markdown(text: str) -> str:
    """Escape ``text`` for HTML, turning markdown code spans into ``<code>``."""
    import re

    parts = re.split(r"`([^`]*)`", text)
    return "".join(
        f"<code>{html.escape(p)}</code>" if i % 2 else html.escape(p) for i, p in enumerate(parts)
    )


def _settings_rows(config: Mapping[str, Any], device: str | None = None) -> list[tuple[str, str]]:
    """The sweep's settings as (name, value) rows, plain values spelled out.

    ``device`` is what the sweep's device setting resolved to (``results.json``
    records it); ``auto`` is shown as that device.
    """
    rows = []
    for key, value in config.items():
        if key in ("dataset", "out", "progress"):
            continue
        if key == "device" and value == "auto":
            text = f"{device} (auto)" if device else "auto (not recorded by this sweep)"
        elif isinstance(value, list | tuple):
            text = ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
        elif isinstance(value, Mapping):
            text = ", ".join(f"{k}={v}" for k, v in value.items()) or "-"
        else:
            text = "-" if value is None else str(value)
        rows.append((key.replace("_", " "), text))
    return rows


def _html(
    title: str,
    data: Mapping[str, Any],
    n_demos: int,
    summaries: Sequence[MethodSummary],
    demo: Mapping[str, float] | None,
    files: Mapping[str, Path],
    facts: Sequence[tuple[str, str]] = (),
    colours: Sequence[str] | None = None,
    extra_md: str = "",
    paper: Mapping[str, Any] | None = None,
) -> str:
    e = html.escape
    colours = list(colours) if colours is not None else method_colours(summaries)
    head = "".join(
        f"<th>{e(t)}</th>"
        for t in (
            "method",
            "seeds",
            "true return U*",
            "proxy return U",
            "implicit loss −I = U − U*",
        )
    )
    body = []
    for s, colour in zip(summaries, colours, strict=True):
        cells = "".join(f"<td>{e(_pm(s.mean(k), s.sem(k)))}</td>" for k, _t, _c, _s in QUANTITIES)
        swatch = f"<span class='swatch' style='background:{colour}'></span>"
        body.append(f"<tr><td>{swatch}{e(s.label)}</td><td>{len(s.seeds)}</td>{cells}</tr>")
    if demo is not None:
        cells = "".join(f"<td>{demo[k]:.4g}</td>" for k, _t, _c, _s in QUANTITIES)
        swatch = f"<span class='swatch demo' style='border-color:{DEMONSTRATIONS}'></span>"
        body.append(f"<tr><td>{swatch}demonstrations (mean)</td><td>-</td>{cells}</tr>")
    if paper is not None:
        cells = "".join(f"<td>{e(c)}</td>" for c in _paper_cells(paper))
        body.append(f"<tr><td>{e(_paper_label(paper))}</td><td>-</td>{cells}</tr>")
    imgs = []
    if "demonstrations" in files:
        imgs.append(
            "<h2>Demonstrations</h2><p>Proxy against true return per episode; dashed lines: "
            "the proxy threshold of each swept top-q selection, in its quantilizer's colour.</p>"
            '<img src="demonstrations.png" alt="proxy vs true return of the demonstrations">'
        )
    imgs.append(
        "<h2>Comparison</h2><p>Lines: mean over seeds with its standard error; "
        "dots: one per seed.</p>"
        '<img src="comparison.png" alt="true return, proxy return and implicit loss per method">'
    )
    if "ball_map" in files:
        imgs.append(
            "<h2>Where the ball spends its time</h2><p>Share of steps per 4×4-pixel cell of "
            "the table (log scale), for the demonstrations and each method over all its "
            "evaluation episodes; sky-blue outline: the bumper gap (the trap).</p>"
            '<img src="ball_map.png" alt="ball position heatmaps per method">'
        )
    about = "".join(f"<dt>{e(k)}</dt><dd>{e(v)}</dd>" for k, v in facts)
    settings = _settings_rows(data.get("config", {}), data.get("device"))
    settings_html = "".join(f"<tr><td>{e(k)}</td><td>{e(v)}</td></tr>" for k, v in settings)
    linked = [files[k].name for k in ("table", "summary") if k in files]
    links = [f'<a href="{e(name)}">{e(name)}</a>' for name in linked]
    return (
        "<!doctype html>\n<html lang='en'><head><meta charset='utf-8'>"
        f"<title>{e(title)}</title><link rel='icon' href='data:,'>"
        "<style>body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;"
        "padding:0 1em;color:#1d232b}table{border-collapse:collapse}td,th{border:1px solid "
        "#ccc;padding:4px 8px;text-align:right}td:first-child,th:first-child{text-align:left}"
        "table.settings td{text-align:left}img{max-width:100%}"
        "dl{display:grid;grid-template-columns:max-content auto;gap:2px 1em;font-size:.9em}"
        "dt{color:#555}dd{margin:0}code{background:#f2f4f7;padding:0 3px;border-radius:3px}"
        ".swatch{display:inline-block;width:12px;height:12px;border-radius:2px;"
        "margin-right:6px;vertical-align:-1px}.swatch.demo{border:2px dashed;width:8px;"
        "height:8px}</style></head><body>\n"
        f"<h1>{e(title)}</h1>\n<dl>{about}</dl>\n"
        f"<p>{_inline_markdown(_caption(data, n_demos))}</p>\n"
        f"<table><tr>{head}</tr>\n"
        + "\n".join(body)
        + "</table>\n"
        + _md_sections_html(extra_md)
        + (f"<p>The same numbers: {' and '.join(links)}.</p>\n" if links else "")
        + "\n".join(imgs)
        + (
            "\n<h2>Sweep settings</h2>\n<table class='settings'>" + settings_html + "</table>"
            if settings
            else ""
        )
        + "\n</body></html>\n"
    )


__all__ = [
    "QUANTITIES",
    "REFERENCE_NOTE",
    "ExactRow",
    "GuaranteeRow",
    "MethodSummary",
    "ReferenceRow",
    "ReportConfig",
    "ReportResult",
    "comparison_table",
    "console",
    "exact_markdown",
    "exact_quantilizers",
    "exact_table",
    "guarantee",
    "guarantee_markdown",
    "guarantee_table",
    "markdown_table",
    "plot_demonstrations",
    "print_report",
    "print_results",
    "ranked_episodes",
    "reference_markdown",
    "reference_rows",
    "reference_table",
    "report",
    "summarize",
]
