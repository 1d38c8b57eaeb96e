"""``demokit import-agc`` through the command line."""

from __future__ import annotations

from pathlib import Path

import pytest

from demokit.cli import main
from demokit.datasets import open_dataset
from tests.datasets.agc.conftest import Tree


def test_import_agc_prints_a_table_and_imports(
    agc_tree: Tree, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cli.h5"
    argv = ["import-agc", str(agc_tree.v2), "--out", str(out), "--workers", "1"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "skipped" in text and "pinball/13" in text and "3 imported" in text
    with open_dataset(out) as ds:
        assert len(ds) == 3
    assert main(argv) == 0
    assert "3 present" in capsys.readouterr().out


def test_strict_is_one_line_error(
    agc_tree: Tree, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "strict"
    code = main(["import-agc", str(agc_tree.v2), "--out", str(out), "--strict", "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 1 and err.strip().startswith("error: ") and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1
    assert "--strict" in err and not out.exists()
    assert main(["import-agc", str(agc_tree.v2), "--palette", "nice"]) == 1
    assert "palette" in capsys.readouterr().err
