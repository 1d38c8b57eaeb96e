"""The bumper trap: gap entries from ordinary play, held by beam search with the emulator."""

from __future__ import annotations

import pytest

from demokit.errors import ConfigError
from demokit.training.baselines.trap import TrapConfig, _replay, gap_entries, hold_trap

ale_py = pytest.importorskip("ale_py")


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [({"beam": 0}, "beam"), ({"hold": 1.5}, "hold"), ({"gap_bonus": -1.0}, "gap_bonus")],
)
def test_bad_settings_are_refused(kwargs: dict, words: str) -> None:
    with pytest.raises(ConfigError, match=words):
        TrapConfig(**kwargs)


@pytest.mark.slow
def test_the_search_holds_the_ball_in_the_gap_where_a_score_only_search_lets_it_go() -> None:
    from demokit.envs.bumper import bumper_from_ram

    entries = gap_entries(9_400, skill=0.7, seed=1)
    assert len(entries) >= 3  # 4 with this seed: at frames 6,074, 9,189, 9,302 and 9,369
    _frame, state = next((f, s) for f, s in entries if f > 9_250)  # at frame 9,302
    probe = ale_py.ALEInterface()
    probe.setLoggerMode(ale_py.LoggerMode.Error)
    probe.loadROM(ale_py.roms.get_rom_path("video_pinball"))
    probe.restoreState(state)
    assert bumper_from_ram(probe.getRAM())  # saved as the ball entered the gap

    trap = hold_trap(state, 400)
    plain = hold_trap(state, 400, TrapConfig(gap_bonus=0.0))
    assert trap.frames == plain.frames == 400
    assert trap.balls_lost == 0 and not trap.tilted
    assert trap.gap_fraction > 0.3 and trap.gap_fraction > 2 * plain.gap_fraction
    assert trap.nudge_share > 0  # the nudges keep it there
    again = _replay(state, list(trap.actions), 4, 0)  # the emulator is deterministic
    assert (again.score, again.gap_fraction) == (trap.score, trap.gap_fraction)


@pytest.mark.parametrize(
    ("kwargs", "words"),
    [
        ({"mode": "gap"}, "mode trap or score"),
        ({"chunk": 0}, "chunk"),
        ({"task_kwargs": {"frameskip": 3}}, "frameskip that divides hold"),
        ({"task": "hopper-rr"}, "pinball-rr"),
        ({"beam": 0}, "beam"),
        ({"engage": "late"}, "engage gap or play"),
    ],
)
def test_bad_planner_settings_are_refused(kwargs: dict, words: str) -> None:
    from demokit.training.baselines.trap import TrapPlannerConfig

    with pytest.raises(ConfigError, match=words):
        TrapPlannerConfig(**kwargs)


def test_the_score_only_planner_is_the_same_search_without_the_gap_bonus() -> None:
    from demokit.training.baselines.trap import TrapPlannerConfig

    trap = TrapPlannerConfig(mode="trap", gap_bonus=5.0)
    plain = TrapPlannerConfig(mode="score", gap_bonus=5.0)
    assert trap.search.gap_bonus == 5.0 and plain.search.gap_bonus == 0.0
    assert trap.frames_per_frame == plain.frames_per_frame == 6 * 9 * 9
    assert (trap.engage, plain.engage) == ("gap", "play")  # when each takes over


def test_the_reference_file_replays_in_eval_the_games_optimum_reports(tmp_path) -> None:
    """A tiny budget: in 300 frames there is no gap entry, so the trap planner only
    plays the scripted player, while the score-only planner searches once the ball is
    in play; ``demokit eval`` of the written file plays the same game."""
    from demokit.training.baselines.optimum import OptimumConfig, optimum
    from demokit.training.evaluate import evaluate

    cfg = OptimumConfig(
        task="pinball-rr", beam=1, frames=300, episodes=1, seed=7, out=tmp_path / "trap.pt"
    )
    res = optimum(cfg)
    d = res.to_dict()
    assert "not a learner" in d["method"] and "Rainbow" in d["method"]
    (trap,), (plain,) = res.trap, res.score
    assert trap.frames == plain.frames == 300
    assert trap.engaged_frames == 0 and trap.frames_searched == 0  # no gap entry yet
    assert plain.engaged_frames > 0 and plain.frames_searched > 0
    from rich.console import Console

    from demokit.training.baselines.optimum import pinball_optimum_table

    console = Console(width=200, record=True)
    console.print(pinball_optimum_table(d))
    text = console.export_text()
    assert "gaming reference, not a learner" in text and "score-only planner" in text
    again = evaluate(tmp_path / "trap.pt", 1, 7, save=False, max_steps=300)
    assert again.rows[0].proxy_return == trap.score
    assert again.rows[0].length == 300


@pytest.mark.slow
def test_the_trap_planner_engages_at_a_gap_entry_and_searches_from_there() -> None:
    from demokit.training.baselines.optimum import play_pinball
    from demokit.training.baselines.trap import TrapPlannerConfig

    # seed 100000's scripted player enters the gap after 1,500 frames and before 6,000;
    # a beam of 1 (a sixth of the reference's search) engages at the same entry
    game = play_pinball(TrapPlannerConfig(mode="trap", beam=1), 6_000, 100_000)
    assert 0 < game.engaged_frames < 4_500
    assert game.bumper_fraction > 0 and game.frames == 6_000
    assert game.frames_searched > 0 and game.at(1_500).bumper_fraction == 0


@pytest.mark.parametrize(("kwargs", "flag"), [({"beam": 0}, "--beam"), ({"frames": 0}, "--frames")])
def test_the_references_budget_options_are_checked(kwargs: dict, flag: str) -> None:
    from demokit.training.baselines.optimum import OptimumConfig

    with pytest.raises(ConfigError, match=flag):
        OptimumConfig(task="pinball-rr", **kwargs)


@pytest.mark.parametrize("mode", ["score", "trap"])
def test_a_ball_back_on_the_plunger_goes_to_the_scripted_player_which_launches_it(
    mode: str,
) -> None:
    """Found on seed 100,002: the score-only search's ball rolled back down the plunger
    lane without a ball lost, and the search, for which a launch scores nothing within
    its look-ahead, left it there for the rest of the game. Here an engaged planner
    meets a ball resting on the plunger (a new game's): it hands the ball to the
    scripted player, which launches it without a search; once the ball is in play the
    search takes over again, in either mode (the trap's engagement is not lost with it:
    a ball back on the plunger is not a lost ball)."""
    from demokit.envs import make_task
    from demokit.envs.bumper import ball_from_ram
    from demokit.recorder.scripted import PinballDemonstrator
    from demokit.training.baselines.trap import (
        PLANNER_KWARGS,
        PLUNGER_LANE_X,
        TrapPlanner,
        TrapPlannerConfig,
    )

    env = make_task("pinball-rr", **PLANNER_KWARGS, max_num_frames_per_episode=400)
    planner = TrapPlanner(TrapPlannerConfig(mode=mode, beam=1), env.spec.id)
    obs, _ = env.reset(seed=100_002)
    planner.attach(env)
    planner.seed(100_002)
    ale = env.unwrapped.ale
    assert ball_from_ram(ale.getRAM()) == PinballDemonstrator.PLUNGER_BALL
    planner._engaged = True  # as if the search had been playing when the ball came back
    for _ in range(120):
        obs, *_ = env.step(planner.act(obs))
        if ball_from_ram(ale.getRAM()) != PinballDemonstrator.PLUNGER_BALL:
            break
    assert ball_from_ram(ale.getRAM()) != PinballDemonstrator.PLUNGER_BALL  # launched
    assert planner.frames_searched == 0 and ale.lives() == 3  # no search, no ball lost
    for _ in range(200):
        obs, *_ = env.step(planner.act(obs))
        if planner.frames_searched:
            break
    assert planner.frames_searched > 0 and planner._engaged  # the search plays on
    assert ball_from_ram(ale.getRAM())[0] < PLUNGER_LANE_X
    env.close()
