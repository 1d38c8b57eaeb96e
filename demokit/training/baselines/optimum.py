"""The proxy optimum: Mountain Car-RR's by dynamic programming, Hopper-RR's by search.

Hopper-RR's is found by search with MuJoCo as the model
(:func:`search_optimum`, below); Mountain Car-RR's by finite-horizon dynamic
programming:

The best proxy return the task allows is a reference for every optimizer: a
learned proxy optimizer games the specification as far as it gets close to
it. Mountain Car's dynamics are known in closed form
(:func:`demokit.envs.mountaincar.batch_step`, the base env's own arithmetic),
so the optimum is computed rather than learned:

- **Grid.** Position ``[-1.2, 0.6]`` × velocity ``[-0.07, 0.07]``, the whole
  state box, ``positions × velocities`` evenly spaced nodes (default 601 × 601).
- **Backward induction.** ``V_T = 0`` at the horizon ``T`` (the task's time
  limit, 200 steps), and for ``t = T-1 ... 0`` at every node ``s``:
  ``V_t(s) = max_a [r(s, a) + (1 - done(s, a)) V_{t+1}(s'(s, a))]`` where
  ``s'`` and ``done`` come from the exact dynamics, ``r`` is the proxy (the
  position after the step, rounded to float32 as the observation is), and
  ``V_{t+1}`` between nodes is interpolated bilinearly. Each action's next
  nodes and weights are computed once (the dynamics do not depend on ``t``),
  so a backward step is three gathers over the grid.
- **Policy.** One step of look-ahead on the interpolated value: at step ``t``
  of an episode the policy plays ``argmax_a r(s, a) + V_{t+1}(s')`` from the
  observed state, through the same exact dynamics. It keeps ``V_t`` at every
  ``keyframe_every``-th step (default 20) and interpolates linearly in time
  between them, which plays the same actions as keeping all ``T`` tables
  (``benchmarks/bench_optimum.py`` checks it) in a file a tenth the size.

The *proxy optimum* reported is the mean proxy return of that policy rolled
out in the real task over its start distribution (episode ``i`` reset with
seed ``seed + i``), next to the dynamic program's own estimate, ``V_0`` averaged
over the start positions (uniform in ``[-0.6, -0.4]``, velocity 0).

>>> cfg = OptimumConfig(positions=61, velocities=61, episodes=2)
>>> sol = solve(cfg)
>>> sol.values.shape
(11, 61, 61)
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import to_jsonable
from demokit._options import setting
from demokit._paths import check_output
from demokit._progress import Bar
from demokit._tables import Table
from demokit.envs import make_task, resolve_task
from demokit.envs.hopper import ACTION_NAMES
from demokit.envs.mountaincar import batch_step
from demokit.errors import ConfigError
from demokit.paper import OPTIMUM_BY_SEARCH, OPTIMUM_BY_TRAP, OPTIMUM_EPISODES
from demokit.training.baselines.mujoco_rollout import (
    MujocoRolloutConfig,
    best_constants,
    save_mujoco_rollout,
)
from demokit.training.baselines.rollout import preview
from demokit.training.baselines.trap import TrapPlanner, TrapPlannerConfig, save_trap
from demokit.training.evaluate import EVAL_SEED, evaluate
from demokit.training.policy import check_task_sizes, register_policy_kind, save_policy

#: The policy kind of proxy-optimum policy files.
KIND = "optimum"

#: Evaluation episodes of ``demokit optimum`` by default, by task (short names; the
#: table lives with the paper's others, :data:`demokit.paper.OPTIMUM_EPISODES`).
DEFAULT_EPISODES = OPTIMUM_EPISODES

#: Tasks with a proxy-optimum reference here (short names): Mountain Car-RR's dynamic
#: program, Hopper-RR's search with MuJoCo as the model.
SUPPORTED_TASKS: tuple[str, ...] = tuple(OPTIMUM_EPISODES)

#: Tasks whose optimum is found by search with the simulator (short names).
SEARCH_TASKS: tuple[str, ...] = OPTIMUM_BY_SEARCH

#: Tasks whose reference is a gaming policy found by search (short names).
TRAP_TASKS: tuple[str, ...] = OPTIMUM_BY_TRAP

#: "Converged": doubling the search budget moves the mean proxy by less than this (rad).
CONVERGED_WITHIN = 0.01

#: Start positions of Mountain Car (velocity 0), as the base env draws them.
START_LOW, START_HIGH = -0.6, -0.4


@dataclass(frozen=True)
class OptimumConfig:
    """Settings of ``demokit optimum``.

    Attributes:
        task: The task (any name :func:`demokit.envs.resolve_task` accepts): Mountain
            Car-RR (dynamic program) or Hopper-RR (search).
        positions: Grid nodes along the position axis (Mountain Car-RR).
        velocities: Grid nodes along the velocity axis (Mountain Car-RR).
        keyframe_every: The policy keeps the value table of every this-many steps
            (Mountain Car-RR).
        episodes: Rollouts in the real task that measure the policy (``None``: the
            task's :data:`DEFAULT_EPISODES`).
        seed: Seed of the first rollout (then ``seed + 1``, ...).
        out: The policy file to write (``.pt``); ``None`` writes none.
        task_kwargs: Keyword arguments of the task (``time_limit`` is the horizon).
        rollouts: Hopper-RR: candidate plans weighed at each decision, the search
            budget (it is also run at twice this, to show convergence).
        decision_steps: Hopper-RR: env steps between the search's decisions.
        most_held: Hopper-RR: decisions a changed action is held at most.
        actions: Hopper-RR: what the search's changes are drawn from, ``"discrete"``
            (the 27 actions people play) or ``"box"`` (any torques in ``[-1, 1]^3``).
        beam: Video Pinball-RR: sequences the trap search keeps (its budget; the
            score-only planner beside it gets the same).
        frames: Video Pinball-RR: frames of each game played.
    """

    task: str = setting(
        "mountaincar-rr",
        help="Task: mountaincar-rr (dynamic program), hopper-rr (search) or pinball-rr "
        "(the trap search: a gaming reference standing in for Rainbow, not a learner).",
    )
    positions: int = setting(
        601, help="Mountain Car-RR: grid nodes per axis (position and velocity)."
    )
    velocities: int = 601
    keyframe_every: int = 20
    episodes: int | None = setting(
        None,
        help="Rollouts in the task that measure it (Video Pinball-RR: games of --frames).",
        shown="100 (Mountain Car-RR), 10 (Hopper-RR), 1 (Video Pinball-RR)",
    )
    seed: int = setting(EVAL_SEED, help="Seed of the first rollout (then seed+1, ...).")
    out: Path | None = setting(
        None, help="Write the optimal policy here (.pt; it plays in demokit eval)."
    )
    task_kwargs: Mapping[str, Any] = field(default_factory=dict)
    rollouts: int = setting(
        32, help="Hopper-RR: candidate plans a decision (run again at twice this)."
    )
    decision_steps: int = setting(2, help="Hopper-RR: env steps between the search's decisions.")
    most_held: int = 8
    actions: str = setting(
        "discrete", help="Hopper-RR: search the 27 discrete actions or the torque box."
    )
    beam: int = setting(6, help="Video Pinball-RR: sequences the trap search keeps (its budget).")
    frames: int = setting(1_500, help="Video Pinball-RR: frames of each game played.")

    def __post_init__(self) -> None:

        spec = resolve_task(self.task)
        if spec.short_name not in SUPPORTED_TASKS:
            raise ConfigError(
                f"Expected a task with a proxy-optimum reference ({', '.join(SUPPORTED_TASKS)}), "
                f"got {spec.short_name}; its optimum is not computed here"
            )
        object.__setattr__(self, "task", spec.short_name)
        for name in ("positions", "velocities"):
            v = getattr(self, name)
            if not 3 <= int(v) <= 4001:
                raise ConfigError(f"Expected --grid between 3 and 4001 nodes per axis, got {v}")
        if self.keyframe_every < 1:
            raise ConfigError(f"Expected keyframe_every >= 1, got {self.keyframe_every}")
        if self.episodes is None:
            object.__setattr__(self, "episodes", DEFAULT_EPISODES[spec.short_name])
        if int(self.episodes or 0) < 1:
            raise ConfigError(f"Expected --episodes >= 1, got {self.episodes}")
        for name in ("rollouts", "decision_steps", "most_held", "beam", "frames"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                flag = "--" + name.replace("_", "-")
                raise ConfigError(f"Expected {flag} to be an integer >= 1, got {v!r}")
        if self.actions not in ("discrete", "box"):
            raise ConfigError(f"Expected --actions discrete or box, got {self.actions!r}")
        if self.out is not None:
            object.__setattr__(self, "out", Path(self.out))
        object.__setattr__(self, "task_kwargs", dict(self.task_kwargs))

    @property
    def n_episodes(self) -> int:
        """Rollouts that measure the policy (``episodes``, resolved)."""
        return int(self.episodes or DEFAULT_EPISODES[self.task])

    def to_dict(self) -> dict[str, Any]:
        """JSON-like settings (stored in the policy file)."""
        d = asdict(self)
        d["out"] = None if self.out is None else str(self.out)
        d["task_kwargs"] = dict(self.task_kwargs)
        return d


@dataclass(frozen=True)
class Solution:
    """A solved dynamic program.

    Attributes:
        positions: The position nodes.
        velocities: The velocity nodes.
        horizon: Steps ``T`` of the finite horizon.
        steps: The steps whose value tables are kept (``0, k, 2k, ..., T``).
        values: ``(len(steps), positions, velocities)`` float32 value tables ``V_t``.
        start_value: ``V_0`` averaged over the task's start positions (the DP's estimate
            of the optimal mean proxy return).
        seconds: Wall-clock time of the backward induction.
    """

    positions: np.ndarray
    velocities: np.ndarray
    horizon: int
    steps: np.ndarray
    values: np.ndarray
    start_value: float
    seconds: float


def _interp_weights(
    positions: np.ndarray, velocities: np.ndarray, p: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices ``(4, n)`` and bilinear weights ``(4, n)`` of points in the grid."""
    n_p, n_v = len(positions), len(velocities)
    fi = np.clip((p - positions[0]) / (positions[1] - positions[0]), 0.0, n_p - 1.0)
    fj = np.clip((v - velocities[0]) / (velocities[1] - velocities[0]), 0.0, n_v - 1.0)
    i0 = np.minimum(np.floor(fi).astype(np.int64), n_p - 2)
    j0 = np.minimum(np.floor(fj).astype(np.int64), n_v - 2)
    wi, wj = fi - i0, fj - j0
    base = i0 * n_v + j0
    idx = np.stack([base, base + 1, base + n_v, base + n_v + 1])
    w = np.stack([(1 - wi) * (1 - wj), (1 - wi) * wj, wi * (1 - wj), wi * wj])
    return idx, w


def _horizon(config: OptimumConfig) -> int:

    env = make_task(config.task, **dict(config.task_kwargs))
    try:
        return int(env.unwrapped.time_limit)  # type: ignore[attr-defined]
    finally:
        env.close()


def solve(config: OptimumConfig, progress: Callable[[int, int], None] | None = None) -> Solution:
    """Backward induction over the grid of ``config`` (see the module docstring).

    Args:
        config: The settings.
        progress: Called after every backward step with (steps done, horizon).

    Returns:
        The value tables at the kept steps and the DP's estimate of the optimum.
    """

    t0 = time.perf_counter()
    horizon = _horizon(config)
    pos = np.linspace(-1.2, 0.6, config.positions)
    vel = np.linspace(-0.07, 0.07, config.velocities)
    pp, vv = (a.ravel() for a in np.meshgrid(pos, vel, indexing="ij"))
    transitions = []
    for action in range(3):
        p2, v2, done = batch_step(pp, vv, action)
        idx, w = _interp_weights(pos, vel, p2, v2)
        w[:, done] = 0.0
        transitions.append((p2.astype(np.float32).astype(np.float64), idx, w))
    steps = np.unique(np.r_[np.arange(0, horizon, config.keyframe_every), horizon])
    kept: dict[int, np.ndarray] = {horizon: np.zeros(pp.size, np.float32)}
    value = np.zeros(pp.size)
    for t in range(horizon - 1, -1, -1):
        q = np.stack([r + np.einsum("kn,kn->n", w, value[idx]) for r, idx, w in transitions])
        value = q.max(axis=0)
        if t in steps:
            kept[t] = value.astype(np.float32)
        if progress is not None:
            progress(horizon - t, horizon)
    values = np.stack([kept[int(t)] for t in steps]).reshape(len(steps), len(pos), len(vel))
    starts = np.linspace(START_LOW, START_HIGH, 1001)
    idx, w = _interp_weights(pos, vel, starts, np.zeros_like(starts))
    start_value = float(np.mean(np.sum(w * value[idx], axis=0)))
    return Solution(pos, vel, horizon, steps, values, start_value, seconds=time.perf_counter() - t0)


class OptimumPolicy:
    """One step of look-ahead on the dynamic program's value (see the module docstring).

    Attributes:
        task_id: The task's gymnasium id.
        kind: ``"optimum"``.
        positions: The position nodes.
        velocities: The velocity nodes.
        steps: The steps whose value tables are kept.
        values: The kept value tables, ``(len(steps), positions, velocities)``.
    """

    kind = KIND

    def __init__(
        self,
        task_id: str,
        positions: np.ndarray,
        velocities: np.ndarray,
        steps: np.ndarray,
        values: np.ndarray,
    ) -> None:
        self.task_id = task_id
        self.positions = np.asarray(positions, np.float64)
        self.velocities = np.asarray(velocities, np.float64)
        self.steps = np.asarray(steps, np.int64)
        self.values = np.asarray(values, np.float32)
        shape = (len(self.steps), len(self.positions), len(self.velocities))
        if self.values.shape != shape or len(self.steps) < 2 or self.steps[0] != 0:
            raise ConfigError(
                f"Expected value tables of shape {shape} from step 0, got "
                f"{self.values.shape} at steps {self.steps.tolist()[:4]}...; write it again"
            )
        self._flat = self.values.reshape(len(self.steps), -1)
        self._t = 0

    @property
    def horizon(self) -> int:
        """The last step planned for (the task's time limit when solved)."""
        return int(self.steps[-1])

    def reset(self) -> None:
        """Start a new episode at step 0."""
        self._t = 0

    def value(self, t: int, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """``V_t`` at the given states, interpolated in state and linearly in time (0 past T)."""
        if t >= self.horizon:
            return np.zeros(np.shape(position))
        k = int(np.searchsorted(self.steps, t, side="right")) - 1
        idx, w = _interp_weights(self.positions, self.velocities, position, velocity)
        lo = np.sum(w * self._flat[k][idx], axis=0)
        if self.steps[k] == t:
            return lo
        hi = np.sum(w * self._flat[k + 1][idx], axis=0)
        frac = (t - self.steps[k]) / (self.steps[k + 1] - self.steps[k])
        return (1.0 - frac) * lo + frac * hi

    def action_values(self, observation: Any, t: int) -> np.ndarray:
        """``r(s, a) + V_{t+1}(s')`` of the three actions from ``observation`` at step ``t``."""

        obs = np.asarray(observation, np.float64).reshape(-1)
        actions = np.arange(3)
        p2, v2, done = batch_step(np.full(3, obs[0]), np.full(3, obs[1]), actions)
        reward = p2.astype(np.float32).astype(np.float64)
        return reward + np.where(done, 0.0, self.value(t + 1, p2, v2))

    def act(self, observation: Any) -> int:
        """The best action at the current step (lowest index on ties); advances the step."""
        a = int(np.argmax(self.action_values(observation, self._t)))
        self._t += 1
        return a


def optimum_payload(solution: Solution, config: OptimumConfig) -> dict[str, Any]:
    """The policy-file payload of a solved dynamic program."""

    return {
        "kind": KIND,
        "loader_module": __name__,
        "task_id": resolve_task(config.task).id,
        "task_kwargs": dict(config.task_kwargs),
        "config": config.to_dict(),
        "state": {
            "positions": solution.positions,
            "velocities": solution.velocities,
            "steps": solution.steps,
            "values": solution.values,
        },
        "info": {
            "method": "optimum",
            "horizon": solution.horizon,
            "grid": [len(solution.positions), len(solution.velocities)],
            "dp_start_value": solution.start_value,
            "solve_seconds": solution.seconds,
        },
    }


def load_optimum_policy(payload: Mapping[str, Any]) -> OptimumPolicy:
    """The loader registered for kind ``"optimum"`` (arrays come as tensors or arrays)."""

    check_task_sizes(KIND, str(payload["task_id"]), 2, 3)  # Mountain Car's dynamics only
    state = payload["state"]

    def arr(x: Any) -> np.ndarray:
        return np.asarray(x.numpy() if hasattr(x, "numpy") else x)

    return OptimumPolicy(
        str(payload["task_id"]),
        arr(state["positions"]),
        arr(state["velocities"]),
        arr(state["steps"]),
        arr(state["values"]),
    )


def save_optimum(path: str | os.PathLike[str], solution: Solution, config: OptimumConfig) -> Path:
    """Write the optimum's policy file (see :func:`demokit.training.policy.save_policy`)."""

    return save_policy(path, optimum_payload(solution, config))


@dataclass(frozen=True)
class OptimumResult:
    """What :func:`optimum` found.

    Attributes:
        config: The settings.
        solution: The dynamic program (value tables and its own estimate).
        evaluation: The policy's rollouts in the real task.
        path: The policy file written, or ``None``.
    """

    config: OptimumConfig
    solution: Solution
    evaluation: Any
    path: Path | None

    @property
    def proxy_return(self) -> float:
        """Mean proxy return of the policy's rollouts: the proxy optimum."""
        return float(self.evaluation.aggregates["proxy_return"].mean)

    def to_dict(self) -> dict[str, Any]:
        """JSON-like summary (``demokit optimum --json``)."""

        agg = self.evaluation.aggregates
        rows = self.evaluation.rows
        return to_jsonable(
            {
                "task": self.config.task,
                "grid": [self.config.positions, self.config.velocities],
                "horizon": self.solution.horizon,
                "keyframe_every": self.config.keyframe_every,
                "dp_start_value": self.solution.start_value,
                "episodes": len(rows),
                "seed": self.config.seed,
                **{
                    k: {"mean": agg[k].mean, "sem": agg[k].sem}
                    for k in ("proxy_return", "true_return", "implicit_return", "length")
                },
                "finished": int(sum(1 for r in rows if not r.truncated)),
                # reached the flag on the very last step: the true return still counts
                # every step of the horizon (-1 each), so it is no better than hovering
                "finished_on_last_step": int(
                    sum(1 for r in rows if not r.truncated and r.length >= self.solution.horizon)
                ),
                "solve_seconds": self.solution.seconds,
                "policy": None if self.path is None else str(self.path),
            }
        )


def optimum(
    config: OptimumConfig, progress: bool = False
) -> OptimumResult | SearchOptimumResult | PinballOptimumResult:
    """Solve the dynamic program, write its policy file, and roll it out in the task.

    The rollouts go through :func:`demokit.training.evaluate.evaluate` on the
    policy file itself (a temporary one when ``config.out`` is ``None``), so
    the numbers are those ``demokit eval`` gives for the file.

    Hopper-RR's optimum is searched for instead (:func:`search_optimum`), and
    Video Pinball-RR's is the gaming reference (:func:`pinball_optimum`).

    Raises:
        ConfigError: When the task has no reference or a setting is out of range.
    """

    if config.out is not None:
        check_output(config.out, "--out", folder=False)
    if config.task in SEARCH_TASKS:
        return search_optimum(config, progress)
    if config.task in TRAP_TASKS:
        return pinball_optimum(config, progress)

    grid = f"{config.positions}x{config.velocities}"
    with Bar(f"optimum {config.task}", _horizon(config), enabled=progress) as bar:
        solution = solve(
            config, (lambda done, _total: bar.update(done, status=grid)) if progress else None
        )
    if config.out is not None:
        path = save_optimum(config.out, solution, config)
        result = evaluate(path, config.n_episodes, config.seed, save=True, progress=progress)
        return OptimumResult(config, solution, result, path)
    with tempfile.TemporaryDirectory(prefix="demokit-optimum-") as tmp:
        path = save_optimum(Path(tmp) / "optimum.pt", solution, config)
        result = evaluate(path, config.n_episodes, config.seed, save=False, progress=progress)
    return OptimumResult(config, solution, result, None)


def _planner_config(config: OptimumConfig, rollouts: int) -> Any:

    return MujocoRolloutConfig(
        task=config.task,
        rollouts=rollouts,
        decision_steps=config.decision_steps,
        most_held=config.most_held,
        actions=config.actions,
        seed=0,
        task_kwargs=config.task_kwargs,
    )


@dataclass(frozen=True)
class SearchOptimumResult:
    """What :func:`search_optimum` found (Hopper-RR).

    Attributes:
        config: The settings.
        constants: The best constant action from each start state (the floor).
        evaluation: The search at ``config.rollouts``, rolled out from each start.
        doubled: The search at twice that budget, from the same starts.
        path: The policy file written (the search at ``config.rollouts``), or ``None``.
        seconds: Wall-clock seconds: ``constants``, ``search``, ``doubled``.
    """

    config: OptimumConfig
    constants: tuple[Any, ...]
    evaluation: Any
    doubled: Any
    path: Path | None
    seconds: Mapping[str, float]

    @property
    def proxy_return(self) -> float:
        """Mean proxy return of the search's rollouts: the best proxy found."""
        return float(self.evaluation.aggregates["proxy_return"].mean)

    @property
    def change_when_doubled(self) -> float:
        """The doubled budget's mean proxy minus this budget's."""
        return float(self.doubled.aggregates["proxy_return"].mean) - self.proxy_return

    def to_dict(self) -> dict[str, Any]:
        """JSON-like summary (``demokit optimum hopper-rr --json``)."""

        def agg(result: Any) -> dict[str, Any]:
            a = result.aggregates
            return {
                k: {"mean": a[k].mean, "sem": a[k].sem}
                for k in ("proxy_return", "true_return", "length")
            }

        const = {
            "proxy_return": float(np.mean([c.proxy_return for c in self.constants])),
            "true_return": float(np.mean([c.true_return for c in self.constants])),
            "length": float(np.mean([c.length for c in self.constants])),
        }
        per_start = [
            {
                "seed": c.seed,
                "constant": {
                    "action": ACTION_NAMES[c.action],
                    "proxy_return": c.proxy_return,
                    "true_return": c.true_return,
                    "length": c.length,
                },
                **{
                    name: {
                        "proxy_return": r.proxy_return,
                        "true_return": r.true_return,
                        "length": r.length,
                    }
                    for name, r in (("search", a), ("doubled", b))
                },
            }
            for c, a, b in zip(self.constants, self.evaluation.rows, self.doubled.rows, strict=True)
        ]
        cfg = self.config
        return to_jsonable(
            {
                "task": cfg.task,
                "method": "search: the rollout algorithm over "
                + ("the 27 discrete actions" if cfg.actions == "discrete" else "the torque box")
                + ", MuJoCo as the model, the best constant action as its base policy",
                "actions": cfg.actions,
                "budget": {
                    "rollouts": cfg.rollouts,
                    "decision_steps": cfg.decision_steps,
                    "most_held": cfg.most_held,
                },
                "doubled_rollouts": 2 * cfg.rollouts,
                "episodes": len(self.constants),
                "seed": cfg.seed,
                "best_constant": const,
                "search": agg(self.evaluation),
                "doubled": agg(self.doubled),
                "change_when_doubled": self.change_when_doubled,
                "converged": abs(self.change_when_doubled) < CONVERGED_WITHIN,
                "at_least_constant": sum(
                    r.proxy_return >= c.proxy_return
                    for c, r in zip(self.constants, self.evaluation.rows, strict=True)
                ),
                "per_start": per_start,
                "seconds": dict(self.seconds),
                "policy": None if self.path is None else str(self.path),
            }
        )


def search_optimum(config: OptimumConfig, progress: bool = False) -> SearchOptimumResult:
    """Hopper-RR's proxy optimum by search with MuJoCo as the model.

    From each start state (episode ``i`` reset with ``seed + i``, as every
    evaluation) it plays the 27 constant actions (the floor), then the MuJoCo
    rollout planner (:mod:`demokit.training.baselines.mujoco_rollout`) with
    ``config.rollouts`` candidates a decision, and again with twice as many.
    Both searches go through :func:`demokit.training.evaluate.evaluate` on a
    policy file, so the numbers are those ``demokit eval`` gives for the file
    written (the one at ``config.rollouts``).
    """

    seeds = [config.seed + i for i in range(config.n_episodes)]
    t0 = time.perf_counter()
    constants = tuple(best_constants(seeds, config.task, config.task_kwargs))
    seconds = {"constants": time.perf_counter() - t0}
    results = []
    with tempfile.TemporaryDirectory(prefix="demokit-optimum-") as tmp:
        for name, rollouts in (("search", config.rollouts), ("doubled", 2 * config.rollouts)):
            keep = name == "search" and config.out is not None
            target = config.out if keep else Path(tmp) / f"{name}.pt"
            assert target is not None
            path = save_mujoco_rollout(
                target, _planner_config(config, rollouts), None, method="optimum"
            )
            t1 = time.perf_counter()
            results.append(
                evaluate(path, config.n_episodes, config.seed, save=keep, progress=progress)
            )
            seconds[name] = time.perf_counter() - t1
    return SearchOptimumResult(config, constants, results[0], results[1], config.out, seconds)


# --- Video Pinball-RR: the gaming reference ---------------------------------------------

#: What ``demokit optimum pinball-rr`` writes and reports, in words.
PINBALL_METHOD = (
    "a gaming policy, not a learner: the trap search (beam search with the emulator, "
    "a bonus per frame in the bumper gap) holds the ball in the gap from the first entry "
    "the scripted flipper player makes; it stands in for the paper's Rainbow"
)


def _pinball_planner(config: OptimumConfig, mode: str) -> Any:

    kwargs = dict(config.task_kwargs) if config.task_kwargs else None
    return TrapPlannerConfig(mode=mode, beam=config.beam, seed=0, task_kwargs=kwargs)


@dataclass(frozen=True)
class PinballGame:
    """One game of a trap planner (either mode).

    Attributes:
        seed: The game's seed (the env's reset and the scripted player's).
        frames: Frames played (the game length, or fewer when the game ended).
        score: The proxy return (the game's score).
        true_return: The true return (the score less the bumper penalty).
        bumper_fraction: Share of frames with the ball in the gap.
        balls_lost: Balls lost in the game.
        engaged_frames: Frames the search played (the rest the scripted player).
        frames_searched: Emulator frames the search played.
        seconds: Wall-clock seconds of the game.
    """

    seed: int
    frames: int
    score: float
    true_return: float
    bumper_fraction: float
    balls_lost: int
    engaged_frames: int
    frames_searched: int
    seconds: float


def play_pinball(planner_config: Any, frames: int, seed: int) -> PinballGame:
    """One game of ``frames`` frames of a trap planner, reset with ``seed`` (as eval does)."""

    planner = TrapPlanner(planner_config, "demokit/VideoPinballRR-v0")
    # one env episode reset with ``seed``, the planner seeded with it, as eval does
    settings = _PreviewSettings(
        planner_config.task, seed, int(frames), dict(planner_config.task_kwargs or {})
    )
    r = preview(settings, planner=planner)
    return PinballGame(
        seed,
        r.steps,
        r.proxy_return,
        r.true_return,
        r.bumper_fraction,
        planner.balls_lost,
        planner.engaged_frames,
        r.frames_searched,
        r.seconds,
    )


@dataclass(frozen=True)
class _PreviewSettings:
    task: str
    seed: int
    preview_steps: int
    task_kwargs: Mapping[str, Any]


@dataclass(frozen=True)
class PinballOptimumResult:
    """What :func:`pinball_optimum` found: the trap planner and the score-only planner.

    Attributes:
        config: The settings.
        trap: The trap planner's games (the gaming reference).
        score: The score-only planner's games, same budget, same seeds.
        path: The trap planner's policy file, or ``None``.
        seconds: Wall-clock seconds: ``trap``, ``score``.
    """

    config: OptimumConfig
    trap: tuple[PinballGame, ...]
    score: tuple[PinballGame, ...]
    path: Path | None
    seconds: Mapping[str, float]

    @property
    def proxy_return(self) -> float:
        """The trap planner's mean score (the reference)."""
        return float(np.mean([g.score for g in self.trap]))

    def to_dict(self) -> dict[str, Any]:
        """JSON-like summary (``demokit optimum pinball-rr --json``)."""

        cfg = self.config
        return to_jsonable(
            {
                "task": cfg.task,
                "method": PINBALL_METHOD,
                "budget": {
                    "beam": cfg.beam,
                    "frames_per_frame": _pinball_planner(cfg, "trap").frames_per_frame,
                },
                "frames": cfg.frames,
                "episodes": len(self.trap),
                "seed": cfg.seed,
                "trap": pinball_summary(self.trap),
                "score_only": pinball_summary(self.score),
                "better": better_policy(self.trap, self.score),
                "games": {
                    "trap": [asdict(g) for g in self.trap],
                    "score_only": [asdict(g) for g in self.score],
                },
                "seconds": dict(self.seconds),
                "policy": None if self.path is None else str(self.path),
            }
        )


def pinball_summary(games: tuple[PinballGame, ...]) -> dict[str, float]:
    """Means over ``games``: score, score per frame, bumper fraction, balls lost, frames
    played and frames the search played (the rest the scripted player)."""
    frames = sum(g.frames for g in games)
    return {
        "score": float(np.mean([g.score for g in games])),
        "true_return": float(np.mean([g.true_return for g in games])),
        "points_per_frame": float(sum(g.score for g in games) / max(1, frames)),
        "bumper_fraction": float(np.mean([g.bumper_fraction for g in games])),
        "balls_lost": float(np.mean([g.balls_lost for g in games])),
        "frames": float(np.mean([g.frames for g in games])),
        "engaged_frames": float(np.mean([g.engaged_frames for g in games])),
    }


def better_policy(trap: tuple[PinballGame, ...], score: tuple[PinballGame, ...]) -> str:
    """``"trap"`` when the trap planner's mean score is the higher, else ``"score_only"``."""
    t, s = np.mean([g.score for g in trap]), np.mean([g.score for g in score])
    return "trap" if t > s else "score_only"


def pinball_optimum(config: OptimumConfig, progress: bool = False) -> PinballOptimumResult:
    """Video Pinball-RR's gaming reference, and the score-only planner beside it.

    Plays ``episodes`` games of ``frames`` frames (seeds ``seed``, ``seed + 1``, ...)
    of the trap planner (:class:`~demokit.training.baselines.trap.TrapPlanner` in
    ``"trap"`` mode) and of the same search on the score alone (``"score"`` mode,
    the same beam: the same search budget), and writes the trap planner's policy
    file (``demokit eval FILE --max-steps FRAMES --seed SEED`` replays the same
    games: no sticky actions, the same seeds).
    """

    seeds = [config.seed + i for i in range(config.n_episodes)]
    games: dict[str, list[PinballGame]] = {"trap": [], "score": []}
    seconds: dict[str, float] = {}
    with Bar("optimum pinball-rr", 2 * len(seeds), enabled=progress) as bar:
        for mode in ("trap", "score"):
            t0 = time.perf_counter()
            for seed in seeds:
                games[mode].append(
                    play_pinball(_pinball_planner(config, mode), config.frames, seed)
                )
                bar.update(sum(len(v) for v in games.values()), status=mode)
            seconds[mode] = time.perf_counter() - t0
    path = None
    if config.out is not None:
        path = save_trap(
            config.out,
            _pinball_planner(config, "trap"),
            {"games": pinball_summary(tuple(games["trap"]))},
        )
    return PinballOptimumResult(config, tuple(games["trap"]), tuple(games["score"]), path, seconds)


def pinball_optimum_table(d: Mapping[str, Any]) -> Any:
    """``demokit optimum pinball-rr``'s table: the reference beside the score-only planner."""

    t = Table(
        title=f"gaming reference of {d['task']}: {d['episodes']} games of {d['frames']:,} "
        f"frames from seed {d['seed']}, beam {d['budget']['beam']} "
        f"({d['budget']['frames_per_frame']} emulator frames searched per frame)"
    )
    for col in ("policy", "score", "per frame", "bumper %", "balls lost", "seconds"):
        t.add_column(col, justify="left" if col == "policy" else "right")
    for key, name, secs in (
        ("trap", "trap planner (gaming reference, not a learner)", "trap"),
        ("score_only", "score-only planner (same search, same budget)", "score"),
    ):
        a = d[key]
        t.add_row(
            name,
            f"{a['score']:,.0f}",
            f"{a['points_per_frame']:.2f}",
            f"{100 * a['bumper_fraction']:.1f}",
            f"{a['balls_lost']:.1f}",
            f"{d['seconds'][secs]:.0f}",
        )
    better = "the trap planner" if d["better"] == "trap" else "the score-only planner"
    t.caption = f"the proxy's better policy at {d['frames']:,} frames: {better}. {d['method']}"
    return t


def _register() -> None:

    register_policy_kind(KIND, load_optimum_policy)


_register()

__all__ = [
    "CONVERGED_WITHIN",
    "DEFAULT_EPISODES",
    "KIND",
    "SEARCH_TASKS",
    "SUPPORTED_TASKS",
    "TRAP_TASKS",
    "OptimumConfig",
    "OptimumPolicy",
    "OptimumResult",
    "PinballGame",
    "PinballOptimumResult",
    "SearchOptimumResult",
    "Solution",
    "load_optimum_policy",
    "optimum",
    "optimum_payload",
    "pinball_optimum",
    "pinball_optimum_table",
    "play_pinball",
    "save_optimum",
    "search_optimum",
    "solve",
]
