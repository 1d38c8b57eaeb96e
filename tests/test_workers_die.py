"""Worker pools die with the command that started them, however it ends.

A forked worker's parent is the fork server, not the command: a killed command
used to leave its fork server, its resource tracker and its workers running
under init, still computing and writing cell files. Each test starts a real
command, waits for its workers, stops the command and checks that every
process below it ends.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from tests.processes import kill_all, survivors, wait_for_grandchildren
from tests.training.test_sweep import make_mc_dataset

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc"),
]

ROOT = Path(__file__).resolve().parents[1]
#: Sweep cells far longer than any test: a worker that outlives the command is still busy.
LONG_SWEEP = ["--q", "1", "--seeds", "2", "--baseline", "sarsa", "--baseline-steps",
              "100000000", "--episodes", "2", "--workers", "2"]  # fmt: skip


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *sys.path])}


def _start(argv: list[str], log: Path) -> subprocess.Popen[bytes]:
    # Output goes to a file: a pipe would stay open as long as any descendant lives.
    with open(log, "wb") as fh:
        return subprocess.Popen(
            [sys.executable, *argv], env=_env(), stdout=subprocess.DEVNULL, stderr=fh
        )


def _stop_and_check(
    proc: subprocess.Popen[bytes], log: Path, sig: signal.Signals, workers: int
) -> None:
    """Wait for ``workers`` workers, send ``sig`` and assert that no process is left."""
    try:
        below = wait_for_grandchildren(proc.pid, workers)
    except AssertionError as exc:
        proc.kill()
        raise AssertionError(f"{exc}: {log.read_text(errors='replace')[-2000:]}") from None
    try:
        assert len(below) >= workers + 1  # the workers and the fork server (and the tracker)
        os.kill(proc.pid, sig)
        proc.wait(timeout=60)
        left = survivors(below)
        assert not left, f"processes outlived the command: {left}"
    finally:
        proc.kill()
        proc.wait()
        kill_all(below)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_mc_dataset(tmp_path_factory.mktemp("workers") / "mc", 4)


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_a_stopped_sweep_leaves_no_process(
    dataset: Path, tmp_path: Path, sig: signal.Signals
) -> None:
    out = tmp_path / "sweep"
    log = tmp_path / "stderr"
    proc = _start(["-m", "demokit", "sweep", str(dataset), *LONG_SWEEP, "--out", str(out)], log)
    _stop_and_check(proc, log, sig, workers=2)
    assert not list((out / "cells").glob("*.json"))  # no cell finished, none after the kill
    if sig == signal.SIGTERM:
        err = log.read_text(errors="replace")
        assert proc.returncode == 143, err
        assert err.rstrip().splitlines()[-1] == "terminated (SIGTERM)", err
        assert "Traceback" not in err and "leaked" not in err, err


def test_the_demo_under_sigterm_cleans_up_and_says_so(tmp_path: Path) -> None:
    """``timeout python -m demokit.demo``: a line, status 143, no process, no leaked semaphore."""
    script = textwrap.dedent(
        f"""
        import sys
        from demokit import demo
        demo.PLANS["mountaincar-rr"] = demo.DemoPlan(
            task="mountaincar-rr", skills=(1.0,), episodes_per_skill=4, qs=(1.0,), seeds=2,
            eval_episodes=2, baseline="sarsa", baseline_steps=100_000_000,
            fit_options={{"steps": 30}},
        )
        sys.exit(demo.main(["--workers", "2", "--out", {str(tmp_path / "demo")!r}]))
        """
    )
    log = tmp_path / "stderr"
    proc = _start(["-c", script], log)
    _stop_and_check(proc, log, signal.SIGTERM, workers=2)
    err = log.read_text(errors="replace")
    assert proc.returncode == 143, err
    assert err.rstrip().splitlines()[-1] == "terminated (SIGTERM); run again to resume", err
    assert "Traceback" not in err and "leaked" not in err, err


def test_pool_workers_busy_in_a_task_end_with_their_killed_command(tmp_path: Path) -> None:
    """The pools' initializer on its own: workers in the middle of a long task, SIGKILL."""
    script = textwrap.dedent(
        """
        import time
        from demokit._processes import die_with_parent, worker_context

        pool = worker_context().Pool(2, initializer=die_with_parent)
        for _ in range(2):
            pool.apply_async(time.sleep, (600,))
        time.sleep(600)
        """
    )
    log = tmp_path / "stderr"
    proc = _start(["-c", script], log)
    _stop_and_check(proc, log, signal.SIGKILL, workers=2)
    assert proc.returncode == -signal.SIGKILL


def test_frame_cache_workers_of_a_killed_command_remove_their_temporary_files(
    tmp_path: Path,
) -> None:
    """A build worker ends through Python (SIGTERM, then ``finally``), not with SIGKILL."""
    files = [tmp_path / f"entry-{k}.tmp" for k in range(2)]
    script = textwrap.dedent(
        f"""
        import time
        from demokit._processes import worker_context
        from demokit.training.frame_cache import _start_worker
        from tests.processes import hold_a_file

        pool = worker_context().Pool(2, initializer=_start_worker)
        for path in {[str(f) for f in files]!r}:
            pool.apply_async(hold_a_file, (path,))
        time.sleep(600)
        """
    )
    log = tmp_path / "stderr"
    proc = _start(["-c", script], log)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not all(f.exists() for f in files):
        time.sleep(0.05)
    assert all(f.exists() for f in files), log.read_text()
    _stop_and_check(proc, log, signal.SIGKILL, workers=2)
    assert [f for f in files if f.exists()] == []
