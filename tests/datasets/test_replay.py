"""verify --replay: episodes re-simulated from their seed and actions."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from demokit.cli import main
from demokit.datasets import Episode, open_writer
from demokit.datasets.tools.replay_check import replay_episode
from demokit.datasets.tools.verify import verify_dataset
from tests.datasets.rollouts import rollout

MC = "demokit/MountainCarRR-v0"


def _write(path: Path, task: str, episodes: list[Episode]) -> Path:
    with open_writer(path, task) as w:
        for ep in episodes:
            w.add_episode(ep)
    return path


def _other_action(ep: Episode, t: int) -> Episode:
    actions = ep.actions.copy()
    actions[t] = (actions[t] + 1) % 3
    return replace(ep, actions=actions)


@pytest.mark.parametrize("workers", [1, 2])
def test_recorded_episodes_replay(dataset_path: Path, workers: int) -> None:
    episodes = [rollout(MC, 80, seed=s) for s in range(6)]
    episodes[4] = _other_action(episodes[4], 25)
    _write(dataset_path, MC, episodes)
    report = verify_dataset(dataset_path, replay=True, workers=workers)
    [problem] = report.problems
    assert problem.kind == "replay" and problem.episode_id == "ep-000004"
    assert problem.message.startswith("replay diverges at step 25: observation differs by up to")


def test_imported_episodes_are_counted_not_replayed(dataset_path: Path) -> None:
    ep = rollout(MC, 30, seed=0).with_metadata(seed=None, source="agc-v2")
    _write(dataset_path, MC, [ep, rollout(MC, 30, seed=1)])
    report = verify_dataset(dataset_path, replay=True, workers=1)
    assert report.ok
    assert report.notes == ("not replayed: 1 episode, no seed (imported data)",)


def test_a_wrong_seed_diverges_at_the_reset() -> None:
    ep = rollout(MC, 20, seed=0).with_metadata(seed=1)
    message = replay_episode(ep)
    assert message == "replay diverges at the reset observation: the seed does not give it"


def test_an_episode_longer_than_its_replay() -> None:
    ep = rollout(MC, 20, seed=0)
    trunc = ep.truncated.copy()
    trunc[9] = True
    assert replay_episode(replace(ep, truncated=trunc)) == (
        "replay diverges at step 9: truncated stored True, replayed False"
    )


def test_hopper_replays() -> None:
    ep = rollout("hopper-rr", 30, seed=4)
    assert replay_episode(ep) is None
    assert "diverges" in str(replay_episode(replace(ep, actions=ep.actions[::-1].copy())))


def test_pinball_with_sticky_actions_replays() -> None:
    ep = rollout("pinball-rr", 60, seed=2, repeat_action_probability=0.25, frameskip=2)
    assert replay_episode(ep) is None
    assert replay_episode(ep) is None  # a second time, on the kept emulator
    proxy = ep.proxy_rewards.copy()
    proxy[7] += 10
    assert replay_episode(replace(ep, proxy_rewards=proxy)) == (
        "replay diverges at step 7: proxy stored 10, replayed 0"
    )


def test_cli_replay(dataset_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _write(dataset_path, MC, [rollout(MC, 30, seed=0)])
    assert main(["verify", str(dataset_path), "--replay", "--workers", "1"]) == 0
    assert main(["verify", str(dataset_path), "--replay", "--workers", "0"]) == 1
    assert "Expected --workers >= 1, got 0" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("sig", ["SIGKILL", "SIGINT"])
def test_replay_workers_die_with_the_command(tmp_path: Path, sig: str) -> None:
    import contextlib
    import os
    import signal
    import subprocess
    import sys
    import time

    import psutil

    base = rollout(MC, 3000, seed=0, time_limit=10_000)  # random play: no flag reached
    # Enough replay work that the command is still running when the signal comes, even
    # when its workers are slow to start on a loaded machine.
    copies = [base.with_metadata(episode_id=f"ep-{k:06d}") for k in range(120)]
    path = _write(tmp_path / "mc.h5", MC, copies)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    cmd = [sys.executable, "-m", "demokit", "verify", str(path), "--replay", "--workers", "2"]
    # A shell's background job inherits SIGINT ignored; the command must see it as a user would.
    proc = subprocess.Popen(
        cmd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    parent = psutil.Process(proc.pid)
    deadline = time.monotonic() + 60
    workers: list[psutil.Process] = []
    while time.monotonic() < deadline and proc.poll() is None:
        # Workers are forked by the fork server, a child of the command.
        workers = []
        for p in parent.children(recursive=True):
            with contextlib.suppress(psutil.NoSuchProcess):
                if p.ppid() != proc.pid:
                    workers.append(p)
        if len(workers) >= 2:
            break
        time.sleep(0.05)
    assert len(workers) >= 2, "the replay finished before its workers were seen"
    everyone = parent.children(recursive=True)
    assert proc.poll() is None, "the replay finished before the signal could be sent"
    os.kill(proc.pid, getattr(signal, sig))
    proc.communicate(timeout=30)
    _, alive = psutil.wait_procs(everyone, timeout=15)
    assert alive == []
    if sig == "SIGINT":
        assert proc.returncode == 130


@pytest.mark.parametrize(
    ("task", "kwargs"),
    [("mountaincar-rr", {}), ("hopper-rr", {}), ("pinball-rr", {"frameskip": 4})],
    ids=["mc", "hopper", "pinball"],
)
def test_every_task_verifies_with_rewards_and_replay(
    tmp_path: Path, task: str, kwargs: dict[str, int]
) -> None:
    from demokit.envs import resolve_task

    episodes = [rollout(task, 40, seed=s, **kwargs) for s in range(2)]
    path = _write(tmp_path / "d.h5", resolve_task(task).id, episodes)
    report = verify_dataset(path, replay=True, workers=1)
    assert report.ok and report.notes == (), (report.problems, report.notes)
