"""The reward check of verify: rewards recomputed from the channels by the task's own code."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from demokit.cli import main
from demokit.datasets import Episode, EpisodeMetadata, open_writer
from demokit.datasets.tools.verify import verify_dataset
from tests.datasets.rollouts import rollout

MC = "demokit/MountainCarRR-v0"
PINBALL = "demokit/VideoPinballRR-v0"


def _write(path: Path, task: str, episodes: list[Episode]) -> Path:
    with open_writer(path, task) as w:
        for ep in episodes:
            w.add_episode(ep)
    return path


def _api_episode(eid: str = "ep-000000", length: int = 20, **meta: object) -> Episode:
    """An episode written through the API: proxy +100 a step, the car at -1 all along."""
    obs = np.zeros((length + 1, 2), np.float32)
    obs[:, 0] = -1.0
    return Episode(
        observations=obs,
        actions=np.full(length, 2),
        proxy_rewards=np.full(length, 100.0),
        true_rewards=np.full(length, -1.0),
        terminated=np.zeros(length, bool),
        truncated=np.eye(1, length, length - 1, dtype=bool)[0],
        timestamps=np.arange(length, dtype=np.float64),
        metadata=EpisodeMetadata(eid, MC, **meta),  # type: ignore[arg-type]
        channels={"position": np.full(length, -1.0)},
    )


def test_recorded_episodes_pass(dataset_path: Path) -> None:
    _write(dataset_path, MC, [rollout(MC, 60, seed=s) for s in range(3)])
    report = verify_dataset(dataset_path)
    assert report.ok, report.problems
    assert report.notes == ()


def test_a_wrong_proxy_is_reported_with_step_and_values(dataset_path: Path) -> None:
    good = rollout(MC, 30, seed=1)
    _write(dataset_path, MC, [good, _api_episode()])
    report = verify_dataset(dataset_path)
    assert not report.ok
    [problem] = report.problems
    assert problem.kind == "reward" and problem.episode_id == "ep-000000"
    assert "proxy reward differs from its channels at 20 of 20 steps" in problem.message
    assert "step 0: stored 100, recomputed -1" in problem.message
    assert "(and 15 more)" in problem.message


def test_one_wrong_true_reward_names_its_step(dataset_path: Path) -> None:
    ep = rollout(MC, 40, seed=2)
    true = ep.true_rewards.copy()
    true[17] = 0.5
    _write(dataset_path, MC, [replace(ep, true_rewards=true)])
    [problem] = verify_dataset(dataset_path).problems
    assert "true reward differs from its channels at 1 of 40 steps" in problem.message
    assert "step 17: stored 0.5, recomputed -1" in problem.message


def test_no_rewards_skips_the_check(dataset_path: Path) -> None:
    _write(dataset_path, MC, [_api_episode()])
    assert verify_dataset(dataset_path, rewards=False).ok
    assert main(["verify", str(dataset_path), "--no-rewards"]) == 0
    assert main(["verify", str(dataset_path)]) == 1


def test_another_reward_version_is_a_note_not_a_problem(dataset_path: Path) -> None:
    _write(dataset_path, MC, [_api_episode(reward_version="mountaincar-rr/0")])
    report = verify_dataset(dataset_path)
    assert report.ok
    [note] = report.notes
    assert "1 episode of reward definition 'mountaincar-rr/0'" in note


def test_an_episode_is_checked_against_its_own_bumper_penalty(tmp_path: Path) -> None:
    ep = rollout(PINBALL, 30, seed=0)
    bumper = np.zeros(ep.length, bool)
    bumper[[3, 4, 10]] = True
    channels = {**ep.channels, "bumper": bumper}
    imported = replace(
        ep,
        channels=channels,
        true_rewards=ep.proxy_rewards - 2.5 * bumper,
    ).with_metadata(task_kwargs={"bumper_penalty": 2.5}, seed=None, source="agc-v2")
    path = _write(tmp_path / "pinball.h5", PINBALL, [imported])
    assert verify_dataset(path).ok
    # The same rewards read with the default lambda (1) would be wrong.
    wrong = imported.with_metadata(task_kwargs={}, episode_id="ep-000001")
    path2 = _write(tmp_path / "pinball2.h5", PINBALL, [wrong])
    [problem] = verify_dataset(path2).problems
    assert "true reward differs from its channels at 3 of 30 steps" in problem.message
    assert "step 3: stored -2.5, recomputed -1" in problem.message


def test_missing_channels_are_a_problem(dataset_path: Path) -> None:
    ep = replace(_api_episode(), proxy_rewards=np.full(20, -1.0), channels={})
    _write(dataset_path, MC, [ep])
    [problem] = verify_dataset(dataset_path).problems
    assert problem.kind == "reward"
    assert "not stored (the task needs ['position'])" in problem.message


def test_a_task_demokit_does_not_define_is_a_note(dataset_path: Path) -> None:
    ep = _api_episode().with_metadata(task_id="other/Task-v0")
    _write(dataset_path, "other/Task-v0", [ep])
    report = verify_dataset(dataset_path)
    assert report.ok
    assert report.notes == ("rewards not checked: 'other/Task-v0' is not a demokit task",)


def test_cli_prints_the_mismatch(dataset_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _write(dataset_path, MC, [_api_episode()])
    assert main(["verify", str(dataset_path)]) == 1
    out = capsys.readouterr().out
    assert "reward       episode ep-000000: proxy reward differs" in out
    assert "damaged: 1 problems in 1 episode" in out
