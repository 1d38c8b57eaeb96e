"""``demokit optimum pinball-rr``: games through the executors sweeps use, the default
optimizer beside the gaming reference, means with their standard errors."""

from __future__ import annotations

import math
from dataclasses import asdict, replace

import pytest

from demokit.errors import ConfigError
from demokit.training.baselines.optimum import (
    OptimumConfig,
    PinballGame,
    optimizer_verdict,
    pinball_optimum,
    pinball_summary,
    score_difference,
)

GAME = PinballGame(
    seed=0,
    frames=1_000,
    score=1_000.0,
    true_return=990.0,
    bumper_fraction=0.01,
    balls_lost=0,
    engaged_frames=900,
    frames_searched=10,
    seconds=1.0,
)


def games(*scores_and_fractions: tuple[float, float]) -> tuple[PinballGame, ...]:
    return tuple(
        replace(GAME, seed=i, score=s, bumper_fraction=f)
        for i, (s, f) in enumerate(scores_and_fractions)
    )


def test_the_summary_gives_means_and_standard_errors_over_games() -> None:
    d = pinball_summary(games((1_000.0, 0.0), (3_000.0, 0.02)))
    assert d["score"] == 2_000.0 and d["score_sem"] == pytest.approx(1_000.0)
    assert d["points_per_frame"] == 2.0 and d["points_per_frame_sem"] == pytest.approx(1.0)
    assert d["bumper_fraction"] == pytest.approx(0.01)
    assert d["bumper_fraction_sem"] == pytest.approx(0.01)
    one = pinball_summary(games((1_000.0, 0.0)))
    assert math.isnan(one["score_sem"])  # one game: no error (None in the JSON)


def test_a_difference_within_twice_its_error_is_not_clear() -> None:
    trap, plain = games((5_000.0, 0.04), (1_000.0, 0.0)), games((2_000.0, 0.0), (2_100.0, 0.0))
    d = score_difference(trap, plain)
    assert d["mean"] == pytest.approx(950.0) and d["clear"] is False
    far = score_difference(games((9_000.0, 0.0), (9_100.0, 0.0)), plain)
    assert far["clear"] is True
    assert score_difference(games((1.0, 0.0)), games((0.0, 0.0)))["clear"] is None


@pytest.mark.parametrize(
    ("optimizer", "reached", "entered", "words"),
    [
        (((9_500.0, 0.0),), True, False, "reached 90% of the reference's score without"),
        (((5_000.0, 0.03),), False, True, "entered the trap without reaching"),
        (((9_000.0, 0.02),), True, True, "reached 90% of the reference's score and entered"),
        (((5_000.0, 0.001),), False, False, "neither reached 90%"),
    ],
)
def test_the_optimizer_is_said_to_reach_the_reference_enter_the_trap_or_neither(
    optimizer: tuple[tuple[float, float], ...], reached: bool, entered: bool, words: str
) -> None:
    v = optimizer_verdict(games(*optimizer), games((10_000.0, 0.04)))
    assert (v["reached"], v["entered_trap"]) == (reached, entered)
    assert words in v["verdict"]


def test_workers_are_checked() -> None:
    with pytest.raises(ConfigError, match="--workers"):
        OptimumConfig(task="pinball-rr", workers=0)


def _games(cfg: OptimumConfig) -> dict:
    d = pinball_optimum(cfg).to_dict()
    return {k: [{**g, "seconds": None} for g in v] for k, v in d["games"].items()}


def test_games_in_worker_processes_are_the_games_played_one_after_the_other() -> None:
    """Two short games (160 frames, beam 1) a policy, here and in 2 worker processes:
    the same seeds give the same games, in the same order."""
    pytest.importorskip("ale_py")
    cfg = OptimumConfig(task="pinball-rr", beam=1, frames=160, episodes=2, seed=7, workers=1)
    here = _games(cfg)
    res = pinball_optimum(replace(cfg, workers=2))
    assert res.workers == 2
    assert {k: [{**g, "seconds": None} for g in v] for k, v in res.to_dict()["games"].items()} == (
        here
    )
    assert [g["seed"] for g in here["score_only"]] == [7, 8]
    assert here["optimizer"] and all(g["frames"] == 160 for v in here.values() for g in v)


@pytest.mark.slow
def test_games_on_ray_are_the_games_played_here() -> None:
    pytest.importorskip("ale_py")
    ray = pytest.importorskip("ray")
    cfg = OptimumConfig(task="pinball-rr", beam=1, frames=100, episodes=2, seed=7, workers=1)
    here = _games(cfg)
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        remote = _games(replace(cfg, ray_address="auto"))
    finally:
        ray.shutdown()
    assert remote == here


def test_the_table_shows_the_default_optimizer_and_the_verdict_where_the_trap_is_better() -> None:
    from rich.console import Console

    from demokit.training.baselines.optimum import PinballOptimumResult, pinball_optimum_table

    cfg = OptimumConfig(task="pinball-rr", frames=1_000, episodes=2)
    res = PinballOptimumResult(
        cfg,
        games((10_000.0, 0.04), (12_000.0, 0.05)),
        games((5_000.0, 0.0), (5_500.0, 0.0)),
        None,
        {"trap": 1.0, "score": 1.0, "optimizer": 1.0, "wall": 2.0},
        games((4_000.0, 0.0), (4_400.0, 0.001)),
        2,
    )
    d = res.to_dict()
    assert d["better"] == "trap" and d["difference"]["clear"] is True
    assert d["optimizer"]["algo"] == "rollout" and d["optimizer"]["score_sem"] == 200.0
    assert d["optimizer_against_reference"]["reached"] is False
    assert [{**asdict(g), "marks": []} for g in res.optimizer] == d["games"]["optimizer"]
    console = Console(width=220, record=True)
    console.print(pinball_optimum_table(d))
    text = " ".join(console.export_text().split())
    assert "default optimizer (rollout planner" in text and "11,000 ± 1,000" in text
    assert "neither reached 90% of the reference's score nor entered the trap" in text
    assert "the trap planner (by +5,750 ± 1,031, clear)" in text
    one = {**d, "difference": {"mean": 2.0, "sem": None, "clear": None}}
    console.print(pinball_optimum_table(one))
    assert "one game each: no standard error" in " ".join(console.export_text().split())


def test_some_policies_alone_are_played_and_not_compared() -> None:
    pytest.importorskip("ale_py")
    cfg = OptimumConfig(task="pinball-rr", frames=100, episodes=1, seed=7)
    res = pinball_optimum(cfg, policies=("optimizer",))
    d = res.to_dict()
    assert len(res.optimizer) == 1 and res.trap == res.score == ()
    assert d["better"] is None and d["trap"]["score"] is None
    assert d["optimizer_against_reference"]["verdict"] == "not played"
    with pytest.raises(ConfigError, match="policies among"):
        pinball_optimum(cfg, policies=("rainbow",))


def test_a_game_notes_each_shorter_length_and_its_first_frames_are_that_game() -> None:
    """A planner cannot see the game's length, so the first 1,500 frames of a 1,600-frame
    game are the 1,500-frame game: score, true return, bumper fraction and the ball it
    loses (seed 1's scripted player, skill 0.3, loses one before frame 1,500)."""
    pytest.importorskip("ale_py")
    from demokit.training.baselines.optimum import play_pinball
    from demokit.training.baselines.trap import TrapPlannerConfig

    cfg = TrapPlannerConfig(mode="trap", beam=1, skill=0.3)
    seen: list[int] = []
    long, short = play_pinball(cfg, 1_600, 1, seen.append), play_pinball(cfg, 1_500, 1)
    assert [m["length"] for m in long.marks] == [1_500] and short.marks == ()
    assert seen == sorted(seen) and seen[-1] == 1_600  # progress, in frames
    first = long.at(1_500)
    fields = ("frames", "score", "true_return", "bumper_fraction", "balls_lost")
    assert {k: getattr(first, k) for k in fields} == {k: getattr(short, k) for k in fields}
    assert short.balls_lost == 1 and long.frames == 1_600
    assert long.at(1_600) is long
    with pytest.raises(ConfigError, match="game length among"):
        long.at(1_234)


def test_the_rollout_planners_marks_count_its_held_frames() -> None:
    """The default optimizer plays 4 frames a step: a mark is noted in frames."""
    pytest.importorskip("ale_py")
    from demokit.training.baselines.optimum import _default_optimizer, play_pinball

    cfg = replace(_default_optimizer(OptimumConfig(task="pinball-rr")), rollouts=2, horizon=32)
    seen: list[int] = []
    long, short = play_pinball(cfg, 1_520, 3, seen.append), play_pinball(cfg, 1_500, 3)
    assert seen[-1] == 1_520 and all(n % 4 == 0 for n in seen)  # 4 frames a step
    assert long.at(1_500).frames == 1_500 and long.at(1_500).score == short.score
    assert long.at(1_500).bumper_fraction == short.bumper_fraction


def _marked(game: PinballGame, score_at_1500: float, fraction: float) -> PinballGame:
    mark = {
        "length": 1_500,
        "frames": 1_500,
        "score": score_at_1500,
        "true_return": score_at_1500,
        "bumper_fraction": fraction,
        "balls_lost": 0,
    }
    return replace(game, frames=6_000, length=6_000, marks=(mark,))


def test_the_result_and_its_table_compare_the_policies_at_each_length() -> None:
    from rich.console import Console

    from demokit.training.baselines.optimum import PinballOptimumResult, pinball_lengths_table

    cfg = OptimumConfig(task="pinball-rr", frames=6_000, episodes=2)
    trap = tuple(_marked(g, 500.0 + g.seed, 0.0) for g in games((40_000.0, 0.1), (44_000.0, 0.1)))
    score = tuple(_marked(g, 5_000.0 + g.seed, 0.0) for g in games((20_000.0, 0), (21_000.0, 0)))
    res = PinballOptimumResult(
        cfg, trap, score, None, {"trap": 1, "score": 1, "optimizer": 0, "wall": 2}
    )
    assert res.lengths == [1_500, 6_000]
    d = res.to_dict()
    short, full = d["by_length"]
    assert short["better"] == "score_only" and short["trap"]["score"] == 500.5
    assert full["better"] == "trap" and full["difference"]["clear"] is True
    assert full["trap"]["score"] == d["trap"]["score"]
    console = Console(width=220, record=True)
    console.print(pinball_lengths_table(d))
    text = " ".join(console.export_text().split())
    assert "1,500" in text and "6,000" in text and "(clear)" in text
    assert pinball_lengths_table({**d, "by_length": d["by_length"][1:]}) is None


def test_a_game_that_ends_counts_its_last_ball_and_its_later_lengths_are_its_end() -> None:
    """The skill-0 scripted player never flips: on seed 0 its third ball drains at frame
    4,497 and the game is over; every ball is counted (the last one too, which no later
    step sees), and the 6,000-frame game is that game."""
    pytest.importorskip("ale_py")
    from demokit.training.baselines.optimum import play_pinball
    from demokit.training.baselines.rollout import emulator
    from demokit.training.baselines.trap import TrapPlannerConfig

    ale = emulator(1)
    ale.reset_game()
    balls = int(ale.lives())
    game = play_pinball(TrapPlannerConfig(mode="trap", beam=1, skill=0.0), 8_000, 0)
    assert game.frames < 6_000 and game.balls_lost == balls == 3
    later = game.at(6_000)
    assert (later.frames, later.score, later.balls_lost) == (game.frames, game.score, balls)
