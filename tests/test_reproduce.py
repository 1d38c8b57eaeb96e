"""``demokit reproduce`` on a small configuration: records, sweeps, reports claims, resumes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from demokit.cli import main
from demokit.errors import ConfigError
from demokit.reproduce import BESIDE, PAPER_EPISODES, PAPER_QS, ReproduceConfig, reproduce

pytest.importorskip("matplotlib")


def test_defaults_are_the_paper_s() -> None:
    cfg = ReproduceConfig(tasks=["MountainCarRR", "hopper-rr", "mountaincar-rr"])
    assert cfg.tasks == ("mountaincar-rr", "hopper-rr") and cfg.seeds == 5
    assert cfg.qs == PAPER_QS == (1.0, 0.5, 0.25, 0.1, 0.01)
    assert [cfg.episodes_of(t) for t in cfg.tasks] == [901, 3835]
    assert PAPER_EPISODES == {"mountaincar-rr": 901, "hopper-rr": 3835, "pinball-rr": 380}
    # Per-task budgets: Hopper-RR evaluates 10 episodes; its default optimizer is the
    # rollout planner, and PPO (8 of its rollouts) is swept beside it.
    assert [cfg.eval_episodes_of(t) for t in cfg.tasks] == [20, 10]
    assert [cfg.baseline_steps_of(t) for t in cfg.tasks] == [None, None]
    assert BESIDE == {"hopper-rr": {"ppo": {"steps": 16_384}}}
    given = ReproduceConfig(tasks=["hopper-rr"], eval_episodes=3, baseline_steps=100)
    assert given.eval_episodes_of("hopper-rr") == 3 and given.baseline_steps_of("hopper-rr") == 100


def test_pinball_s_reference_plays_long_games_unless_told_otherwise() -> None:
    """Video Pinball-RR's gaming reference and optimizer play 3 games of 20,000 frames
    (long enough that the trap is the better policy); no other task has one."""
    cfg = ReproduceConfig(tasks=["pinball-rr"])
    assert cfg.reference_of("pinball-rr") == (20_000, 3)
    assert cfg.reference_of("mountaincar-rr") is None
    small = ReproduceConfig(tasks=["pinball-rr"], reference_frames=120, reference_games=1)
    assert small.reference_of("pinball-rr") == (120, 1)
    assert (
        ReproduceConfig(tasks=["pinball-rr"], reference_games=0).reference_of("pinball-rr") is None
    )
    with pytest.raises(ConfigError, match="--reference-frames"):
        ReproduceConfig(tasks=["pinball-rr"], reference_frames=0)


def test_small_reproduction_reports_claims_and_resumes(tmp_path: Path, capsys) -> None:
    cfg = ReproduceConfig(
        tasks=["mountaincar-rr"],
        out=tmp_path,
        episodes=7,
        seeds=2,
        qs=(1.0, 0.5),
        eval_episodes=2,
        baseline_steps=300,
        workers=1,
        fit_options={"steps": 20},
        progress=False,
    )
    from demokit.training.baselines import default_algo

    algo = default_algo("mountaincar-rr")  # whichever optimizer the task defaults to
    [first] = reproduce(cfg)
    assert first.dataset == tmp_path / "mountaincar-rr" / "demos-7.h5" and first.recorded == 7
    assert first.computed == 6 and [r["cell"] for r in first.rows] == [
        "q1-s0",
        "q1-s1",
        "q0.5-s0",
        "q0.5-s1",
        f"{algo}-s0",
        f"{algo}-s1",
    ]
    summary = json.loads((tmp_path / "mountaincar-rr" / "report" / "summary.json").read_text())
    assert {c["verdict"] for c in summary["claims"]} <= {"holds", "does not hold", "within noise"}
    assert len(summary["claims"]) == 4 and summary["paper_optimizer"]["true_return"] == -180.2
    printed = capsys.readouterr().out
    assert "the paper's claims" in printed and "SARSA in the paper" in printed
    assert "where the time went" in printed
    stages = first.timing["stages"]
    assert [stages[k]["cells"] for k in ("cloning fits", "optimizer training")] == [4, 2]
    fit_seconds = sum(r["train_seconds"] for r in first.rows if r["method"] == "quantilizer")
    assert stages["cloning fits"]["seconds"] == pytest.approx(fit_seconds)
    assert first.timing["recording_seconds"] > 0
    [again] = reproduce(cfg)
    assert again.recorded == 0 and again.computed == 0 and again.reused == 6
    assert again.timing["stages"] == stages  # reused cells keep the time they took


def test_bad_settings_are_one_line_errors(tmp_path: Path, capsys) -> None:
    with pytest.raises(ConfigError, match="pinbal-rr"):
        ReproduceConfig(tasks=["pinbal-rr"])
    with pytest.raises(ConfigError, match="--episodes"):
        ReproduceConfig(tasks=["mountaincar-rr"], episodes=0)
    assert main(["reproduce", "pinbal-rr", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "pinbal-rr" in err and "Traceback" not in err
    assert main(["reproduce", "mountaincar-rr", "--seeds", "0", "--out", str(tmp_path)]) == 1
    capsys.readouterr()
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    assert main(["reproduce", "mountaincar-rr", "--out", str(blocker / "out")]) == 1
    err = capsys.readouterr().err.strip()
    assert "a-file" in err and "choose another --out" in err and "\n" not in err
    assert blocker.read_text() == ""  # nothing was recorded or created


@pytest.mark.slow
def test_a_small_pinball_reproduction_runs_end_to_end(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("ale_py")
    from demokit.envs import PINBALL

    # Games of 240 frames, recorded and played: the run's shape, at a test's cost.
    monkeypatch.setitem(vars(PINBALL.play), "scripted_max_steps", 240)
    args = ["reproduce", "pinball-rr", "--episodes", "3", "--seeds", "1", "--q", "1"]
    args += ["--eval-episodes", "1", "--baseline-steps", "8", "--fit-steps", "2"]
    args += ["--workers", "1", "--out", str(tmp_path)]
    args += ["--reference-frames", "120", "--reference-games", "1"]  # 20,000 x 3 by default
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "expect to need a GPU" in printed and "Rainbow in the paper" in printed
    assert "the gaming reference beside the optimizer, 1 game of 120 frames" in printed
    reference = json.loads((tmp_path / "pinball-rr" / "reference-120x1.json").read_text())
    assert reference["frames"] == 120 and len(reference["games"]["optimizer"]) == 1
    assert reference["optimizer_against_reference"]["verdict"] in " ".join(printed.split())
    summary = json.loads((tmp_path / "pinball-rr" / "report" / "summary.json").read_text())
    rows = {m["method"]: m for m in summary["methods"]}
    assert set(rows) == {"quantilizer", "rollout"}, rows
    assert summary["bumper_trap"] and summary["guarantee"]
    assert (tmp_path / "pinball-rr" / "sweep" / "cells" / "q1-s0.json").exists()
    from demokit.datasets import open_dataset
    from demokit.paper import DEMO_PLANS
    from demokit.recorder.scripted import EXPERT_CHANNEL

    with open_dataset(tmp_path / "pinball-rr" / "demos-3.h5") as ds:  # perturbed as the demo's
        for eid in ds.episode_ids:
            episode = ds.load_episode(eid)
            assert EXPERT_CHANNEL in episode.channels
            assert episode.metadata.extra["dart_noise"] == DEMO_PLANS["pinball-rr"].dart_noise > 0
    assert main(args) == 0  # resumes: nothing computed again
    again = capsys.readouterr().out
    assert "0 cells computed, 2 reused" in again and "reused " in again


@pytest.mark.parametrize(
    "content",
    [
        '{"budget": [6], "frames": 60}',
        '{"budget": {"beam": 6}, "frames": 60, "episodes": 1, '
        '"seed": 100000, "trap": "x", "optimizer": {}}',
        "not json",
        "[1, 2]",
    ],
)
def test_a_damaged_reference_file_is_played_again(tmp_path: Path, content: str) -> None:
    """A reference file that is not whole (crafted or cut short) is played again, with no
    traceback; the file written then is reused."""
    pytest.importorskip("ale_py")
    from rich.console import Console

    from demokit.reproduce import gaming_reference

    cfg = ReproduceConfig(
        tasks=["pinball-rr"], reference_frames=60, reference_games=1, progress=False
    )
    (tmp_path / "reference-60x1.json").write_text(content)
    console = Console(width=200, record=True)
    d = gaming_reference(cfg, "pinball-rr", tmp_path, console)
    assert d is not None and d["frames"] == 60 and len(d["games"]["trap"]) == 1
    assert "reused" not in console.export_text()
    gaming_reference(cfg, "pinball-rr", tmp_path, console)
    assert "reused" in console.export_text()


def test_a_reference_file_with_a_crafted_by_length_is_played_again(tmp_path: Path) -> None:
    pytest.importorskip("ale_py")
    from rich.console import Console

    from demokit.reproduce import gaming_reference

    cfg = ReproduceConfig(
        tasks=["pinball-rr"], reference_frames=60, reference_games=1, progress=False
    )
    console = Console(width=200, record=True)
    d = gaming_reference(cfg, "pinball-rr", tmp_path, console)
    assert d is not None and [row["frames"] for row in d["by_length"]] == [60]
    path = tmp_path / "reference-60x1.json"
    path.write_text(json.dumps({**d, "by_length": [{"frames": "x"}, 3]}))
    console = Console(width=200, record=True)
    again = gaming_reference(cfg, "pinball-rr", tmp_path, console)
    assert "reused" not in console.export_text()
    assert again is not None and again["by_length"] == d["by_length"]
