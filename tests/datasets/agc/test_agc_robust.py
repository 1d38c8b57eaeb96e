"""import-agc under kills, re-runs, --limit, --json and logs: nothing lost or left behind."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from demokit.cli import main
from demokit.datasets import open_dataset, open_writer
from demokit.datasets.agc import ImportConfig, episode_id_for, import_agc
from tests.datasets.agc.conftest import Tree, shifted_palette, write_screens, write_text

pytest.importorskip("ale_py")

ROWS = 400  # long enough for a kill to land inside an episode


@pytest.fixture(scope="module")
def long_tree(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One release folder of three long Video Pinball trajectories."""
    from demokit.envs.bumper import emulator_samples

    root = tmp_path_factory.mktemp("long") / "atari_v2_release"
    pool, _ = emulator_samples(64, seed=5, planted_fraction=0.4)
    rng = np.random.default_rng(1)
    for traj_id in range(3):
        frames = pool[rng.integers(0, len(pool), ROWS)]
        rewards = np.where(rng.random(ROWS) < 0.1, 100, 0)
        rewards[:4] = 0
        terminal = np.zeros(ROWS, bool)
        terminal[-1] = True
        write_text(root / "trajectories" / "pinball" / f"{traj_id}.txt", 2000 + traj_id, rewards,
                   np.cumsum(rewards), terminal, rng.integers(0, 18, ROWS), "v2")  # fmt: skip
        write_screens(root / "screens" / "pinball" / str(traj_id), frames, shifted_palette())
    return root


def _shm() -> set[str]:
    shm = Path("/dev/shm")
    return {p.name for p in shm.glob("demokit-agc-*")} if shm.is_dir() else set()


def _workers_of(pid: int) -> list[int]:
    """Decoding workers (spawned multiprocessing children) of process ``pid``."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmd = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        if int(fields[1]) == pid and b"spawn_main" in cmd:
            out.append(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _start(tree: Path, out: Path, *extra: str) -> subprocess.Popen[bytes]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    argv = [sys.executable, "-m", "demokit", "import-agc", str(tree), "--out", str(out),
            "--workers", "2", *extra]  # fmt: skip
    return subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _wait_for_episode_file(proc: subprocess.Popen[bytes], out: Path) -> list[int]:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        workers = _workers_of(proc.pid)
        if len(workers) == 2 and any((out / "episodes").glob("*.mcap")):
            return workers
        time.sleep(0.05)
    raise AssertionError(f"the import did not start ({proc.poll()}): {proc.stderr.read()!r}")


def _assert_complete(out: Path, n: int = 3) -> None:
    with open_dataset(out) as ds:
        assert sorted(ds.episode_ids) == [episode_id_for("v2", "pinball", i) for i in range(n)]
        for info in ds.episodes:
            assert info.metadata.status == "complete" and info.length == ROWS - 1
        assert ds.verify().ok


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_killed_import_leaves_no_worker_no_shm_and_a_rerun_completes(
    long_tree: Path, tmp_path: Path, sig: signal.Signals
) -> None:
    before = _shm()
    out = tmp_path / "out"
    proc = _start(long_tree, out)
    workers = _wait_for_episode_file(proc, out)
    os.kill(proc.pid, sig)
    proc.wait(30)
    if sig == signal.SIGTERM:
        assert proc.returncode == 143
        err = proc.stderr.read().decode()
        assert "Traceback" not in err
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.05)
    assert not [w for w in workers if _alive(w)], "a decoding worker outlived its parent"
    assert _shm() <= before
    if sig == signal.SIGTERM and out.exists():  # the open episode was discarded
        with open_dataset(out) as ds:
            assert all(i.metadata.status == "complete" for i in ds.episodes)
    rerun = _start(long_tree, out, "--json")
    stdout, stderr = rerun.communicate(timeout=300)
    assert rerun.returncode == 0, stderr
    summary = json.loads(stdout)
    assert summary["ok"] and summary["counts"]["imported"] + summary["counts"]["present"] == 3
    _assert_complete(out)
    assert _shm() <= before


@pytest.mark.slow
def test_a_killed_worker_is_a_one_line_error(long_tree: Path, tmp_path: Path) -> None:
    before = _shm()
    out = tmp_path / "out"
    proc = _start(long_tree, out)
    workers = _wait_for_episode_file(proc, out)
    os.kill(workers[0], signal.SIGKILL)
    _, err = proc.communicate(timeout=120)
    lines = [x for x in err.decode().splitlines() if x.strip() and not x.startswith("importing ")]
    assert proc.returncode == 1 and len(lines) == 1, err
    assert lines[0].startswith("error: ") and "decoding workers" in lines[0]
    assert not [w for w in workers if _alive(w)]
    assert _shm() <= before
    if out.exists():
        with open_dataset(out) as ds:  # nothing half-imported
            assert all(i.length == ROWS - 1 for i in ds.episodes) and not ds.problems


def test_rerun_replaces_a_salvaged_or_shorter_copy(long_tree: Path, tmp_path: Path) -> None:
    out = tmp_path / "out.h5"
    first = import_agc(ImportConfig(long_tree, out=out, workers=1, max_frames=50, limit=2))
    assert [r.episode_id for r in first.imported] == [
        episode_id_for("v2", "pinball", i) for i in range(2)
    ]
    assert first.rows[-1].trajectory.endswith("/1")  # the limit stopped the scan
    # Turn episode 0 into the fragment a killed run leaves: fewer steps, salvaged.
    eid = episode_id_for("v2", "pinball", 0)
    with open_writer(out, "demokit/VideoPinballRR-v0") as w:
        with open_dataset(out) as ds:
            ep = ds.load_episode(eid)
        w.remove_episodes([eid])
        cut = ep.length // 2
        fragment = type(ep)(
            observations=ep.observations[: cut + 1], actions=ep.actions[:cut],
            proxy_rewards=ep.proxy_rewards[:cut], true_rewards=ep.true_rewards[:cut],
            terminated=ep.terminated[:cut], truncated=ep.truncated[:cut],
            timestamps=ep.timestamps[:cut], channels={k: v[:cut] for k, v in ep.channels.items()},
            metadata=ep.metadata,
        ).with_metadata(status="salvaged")  # fmt: skip
        w.add_episode(fragment)
    again = import_agc(ImportConfig(long_tree, out=out, workers=1, max_frames=50, limit=2))
    assert [r.episode_id for r in again.imported] == [eid]
    assert again.imported[0].reason.startswith("replaced an interrupted copy")
    assert [r.episode_id for r in again.by_status("present")] == [
        episode_id_for("v2", "pinball", 1)
    ]
    with open_dataset(out) as ds:
        info = {i.episode_id: i for i in ds.episodes}[eid]
        assert info.length == 49 and info.metadata.status == "complete"
        redone = ds.load_episode(eid)
    for name in ("observations", "actions", "proxy_rewards", "true_rewards"):
        np.testing.assert_array_equal(getattr(redone, name), getattr(ep, name))
    full = import_agc(ImportConfig(long_tree, out=out, workers=1, max_frames=60))
    assert len(full.imported) == 3 and len(full.replaced) == 2  # 60 rows now, not 50
    assert all("50 rows by 60 rows" in r.reason for r in full.replaced)
    with open_dataset(out) as ds:
        assert sorted(i.length for i in ds.episodes) == [59, 59, 59] and ds.verify().ok


def test_cli_limit_json_lines_and_exit_status(
    long_tree: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    out = tmp_path / "out"
    argv = ["import-agc", str(long_tree), "--out", str(out), "--workers", "1",
            "--max-frames", "20", "--limit", "1", "--json"]  # fmt: skip
    monkeypatch.setattr("demokit._progress.HEARTBEAT_SECONDS", 0.0)  # a line at every update
    assert main(argv) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["counts"] == {"imported": 1, "present": 0, "filtered": 0, "skipped": 0}
    assert summary["rows"][0]["episode_id"] == episode_id_for("v2", "pinball", 0)
    assert "importing pinball (frames): 20/20 (100%)" in captured.err  # a log line, not a bar
    nothing = ["import-agc", str(long_tree), "--out", str(tmp_path / "none"), "--workers", "1",
               "--min-score", "1e9"]  # fmt: skip
    assert main(nothing) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: Expected at least one trajectory") and "3 filtered" in err[-1]
    assert not (tmp_path / "none").exists()
    assert main(["import-agc", str(long_tree), "--limit", "0"]) == 1
    assert "--limit >= 1" in capsys.readouterr().err


def test_the_python_example_of_the_docs_runs_as_a_script(agc_tree: Tree, tmp_path: Path) -> None:
    docs = (Path(__file__).parents[3] / "docs" / "agc.md").read_text()
    code = docs.split("```python\n", 1)[1].split("```", 1)[0]
    assert 'if __name__ == "__main__":' in code
    out = tmp_path / "pinball.h5"
    code = code.replace('"atari_v2_release"', repr(str(agc_tree.v2)))
    code = code.replace('"pinball.h5"', repr(str(out)))
    script = tmp_path / "example.py"
    script.write_text(code)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    done = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, timeout=300)
    assert done.returncode == 0, done.stderr.decode()
    assert "3 imported" in done.stdout.decode()
    with open_dataset(out) as ds:
        assert len(ds) == 3
