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
