"""``demokit report``: a sweep's figures 2 and 3 as PNGs, a markdown table and a web page.

:func:`report` reads a sweep's results table (``results.json``) and,
optionally, its demonstrations, and writes into one folder:

- ``demonstrations.png`` (figure 2 style) and ``comparison.png`` (figure 3
  style), drawn by :mod:`demokit.report.figures`;
- ``table.md``: the numbers (mean ± standard error over seeds), then the
  exact q-quantilizer over the demonstrations beside each cloned one (the
  cloning gap), the luck-free selection references, the quantilizer's
  guarantee where the implicit loss is non-negative, and the paper's claims
  with their verdicts (:mod:`demokit.report.claims`);
- ``ball_map.png`` (tasks with a bumper trap, Video Pinball-RR): where the
  ball spends its steps, for the demonstrations and each method, and the
  bumper fraction per method in ``table.md`` (:mod:`demokit.report.ball`);
- ``summary.json``: the same numbers, machine-readable;
- ``index.html``: a short page with the same sections, both plots and the
  sweep's settings.

``table.md`` and ``index.html`` are written from the same section objects
(:mod:`demokit.report.sections`), by :mod:`demokit.report.markdown` and
:mod:`demokit.report.html`.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import write_atomic
from demokit._optional import require_package
from demokit._options import setting
from demokit._paths import check_output_folder, mark_output_folder
from demokit._text import counted
from demokit._version import __version__
from demokit.datasets import open_dataset
from demokit.errors import ConfigError
from demokit.report import html, markdown
from demokit.report.ball import BumperSection, bumper_section
from demokit.report.claims import check_claims, claims_section, paper_optimizer, trap_evidence
from demokit.report.figures import figure_comparison, figure_demonstrations, method_colours
from demokit.report.numbers import (
    QUANTITIES,
    ExactRow,
    GuaranteeRow,
    MethodSummary,
    ReferenceRow,
    demo_means,
    exact_quantilizers,
    guarantee,
    ranked_episodes,
    reference_rows,
    short_name,
    summarize,
    task_name,
)
from demokit.report.sections import Figure, Paragraph, Section, Table
from demokit.report.tables import (
    comparison_block,
    exact_section,
    guarantee_section,
    markdown_table,
    reference_section,
)
from demokit.training.sweep import load_results

#: The files a report writes in its folder: a folder of only these is a report's.
REPORT_FILES = (
    "demonstrations.png", "comparison.png", "table.md", "summary.json", "index.html",
)  # fmt: skip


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

    results: Path = setting(help="A sweep's results.json or its folder.")
    dataset: Path | None = setting(
        None, help="Demonstrations for the proxy-vs-true plot.", shown="the sweep's"
    )
    out: Path = setting(Path("report"), help="Output folder.")
    title: str | None = setting(None, help="Page title.", shown="from the task")
    proxy_optimum: float | None = setting(
        None, help="Draw this proxy return as 'proxy optimum' (see demokit optimum)."
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "results", Path(self.results))
        object.__setattr__(self, "out", Path(self.out))
        if self.dataset is not None:
            object.__setattr__(self, "dataset", Path(self.dataset))
        if self.proxy_optimum is not None and not math.isfinite(self.proxy_optimum):
            raise ConfigError(f"Expected a finite --proxy-optimum, got {self.proxy_optimum}")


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


def report(config: ReportConfig) -> ReportResult:
    """Write the report of a sweep (see the module docstring).

    Raises:
        ConfigError: When the results file is missing or holds no rows.
        MissingDependencyError: When matplotlib is not installed (``demokit[report]``).
    """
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
    title = config.title or f"{task_name(task_id)}: imitation, quantilizers and a proxy optimizer"

    files: dict[str, Path] = {}
    demo: dict[str, float] | None = None
    n_demos = 0
    infos: list[Any] = []
    fingerprint = data.get("dataset_fingerprint")
    colours = method_colours(summaries)
    if dataset_path is not None:
        with open_dataset(dataset_path) as reader:
            infos = list(reader.episodes)
            fingerprint = reader.fingerprint()
        if infos:
            n_demos = len(infos)
            demo = demo_means(infos)
            qs = sorted({s.q for s in summaries if s.q is not None and s.q < 1.0}, reverse=True)
            files["demonstrations"] = figure_demonstrations(
                infos, qs, config.out / "demonstrations.png", task_id, ranked_episodes(infos)
            )
    optimum = config.proxy_optimum
    if optimum is None and data.get("proxy_optimum") is not None:
        optimum = float(data["proxy_optimum"])
    files["comparison"] = figure_comparison(
        summaries, demo, config.out / "comparison.png", task_id, optimum
    )
    task = short_name(task_id)
    paper = paper_optimizer(task)
    exact = exact_quantilizers(summaries, infos)
    bound = guarantee(exact, infos)
    refs = reference_rows(summaries, rows)
    proxy_range = float(np.ptp([i.proxy_return for i in infos])) if infos else None
    ball = _bumper(summaries, rows, Path(data["path"]).parent, dataset_path, config.out)
    claims = check_claims(
        summaries, task, trap=None if ball is None else trap_evidence(ball.summary)
    )
    if ball is not None and ball.png is not None:
        files["ball_map"] = ball.png

    lead = Section(
        None,
        (Paragraph(_caption(data, n_demos)), comparison_block(summaries, demo, paper, colours)),
    )
    sections = [lead]
    if exact:
        sections.append(exact_section(exact, proxy_range))
    if refs:
        sections.append(reference_section(refs))
    if bound:
        sections.append(guarantee_section(bound))
    if ball is not None:
        sections.append(ball.section)
    if claims:
        sections.append(claims_section(claims))
    files["table"] = write_atomic(config.out / "table.md", markdown.page(title, sections))
    summary = {
        "task_id": task_id,
        "results": data["path"],
        "dataset": None if dataset_path is None else str(dataset_path),
        "demonstrations": {"episodes": n_demos, "means": demo},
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
        "bumper_trap": None if ball is None else ball.summary,
        "luck_free_reference": [asdict(r) for r in refs],
    }
    files["summary"] = write_atomic(
        config.out / "summary.json", json.dumps(summary, indent=1) + "\n"
    )
    page = [*sections, *_page_sections(data, files)]
    files["html"] = write_atomic(
        config.out / "index.html",
        html.page(title, page, _page_facts(data, dataset_path, fingerprint)),
    )
    return ReportResult(
        config.out,
        files,
        tuple(summaries),
        markdown_table(summaries, demo, paper),
        demo,
        tuple(claims),
        tuple(exact),
        paper,
        None if ball is None else ball.summary,
        tuple(bound or ()),
        tuple(notes),
        tuple(refs),
    )


def _page_sections(data: Mapping[str, Any], files: Mapping[str, Path]) -> list[Section]:
    """What the page adds after the sections of ``table.md``: links, figures, settings."""
    out = []
    linked = [files[k].name for k in ("table", "summary") if k in files]
    if linked:
        links = " and ".join(f"[{name}]({name})" for name in linked)
        out.append(Section(None, (Paragraph(f"The same numbers: {links}."),)))
    if "demonstrations" in files:
        out.append(
            Section(
                "Demonstrations",
                (
                    Paragraph(
                        "Proxy against true return per episode; dashed lines: the proxy "
                        "threshold of each swept top-q selection, in its quantilizer's colour."
                    ),
                    Figure("demonstrations.png", "proxy vs true return of the demonstrations"),
                ),
            )
        )
    out.append(
        Section(
            "Comparison",
            (
                Paragraph("Lines: mean over seeds with its standard error; dots: one per seed."),
                Figure("comparison.png", "true return, proxy return and implicit loss per method"),
            ),
        )
    )
    if "ball_map" in files:
        out.append(
            Section(
                "Where the ball spends its time",
                (
                    Paragraph(
                        "Share of steps per 4×4-pixel cell of the table (log scale), for the "
                        "demonstrations and each method over all its evaluation episodes; "
                        "sky-blue outline: the bumper gap (the trap)."
                    ),
                    Figure("ball_map.png", "ball position heatmaps per method"),
                ),
            )
        )
    settings = _settings_rows(data.get("config", {}), data.get("device"))
    if settings:
        table = Table(None, tuple(settings), css_class="settings")
        out.append(Section("Sweep settings", (table,)))
    return out


def _bumper(
    summaries: Sequence[MethodSummary],
    rows: Sequence[Mapping[str, Any]],
    results_dir: Path,
    dataset_path: Path | None,
    out: Path,
) -> BumperSection | None:
    """The bumper-trap section (bumper fractions, ball maps), for tasks that have one."""
    if dataset_path is None:
        return bumper_section(summaries, rows, results_dir, None, out)
    with open_dataset(dataset_path) as reader:
        return bumper_section(summaries, rows, results_dir, reader, out)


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


def _none(x: float) -> float | None:
    return x if math.isfinite(x) else None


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


def _page_facts(
    data: Mapping[str, Any], dataset_path: Path | None, fingerprint: str | None
) -> list[tuple[str, str]]:
    """What the page says the report is of: task, data, version, date."""
    task_id = str(data.get("task_id", "?"))
    facts = [
        ("task", f"{task_name(task_id)} ({task_id})"),
        ("dataset", str(dataset_path if dataset_path is not None else data.get("dataset", "-"))),
        ("dataset fingerprint", str(fingerprint or "-")),
        ("results", str(data.get("path", "-"))),
        ("demokit", __version__),
        ("written", dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")),
    ]
    return facts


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


__all__ = [
    "REPORT_FILES",
    "ReportConfig",
    "ReportResult",
    "check_dataset_matches",
    "report",
]
