"""Without the ``train`` extra (no torch), the dataset commands work and training ones say so.

Each command runs in a fresh interpreter in which ``import torch`` fails as it does
where torch is not installed.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: Runs the command line with every import of torch failing as an absent package's does.
WITHOUT_TORCH = """
import sys

class NoTorch:
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)

sys.meta_path.insert(0, NoTorch())
from demokit.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _demokit(tmp_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "SDL_VIDEODRIVER": "dummy"}
    return subprocess.run(
        [sys.executable, "-c", WITHOUT_TORCH, *args],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_dataset_commands_need_no_torch(tmp_path: Path) -> None:
    args = ["record", "mountaincar-rr", "--agent", "scripted", "--episodes", "2", "--out", "mc"]
    steps = [
        args,
        ["stats", "mc"],
        ["verify", "mc"],
        ["verify", "--replay", "mc", "--workers", "1"],
        ["convert", "mc", "mc.h5"],
        ["tasks"],
        ["fit", "--help"],
    ]
    for step in steps:
        done = _demokit(tmp_path, *step)
        assert done.returncode == 0, (step, done.stderr)
    assert (tmp_path / "mc.h5").is_file()


@pytest.mark.parametrize(
    "args",
    [
        ["fit", "mc", "--q", "0.5", "--out", "p.pt"],
        ["baseline", "mountaincar-rr", "--out", "b.pt"],
    ],
)
def test_training_commands_name_the_extra(tmp_path: Path, args: list[str]) -> None:
    record = ["record", "mountaincar-rr", "--agent", "scripted", "--episodes", "2", "--out", "mc"]
    assert _demokit(tmp_path, *record).returncode == 0
    done = _demokit(tmp_path, *args)
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert lines == [
        "error: Expected the optional package 'torch' to be importable, got it missing; "
        "install it with: pip install 'demokit[train]'"
    ]
    assert not (tmp_path / args[-1]).exists()
