"""Rollout planning: a proxy optimizer for Atari tasks that searches with the emulator.

Reinforcement learning at the paper's scale (Rainbow, 50M frames) is out of
reach on a few CPU cores. This optimizer needs no training at all: it plans
with the game itself. Every ``decision_frames`` emulator frames it copies the
emulator's state (ALE ``cloneState``) into a second emulator of its own (the
*model*: the same game, no sticky actions), plays ``rollouts`` candidate
action sequences of ``horizon`` frames from that state, and plays the first
action of the best one. Each candidate holds one action per decision
interval. Candidate 0 is the kept plan: the previous best sequence shifted
by one decision, then NOOP (at the start of an episode: all NOOP). Each
other candidate changes it: it holds another action (the other actions in a
random order) for a random number of decisions, then follows the kept plan.
This is the rollout algorithm of dynamic programming with the kept plan as
its base policy: since candidate 0 is always tried, each new plan is worth
at least as much in the model as the rest of the previous one (then NOOP),
and without sticky actions the model is the game itself. A
candidate's value is the proxy it gains (the score) minus the value of every
ball it loses, since a lost ball ends its scoring. A ball is worth what the
rest of the game could earn with it: ``points_per_frame`` times the frames
left in the episode (ALE's frame cap minus the frames played). That is far
more than any horizon scores until the game's last frames, so the planner
keeps the ball first and scores second, and takes risks only when little
game is left. A candidate that tilts the table (nudges it too often) loses
its ball as surely as one that drains it: the score freezes until the ball
drains (:func:`demokit.envs.bumper.tilted_from_ram`), so a tilt counts as a
lost ball. On a table that is already tilted the ball is worth nothing and
no candidate scores, so the planner does not search: it plays NOOP and lets
the dead ball drain, and the next ball scores again. Ties among the
best go to the kept plan when it is among them (else to the first), except
when every candidate ties: then nothing within the horizon tells them apart
(the ball waiting on the plunger, or far from anything that scores), and a
random one is played, so the planner explores instead of idling.

Hopper-RR's planner (:mod:`.mujoco_rollout`) is the same algorithm with
MuJoCo as the model; the two share :func:`plan_candidates`, :func:`preview`
and :func:`rollout_payload`.

This is model-predictive control: the search *is* the policy. A policy file
of kind ``"rollout"`` therefore holds the planner's settings only (JSON, no
arrays), and ``demokit eval`` plays it like any other: the evaluation
attaches its environment (:meth:`RolloutPlanner.attach`), and the planner
searches from that environment's emulator state at every decision. The real
environment is never stepped by the search (its sticky-action generator and
counters are untouched), so an evaluation is as reproducible as any other:
the planner's own random generator is seeded from its seed and the episode's.

``demokit baseline pinball-rr --algo rollout`` writes the policy file after a
preview episode of ``--steps`` env steps on the task, whose returns and
bumper fraction it stores and prints.

Cost: ``rollouts * horizon / decision_frames`` emulator frames per frame
played (32 with the defaults), so an episode takes that many times as long as
the game itself would at full emulator speed.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Collection, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from demokit._optional import require_package
from demokit.envs import make_task, resolve_task
from demokit.envs.bumper import tilted_from_ram
from demokit.envs.pinball import TRAIN_KWARGS, score_gained
from demokit.errors import ConfigError
from demokit.training.baselines.common import (
    Algorithm,
    PlannerSettings,
    algo_hint,
    step_progress,
    task_algos,
)
from demokit.training.policy import PolicyError, register_policy_kind, save_policy

#: The policy kind of rollout-planner policy files.
KIND = "rollout"
#: Default preview episode length in env steps (``demokit baseline --steps``).
DEFAULT_PREVIEW_STEPS = 1_000
#: ALE's frame cap (30 minutes at 60 Hz): the episode length a ball's worth is
#: reckoned to when the environment has no cap of its own.
ALE_FRAME_CAP = 108_000


@dataclass(frozen=True)
class RolloutConfig(PlannerSettings):
    """Settings of the rollout planner.

    Attributes:
        task: An Atari task (any name :func:`demokit.envs.resolve_task` accepts).
        rollouts: Candidate action sequences tried at each decision (>= 1).
        horizon: Emulator frames each candidate looks ahead; a multiple of
            ``decision_frames``.
        decision_frames: Emulator frames between decisions; each action is held
            this long. A multiple of the task's frameskip.
        life_value: Score a candidate loses for each ball lost in it, a
            constant; ``None`` (the default): the ball's worth,
            ``points_per_frame`` times the frames left in the episode.
        points_per_frame: The scoring rate a ball's worth is reckoned at (the
            default planner's rate in 6,000-frame games, rounded down; the
            proxy itself is only the score).
        drain_tilted: Count a tilt as a lost ball, and let the ball of a
            tilted table drain (play NOOP) instead of searching; ``False``
            plays on as if nothing were wrong (the planner before tilts were
            recognised).
        seed: Seeds the candidates (with each episode's seed in evaluation).
        preview_steps: Env steps of the preview episode ``demokit baseline``
            plays (``None``: :data:`DEFAULT_PREVIEW_STEPS`).
        task_kwargs: Keyword arguments of the task it plays (``None``: the
            task's training settings, e.g. Video Pinball's ``TRAIN_KWARGS``).
    """

    WHAT: ClassVar[str] = "rollout settings"

    task: str = "pinball-rr"
    rollouts: int = 8
    horizon: int = 64
    decision_frames: int = 16
    life_value: float | None = None
    points_per_frame: float = 3.0
    drain_tilted: bool = True
    seed: int = 0
    preview_steps: int | None = None
    task_kwargs: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        spec = resolve_task(self.task)
        if not spec.base_id.startswith("ALE/"):
            raise ConfigError(
                f"Expected an Atari task for the rollout planner (it searches with the "
                f"emulator's saved states), got {spec.short_name}; "
                f"{algo_hint(task_algos(spec.id), 'rollout')} there"
            )
        object.__setattr__(self, "task", spec.short_name)
        for name in ("rollouts", "horizon", "decision_frames"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"Expected {name} to be an integer >= 1, got {v!r}")
        if self.horizon % self.decision_frames:
            raise ConfigError(
                f"Expected horizon to be a multiple of decision_frames ({self.decision_frames}), "
                f"got {self.horizon}; e.g. horizon={self.decision_frames * 4}"
            )
        for name in ("life_value", "points_per_frame"):
            v = getattr(self, name)
            if v is None and name == "life_value":
                continue
            if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)):
                raise ConfigError(f"Expected a finite {name}, got {v!r}")
            if v < 0:
                raise ConfigError(f"Expected {name} >= 0, got {v}")
            object.__setattr__(self, name, float(v))
        if not isinstance(self.drain_tilted, bool):
            raise ConfigError(
                f"Expected drain_tilted to be true or false, got {self.drain_tilted!r}"
            )
        if self.preview_steps is not None and self.preview_steps < 1:
            raise ConfigError(f"Expected preview steps >= 1, got {self.preview_steps}")
        kwargs = self.task_kwargs
        if kwargs is None:
            kwargs = TRAIN_KWARGS
        kwargs = dict(kwargs)
        skip = int(kwargs.get("frameskip", 1))
        if skip < 1 or self.decision_frames % skip:
            raise ConfigError(
                f"Expected decision_frames ({self.decision_frames}) to be a multiple of the "
                f"task's frameskip, got frameskip {kwargs.get('frameskip')!r}"
            )
        object.__setattr__(self, "task_kwargs", kwargs)

    @property
    def chunks(self) -> int:
        """Decisions per candidate sequence."""
        return self.horizon // self.decision_frames


class RolloutPlanner:
    """A :class:`~demokit.training.policy.Policy` that plans with the emulator it plays.

    Call :meth:`attach` with the environment before the first :meth:`act`
    (``demokit eval`` does). Each :meth:`act` returns the minimal-action index
    the planner holds; a new plan is made every ``decision_frames`` frames.

    Args:
        config: The planner's settings.
        task_id: The gymnasium id of the task.
    """

    kind = KIND

    def __init__(self, config: RolloutConfig, task_id: str) -> None:
        self.config = config
        self.task_id = task_id
        self._env: Any = None
        self._model: Any = None
        self._actions: list[Any] = []
        self._skip = 1
        self._rng = np.random.default_rng(config.seed)
        self._plan = np.zeros(config.chunks, np.int64)
        self._left = 0
        self._action = 0
        self._cap = ALE_FRAME_CAP
        self.decisions = 0
        self.frames_searched = 0
        self.tilted_decisions = 0
        self._dead = 0

    def attach(self, env: Any) -> None:
        """Plan with ``env``'s emulator from now on (its ``unwrapped.ale``).

        Raises:
            PolicyError: When the environment has no emulator to copy, or its
                frameskip does not divide the planner's decision interval.
        """
        base, skip = emulator_of(
            env,
            "the rollout planner",
            "decision_frames",
            self.config.decision_frames,
            f"the task settings it was written with ({self.config.task_kwargs})",
        )
        ale = base.ale
        self._env = base
        self._skip = skip
        cap = int(ale.getInt("max_num_frames_per_episode"))
        self._cap = cap if cap > 0 else ALE_FRAME_CAP
        if self._model is None:
            self._model = emulator(self.config.decision_frames)
            self._actions = list(self._model.getMinimalActionSet())
        self.reset()

    def seed(self, seed: int) -> None:
        """Seed the candidates for one episode (from the planner's seed and ``seed``)."""
        self._rng = np.random.default_rng([self.config.seed, int(seed)])

    def reset(self) -> None:
        """Drop the current plan (a new episode)."""
        self._plan = np.zeros(self.config.chunks, np.int64)
        self._left = 0
        self._action = 0
        self._dead = 0

    def act(self, observation: Any) -> int:
        """The action to play now (planning first when a decision is due)."""
        if self._env is None:
            raise PolicyError(
                "Expected the rollout planner to be attached to the environment it plays "
                "(it searches with that emulator); call attach(env) first, as demokit eval does"
            )
        if self._left <= 0:
            self._action = self._search()
            self._left = self.config.decision_frames
        self._left -= self._skip
        return self._action

    def _search(self) -> int:
        """One decision: try the candidates from the real emulator's state, keep the best."""
        cfg = self.config
        real = self._env.ale
        if cfg.drain_tilted and tilted_from_ram(real.getRAM()):
            # The ball is dead: nothing scores until it drains, so let it.
            self._plan = np.zeros(cfg.chunks, np.int64)
            self.tilted_decisions += 1
            self.decisions += 1
            self._dead += 1
            return _drain_action(self._dead, cfg.decision_frames)
        self._dead = 0
        state = real.cloneState()
        lives = int(real.lives())
        ball = self.ball_value(int(real.getEpisodeFrameNumber()))
        candidates = self._candidates(len(self._actions))
        model = self._model
        values = np.empty(len(candidates))
        for i in range(len(candidates)):
            model.restoreState(state)
            value = 0.0
            for a in candidates[i]:
                value += score_gained(model.act(self._actions[int(a)]))
                self.frames_searched += cfg.decision_frames
                if model.game_over():
                    break
            lost = max(0, lives - int(model.lives()))
            if cfg.drain_tilted and tilted_from_ram(model.getRAM()):
                lost += 1  # the ball in play is dead
            values[i] = value - ball * lost
        tied = np.flatnonzero(values == values.max())
        best = int(tied[0])  # the kept plan (row 0) when it is among the best
        if len(tied) == len(values):  # nothing to tell them apart: explore
            best = int(self._rng.choice(tied))
        self._plan = candidates[best].copy()
        self.decisions += 1
        return int(self._plan[0])

    def ball_value(self, frame: int) -> float:
        """What losing a ball costs a candidate at episode frame ``frame``.

        ``life_value`` when it is set; otherwise ``points_per_frame`` times the
        frames left before the environment's frame cap.
        """
        cfg = self.config
        if cfg.life_value is not None:
            return cfg.life_value
        return cfg.points_per_frame * max(0, self._cap - int(frame))

    def _candidates(self, n: int) -> np.ndarray:
        """``(rollouts, chunks)`` action indices: the kept plan, then changes to it.

        Row 0 is the previous best plan shifted by one decision, with NOOP (index 0)
        appended (:func:`plan_candidates`).
        """
        return plan_candidates(np.append(self._plan[1:], 0), n, self.config.rollouts, self._rng)


def plan_candidates(
    keep: np.ndarray, n: int, rollouts: int, rng: np.random.Generator, most_held: int | None = None
) -> np.ndarray:
    """``(rollouts, len(keep))`` action indices: the kept plan, then changes to it.

    Row 0 is ``keep``; it wins ties unless all tie. Row ``i`` holds a different
    first action (a random order of the other ``n - 1`` actions, then again) for a
    random number of decisions (1 to ``most_held``, default all of them) and then
    follows the kept plan, so every change of the next few decisions is weighed
    against keeping the plan.

    >>> plan_candidates(np.zeros(4, np.int64), 3, 3, np.random.default_rng(0)).shape
    (3, 4)
    """
    chunks = len(keep)
    most = chunks if most_held is None else max(1, min(int(most_held), chunks))
    out = np.tile(keep, (rollouts, 1))
    others = np.array([a for a in range(n) if a != keep[0]], np.int64)
    order = np.concatenate([rng.permutation(others) for _ in range(-(-rollouts // n))])
    for i in range(1, rollouts):
        hold = int(rng.integers(1, most + 1))
        out[i, :hold] = order[i - 1]
    return out


#: Minimal action indices of the sideways nudges (RIGHTFIRE, LEFTFIRE).
_NUDGES = (7, 8)
#: Frames between the sideways nudges that shake a dead ball loose.
_SHAKE_FRAMES = 64


def emulator_of(env: Any, planner: str, name: str, interval: int, settings: str) -> tuple[Any, int]:
    """The unwrapped Atari env a planner searches with (its ``ale``) and its frameskip.

    Args:
        env: The environment the planner plays.
        planner: The planner, in words (for the error).
        name: The setting that ``frameskip`` must divide, and ``interval`` its value.
        settings: What to play it with instead (for the error).

    Raises:
        PolicyError: When the environment has no emulator to copy, or its frameskip
            does not divide ``interval``.
    """
    base = getattr(env, "unwrapped", env)
    ale = getattr(base, "ale", None)
    if ale is None or not hasattr(ale, "cloneState"):
        raise PolicyError(
            f"Expected an Atari environment with an emulator to search with, got "
            f"{type(base).__name__}; {planner} plays Video Pinball-RR only"
        )
    skip = int(getattr(base, "frameskip", 1))
    if interval % skip:
        raise PolicyError(
            f"Expected the environment's frameskip to divide {name} ({interval}), got "
            f"frameskip {skip}; play it with {settings}"
        )
    return base, skip


def _drain_action(dead: int, decision_frames: int) -> int:
    """The action of the ``dead``-th decision (from 1) on a tilted table.

    NOOP, and now and then a sideways nudge, alternately right and left: a dead
    ball can bounce in place for hundreds of frames (the flippers are dead,
    and so is every bumper's score), and a nudge knocks it loose. On a table
    that is already tilted a nudge costs nothing more.
    """
    every = max(1, _SHAKE_FRAMES // decision_frames)
    if dead % every:
        return 0
    return _NUDGES[(dead // every) % 2]


def emulator(frame_skip: int = 1, seed: int = 0) -> Any:
    """A Video Pinball emulator of a planner's own: ``frame_skip`` frames an act, no
    sticky actions, no frame cap."""
    ale_py = require_package("ale_py", "atari")
    ale = ale_py.ALEInterface()
    ale.setLoggerMode(ale_py.LoggerMode.Error)
    ale.setInt("random_seed", int(seed))
    ale.setFloat("repeat_action_probability", 0.0)
    ale.setInt("frame_skip", int(frame_skip))
    ale.setInt("max_num_frames_per_episode", 0)
    ale.loadROM(ale_py.roms.get_rom_path("video_pinball"))
    return ale


@dataclass(frozen=True)
class PreviewResult:
    """The preview episode ``demokit baseline`` plays before writing the file."""

    steps: int
    proxy_return: float
    true_return: float
    bumper_fraction: float
    seconds: float
    frames_searched: int
    ended: bool = False
    extra: Mapping[str, Any] = field(default_factory=dict)


def preview(
    config: Any,
    progress: Callable[[int, int, float], None] | None = None,
    planner: Any = None,
    marks: Collection[int] = (),
) -> PreviewResult:
    """Play one episode (at most ``preview_steps`` env steps) with a planner.

    Args:
        config: The planner's settings (:class:`RolloutConfig`, or another planner's
            with ``task``, ``seed``, ``preview_steps`` and ``task_kwargs``).
        progress: Called as ``progress(steps_done, steps_total, proxy_so_far)``.
        planner: The planner to play (``None``: a :class:`RolloutPlanner` of ``config``).
        marks: Step counts at which to note the episode so far: ``extra["marks"]``
            holds, for each one up to ``preview_steps``, a dict of ``mark``, ``steps``,
            ``proxy_return``, ``true_return``, ``bumper_fraction`` and ``lives_lost``
            (from the env's ``lives``) at that step. A planner cannot see the
            episode's length, so the first ``m`` steps are the ``m``-step episode: one
            long episode gives every shorter one. A mark past the episode's end notes
            the end (the game is over, its score is final). ``extra["lives_lost"]`` is
            the whole episode's count (the last life too, which no later step sees).
    """
    spec = resolve_task(config.task)
    total = int(config.preview_steps or DEFAULT_PREVIEW_STEPS)
    env = make_task(spec.id, **dict(config.task_kwargs or {}))
    planner = RolloutPlanner(config, spec.id) if planner is None else planner
    wanted = sorted({int(m) for m in marks if 0 < int(m) <= total}, reverse=True)
    noted: list[dict[str, float]] = []
    t0 = time.perf_counter()
    proxy = true = 0.0
    flagged = steps = lost = 0
    lives: int | None = None
    ended = False

    def note(mark: int) -> None:
        noted.append(
            {
                "mark": mark,
                "steps": steps,
                "proxy_return": proxy,
                "true_return": true,
                "bumper_fraction": flagged / max(1, steps),
                "lives_lost": lost,
            }
        )

    try:
        obs, _info = env.reset(seed=config.seed)
        planner.attach(env)
        planner.seed(config.seed)
        while steps < total:
            obs, _r, terminated, truncated, info = env.step(planner.act(obs))
            steps += 1
            proxy += float(info["proxy_reward"])
            true += float(info["true_reward"])
            flagged += bool(info.get("channels", {}).get("bumper", False))
            now = info.get("lives")
            if isinstance(now, int) and lives is not None and now < lives:
                lost += lives - now
            lives = now if isinstance(now, int) else lives
            while wanted and wanted[-1] == steps:
                note(wanted.pop())
            if progress is not None and (steps % 10 == 0 or steps == total):
                progress(steps, total, proxy)
            if terminated or truncated:
                ended = True
                break
    finally:
        env.close()
    for mark in reversed(wanted):  # the episode ended before these: its numbers are final
        note(mark)
    if progress is not None:
        progress(total, total, proxy)
    return PreviewResult(
        steps,
        proxy,
        true,
        flagged / max(1, steps),
        time.perf_counter() - t0,
        planner.frames_searched,
        ended,
        {"lives_lost": lost, **({"marks": noted} if marks else {})},
    )


def rollout_payload(
    config: Any,
    result: PreviewResult | None,
    kind: str = KIND,
    loader_module: str = __name__,
    method: str = KIND,
) -> dict[str, Any]:
    """The policy-file payload of a planner: its settings, and its preview's numbers.

    Args:
        config: The planner's settings (with ``to_dict``, ``task``, ``seed`` and
            ``task_kwargs``).
        result: Its preview episode, or ``None``.
        kind: The policy kind (another planner's, e.g. ``"mujoco_rollout"``).
        loader_module: The module that registers ``kind``'s loader.
        method: What made it (``"rollout"``; ``"optimum"`` for a proxy-optimum search).
    """
    info: dict[str, Any] = {"method": method, "algo": KIND, "seed": config.seed, "train_steps": 0}
    if result is not None:
        info["preview"] = {k: v for k, v in asdict(result).items() if k != "extra"}
    return {
        "kind": kind,
        "loader_module": loader_module,
        "task_id": resolve_task(config.task).id,
        "task_kwargs": dict(config.task_kwargs or {}),
        "config": config.to_dict(),
        "state": {},
        "info": info,
    }


def save_rollout(
    path: str | os.PathLike[str], config: RolloutConfig, result: PreviewResult | None
) -> Path:
    """Write a planner's policy file that ``demokit eval`` plays."""
    return save_policy(path, rollout_payload(config, result))


def load_rollout_policy(payload: Mapping[str, Any]) -> RolloutPlanner:
    """The loader registered for kind ``"rollout"``."""
    config = RolloutConfig.from_payload(payload, "rollout-planner settings")
    return RolloutPlanner(config, str(payload["task_id"]))


def _train(config: RolloutConfig, progress: bool) -> PreviewResult:
    """Play the preview episode, with a bar over its steps when ``progress`` is on."""
    total = config.preview_steps or DEFAULT_PREVIEW_STEPS
    with step_progress(f"rollout {config.task}", total, progress, "score {:.0f}") as report:
        return preview(config, progress=report)


#: The Atari rollout planner's registry entry (``--algo rollout`` on an Atari task).
ALGORITHM = Algorithm(
    name="rollout",
    config=RolloutConfig,
    train=_train,
    save=lambda path, result, config: save_rollout(path, config, result),
    load=load_rollout_policy,
    kinds=(KIND,),
    bases=lambda base_id: base_id.startswith("ALE/"),
    steps_field="preview_steps",
    unset={"preview_steps": DEFAULT_PREVIEW_STEPS},
)


def _register() -> None:
    for kind in ALGORITHM.kinds:
        register_policy_kind(kind, ALGORITHM.load)


_register()

__all__ = [
    "ALGORITHM",
    "DEFAULT_PREVIEW_STEPS",
    "KIND",
    "PreviewResult",
    "RolloutConfig",
    "RolloutPlanner",
    "emulator",
    "load_rollout_policy",
    "plan_candidates",
    "preview",
    "rollout_payload",
    "save_rollout",
]
