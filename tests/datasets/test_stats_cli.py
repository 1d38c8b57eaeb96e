"""``demokit stats``, ``convert`` and ``verify``: output, exit codes, one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from demokit.cli import main
from demokit.datasets import open_dataset, open_writer
from demokit.datasets.tools.summary import correlation, dataset_stats, rank_correlation, summary
from tests.datasets.conftest import TASK, make_episode


@pytest.fixture
def dataset(tmp_path: Path) -> Path:
    path = tmp_path / "d"
    with open_writer(path, TASK) as w:
        for i in range(5):
            ep = make_episode(f"ep-{i}", length=10 + i, seed=i)
            if i == 4:
                ep = ep.with_metadata(operator="alice", source="record")
            w.add_episode(ep)
    return path


def test_summary_and_correlations_match_numpy() -> None:
    rng = np.random.default_rng(0)
    x = rng.normal(size=50)
    y = 2 * x + rng.normal(size=50)
    s = summary(x.tolist())
    assert s["mean"] == pytest.approx(x.mean()) and s["std"] == pytest.approx(x.std())
    assert s["q25"] == pytest.approx(np.quantile(x, 0.25)) and s["max"] == x.max()
    assert correlation(x.tolist(), y.tolist()) == pytest.approx(np.corrcoef(x, y)[0, 1])
    assert rank_correlation([1, 2, 3, 4], [10, 20, 30, 1000]) == pytest.approx(1.0)
    assert correlation([1.0], [2.0]) is None and correlation([1, 1], [2, 3]) is None
    assert summary([])["mean"] is None


def test_dataset_stats(dataset: Path) -> None:
    with open_dataset(dataset) as ds:
        stats = dataset_stats(ds)
        infos = ds.episodes
    assert stats["episodes"] == 5 and stats["steps"] == sum(range(10, 15))
    assert stats["operators"] == {"scripted:test": 4, "alice": 1}
    assert stats["sources"] == {"test": 4, "record": 1}
    assert stats["tasks"] == {TASK: 5}
    assert stats["length"]["min"] == 10 and stats["length"]["max"] == 14
    true = [i.true_return for i in infos]
    proxy = [i.proxy_return for i in infos]
    assert stats["true_return"]["mean"] == pytest.approx(np.mean(true))
    assert stats["implicit_return"]["min"] == pytest.approx(min(np.subtract(true, proxy)))
    assert stats["proxy_true_correlation"] == pytest.approx(np.corrcoef(proxy, true)[0, 1])


def test_stats_command_text_and_json(dataset: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["stats", str(dataset)]) == 0
    text = capsys.readouterr().out
    assert "episodes   5" in text and "alice (1)" in text and "proxy/true" in text
    assert main(["stats", str(dataset), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    for key in ("episodes", "steps", "proxy_return", "true_return", "implicit_return"):
        assert key in data
    for key in ("proxy_return", "true_return", "implicit_return"):
        assert set(data[key]) >= {"mean", "std", "min", "max"}


def test_convert_and_verify_commands(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    dst = tmp_path / "out.h5"
    assert main(["convert", str(dataset), str(dst)]) == 0
    assert "converted 5 episodes" in capsys.readouterr().out
    assert main(["verify", str(dst)]) == 0
    assert "ok: 5 episodes" in capsys.readouterr().out
    assert main(["convert", str(dataset), str(dst)]) == 1
    assert "--force" in capsys.readouterr().err
    assert main(["convert", str(dataset), str(dst), "--force", "--format", "hdf5"]) == 0
    assert main(["convert", str(dst), str(tmp_path / "back"), "--format", "mcap"]) == 0
    with open_dataset(tmp_path / "back") as a, open_dataset(dataset) as b:
        assert a.fingerprint() == b.fingerprint()


def _one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err
    return err


def test_bad_input_gives_one_line_errors(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plain = tmp_path / "plain.txt"
    plain.write_text("hello")
    assert "Expected a demokit dataset" in _one_line_error(capsys, ["stats", str(plain)])
    _one_line_error(capsys, ["verify", str(tmp_path / "missing")])
    _one_line_error(capsys, ["convert", str(plain), str(tmp_path / "x")])
    truncated = tmp_path / "cut.h5"
    assert main(["convert", str(dataset), str(truncated)]) == 0
    data = truncated.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    capsys.readouterr()
    assert "truncated" in _one_line_error(capsys, ["stats", str(truncated)])
    _one_line_error(capsys, ["convert", str(truncated), str(tmp_path / "y")])
    assert main(["verify", str(truncated)]) == 1
    assert "unreadable" in capsys.readouterr().out


def test_verify_exits_1_on_a_bit_flip(dataset: Path, capsys: pytest.CaptureFixture[str]) -> None:
    f = dataset / "episodes" / "ep-3.mcap"
    with open(f, "rb") as fh:
        chunk = make_reader(fh).get_summary().chunk_indexes[0]  # type: ignore[union-attr]
    data = bytearray(f.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0x40
    f.write_bytes(bytes(data))
    assert main(["verify", str(dataset)]) == 1
    out = capsys.readouterr().out
    assert "ep-3" in out and "ep-3.mcap" in out and "damaged: 1 problems" in out
    assert main(["stats", str(dataset)]) == 0  # the index still lists it: stats need no arrays
    capsys.readouterr()
    _one_line_error(capsys, ["convert", str(dataset), str(dataset.parent / "c.h5")])


def test_tampered_lengths_give_one_line_errors(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import h5py

    h5 = tmp_path / "t.h5"
    assert main(["convert", str(dataset), str(h5)]) == 0
    with h5py.File(h5, "a") as f:
        f["index/step_offset"][2] += 1  # episodes 1 and 2 now disagree with their index rows
    capsys.readouterr()
    assert "index" in _one_line_error(capsys, ["convert", str(h5), str(tmp_path / "u")])
    assert main(["verify", str(h5)]) == 1
    lines = (dataset / "index.jsonl").read_text().splitlines()
    row = json.loads(lines[0])
    row["length"] += 5
    (dataset / "index.jsonl").write_text("\n".join([json.dumps(row), *lines[1:]]) + "\n")
    capsys.readouterr()
    assert "ep-0" in _one_line_error(capsys, ["convert", str(dataset), str(tmp_path / "v.h5")])
    assert main(["verify", str(dataset)]) == 1
    assert "mismatch" in capsys.readouterr().out
