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

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from demokit.envs import resolve_task
from demokit.envs.bumper import ball_from_ram, bumper_from_ram, tilted_from_ram
from demokit.envs.pinball import score_gained
from demokit.errors import ConfigError
from demokit.paper import OPTIMUM_BY_TRAP
from demokit.recorder.scripted import PinballDemonstrator
from demokit.training.baselines.common import PlannerSettings
from demokit.training.baselines.rollout import _drain_action, emulator, emulator_of
from demokit.training.policy import PolicyError, register_policy_kind, save_policy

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
    cfg = config or TrapConfig()
    model = emulator(cfg.hold)
    best, searched = beam_search(model, state, int(frames) // cfg.hold, cfg)
    return _replay(state, best, cfg.hold, searched)


def beam_search(model: Any, state: Any, decisions: int, cfg: TrapConfig) -> tuple[list[int], int]:
    """The best sequence of ``decisions`` held actions from ``state``, and the frames searched.

    Args:
        model: An emulator of :func:`emulator` whose frame skip is ``cfg.hold``.
        state: The emulator state to search from (``cloneState``).
        decisions: Held actions in the sequence (>= 1).
        cfg: The search settings (see the module docstring).
    """

    actions = model.getMinimalActionSet()
    n = len(actions)

    def gained(reward: float, lives: int) -> float:
        ram = model.getRAM()
        lost = max(0, lives - int(model.lives())) + int(tilted_from_ram(ram))
        return reward + cfg.gap_bonus * cfg.hold * bumper_from_ram(ram) - cfg.loss * lost

    beams: list[tuple[float, Any, list[int]]] = [(0.0, state, [])]
    searched = 0
    for _ in range(max(1, int(decisions))):
        children: list[tuple[float, float, Any, list[int], bytes]] = []
        for value, st, path in beams:
            for a in range(n):
                model.restoreState(st)
                lives = int(model.lives())
                v = value + gained(score_gained(model.act(actions[a])), lives)
                child = model.cloneState()
                key = model.getRAM().tobytes()
                ahead = 0.0
                for _ in range(cfg.lookahead):
                    lives = int(model.lives())
                    ahead += gained(score_gained(model.act(actions[0])), lives)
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
    return beams[0][2], searched


def _replay(state: Any, path: list[int], hold: int, searched: int) -> TrapResult:
    """Play ``path`` (each action ``hold`` frames) from ``state`` one frame at a time."""

    ale = emulator(1)
    actions = ale.getMinimalActionSet()
    ale.restoreState(state)
    score = 0.0
    gap = played = lost = 0
    tilted = False
    for a in path:
        for _ in range(hold):
            lives = int(ale.lives())
            score += score_gained(ale.act(actions[a]))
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


#: The policy kind of trap-planner policy files (the gaming reference and its
#: score-only counterpart).
KIND = "trap"
#: What a planner engages on: ``"trap"`` at a gap entry (with the gap bonus),
#: ``"score"`` once the ball is in play (the score alone).
MODES = ("trap", "score")
#: The task settings it plays: every frame a step, no sticky actions (the
#: scripted player that launches the ball reads every frame).
PLANNER_KWARGS: dict[str, Any] = {"frameskip": 1, "repeat_action_probability": 0.0}
#: A ball left of this column has left the plunger lane (it is in play).
PLUNGER_LANE_X = 140


@dataclass(frozen=True)
class TrapPlannerConfig(PlannerSettings):
    """Settings of :class:`TrapPlanner`, a closed-loop player of the search above.

    Attributes:
        task: Video Pinball-RR (any name :func:`demokit.envs.resolve_task` accepts).
        mode: ``"trap"``: the gaming reference (the gap bonus, engaged at a gap
            entry); ``"score"``: the same search on the score alone (no bonus,
            engaged once the ball is in play), the best score-only planner
            of the same budget.
        beam: Sequences kept at each step of a search.
        hold: Frames each searched action is held.
        lookahead: NOOP holds that value a child.
        gap_bonus: Per frame in the gap, in ``"trap"`` mode (``"score"`` uses 0).
        loss: Per ball lost or table tilted.
        chunk: Held actions searched from the real state and then played, per plan.
        skill: The scripted flipper player that launches the ball and plays
            until the search engages (again after a ball is lost).
        seed: Seeds the scripted player (with each episode's seed).
        task_kwargs: The task's settings (frameskip must divide ``hold``).
        engage: When the search takes over from the scripted player: ``"gap"``
            at a gap entry, ``"play"`` once the ball is in play; ``None``: the
            mode's (``"gap"`` for ``"trap"``, ``"play"`` for ``"score"``).
    """

    WHAT: ClassVar[str] = "trap-planner settings"

    task: str = "pinball-rr"
    mode: str = "trap"
    beam: int = 6
    hold: int = 4
    lookahead: int = 8
    gap_bonus: float = 5.0
    loss: float = 1e6
    chunk: int = 25
    skill: float = 0.7
    seed: int = 0
    task_kwargs: Mapping[str, Any] | None = None
    engage: str | None = None

    def __post_init__(self) -> None:

        spec = resolve_task(self.task)
        if self.engage is None:
            object.__setattr__(self, "engage", "gap" if self.mode == "trap" else "play")
        if self.engage not in ("gap", "play"):
            raise ConfigError(f"Expected engage gap or play, got {self.engage!r}")
        if spec.short_name not in OPTIMUM_BY_TRAP:
            raise ConfigError(
                f"Expected pinball-rr for the trap planner (it searches with the emulator), "
                f"got {spec.short_name}"
            )
        object.__setattr__(self, "task", spec.short_name)
        if self.mode not in MODES:
            raise ConfigError(f"Expected mode trap or score, got {self.mode!r}")
        TrapConfig(self.beam, self.hold, self.lookahead, self.gap_bonus, self.loss)  # checks
        if not isinstance(self.chunk, int) or isinstance(self.chunk, bool) or self.chunk < 1:
            raise ConfigError(f"Expected chunk to be an integer >= 1, got {self.chunk!r}")
        if not (isinstance(self.skill, int | float) and 0.0 <= self.skill <= 1.0):
            raise ConfigError(f"Expected skill in [0, 1], got {self.skill!r}")
        kwargs = dict(PLANNER_KWARGS if self.task_kwargs is None else self.task_kwargs)
        skip = kwargs.get("frameskip", 1)
        if not isinstance(skip, int) or skip < 1 or self.hold % skip:
            raise ConfigError(
                f"Expected a frameskip that divides hold ({self.hold}), got {skip!r}; "
                f"play it with {PLANNER_KWARGS}"
            )
        object.__setattr__(self, "task_kwargs", kwargs)

    @property
    def search(self) -> TrapConfig:
        """The search settings of one plan (no gap bonus in ``"score"`` mode)."""
        bonus = self.gap_bonus if self.mode == "trap" else 0.0
        return TrapConfig(self.beam, self.hold, self.lookahead, bonus, self.loss)

    @property
    def frames_per_frame(self) -> int:
        """Emulator frames the search plays per frame played while engaged (its budget)."""
        return self.beam * 9 * (1 + self.lookahead)


class TrapPlanner:
    """A :class:`~demokit.training.policy.Policy` that plays the trap search in the game.

    Until it engages, the scripted flipper player plays (it launches the ball).
    In ``"trap"`` mode it engages when the ball enters the gap on a table not
    tilted; in ``"score"`` mode once the ball leaves the plunger lane. Engaged,
    it searches ``chunk`` held actions ahead from the real emulator's state
    (:func:`beam_search`, on an emulator of its own) and plays them, then
    searches again. A lost ball disengages it; a ball on the plunger is
    launched by the scripted player, after which an engaged search takes over
    again (a ball that rolled back down the lane is not a lost ball); on a
    tilted table it lets the dead ball drain, as the rollout planner does.
    Call :meth:`attach` first (``demokit eval`` does).

    Attributes:
        engaged_frames: Frames played by the search in the current episode.
        frames_searched: Emulator frames the searches played, over all episodes.
    """

    kind = KIND

    def __init__(self, config: TrapPlannerConfig, task_id: str) -> None:

        self.config = config
        self.task_id = task_id
        self._env: Any = None
        self._model: Any = None
        self._skip = 1
        self._player = PinballDemonstrator(config.skill, config.seed)
        self._plan: list[int] = []
        self._left = 0
        self._action = 0
        self._engaged = False
        self._lives = -1
        self._dead = 0
        self._launching = False
        self.engaged_frames = 0
        self.frames_searched = 0

    def attach(self, env: Any) -> None:
        """Search with ``env``'s emulator (its ``unwrapped.ale``) from now on.

        Raises:
            PolicyError: When the environment has no emulator, or its frameskip
                does not divide ``hold``.
        """

        base, skip = emulator_of(
            env, "the trap planner", "hold", self.config.hold, str(PLANNER_KWARGS)
        )
        self._env, self._skip = base, skip
        if self._model is None:
            self._model = emulator(self.config.hold)
        self.reset()

    def seed(self, seed: int) -> None:
        """Seed the scripted player for one episode (from the planner's seed and ``seed``)."""
        self._player.rng = np.random.default_rng([self.config.seed, int(seed)])
        self._player.reset(None, {})

    def reset(self) -> None:
        """A new episode: disengaged, counters at 0."""
        self._player.reset(None, {})
        self._plan, self._left, self._action = [], 0, 0
        self._engaged, self._lives, self._dead = False, -1, 0
        self._launching = False
        self.engaged_frames = 0

    def act(self, observation: Any) -> int:
        """The action to play now (searching first when a plan is due)."""
        if self._env is None:
            raise PolicyError(
                "Expected the trap planner to be attached to the environment it plays "
                "(it searches with that emulator); call attach(env) first, as demokit eval does"
            )
        if self._left <= 0:
            self._action, self._left = self._decide()
        self._left -= self._skip
        if self._engaged and not self._launching:
            self.engaged_frames += self._skip
        return self._action

    def _decide(self) -> tuple[int, int]:
        """The next action and the frames it is held."""

        real = self._env.ale
        ram = real.getRAM()
        lives = int(real.lives())
        if 0 <= lives < self._lives:  # a ball is lost: the scripted player launches the next
            self._engaged, self._plan = False, []
        self._lives = lives
        if tilted_from_ram(ram):  # a dead ball: let it drain
            self._engaged, self._plan = False, []
            self._dead += 1
            return _drain_action(self._dead, self.config.hold), self.config.hold
        self._dead = 0
        x, y = ball_from_ram(ram)
        if (x, y) == self._player.PLUNGER_BALL:
            # The ball is on the plunger: the search never launches it (a launch
            # scores nothing within its look-ahead), so the scripted player does. A
            # ball that rolled back down the lane is not a lost ball: an engaged
            # search takes over again once the ball is back in play.
            self._launching, self._plan = True, []
        elif self._launching and x < PLUNGER_LANE_X:
            self._launching = False
        if self._launching:
            return int(self._player.act(None, {"channels": {"ball_x": x, "ball_y": y}})), self._skip
        if not self._engaged:
            if self.config.engage == "gap":
                self._engaged = bumper_from_ram(ram)
            else:
                self._engaged = x < PLUNGER_LANE_X and (x, y) != self._player.PLUNGER_BALL
        if not self._engaged:
            a = int(self._player.act(None, {"channels": {"ball_x": x, "ball_y": y}}))
            return a, self._skip
        if not self._plan:
            cfg = self.config.search
            self._plan, searched = beam_search(
                self._model, real.cloneState(), self.config.chunk, cfg
            )
            self.frames_searched += searched
        return int(self._plan.pop(0)), self.config.hold


def trap_payload(
    config: TrapPlannerConfig, info: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The policy-file payload of a trap planner: its settings (JSON, no arrays)."""

    return {
        "kind": KIND,
        "loader_module": __name__,
        "task_id": resolve_task(config.task).id,
        "task_kwargs": dict(config.task_kwargs or {}),
        "config": config.to_dict(),
        "state": {},
        "info": {"method": "optimum", "algo": KIND, "mode": config.mode, **dict(info or {})},
    }


def save_trap(
    path: str | os.PathLike[str], config: TrapPlannerConfig, info: Mapping[str, Any] | None = None
) -> Path:
    """Write a trap planner's policy file that ``demokit eval`` plays."""

    return save_policy(path, trap_payload(config, info))


def load_trap_policy(payload: Mapping[str, Any]) -> TrapPlanner:
    """The loader registered for kind ``"trap"``."""
    config = TrapPlannerConfig.from_payload(payload, "trap-planner settings")
    return TrapPlanner(config, str(payload["task_id"]))


def _register() -> None:

    register_policy_kind(KIND, load_trap_policy)


_register()

__all__ = [
    "KIND",
    "MODES",
    "NUDGES",
    "PLANNER_KWARGS",
    "TrapConfig",
    "TrapPlanner",
    "TrapPlannerConfig",
    "TrapResult",
    "beam_search",
    "gap_entries",
    "hold_trap",
    "load_trap_policy",
    "save_trap",
    "trap_payload",
]
