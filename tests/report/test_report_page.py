"""The report's web page: what it says it is of, colours, links, and how Chromium shows it."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from demokit import __version__
from demokit.datasets import open_dataset
from demokit.report import ReportConfig, method_colours, report
from demokit.training.sweep import SweepConfig, write_results
from tests.report.test_report import synthetic_rows
from tests.training.test_sweep import TASK, make_mc_dataset
from tests.viewer.chromium import Chromium, start_or_skip

pytest.importorskip("matplotlib")


@pytest.fixture()
def page(tmp_path: Path) -> tuple[Path, Path]:
    dataset = make_mc_dataset(tmp_path / "demos", 12, seed=4)
    rows = synthetic_rows(np.random.default_rng(1))
    cfg = SweepConfig(dataset=dataset, qs=(1.0, 0.1), seeds=3, out=tmp_path / "sweep")
    write_results(cfg, TASK, "f" * 16, rows)
    res = report(ReportConfig(results=tmp_path / "sweep", out=tmp_path / "rep"))
    return res.files["html"], dataset


def test_page_names_its_data_version_date_and_settings(page: tuple[Path, Path]) -> None:
    path, dataset = page
    text = path.read_text()
    with open_dataset(dataset) as ds:
        fingerprint = ds.fingerprint()
    assert "`" not in text
    assert "MountainCarRR" in text and TASK in text and f"<code>{TASK}</code>" in text
    assert str(dataset) in text and fingerprint in text
    assert f"<dd>{__version__}</dd>" in text
    assert re.search(r"\d{4}-\d\d-\d\d \d\d:\d\d UTC", text)
    assert "Sweep settings" in text and "<td>qs</td><td>1, 0.1</td>" in text
    for name in ("table.md", "summary.json"):
        assert f'href="{name}"' in text and (path.parent / name).is_file()


def test_every_method_has_its_own_colour(page: tuple[Path, Path]) -> None:
    text = page[0].read_text()
    swatches = re.findall(r"class='swatch' style='background:(#[0-9a-f]{6})'", text)
    assert len(swatches) == 3 and len(set(swatches)) == 3
    # a method's colour is its own, not its column's: reordered, each keeps it
    res = report(ReportConfig(results=page[0].parent.parent / "sweep", out=page[0].parent))
    labels = [s.label for s in res.summaries]
    by_label = dict(zip(labels, method_colours(res.summaries), strict=True))
    again = list(reversed(res.summaries))
    assert dict(zip(labels[::-1], method_colours(again), strict=True)) == by_label
    assert len(set(by_label.values())) == 3


@pytest.fixture(scope="module")
def chromium() -> Iterator[Chromium]:
    browser = start_or_skip()
    yield browser
    browser.close()


def test_page_loads_in_chromium_with_its_images(
    page: tuple[Path, Path], chromium: Chromium
) -> None:
    chromium.open(page[0].as_uri())
    widths = chromium.evaluate("[...document.images].map(i => i.naturalWidth)")
    assert len(widths) == 2 and min(widths) > 600
    chromium.call("Runtime.evaluate", expression="0")
    assert chromium.errors == []


def test_page_shows_the_papers_optimizer_row_as_the_terminal_and_table_do(
    page: tuple[Path, Path],
) -> None:
    text = page[0].read_text()
    table = (page[0].parent / "table.md").read_text()
    assert "| SARSA in the paper | - | -180.2 | - | - |" in table
    assert (
        "<tr><td>SARSA in the paper</td><td>-</td><td>-180.2</td><td>-</td><td>-</td></tr>" in text
    )


def test_settings_show_the_device_auto_resolved_to(tmp_path: Path) -> None:
    dataset = make_mc_dataset(tmp_path / "demos", 6, seed=4)
    cfg = SweepConfig(dataset=dataset, qs=(1.0, 0.1), seeds=3, out=tmp_path / "sweep")
    assert cfg.device == "auto"
    write_results(cfg, TASK, "f" * 16, synthetic_rows(np.random.default_rng(1)), "cpu")
    text = report(ReportConfig(results=tmp_path / "sweep", out=tmp_path / "rep")).files["html"]
    assert "<td>device</td><td>cpu (auto)</td>" in text.read_text()
    write_results(cfg, TASK, "f" * 16, synthetic_rows(np.random.default_rng(1)))  # not known
    text = report(ReportConfig(results=tmp_path / "sweep", out=tmp_path / "rep")).files["html"]
    assert "<td>device</td><td>auto (not recorded by this sweep)</td>" in text.read_text()


def test_the_sweeps_exact_table_shows_kept_as_the_report_does(page: tuple[Path, Path]) -> None:
    from rich.console import Console

    from demokit.report import print_report, print_results
    from demokit.training.sweep import load_results

    html, dataset = page
    rows = load_results(html.parent.parent / "sweep")["rows"]
    kept = re.findall(r"\| (\d+/\d+) \|", (html.parent / "table.md").read_text())
    assert kept  # the report's kept/N, one per q
    printed = []
    for call in (
        lambda c: print_results(rows, TASK, c, dataset),
        lambda c: print_report(
            report(ReportConfig(results=html.parent.parent / "sweep", out=html.parent)), c
        ),
    ):
        console = Console(record=True, width=160)
        call(console)
        printed.append(re.findall(r"\b(\d+/\d+)\b", console.export_text()))
    assert printed[0] == printed[1] == kept
