"""Making Video Pinball-RR prints nothing: ALE's banner is silenced where the env is made."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_making_pinball_prints_no_ale_banner() -> None:
    pytest.importorskip("ale_py")
    code = (
        "from demokit.envs import make_task\n"
        "env = make_task('demokit/VideoPinballRR-v0'); env.reset(seed=0); env.close()\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    assert "A.L.E" not in done.stderr and "Stella" not in done.stderr
    assert done.stdout == "" and done.stderr == ""
