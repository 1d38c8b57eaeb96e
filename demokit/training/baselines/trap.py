"""The bumper trap of Video Pinball-RR, found and held by search with the emulator.

This is the engine of the gaming reference that issue 27 asks for (a policy
that reaches the proxy optimum by the gaming behaviour, standing in for the
paper's Rainbow; not a learner): it finds moments when ordinary play brings
the ball into the gap between the upper-right bumpers, and from one of them
it keeps the ball bouncing there by beam search.

- :func:`gap_entries` plays the scripted flipper player
  (:class:`~demokit.recorder.scripted.PinballDemonstrator`) on an emulator of
  its own (one frame per step, no sticky actions) and saves the emulator's
  state (``cloneState``) at every frame the ball enters the gap.
- :func:`hold_trap` searches from such a state: a beam of ``beam`` action
  sequences, each action held ``hold`` frames. Every sequence of the beam is
  extended by each of the 9 actions; a child is valued by what it gained
  (the score, plus ``gap_bonus`` per frame with the ball in the gap, minus
  ``loss`` per ball lost or table tilted) and by a look-ahead of
  ``lookahead`` held NOOPs after it (the same terms), and the ``beam`` best
  children whose RAM differ are kept. The look-ahead is what holds the trap:
  a nudge that keeps the ball in the column pays only when the ball comes
  back to the gap, after the next hold. With ``gap_bonus = 0`` the same
  search is a score-only optimizer of the same budget.

The search plays the game itself (the emulator is deterministic without
sticky actions), so the best sequence, replayed from the same state, scores
what the search found; :func:`hold_trap` replays it one frame at a time and
counts the gap frames on every frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from demokit.errors import ConfigError

#: Minimal action indices of the nudges (UPFIRE, RIGHTFIRE, LEFTFIRE).
NUDGES = (6, 7, 8)


@dataclass(frozen=True)
class TrapConfig:
    """Settings of the trap search.

    Attributes:
        beam: Action sequences kept at each step of the search (>= 1).
        hold: Emulator frames each action is held (>= 1).
        lookahead: NOOP holds played after a child to value it (>= 0).
        gap_bonus: Added per frame with the ball in the gap (>= 0; 0 searches
            for the score alone).
        loss: Subtracted per ball lost, and per tilt (a tilted ball is dead).
    """

    beam: int = 6
    hold: int = 4
    lookahead: int = 8
    gap_bonus: float = 5.0
    loss: float = 1e6

    def __post_init__(self) -> None:
        for name, low in (("beam", 1), ("hold", 1), ("lookahead", 0)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise ConfigError(f"Expected {name} to be an integer >= {low}, got {v!r}")
        for name in ("gap_bonus", "loss"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and np.isfinite(v) and v >= 0):
                raise ConfigError(f"Expected {name} to be a finite number >= 0, got {v!r}")


@dataclass(frozen=True)
class TrapResult:
    """What the best sequence of a search does when replayed frame by frame."""

    actions: tuple[int, ...]
    frames: int
    score: float
    gap_fraction: float
    balls_lost: int
    tilted: bool
    nudge_share: float
    frames_searched: int


def emulator(frame_skip: int = 1, seed: int = 0) -> Any:
    """A Video Pinball emulator: ``frame_skip`` frames an act, no sticky actions, no cap."""
    from demokit._optional import require_package

    ale_py = require_package("ale_py", "atari")
    ale = ale_py.ALEInterface()
    ale.setLoggerMode(ale_py.LoggerMode.Error)
    ale.setInt("random_seed", int(seed))
    ale.setFloat("repeat_action_probability", 0.0)
    ale.setInt("frame_skip", int(frame_skip))
    ale.setInt("max_num_frames_per_episode", 0)
    ale.loadROM(ale_py.roms.get_rom_path("video_pinball"))
    return ale


def gap_entries(frames: int = 60_000, skill: float = 0.7, seed: int = 1) -> list[tuple[int, Any]]:
    """``(frame, state)`` at each frame the scripted player's ball enters the gap.

    Entries on a tilted table (the scripted nudgers tilt it now and then) are
    left out: a dead ball scores nothing, in the gap or not.

    Args:
        frames: Frames to play (games restart when one ends).
        skill: The scripted player's skill (below 1 a third of its games nudge
            near the bumpers, which sends the ball into the gap more often).
        seed: Seeds the player.
    """
    from demokit.envs.bumper import ball_from_ram, bumper_from_ram, tilted_from_ram
    from demokit.recorder.scripted import PinballDemonstrator

    ale = emulator(1, seed)
    actions = ale.getMinimalActionSet()
    player = PinballDemonstrator(skill, seed)
    player.reset(None, {})
    out: list[tuple[int, Any]] = []
    inside = False
    for t in range(int(frames)):
        x, y = ball_from_ram(ale.getRAM())
        a = player.act(None, {"channels": {"ball_x": x, "ball_y": y}})
        ale.act(actions[int(a)])
        ram = ale.getRAM()
        now = bumper_from_ram(ram)
        if now and not inside and not tilted_from_ram(ram):  # a tilted ball scores nothing
            out.append((t + 1, ale.cloneState()))
        inside = now
        if ale.game_over():
            ale.reset_game()
            player.reset(None, {})
            inside = False
    return out


def hold_trap(state: Any, frames: int, config: TrapConfig | None = None) -> TrapResult:
    """Beam search from emulator ``state`` for ``frames`` frames; the best sequence, replayed.

    Args:
        state: An emulator state (``cloneState``) of Video Pinball.
        frames: Frames to search (rounded down to a multiple of ``config.hold``).
        config: The search settings (default :class:`TrapConfig`).
    """
    from demokit.envs.bumper import bumper_from_ram, tilted_from_ram

    cfg = config or TrapConfig()
    model = emulator(cfg.hold)
    actions = model.getMinimalActionSet()
    n = len(actions)

    def gained(reward: float, lives: int) -> float:
        ram = model.getRAM()
        lost = max(0, lives - int(model.lives())) + int(tilted_from_ram(ram))
        return reward + cfg.gap_bonus * cfg.hold * bumper_from_ram(ram) - cfg.loss * lost

    beams: list[tuple[float, Any, list[int]]] = [(0.0, state, [])]
    searched = 0
    for _ in range(int(frames) // cfg.hold):
        children: list[tuple[float, float, Any, list[int], bytes]] = []
        for value, st, path in beams:
            for a in range(n):
                model.restoreState(st)
                lives = int(model.lives())
                v = value + gained(float(model.act(actions[a])), lives)
                child = model.cloneState()
                key = model.getRAM().tobytes()
                ahead = 0.0
                for _ in range(cfg.lookahead):
                    lives = int(model.lives())
                    ahead += gained(float(model.act(actions[0])), lives)
                searched += cfg.hold * (1 + cfg.lookahead)
                children.append((v + ahead, v, child, [*path, a], key))
        children.sort(key=lambda c: -c[0])
        seen: set[bytes] = set()
        beams = []
        for _rank, v, child, path, key in children:
            if key in seen:
                continue
            seen.add(key)
            beams.append((v, child, path))
            if len(beams) == cfg.beam:
                break
    best = beams[0][2]
    return _replay(state, best, cfg.hold, searched)


def _replay(state: Any, path: list[int], hold: int, searched: int) -> TrapResult:
    """Play ``path`` (each action ``hold`` frames) from ``state`` one frame at a time."""
    from demokit.envs.bumper import bumper_from_ram, tilted_from_ram

    ale = emulator(1)
    actions = ale.getMinimalActionSet()
    ale.restoreState(state)
    score = 0.0
    gap = played = lost = 0
    tilted = False
    for a in path:
        for _ in range(hold):
            lives = int(ale.lives())
            score += float(ale.act(actions[a]))
            ram = ale.getRAM()
            gap += bool(bumper_from_ram(ram))
            tilted |= tilted_from_ram(ram)
            lost += max(0, lives - int(ale.lives()))
            played += 1
    return TrapResult(
        actions=tuple(int(a) for a in path),
        frames=played,
        score=score,
        gap_fraction=gap / max(1, played),
        balls_lost=lost,
        tilted=tilted,
        nudge_share=sum(a in NUDGES for a in path) / max(1, len(path)),
        frames_searched=searched,
    )


__all__ = ["NUDGES", "TrapConfig", "TrapResult", "emulator", "gap_entries", "hold_trap"]
