"""JSON files demokit reads besides datasets (sweep cells and results, evaluations, keymaps,
the frame cache's manifests, episode markers): deep, non-UTF-8 or wrong-typed text is one
line, or a cache miss, never a traceback."""

from __future__ import annotations

from pathlib import Path

import pytest

from demokit.errors import ConfigError, DemokitError

DEEP = "[" * 100_000 + "]" * 100_000
BAD = [DEEP.encode(), b'{"rows": "\xff"}', b"[1, 2]", b'{"rows": 7}']


@pytest.mark.parametrize("content", BAD, ids=["deep", "not-utf8", "list", "rows-7"])
def test_a_crafted_results_file_is_one_line(tmp_path: Path, content: bytes) -> None:
    from demokit.cli import main
    from demokit.training.sweep import load_results

    (tmp_path / "results.json").write_bytes(content)
    with pytest.raises(ConfigError, match=r"results\.json"):
        load_results(tmp_path)
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "rep")]) == 1


@pytest.mark.parametrize("content", BAD[:2], ids=["deep", "not-utf8"])
def test_a_crafted_keymap_file_is_one_line(tmp_path: Path, content: bytes) -> None:
    from demokit.views.keymaps import load_keymap

    path = tmp_path / "keys.json"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=r"keys\.json"):
        load_keymap("demokit/MountainCarRR-v0", path)
    toml = tmp_path / "keys.toml"
    toml.write_bytes(b"left = '\xff'\n")
    with pytest.raises(ConfigError, match=r"keys\.toml"):
        load_keymap("demokit/MountainCarRR-v0", toml)


def test_a_crafted_sweep_cell_is_computed_again(tmp_path: Path) -> None:
    from demokit.training.sweep import read_cell

    class Spec:
        cell_path = tmp_path / "cell.json"

        @staticmethod
        def key() -> str:
            return "k"

    for content in (DEEP.encode(), b"\xff", b'{"key": "k", "row": [1]}'):
        Spec.cell_path.write_bytes(content)
        assert read_cell(Spec) is None  # type: ignore[arg-type]


def test_an_episode_marker_of_crafted_json_is_one_line(tmp_path: Path) -> None:
    from demokit.datasets.mcap._scanner import Scan, start_episode_id

    for text in (DEEP, "[1]", '{"episode_id": 7}', "\ud800"):
        scan = Scan(tmp_path / "ep-0.mcap", start={"metadata": text})
        assert start_episode_id(scan) is None
        with pytest.raises(DemokitError):
            scan.metadata()
