"""``make demo TASK=pinball-rr`` on a tiny plan: games, clones, the planner, the bumper report."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from demokit.datasets import open_dataset
from demokit.demo import PLANS, DemoPlan, run_demo
from demokit.recorder.scripted import EXPERT_CHANNEL

pytest.importorskip("ale_py")
pytest.importorskip("matplotlib")


@pytest.mark.slow
def test_pinball_demo_reports_bumper_fractions_ball_maps_and_the_guarantee(
    tmp_path: Path, capsys
) -> None:
    frames = 120
    base = PLANS["pinball-rr"]
    plan = DemoPlan(
        task="pinball-rr",
        skills=(0.3, 0.6),
        episodes_per_skill=2,
        qs=(1.0, 0.5),
        seeds=1,
        eval_episodes=1,
        baseline_steps=2,
        fit_options={"steps": 2, "batch_size": 4},
        max_steps=frames,
        dart_noise=base.dart_noise,
        cache_frames=True,
        baseline_options={
            **base.baseline_options,
            "rollouts": 2,
            "horizon": 32,
            "task_kwargs": {
                **base.baseline_options["task_kwargs"],
                "max_num_frames_per_episode": frames,
            },
        },
    )
    out = run_demo("pinball-rr", tmp_path, workers=1, plan=plan)
    assert out["stats"]["episodes"] == 4
    with open_dataset(tmp_path / "pinball-rr" / "pinball-rr-demos") as ds:  # perturbed (DART)
        assert base.dart_noise > 0
        assert all(f"channel:{EXPERT_CHANNEL}" in ds.array_names(e.episode_id) for e in ds.episodes)
    assert [r["cell"] for r in out["rows"]] == ["q1-s0", "q0.5-s0", "rollout-s0"]
    for r in out["rows"]:  # every policy played a game of the recorded length
        assert r["length_mean"] == (frames if r["method"] == "quantilizer" else frames // 4)
        assert 0.0 <= r["bumper_fraction_mean"] <= 1.0
    report = tmp_path / "pinball-rr" / "report"
    assert (report / "ball_map.png").is_file()
    summary = json.loads((report / "summary.json").read_text())
    labels = [e["label"] for e in summary["bumper_trap"]["bumper_fraction"]]
    assert labels == ["demonstrations", "imitation", "0.5-quantilizer", "rollout planner"]
    assert summary["guarantee"] is not None  # the implicit loss is never negative here
    assert summary["paper_optimizer"]["algo"] == "Rainbow"
    table = (report / "table.md").read_text()
    assert "## The bumper trap" in table and "## The quantilizer's guarantee" in table
    printed = capsys.readouterr().out
    assert "4 episodes preprocessed into the frame cache" in printed  # before the sweep
    assert "the bumper trap" in printed and "rollout planner" in printed
    assert "the quantilizer's guarantee" in printed
