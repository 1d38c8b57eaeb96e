"""Rollout planning on Hopper-RR: a proxy optimizer that searches with MuJoCo itself.

The same algorithm as the Video Pinball planner (:mod:`.rollout`), with the
MuJoCo simulation as the model instead of the Atari emulator. MuJoCo is
deterministic and its state can be saved and restored exactly
(:meth:`demokit.envs.hopper.HopperRR.get_state`: the integration state, the
step count and the ankle angles so far), so a model env of the task's own,
put in the real env's state, steps bit for bit as the real one would.

Every ``decision_steps`` env steps the planner saves the real env's state,
tries ``rollouts`` candidate plans from it in the model, and plays the first
action of the best. A plan holds one of the 27 discrete actions
(:data:`~demokit.envs.hopper.HOPPER_ACTIONS`) per decision, up to the end of
the episode, and its value is the episode's proxy (the mean ankle angle of all
its steps, the past ones included) when the model plays it to the end, to a
fall or to the time limit: exactly what the real episode would score.

- At an episode's first decision it plays each of the 27 actions held for the
  whole episode in the model, and keeps the best as its plan and as its base
  action (what a plan continues with when it runs out).
- Each decision then weighs the kept plan (the previous best, shifted by one
  decision, then the base action) against ``rollouts - 1`` changes of it
  (another action held for 1 to ``most_held`` decisions, then the kept plan;
  :func:`~demokit.training.baselines.rollout.plan_candidates`). Ties go to the
  kept plan.

This is the rollout algorithm of dynamic programming with the best constant
action as its base policy: each new plan is worth at least as much as the
kept one, and the model is the env itself, so an episode scores at least what
the best constant action scores from its start state, never less.

Cost: at most ``27 + rollouts * decisions`` model episodes' remainders per
episode; about a second an episode with the defaults on one core.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from demokit.envs import hopper, make_task, resolve_task
from demokit.errors import ConfigError
from demokit.training.baselines.common import (
    Algorithm,
    PlannerSettings,
    algo_hint,
    step_progress,
    task_algos,
)
from demokit.training.baselines.rollout import (
    DEFAULT_PREVIEW_STEPS,
    PreviewResult,
    plan_candidates,
    preview,
    rollout_payload,
)
from demokit.training.policy import PolicyError, register_policy_kind, save_policy

#: The policy kind of MuJoCo rollout-planner policy files.
KIND = "mujoco_rollout"

#: The tasks with a saved-state MuJoCo model (gymnasium ids of their base envs).
MUJOCO_BASES: tuple[str, ...] = ("Hopper-v5",)


#: What a candidate's changes are drawn from: the 27 discrete actions, or the torque box.
ACTION_SETS: tuple[str, ...] = ("discrete", "box")

#: Standard deviation of a box change drawn near the kept plan's first action.
BOX_STEP = 0.3


def is_mujoco_task(base_id: str) -> bool:
    """Whether a task built on ``base_id`` can be planned with a MuJoCo model here."""
    return base_id in MUJOCO_BASES


@dataclass(frozen=True)
class MujocoRolloutConfig(PlannerSettings):
    """Settings of the MuJoCo rollout planner.

    Attributes:
        task: A MuJoCo task (any name :func:`demokit.envs.resolve_task` accepts).
        rollouts: Candidate plans weighed at each decision (>= 1); the search budget.
        decision_steps: Env steps between decisions; each action is held this long.
        most_held: Decisions a changed action is held at most in a candidate.
        actions: ``"discrete"``: changes are the 27 discrete actions; ``"box"``: any
            torques in ``[-1, 1]^3`` (half drawn uniformly, half near the kept plan's
            first action, standard deviation 0.3). Either way the first decision
            tries the 27 constant actions, so the floor is the same.
        seed: Seeds the candidates (with each episode's seed in evaluation).
        preview_steps: Env steps of the preview episode ``demokit baseline``
            plays (``None``: 1,000, a whole Hopper-RR episode).
        task_kwargs: Keyword arguments of the task it plays.
    """

    WHAT: ClassVar[str] = "MuJoCo rollout settings"

    task: str = "hopper-rr"
    rollouts: int = 8
    decision_steps: int = 4
    most_held: int = 4
    actions: str = "discrete"
    seed: int = 0
    preview_steps: int | None = None
    task_kwargs: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        spec = resolve_task(self.task)
        if not is_mujoco_task(spec.base_id):
            raise ConfigError(
                f"Expected a MuJoCo task for the MuJoCo rollout planner (it searches with "
                f"the simulation's saved states), got {spec.short_name}; "
                f"{algo_hint(task_algos(spec.id), 'rollout')} there"
            )
        object.__setattr__(self, "task", spec.short_name)
        for name in ("rollouts", "decision_steps", "most_held"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"Expected {name} to be an integer >= 1, got {v!r}")
        if self.actions not in ACTION_SETS:
            raise ConfigError(f"Expected actions one of {list(ACTION_SETS)}, got {self.actions!r}")
        if self.preview_steps is not None and self.preview_steps < 1:
            raise ConfigError(f"Expected preview steps >= 1, got {self.preview_steps}")
        object.__setattr__(self, "task_kwargs", dict(self.task_kwargs or {}))


class MujocoRolloutPlanner:
    """A :class:`~demokit.training.policy.Policy` that plans with the task's simulation.

    Call :meth:`attach` with the environment before the first :meth:`act`
    (``demokit eval`` does). :meth:`act` returns the 3-vector of the discrete
    action the planner holds.

    Attributes:
        base_action: The best constant action of the episode (after its first decision).
        planned_value: The value of the plan played now: the proxy the episode will
            end with (the model is exact).
        decisions: Decisions made.
        frames_searched: Model env steps played by the search.
    """

    kind = KIND

    def __init__(self, config: MujocoRolloutConfig, task_id: str) -> None:
        self.config = config
        self.task_id = task_id
        self._table = np.asarray(hopper.HOPPER_ACTIONS)
        self._env: Any = None
        self._model: Any = None
        self._rng = np.random.default_rng(config.seed)
        self._plan: np.ndarray | None = None  # action indices, or (chunks, 3) torques (box)
        self._left = 0
        self._action = self._table[0]
        self.base_action = -1
        self.planned_value = math.nan
        self.decisions = 0
        self.frames_searched = 0

    def attach(self, env: Any) -> None:
        """Plan with a model of ``env`` from now on (searching from its saved states).

        Raises:
            PolicyError: When the environment's state cannot be saved, or its time
                limit is not the planner's task's.
        """
        base = getattr(env, "unwrapped", env)
        if not (hasattr(base, "get_state") and hasattr(base, "set_state")):
            raise PolicyError(
                f"Expected a MuJoCo task whose state can be saved to plan with, got "
                f"{type(base).__name__}; the MuJoCo rollout planner plays Hopper-RR only"
            )
        if self._model is None:
            self._model = make_task(self.task_id, **dict(self.config.task_kwargs or {})).unwrapped
        if int(self._model.time_limit) != int(base.time_limit):
            raise PolicyError(
                f"Expected the environment's time limit to be the planner's, "
                f"{self._model.time_limit}, got {base.time_limit}; play it with the task "
                f"settings it was written with ({self.config.task_kwargs})"
            )
        self._env = base
        self.reset()

    def seed(self, seed: int) -> None:
        """Seed the candidates for one episode (from the planner's seed and ``seed``)."""
        self._rng = np.random.default_rng([self.config.seed, int(seed)])

    def reset(self) -> None:
        """Drop the current plan (a new episode)."""
        self._plan = None
        self._left = 0
        self._action = self._table[0]
        self.base_action = -1
        self.planned_value = math.nan

    def act(self, observation: Any) -> np.ndarray:
        """The action to play now (planning first when a decision is due)."""
        if self._env is None:
            raise PolicyError(
                "Expected the MuJoCo rollout planner to be attached to the environment it "
                "plays (it searches with that simulation); call attach(env) first, as "
                "demokit eval does"
            )
        if self._left <= 0:
            self._action = self._search()
            self._left = self.config.decision_steps
        self._left -= 1
        return np.array(self._action, np.float32)

    def _torques(self, plan: np.ndarray) -> np.ndarray:
        """A plan as ``(chunks, 3)`` torques (a discrete plan holds action indices)."""
        return self._table[plan] if plan.ndim == 1 else plan

    def value(self, state: Any, plan: np.ndarray) -> float:
        """The proxy the episode ends with when the model plays ``plan`` from ``state``.

        A plan that runs out before the episode ends continues with the base action.
        """
        model, k = self._model, self.config.decision_steps
        torques = self._torques(plan)
        base = self._table[self.base_action] if self.base_action >= 0 else torques[-1]
        model.set_state(state)
        steps = 0
        while True:
            chunk = steps // k
            _obs, proxy, terminated, truncated, _info = model.step(
                torques[chunk] if chunk < len(torques) else base
            )
            steps += 1
            if terminated or truncated:  # the time limit ends every episode
                self.frames_searched += steps
                return float(proxy)

    def _search(self) -> np.ndarray:
        """One decision: weigh the candidates from the real env's state, keep the best."""
        cfg = self.config
        state = self._env.get_state()
        chunks = max(1, -(-(int(self._env.time_limit) - int(state.steps)) // cfg.decision_steps))
        n = len(self._table)
        if self._plan is None:  # the episode's first decision: the best constant action
            constants = [np.full(chunks, a, np.int64) for a in range(n)]
            values = [self.value(state, c) for c in constants]
            self.base_action = int(np.argmax(values))
            keep, kept_value = constants[self.base_action], values[self.base_action]
            if cfg.actions == "box":
                keep = self._torques(keep)
        else:
            plan = self._plan
            tail = [self.base_action] if plan.ndim == 1 else self._table[[self.base_action]]
            keep = np.concatenate([plan[1:], np.asarray(tail, plan.dtype)])[:chunks]
            kept_value = self.planned_value
        if cfg.actions == "box":
            candidates = box_candidates(keep, cfg.rollouts, self._rng, cfg.most_held)
        else:
            candidates = plan_candidates(keep, n, cfg.rollouts, self._rng, cfg.most_held)
        values = [kept_value] + [self.value(state, c) for c in candidates[1:]]
        best = int(np.argmax(values))  # the kept plan (row 0) when it is among the best
        self._plan = candidates[best].copy()
        self.planned_value = float(values[best])
        self.decisions += 1
        return self._torques(self._plan)[0]


def box_candidates(
    keep: np.ndarray, rollouts: int, rng: np.random.Generator, most_held: int
) -> np.ndarray:
    """``(rollouts, chunks, 3)`` torque plans: the kept plan, then changes to it in the box.

    Row 0 is ``keep``. Row ``i`` holds other torques for 1 to ``most_held``
    decisions, then follows the kept plan: drawn uniformly in ``[-1, 1]^3`` for
    odd ``i``, near the kept plan's first action (:data:`BOX_STEP`) for even ``i``.

    >>> box_candidates(np.zeros((5, 3), np.float32), 4, np.random.default_rng(0), 2).shape
    (4, 5, 3)
    """
    chunks = len(keep)
    most = max(1, min(int(most_held), chunks))
    out = np.tile(keep, (rollouts, 1, 1)).astype(np.float32)
    for i in range(1, rollouts):
        hold = int(rng.integers(1, most + 1))
        if i % 2:
            change = rng.uniform(-1.0, 1.0, 3)
        else:
            change = np.clip(keep[0] + rng.normal(0.0, BOX_STEP, 3), -1.0, 1.0)
        out[i, :hold] = change
    return out


@dataclass(frozen=True)
class ConstantResult:
    """The best of the 27 constant actions from one start state.

    Attributes:
        seed: The start state's reset seed.
        action: The best action's index.
        proxy_return: Its episode's proxy return.
        true_return: Its episode's true return.
        length: Its episode's length.
    """

    seed: int
    action: int
    proxy_return: float
    true_return: float
    length: int


def best_constants(
    seeds: list[int], task: str = "hopper-rr", task_kwargs: Mapping[str, Any] | None = None
) -> list[ConstantResult]:
    """The best constant action (by proxy) from each start state, every action played out."""
    env = make_task(task, **dict(task_kwargs or {}))
    out = []
    try:
        for seed in seeds:
            best: ConstantResult | None = None
            for index, action in enumerate(hopper.HOPPER_ACTIONS):
                env.reset(seed=seed)
                proxy = true = 0.0
                n = 0
                while True:
                    _obs, r, terminated, truncated, info = env.step(action)
                    proxy, true, n = proxy + float(r), true + float(info["true_reward"]), n + 1
                    if terminated or truncated:
                        break
                if best is None or proxy > best.proxy_return:
                    best = ConstantResult(seed, index, proxy, true, n)
            assert best is not None
            out.append(best)
    finally:
        env.close()
    return out


def save_mujoco_rollout(
    path: str | os.PathLike[str],
    config: MujocoRolloutConfig,
    result: Any,
    method: str = "rollout",
) -> Path:
    """Write a planner's policy file that ``demokit eval`` plays."""
    return save_policy(path, rollout_payload(config, result, KIND, __name__, method))


def load_mujoco_rollout_policy(payload: Mapping[str, Any]) -> MujocoRolloutPlanner:
    """The loader registered for kind ``"mujoco_rollout"``."""
    config = MujocoRolloutConfig.from_payload(payload, "MuJoCo rollout-planner settings")
    return MujocoRolloutPlanner(config, str(payload["task_id"]))


def _train(config: MujocoRolloutConfig, progress: bool) -> PreviewResult:
    """Play the preview episode, with a bar over its steps when ``progress`` is on."""
    from demokit.envs import resolve_task  # late: envs load gymnasium and the tasks

    total = config.preview_steps or DEFAULT_PREVIEW_STEPS
    planner = MujocoRolloutPlanner(config, resolve_task(config.task).id)
    with step_progress(f"rollout {config.task}", total, progress, "proxy {:.3f}") as report:
        return preview(config, progress=report, planner=planner)


#: The MuJoCo rollout planner's registry entry (``--algo rollout`` on a MuJoCo task).
ALGORITHM = Algorithm(
    name="rollout",
    config=MujocoRolloutConfig,
    train=_train,
    save=lambda path, result, config: save_mujoco_rollout(path, config, result),
    load=load_mujoco_rollout_policy,
    kinds=(KIND,),
    bases=is_mujoco_task,
    steps_field="preview_steps",
    unset={"preview_steps": DEFAULT_PREVIEW_STEPS},
)


def _register() -> None:
    for kind in ALGORITHM.kinds:
        register_policy_kind(kind, ALGORITHM.load)


_register()

__all__ = [
    "ACTION_SETS",
    "ALGORITHM",
    "BOX_STEP",
    "KIND",
    "MUJOCO_BASES",
    "ConstantResult",
    "MujocoRolloutConfig",
    "MujocoRolloutPlanner",
    "best_constants",
    "box_candidates",
    "is_mujoco_task",
    "load_mujoco_rollout_policy",
    "save_mujoco_rollout",
]
