"""verify of a damaged dataset says what to do next, and doing it gives a sound dataset."""

from __future__ import annotations

import re
from pathlib import Path

import h5py
import pytest

import demokit
from demokit.cli import main
from tests.datasets.test_integrity import _three


def _damage(path: Path, backend: str) -> str:
    """Flip a bit of one episode's data; return its id."""
    if backend == "mcap":
        f = path / "episodes" / "ep-2.mcap"
        data = bytearray(f.read_bytes())
        data[len(data) // 2] ^= 0x10
        f.write_bytes(bytes(data))
        return "ep-2"
    with h5py.File(path, "r") as f:
        ds = f["data/true_rewards"]
        offset = ds.id.get_chunk_info(0).byte_offset + 200 * 8
    data = bytearray(path.read_bytes())
    data[offset + 3] ^= 0x01
    path.write_bytes(bytes(data))
    return "ep-1"


@pytest.mark.parametrize("backend", ["mcap", "hdf5"])
def test_verify_says_how_to_remove_the_damaged_episode_then_repair(
    backend: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / ("d" if backend == "mcap" else "d.h5")
    _three(path, backend)
    bad = _damage(path, backend)
    assert main(["verify", str(path)]) == 1
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last.startswith("next: remove the damaged episodes")
    assert f"demokit verify --repair {path}" in last and f"remove_episodes(['{bad}'])" in last
    snippet = re.search(r"in Python, (with .*?\))(?:;|$)", last)
    assert snippet is not None
    exec(snippet.group(1), {"demokit": demokit})  # the advice, followed as given
    assert main(["verify", "--repair", str(path)]) == 0
    out = capsys.readouterr().out
    assert "ok: 2 episodes verified" in out
