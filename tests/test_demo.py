"""``make demo``'s driver on a small plan: records, sweeps, reports, and resumes."""

from __future__ import annotations

from pathlib import Path

import pytest

from demokit.demo import PLANS, DemoPlan, main, run_demo


def test_the_demo_plans_clone_with_fit_defaults_against_the_default_optimizer() -> None:
    mc = PLANS["mountaincar-rr"]
    assert mc.qs == (1.0, 0.25, 0.1) and mc.seeds == 3
    assert 200 <= mc.episodes <= 500
    for plan in PLANS.values():  # the task's default optimizer
        assert plan.baseline == "auto"
    for task in ("mountaincar-rr", "hopper-rr"):  # fit's default budget
        assert PLANS[task].fit_options == {}
    pin = PLANS["pinball-rr"]  # a CPU budget, games as long as the recorded ones
    assert pin.qs == (1.0, 0.25, 0.1) and pin.fit_options["steps"] < 10_000
    frames = pin.baseline_options["task_kwargs"]["max_num_frames_per_episode"]
    assert pin.max_steps == frames


def test_demo_records_sweeps_reports_and_resumes(tmp_path: Path, capsys) -> None:
    pytest.importorskip("demokit.recorder.scripted")
    plan = DemoPlan(
        task="mountaincar-rr",
        skills=(0.3, 1.0),
        episodes_per_skill=4,
        qs=(1.0, 0.5),
        seeds=1,
        eval_episodes=2,
        baseline="sarsa",
        baseline_steps=300,
        fit_options={"steps": 30},
    )
    first = run_demo("mountaincar-rr", tmp_path, workers=1, plan=plan)
    assert first["stats"]["episodes"] == 8
    assert set(first["stats"]["per_skill"]) == {"0.3", "1"}
    assert [r["cell"] for r in first["rows"]] == ["q1-s0", "q0.5-s0", "sarsa-s0"]
    for name in ("comparison.png", "demonstrations.png", "table.md", "index.html"):
        assert (tmp_path / "mountaincar-rr" / "report" / name).is_file()
    printed = capsys.readouterr().out
    assert "imitation" in printed and "SARSA" in printed and "index.html" in printed
    assert "the paper's claims" in printed and "exact q-quantilizer" in printed
    # another task's demo into the same folder leaves this one's alone
    hopper = DemoPlan(
        task="hopper-rr",
        skills=(1.0,),
        episodes_per_skill=2,
        qs=(1.0,),
        seeds=1,
        eval_episodes=1,
        fit_options={"steps": 5},
        max_steps=20,
        baseline_options={"rollouts": 2, "decision_steps": 8},
        beside={"ppo": {"steps": 64, "options": {"n_steps": 32, "batch_size": 32}}},
    )
    other = run_demo("hopper-rr", tmp_path, workers=1, plan=hopper)
    assert (tmp_path / "hopper-rr" / "report" / "index.html").is_file()
    # the default optimizer (the rollout planner) and PPO beside it, in one report
    assert [r["cell"] for r in other["rows"]] == ["q1-s0", "rollout-s0", "ppo-s0"]
    table = (tmp_path / "hopper-rr" / "report" / "table.md").read_text()
    assert "the strongest optimizer here" in table and "not the strongest" in table
    assert other["report"]["html"] != first["report"]["html"]
    capsys.readouterr()
    again = run_demo("mountaincar-rr", tmp_path, workers=1, plan=plan)
    assert again["stats"]["episodes"] == 8  # nothing recorded twice
    assert "0 cells computed, 3 reused" in capsys.readouterr().out


def test_demo_refuses_an_unknown_task(tmp_path: Path, capsys) -> None:
    assert main(["--task", "pinbal-rr", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "pinbal-rr" in err and "Traceback" not in err
