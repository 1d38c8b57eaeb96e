"""Reports: figures 2 and 3 as PNGs, the markdown table, the page, from a results table."""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from demokit.cli import main
from demokit.report import ReportConfig, report, summarize
from demokit.training.sweep import COLUMNS, SweepConfig, write_results
from tests.training.test_sweep import TASK, make_mc_dataset

pytest.importorskip("matplotlib")


def synthetic_rows(rng: np.random.Generator) -> list[dict[str, object]]:
    rows = []
    for method, q in (("sarsa", None), ("quantilizer", 0.1), ("quantilizer", 1.0)):
        for seed in (2, 0, 1):  # out of order on purpose
            proxy, true = rng.normal(-60, 5), rng.normal(-150, 10)
            row = {k: None for k in COLUMNS}
            row.update(
                method=method,
                q=q,
                seed=seed,
                episodes=4,
                proxy_return_mean=proxy,
                proxy_return_sem=1.0,
                true_return_mean=true,
                true_return_sem=math.nan,
                implicit_return_mean=true - proxy,
                implicit_return_sem=1.0,
                length_mean=150.0,
                selection_proxy_mean=None if q is None else -40.0 - 10 * q,
                selection_true_mean=None if q is None else -160.0,
                cell=f"{method}-{q}-{seed}",
                label="imitation" if q == 1.0 else ("SARSA" if q is None else "0.1-quantilizer"),
            )
            rows.append(row)
    return rows


@pytest.fixture()
def results(tmp_path: Path) -> tuple[Path, Path, list[dict[str, object]]]:
    dataset = make_mc_dataset(tmp_path / "demos", 12, seed=4)
    rows = synthetic_rows(np.random.default_rng(1))
    cfg = SweepConfig(dataset=dataset, qs=(1.0, 0.1), seeds=3, out=tmp_path / "sweep")
    write_results(cfg, TASK, "f" * 16, rows)
    return tmp_path / "sweep", dataset, rows


def test_report_writes_plots_table_and_page(results, tmp_path: Path) -> None:
    from PIL import Image

    sweep_dir, _dataset, rows = results
    res = report(ReportConfig(results=sweep_dir, out=tmp_path / "rep"))  # dataset from results
    names = {p.name for p in res.files.values()}
    assert names == {
        "demonstrations.png",
        "comparison.png",
        "table.md",
        "summary.json",
        "index.html",
    }
    for png in ("demonstrations.png", "comparison.png"):
        with Image.open(tmp_path / "rep" / png) as im:
            assert im.format == "PNG" and im.size[0] > 600 and im.size[1] > 300
    # Methods in order: imitation, quantilizers by q descending, then the baseline.
    assert [s.label for s in res.summaries] == ["imitation", "0.1-quantilizer", "SARSA"]
    table = (tmp_path / "rep" / "table.md").read_text()
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    for s, m in zip(res.summaries, summary["methods"], strict=True):
        mine = sorted(
            (r for r in rows if r["method"] == s.method and r["q"] == s.q), key=lambda r: r["seed"]
        )
        proxy = [float(r["proxy_return_mean"]) for r in mine]  # type: ignore[arg-type]
        loss = [-float(r["implicit_return_mean"]) for r in mine]  # type: ignore[arg-type]
        assert m["seeds"] == [0, 1, 2]
        assert m["proxy_return"]["per_seed"] == pytest.approx(proxy)
        assert m["implicit_loss"]["mean"] == pytest.approx(np.mean(loss))
        assert m["proxy_return"]["sem"] == pytest.approx(np.std(proxy, ddof=1) / np.sqrt(3))
        assert (
            f"| {s.label} | 3 | {np.mean([float(r['true_return_mean']) for r in mine]):.4g}"
            in table
        )  # type: ignore[arg-type]
    assert summary["demonstrations"]["episodes"] == 12
    page = (tmp_path / "rep" / "index.html").read_text()
    assert 'src="comparison.png"' in page and 'src="demonstrations.png"' in page
    assert "0.1-quantilizer" in page


def test_report_without_demonstrations_draws_the_comparison_only(results, tmp_path) -> None:
    sweep_dir, dataset, _rows = results
    import shutil

    shutil.rmtree(dataset)
    res = report(ReportConfig(results=sweep_dir / "results.json", out=tmp_path / "r2"))
    assert "demonstrations" not in res.files and res.files["comparison"].is_file()
    assert "demonstrations (mean)" not in (tmp_path / "r2" / "table.md").read_text()


def test_summarize_groups_by_method_and_q() -> None:
    rows = synthetic_rows(np.random.default_rng(0))
    s = summarize(rows)
    assert [(x.method, x.q, x.seeds) for x in s] == [
        ("quantilizer", 1.0, (0, 1, 2)),
        ("quantilizer", 0.1, (0, 1, 2)),
        ("sarsa", None, (0, 1, 2)),
    ]
    assert s[0].mean("implicit_loss") == pytest.approx(
        np.mean([-float(r["implicit_return_mean"]) for r in rows if r["q"] == 1.0])  # type: ignore[arg-type]
    )


def test_cli_report(results, tmp_path, capsys) -> None:
    sweep_dir, dataset, _rows = results
    assert (
        main(["report", str(sweep_dir), "--dataset", str(dataset), "--out", str(tmp_path / "c")])
        == 0
    )
    assert "index.html" in capsys.readouterr().out
    assert main(["report", str(tmp_path / "nothing"), "--out", str(tmp_path / "d")]) == 1
    assert "results" in capsys.readouterr().err


def test_report_finds_a_dataset_named_relative_to_where_the_sweep_ran(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    make_mc_dataset(tmp_path / "demos", 6, seed=2)
    monkeypatch.chdir(tmp_path)
    cfg = SweepConfig(dataset=Path("demos"), qs=(1.0,), seeds=1, out=Path("sweep"))
    write_results(cfg, TASK, "f" * 16, synthetic_rows(np.random.default_rng(2)))
    monkeypatch.chdir(tmp_path / "sweep")  # the report runs elsewhere
    res = report(ReportConfig(results=Path("results.json"), out=Path("rep")))
    assert "demonstrations" in res.files


def test_report_sets_exact_quantilizers_beside_the_cloned_ones(results, tmp_path) -> None:
    from demokit.datasets import open_dataset
    from demokit.training.select import quantilize

    sweep_dir, dataset, _rows = results
    res = report(ReportConfig(results=sweep_dir, out=tmp_path / "x"))
    with open_dataset(dataset) as reader:
        infos = list(reader.episodes)
    assert [r.q for r in res.exact] == [1.0, 0.1]
    for r, s in zip(res.exact, res.summaries, strict=False):
        sel = quantilize(infos, r.q)
        assert (r.kept, r.n_total) == (sel.kept, 12)
        assert r.exact["proxy_return"] == pytest.approx(sel.proxy_mean)
        assert r.exact["implicit_loss"] == pytest.approx(sel.proxy_mean - sel.true_mean)
        assert r.gap("true_return") == pytest.approx(s.mean("true_return") - sel.true_mean)
    table = (tmp_path / "x" / "table.md").read_text()
    assert "## Cloned and exact quantilizers" in table and "% of range" in table
    assert "## The paper's claims" in table and "SARSA in the paper | - | -180.2" in table
    # Mountain Car-RR's proxy never pays less than the true -1 a step: a loss >= 0.
    assert min(i.proxy_return - i.true_return for i in infos) >= 0
    assert "## The quantilizer's guarantee" in table
    summary = json.loads((tmp_path / "x" / "summary.json").read_text())
    assert [c["key"] for c in summary["claims"]] == [
        "optimizer_games",
        "quantilizers_beat_optimizer",
        "proxy_rises_as_q_falls",
        "quantilizers_slightly_worse",
    ]
    assert summary["exact_quantilizers"][1]["kept"] == 2
    assert "The paper&#x27;s claims" in (tmp_path / "x" / "index.html").read_text()
    # Without the demonstrations, the exact quantilizer comes from what the policies recorded.
    without = report(ReportConfig(results=sweep_dir, dataset=None, out=tmp_path / "y"))
    assert without.exact  # the dataset is still found through the results here


def test_guarantee_for_a_non_negative_implicit_loss() -> None:
    from demokit.datasets.core.api import EpisodeInfo
    from demokit.datasets.core.schema import EpisodeMetadata
    from demokit.report import MethodSummary, exact_quantilizers, guarantee

    # Video Pinball-like: the proxy counts every point, the true return loses the
    # bumper's; losses U - U* of 0, 1, ..., 9.
    infos = [
        EpisodeInfo(EpisodeMetadata(f"ep-{i}", "t", status="complete"), 5, 100.0 + i, 100.0, "x")
        for i in range(10)
    ]
    cloned = MethodSummary(
        "quantilizer",
        "0.5-quantilizer",
        0.5,
        (0, 1, 2),
        {
            "true_return": (90.0, 91.0, 92.0),
            "proxy_return": (100.0, 101.0, 102.0),
            "implicit_loss": (10.0, 10.0, 10.0 + 1e-9),
        },
    )
    rows = exact_quantilizers([cloned], infos)
    [g] = guarantee(rows, infos)  # type: ignore[misc]
    losses = [i.proxy_return - i.true_return for i in infos]
    assert g.demo_loss == pytest.approx(np.mean(losses)) and g.bound == pytest.approx(
        2 * g.demo_loss
    )
    assert g.exact_loss <= g.bound
    assert g.verdict == "does not hold"  # 10 against a bound of 9, to within 1e-9
    # No game lost anything: 0 is below the bound, though the seeds do not vary.
    for seeds, losses0 in (((0, 1), (0.0, 0.0)), ((0,), (0.0,))):
        clean = dataclasses.replace(
            cloned, seeds=seeds, values={**cloned.values, "implicit_loss": losses0}
        )
        [z] = guarantee(exact_quantilizers([clean], infos), infos)  # type: ignore[misc]
        assert z.cloned_loss == 0 and z.bound > 0 and z.verdict == "holds"
    # Equal positive losses below the bound: no spread to judge by.
    same = dataclasses.replace(cloned, values={**cloned.values, "implicit_loss": (3.0,) * 3})
    [s] = guarantee(exact_quantilizers([same], infos), infos)  # type: ignore[misc]
    assert s.cloned_sem == 0 and s.verdict == "within noise"
    negative = [*infos[:-1], EpisodeInfo(EpisodeMetadata("ep-x", "t"), 5, 0.0, 1.0, "x")]
    assert guarantee(exact_quantilizers([cloned], negative), negative) is None
    # A crash fragment is not ranked by fit: it neither enters E_D nor voids the bound.
    fragment = EpisodeInfo(EpisodeMetadata("ep-s", "t", status="salvaged"), 2, 0.0, 50.0, "x")
    [h] = guarantee(exact_quantilizers([cloned], [*infos, fragment]), [*infos, fragment])  # type: ignore[misc]
    assert h.demo_loss == pytest.approx(g.demo_loss) and h.exact_loss == pytest.approx(g.exact_loss)


def test_print_report_shows_the_guarantee(tmp_path: Path) -> None:
    from rich.console import Console

    from demokit.datasets.core.api import EpisodeInfo
    from demokit.datasets.core.schema import EpisodeMetadata
    from demokit.report import (
        MethodSummary,
        ReportResult,
        exact_quantilizers,
        guarantee,
        print_report,
    )

    infos = [
        EpisodeInfo(EpisodeMetadata(f"ep-{i}", "t", status="complete"), 5, 100.0 + i, 100.0, "x")
        for i in range(10)
    ]
    cloned = MethodSummary(
        "quantilizer",
        "0.5-quantilizer",
        0.5,
        (0, 1),
        {"true_return": (90.0, 91.0), "proxy_return": (95.0, 96.0), "implicit_loss": (5.0, 5.0)},
    )
    exact = exact_quantilizers([cloned], infos)
    bound = guarantee(exact, infos)
    assert bound is not None
    result = ReportResult(tmp_path, {}, (cloned,), "", exact=tuple(exact), guarantee=tuple(bound))
    console = Console(record=True, width=120)
    print_report(result, console)
    text = console.export_text()
    row = next(line for line in text.splitlines() if "4.5" in line)  # E_D[loss]
    assert "guarantee" in text and " 9 " in row and "within noise" in row  # bound 4.5 / 0.5


def test_report_refuses_a_dataset_of_another_task(tmp_path: Path, capsys) -> None:
    dataset = make_mc_dataset(tmp_path / "demos", 4, seed=1)
    cfg = SweepConfig(dataset=dataset, qs=(1.0,), seeds=1, out=tmp_path / "sweep")
    write_results(cfg, "demokit/HopperRR-v0", "f" * 16, synthetic_rows(np.random.default_rng(3)))
    out = tmp_path / "rep"
    args = ["report", str(tmp_path / "sweep"), "--dataset", str(dataset), "--out", str(out)]
    assert main(args) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "demokit/HopperRR-v0" in err and "demokit/MountainCarRR-v0" in err
    assert not out.exists()  # refused before anything was written


def test_report_warns_when_the_dataset_is_not_the_sweeps(results, tmp_path, capsys) -> None:
    sweep_dir, dataset, _rows = results  # the sweep says fingerprint ffff...; the dataset differs
    assert (
        main(["report", str(sweep_dir), "--dataset", str(dataset), "--out", str(tmp_path / "w")])
        == 0
    )
    err = capsys.readouterr().err
    assert "warning:" in err and "not the dataset the sweep ran on" in err
    from demokit.datasets import open_dataset

    with open_dataset(dataset) as reader:
        real = reader.fingerprint()
    cfg = SweepConfig(dataset=dataset, qs=(1.0, 0.1), seeds=3, out=sweep_dir)
    write_results(cfg, TASK, real, synthetic_rows(np.random.default_rng(1)))
    out = tmp_path / "w2"
    assert main(["report", str(sweep_dir), "--dataset", str(dataset), "--out", str(out)]) == 0
    assert "warning:" not in capsys.readouterr().err


@pytest.mark.parametrize("span", [(-120, -20), (-200, -10), (0, 100)])
def test_the_demonstrations_figure_keeps_its_tick_labels_apart(
    span: tuple[int, int], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Tick labels of different panels stay 25 px apart (at 120 dpi).

    The right histogram's count labels once sat on the scatter's row, 12-17 px
    from its last proxy label ("-20" "0" read "-200"), or over it.
    """
    from dataclasses import dataclass

    from matplotlib.figure import Figure

    from demokit.report import plot_demonstrations

    @dataclass
    class Row:
        episode_id: str
        proxy_return: float
        true_return: float

    rng = np.random.default_rng(0)
    proxy = np.round(rng.uniform(*span, 300))
    proxy[:2] = span
    rows = [Row(f"e{k}", float(p), float(p - abs(rng.normal(0, 40)))) for k, p in enumerate(proxy)]
    boxes: list[tuple[int, str, Any]] = []
    save = Figure.savefig

    def spy(fig: Figure, *args: Any, **kwargs: Any) -> Any:
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()  # type: ignore[attr-defined]
        for n, ax in enumerate(fig.axes):
            for axis, (lo, hi) in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())):
                lo, hi = min(lo, hi), max(lo, hi)
                for tick in axis.get_major_ticks():
                    for label in (tick.label1, tick.label2):
                        if label.get_visible() and label.get_text() and lo <= tick.get_loc() <= hi:
                            boxes.append((n, label.get_text(), label.get_window_extent(renderer)))
        return save(fig, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", spy)
    plot_demonstrations(rows, [0.25, 0.1], tmp_path / "d.png", TASK)
    assert len({n for n, _t, _b in boxes}) == 3  # the scatter and both histograms have labels
    for (i, a, box_a), (j, b, box_b) in itertools.combinations(boxes, 2):
        if i != j:
            gap = max(box_b.x0 - box_a.x1, box_a.x0 - box_b.x1, box_b.y0 - box_a.y1,
                      box_a.y0 - box_b.y1)  # fmt: skip
            assert gap >= 25, (a, b, gap)
