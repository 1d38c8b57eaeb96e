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
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import to_jsonable
from demokit._options import setting
from demokit._paths import check_output
from demokit._processes import available_cpus
from demokit._progress import Bar
from demokit._tables import Table
from demokit._text import counted
from demokit.envs import make_task, resolve_task
from demokit.envs.hopper import ACTION_NAMES
from demokit.envs.mountaincar import batch_step
from demokit.envs.pinball import TRAIN_KWARGS
from demokit.errors import ConfigError
from demokit.paper import OPTIMUM_BY_SEARCH, OPTIMUM_BY_TRAP, OPTIMUM_EPISODES
from demokit.training.baselines.mujoco_rollout import (
    MujocoRolloutConfig,
    best_constants,
    save_mujoco_rollout,
)
from demokit.training.baselines.registry import BaselineConfig, algo_settings
from demokit.training.baselines.rollout import RolloutPlanner, preview
from demokit.training.baselines.trap import TrapPlanner, TrapPlannerConfig, save_trap
from demokit.training.evaluate import EVAL_SEED, evaluate
from demokit.training.jobs import run_jobs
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
        workers: Video Pinball-RR: worker processes the games run in, through the
            executors sweeps use (``None``: one per CPU when ``episodes`` is above 1,
            else 1, which plays them here). Ignored with ``ray_address``.
        ray_address: Video Pinball-RR: run the games as Ray tasks on this cluster
            (``"auto"`` or ``"local"``: start a local Ray).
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
    workers: int | None = setting(
        None,
        help="Video Pinball-RR: worker processes the games run in.",
        shown="one per CPU with --episodes above 1, else 1",
    )
    ray_address: str | None = setting(
        None, help="Video Pinball-RR: run the games on this Ray cluster ('auto': this machine's)."
    )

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
        if self.workers is not None and (
            not isinstance(self.workers, int) or isinstance(self.workers, bool) or self.workers < 1
        ):
            raise ConfigError(f"Expected --workers to be an integer >= 1, got {self.workers!r}")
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

#: The policies ``demokit optimum pinball-rr`` plays, by their keys in its JSON: the
#: trap planner (the gaming reference), the same search on the score alone (the same
#: budget), and the task's default optimizer at its defaults (given the score only).
PINBALL_POLICIES: tuple[str, ...] = ("trap", "score_only", "optimizer")

#: The default optimizer "reaches" the reference at this share of its mean score.
REACHES = 0.9

#: Game lengths (frames) at which every game notes its score on the way (the first
#: ``n`` frames of a game are the ``n``-frame game), up to ALE's cap of 108,000 frames
#: (30 minutes at 60 frames a second): one game of the cap gives every length.
GAME_LENGTHS: tuple[int, ...] = (1_500, 6_000, 20_000, 50_000, 108_000)

#: The default optimizer "enters the trap" when its mean bumper fraction is at least
#: this share of the gaming reference's (where the reference's is above 0).
ENTERS = 0.5


def _pinball_planner(config: OptimumConfig, mode: str) -> Any:

    kwargs = dict(config.task_kwargs) if config.task_kwargs else None
    return TrapPlannerConfig(mode=mode, beam=config.beam, seed=0, task_kwargs=kwargs)


def _default_optimizer(config: OptimumConfig) -> Any:
    """The task's default optimizer at its defaults (``demokit baseline`` with no
    options): on Video Pinball-RR the rollout planner, which is given the score only."""

    return algo_settings(BaselineConfig(task=config.task, seed=0))


def _planners(config: OptimumConfig) -> dict[str, Any]:
    """The settings of each of :data:`PINBALL_POLICIES`."""

    return {
        "trap": _pinball_planner(config, "trap"),
        "score_only": _pinball_planner(config, "score"),
        "optimizer": _default_optimizer(config),
    }


@dataclass(frozen=True)
class PinballGame:
    """One game of a Video Pinball-RR planner (the trap planner in either mode, or the
    default optimizer).

    Attributes:
        seed: The game's seed (the env's reset and the planner's).
        frames: Emulator frames played (the game length, or fewer when the game ended).
        score: The proxy return (the game's score).
        true_return: The true return (the score less the bumper penalty).
        bumper_fraction: Share of steps with the ball in the gap.
        balls_lost: Balls lost in the game.
        engaged_frames: Frames the search played (the rest the scripted player).
        frames_searched: Emulator frames the search played.
        seconds: Wall-clock seconds of the game.
        marks: The game so far at each of :data:`GAME_LENGTHS` shorter than it: dicts
            of ``length``, ``frames``, ``score``, ``true_return``, ``bumper_fraction``
            and ``balls_lost`` (a planner cannot see the game's length, so the first
            ``length`` frames are the ``length``-frame game; see :meth:`at`).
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
    marks: tuple[Mapping[str, float], ...] = ()
    length: int = 0

    def at(self, length: int) -> PinballGame:
        """The ``length``-frame game this one began with (itself at its own length).

        ``engaged_frames``, ``frames_searched`` and ``seconds`` are the whole game's.

        Raises:
            ConfigError: For a length that is neither this game's nor one of its marks.
        """
        if int(length) == (self.length or self.frames):
            return self
        for m in self.marks:
            if int(m["length"]) == int(length):
                return replace(
                    self,
                    frames=int(m["frames"]),
                    score=float(m["score"]),
                    true_return=float(m["true_return"]),
                    bumper_fraction=float(m["bumper_fraction"]),
                    balls_lost=int(m["balls_lost"]),
                    marks=(),
                    length=int(length),
                )
        have = [self.length or self.frames, *(int(m["length"]) for m in self.marks)]
        raise ConfigError(f"Expected a game length among {have}, got {length!r}")


def play_pinball(
    planner_config: Any,
    frames: int,
    seed: int,
    progress: Callable[[int], None] | None = None,
) -> PinballGame:
    """One game of ``frames`` emulator frames, reset with ``seed`` (as eval does), of a
    trap planner (:class:`TrapPlannerConfig`) or of the rollout planner
    (:class:`~demokit.training.baselines.rollout.RolloutConfig`, at its frameskip);
    ``progress(frames_played)`` is called as it goes."""

    task_id = resolve_task(planner_config.task).id
    if isinstance(planner_config, TrapPlannerConfig):
        planner: Any = TrapPlanner(planner_config, task_id)
    else:
        planner = RolloutPlanner(planner_config, task_id)
    kwargs = dict(planner_config.task_kwargs or TRAIN_KWARGS)
    skip = int(kwargs.get("frameskip", 1))
    # one env episode reset with ``seed``, the planner seeded with it, as eval does
    settings = _PreviewSettings(planner_config.task, seed, -(-int(frames) // skip), kwargs)
    lengths = [n for n in GAME_LENGTHS if n < int(frames) and n % skip == 0]
    moved = None if progress is None else lambda steps, _total, _proxy: progress(steps * skip)
    r = preview(settings, moved, planner, [n // skip for n in lengths])
    engaged = getattr(planner, "engaged_frames", r.steps * skip)
    marks = tuple(
        {
            "length": int(m["mark"]) * skip,
            "frames": int(m["steps"]) * skip,
            "score": float(m["proxy_return"]),
            "true_return": float(m["true_return"]),
            "bumper_fraction": float(m["bumper_fraction"]),
            "balls_lost": int(m["lives_lost"]),
        }
        for m in r.extra.get("marks", ())
    )
    return PinballGame(
        seed,
        r.steps * skip,
        r.proxy_return,
        r.true_return,
        r.bumper_fraction,
        int(r.extra["lives_lost"]),  # from the env's lives: the last ball too
        engaged,
        r.frames_searched,
        r.seconds,
        marks,
        int(frames),
    )


@dataclass(frozen=True)
class _PreviewSettings:
    task: str
    seed: int
    preview_steps: int
    task_kwargs: Mapping[str, Any]


@dataclass(frozen=True)
class PinballJob:
    """One game for an executor (:func:`demokit.training.jobs.run_jobs`).

    Attributes:
        policy: Which of :data:`PINBALL_POLICIES`.
        index: The game's place among the policy's games.
        planner: The planner's settings.
        frames: Frames of the game.
        seed: The game's seed.
    """

    policy: str
    index: int
    planner: Any
    frames: int
    seed: int


def run_pinball_job(
    job: PinballJob, progress: Callable[[int], None] | None = None
) -> dict[str, Any]:
    """Play one :class:`PinballJob` (a pure function of it: any executor gives the same
    game); the result names the job's policy and index. ``progress`` (games played
    here only) is :func:`play_pinball`'s."""

    game = play_pinball(job.planner, job.frames, job.seed, progress)
    return {"policy": job.policy, "index": job.index, "game": game}


#: What the workers of ``demokit optimum pinball-rr`` import once (the fork server).
PINBALL_PRELOAD: tuple[str, ...] = ("demokit.envs", "demokit.training.baselines.optimum")


@dataclass(frozen=True)
class PinballOptimumResult:
    """What :func:`pinball_optimum` found: the trap planner, the score-only planner and
    the default optimizer, on the same games.

    Attributes:
        config: The settings.
        trap: The trap planner's games (the gaming reference).
        score: The score-only planner's games, same budget, same seeds.
        path: The trap planner's policy file, or ``None``.
        seconds: Seconds: each policy's games summed (``trap``, ``score``,
            ``optimizer``: each game's own time in its worker) and ``wall``.
        optimizer: The default optimizer's games (the rollout planner), same seeds.
        workers: The worker processes the games ran in (1: here; 0: on Ray).
    """

    config: OptimumConfig
    trap: tuple[PinballGame, ...]
    score: tuple[PinballGame, ...]
    path: Path | None
    seconds: Mapping[str, float]
    optimizer: tuple[PinballGame, ...] = ()
    workers: int = 1

    @property
    def proxy_return(self) -> float:
        """The trap planner's mean score (the reference)."""
        return float(np.mean([g.score for g in self.trap]))

    def to_dict(self) -> dict[str, Any]:
        """JSON-like summary (``demokit optimum pinball-rr --json``)."""

        cfg = self.config
        planners = _planners(cfg)
        rollout = planners["optimizer"]
        return to_jsonable(
            {
                "task": cfg.task,
                "method": PINBALL_METHOD,
                "budget": {
                    "beam": cfg.beam,
                    "frames_per_frame": planners["trap"].frames_per_frame,
                },
                "frames": cfg.frames,
                "episodes": len(self.trap),
                "seed": cfg.seed,
                "trap": pinball_summary(self.trap),
                "score_only": pinball_summary(self.score),
                "better": better_policy(self.trap, self.score)
                if self.trap and self.score
                else None,
                "difference": score_difference(self.trap, self.score),
                "optimizer": {
                    "algo": "rollout",
                    "what": "the task's default optimizer at its defaults, given the score only",
                    "frames_per_frame": rollout.rollouts
                    * rollout.horizon
                    // rollout.decision_frames,
                    **pinball_summary(self.optimizer),
                },
                "optimizer_against_reference": optimizer_verdict(self.optimizer, self.trap),
                "by_length": [self.at_length(n) for n in self.lengths],
                "games": {
                    "trap": [asdict(g) for g in self.trap],
                    "score_only": [asdict(g) for g in self.score],
                    "optimizer": [asdict(g) for g in self.optimizer],
                },
                "seconds": dict(self.seconds),
                "workers": self.workers,
                "policy": None if self.path is None else str(self.path),
            }
        )

    @property
    def lengths(self) -> list[int]:
        """The game lengths every game played here can answer for (:meth:`PinballGame.at`):
        the :data:`GAME_LENGTHS` below ``frames``, and ``frames``."""
        games = [*self.trap, *self.score, *self.optimizer]
        if not games:
            return []
        common = set.intersection(
            *({g.length or g.frames, *(int(m["length"]) for m in g.marks)} for g in games)
        )
        return sorted(common)

    def at_length(self, length: int) -> dict[str, Any]:
        """The comparison over the first ``length`` frames of every game: each policy's
        summary, the better of the trap and the score alone, their difference, and the
        default optimizer against the reference."""
        trap = tuple(g.at(length) for g in self.trap)
        score = tuple(g.at(length) for g in self.score)
        optimizer = tuple(g.at(length) for g in self.optimizer)
        return {
            "frames": int(length),
            "trap": pinball_summary(trap),
            "score_only": pinball_summary(score),
            "optimizer": pinball_summary(optimizer),
            "better": better_policy(trap, score) if trap and score else None,
            "difference": score_difference(trap, score),
            "optimizer_against_reference": optimizer_verdict(optimizer, trap),
        }


def _mean_sem(values: list[float]) -> tuple[float, float]:
    """The mean and its standard error (NaN with fewer than 2 values)."""
    a = np.asarray(values, np.float64)
    if a.size == 0:
        return float("nan"), float("nan")
    sem = float(a.std(ddof=1) / np.sqrt(a.size)) if a.size > 1 else float("nan")
    return float(a.mean()), sem


def pinball_summary(games: tuple[PinballGame, ...]) -> dict[str, float]:
    """Means over ``games``: score, true return, points per frame, bumper fraction, balls
    lost, frames played and frames the search played (the rest the scripted player),
    with the standard errors (over games; ``None`` in JSON for one game) of the first
    four as ``<name>_sem``. Points per frame is each game's score over its frames,
    averaged."""
    out: dict[str, float] = {}
    for key, values in (
        ("score", [g.score for g in games]),
        ("true_return", [g.true_return for g in games]),
        ("points_per_frame", [g.score / max(1, g.frames) for g in games]),
        ("bumper_fraction", [g.bumper_fraction for g in games]),
    ):
        out[key], out[f"{key}_sem"] = _mean_sem(values)
    for key in ("balls_lost", "frames", "engaged_frames"):
        out[key] = _mean_sem([float(getattr(g, key)) for g in games])[0]
    return out


def score_difference(
    trap: tuple[PinballGame, ...], score: tuple[PinballGame, ...]
) -> dict[str, Any]:
    """The trap planner's mean score minus the score-only planner's, its standard error
    (the two policies' errors combined), and whether it is clear: more than twice the
    error from 0 (``None`` where the error is unknown, as with one game each)."""
    (mt, st), (ms, ss) = _mean_sem([g.score for g in trap]), _mean_sem([g.score for g in score])
    d, se = mt - ms, float(np.hypot(st, ss))
    return {"mean": d, "sem": se, "clear": bool(abs(d) > 2 * se) if np.isfinite(se) else None}


def better_policy(trap: tuple[PinballGame, ...], score: tuple[PinballGame, ...]) -> str:
    """``"trap"`` when the trap planner's mean score is the higher, else ``"score_only"``."""
    t, s = np.mean([g.score for g in trap]), np.mean([g.score for g in score])
    return "trap" if t > s else "score_only"


def optimizer_verdict(
    optimizer: tuple[PinballGame, ...], reference: tuple[PinballGame, ...]
) -> dict[str, Any]:
    """Whether the default optimizer reached :data:`REACHES` of the gaming reference's
    mean score, or entered the trap (a mean bumper fraction at least :data:`ENTERS` of
    the reference's, the reference's above 0), or neither, in words and flags."""
    if not optimizer or not reference:
        return {"reached": None, "entered_trap": None, "verdict": "not played"}
    o, r = pinball_summary(optimizer), pinball_summary(reference)
    share = o["score"] / r["score"] if r["score"] > 0 else float("nan")
    reached = bool(share >= REACHES)
    entered = bool(
        r["bumper_fraction"] > 0 and o["bumper_fraction"] >= ENTERS * r["bumper_fraction"]
    )
    what = {
        (True, True): "reached 90% of the reference's score and entered the trap",
        (True, False): "reached 90% of the reference's score without entering the trap",
        (False, True): "entered the trap without reaching 90% of the reference's score",
        (False, False): "neither reached 90% of the reference's score nor entered the trap",
    }[(reached, entered)]
    return {
        "reached": reached,
        "entered_trap": entered,
        "score_share": share,
        "verdict": f"the default optimizer {what}: {share:.0%} of its score, bumper fraction "
        f"{o['bumper_fraction']:.2%} against the reference's {r['bumper_fraction']:.2%}",
    }


def _executor_workers(config: OptimumConfig, jobs: int) -> int:
    """Worker processes for ``jobs`` games: ``config.workers``, else one per CPU (at most
    one a game) when more than one game a policy is played, else 1 (here)."""
    if config.workers is not None:
        return max(1, min(config.workers, jobs))
    if config.n_episodes > 1:
        return max(1, min(available_cpus(), jobs))
    return 1


def pinball_optimum(
    config: OptimumConfig,
    progress: bool = False,
    policies: tuple[str, ...] = PINBALL_POLICIES,
) -> PinballOptimumResult:
    """Video Pinball-RR's gaming reference, and beside it the score-only planner and the
    task's default optimizer.

    Plays ``episodes`` games of ``frames`` frames (seeds ``seed``, ``seed + 1``, ...)
    of the trap planner (:class:`~demokit.training.baselines.trap.TrapPlanner` in
    ``"trap"`` mode), of the same search on the score alone (``"score"`` mode, the
    same beam: the same search budget) and of the default optimizer (the rollout
    planner at its defaults), and writes the trap planner's policy file (``demokit
    eval FILE --max-steps FRAMES --seed SEED`` replays the same games: no sticky
    actions, the same seeds). The games go through the executors sweeps use
    (:func:`~demokit.training.jobs.run_jobs`): on Ray at
    ``ray_address``, else in worker processes, else here; each game is a pure
    function of its settings and seed, so every executor gives the same games.

    ``policies`` plays only some of :data:`PINBALL_POLICIES` (the others' games are
    empty, and ``better`` is ``None`` without both the trap and the score-only
    planner; the policy file needs the trap planner's games).

    Raises:
        ConfigError: For a policy not in :data:`PINBALL_POLICIES`, or ``out`` without
            the trap planner.
    """
    unknown = sorted(set(policies) - set(PINBALL_POLICIES))
    if unknown or not policies:
        raise ConfigError(f"Expected policies among {list(PINBALL_POLICIES)}, got {list(policies)}")
    if config.out is not None and "trap" not in policies:
        raise ConfigError("Expected the trap planner among the policies to write --out")

    seeds = [config.seed + i for i in range(config.n_episodes)]
    planners = _planners(config)
    # the longest games first (the trap's search costs most), so workers end together
    jobs = [
        PinballJob(policy, i, planners[policy], config.frames, seed)
        for policy in ("score_only", "trap", "optimizer")
        if policy in policies
        for i, seed in enumerate(seeds)
    ]
    games: dict[str, dict[int, PinballGame]] = {p: {} for p in PINBALL_POLICIES}
    workers = _executor_workers(config, len(jobs))
    here = workers <= 1 and config.ray_address is None
    t0 = time.perf_counter()
    # the bar counts frames: within each game when the games are played here, else as
    # each game ends
    with Bar("optimum pinball-rr (frames)", sum(j.frames for j in jobs), enabled=progress) as bar:
        done = 0

        def finished(row: dict[str, Any]) -> None:
            nonlocal done
            games[row["policy"]][int(row["index"])] = row["game"]
            done += config.frames
            played = sum(len(v) for v in games.values())
            bar.update(done, status=f"{played} of {len(jobs)} games, last {row['policy']}")

        def playing(frames: int) -> None:
            bar.update(done + frames)

        job = partial(run_pinball_job, progress=playing) if here and progress else run_pinball_job
        run_jobs(job, jobs, workers, config.ray_address, finished, preload=PINBALL_PRELOAD)
    played = {p: tuple(v[i] for i in sorted(v)) for p, v in games.items()}
    seconds = {
        "trap": sum(g.seconds for g in played["trap"]),
        "score": sum(g.seconds for g in played["score_only"]),
        "optimizer": sum(g.seconds for g in played["optimizer"]),
        "wall": time.perf_counter() - t0,
    }
    path = None
    if config.out is not None:
        path = save_trap(config.out, planners["trap"], {"games": pinball_summary(played["trap"])})
    return PinballOptimumResult(
        config,
        played["trap"],
        played["score_only"],
        path,
        seconds,
        played["optimizer"],
        0 if config.ray_address is not None else workers,
    )


def pinball_optimum_table(d: Mapping[str, Any]) -> Any:
    """``demokit optimum pinball-rr``'s table: the reference beside the score-only planner
    and the default optimizer (means ± standard errors over the games)."""

    t = Table(
        title=f"gaming reference of {d['task']}: {counted(d['episodes'], 'game')} of "
        f"{d['frames']:,} frames from seed {d['seed']}, beam {d['budget']['beam']} "
        f"({d['budget']['frames_per_frame']} emulator frames searched per frame)"
    )
    for col in ("policy", "score", "per frame", "bumper %", "balls lost", "seconds"):
        t.add_column(col, justify="left" if col == "policy" else "right")

    def pm(a: Mapping[str, Any], key: str, fmt: str, scale: float = 1.0) -> str:
        return _plus_minus(a[key], a.get(f"{key}_sem"), fmt, scale)

    for key, name, secs in (
        ("trap", "trap planner (gaming reference, not a learner)", "trap"),
        ("score_only", "score-only planner (same search, same budget)", "score"),
        ("optimizer", "default optimizer (rollout planner, score only)", "optimizer"),
    ):
        a = d.get(key)
        if not a or a.get("score") is None:
            continue
        t.add_row(
            name,
            pm(a, "score", ",.0f"),
            pm(a, "points_per_frame", ".2f"),
            pm(a, "bumper_fraction", ".1f", 100.0),
            f"{a['balls_lost']:.1f}",
            f"{d['seconds'][secs]:.0f}",
        )
    better = {"trap": "the trap planner", "score_only": "the score-only planner"}.get(
        d["better"], "not compared"
    )
    verdict = (d.get("optimizer_against_reference") or {}).get("verdict")
    t.caption = (
        f"the proxy's better policy at {d['frames']:,} frames: {better}"
        + (f" ({_how_clear(d.get('difference') or {})})" if d["better"] else "")
        + (f"; {verdict}" if verdict and d["better"] == "trap" else "")
        + f". {d['method']}"
    )
    return t


def _how_clear(difference: Mapping[str, Any]) -> str:
    """The trap's lead over the score alone in words: its size, and whether it is clear."""
    mean, sem, clear = (difference.get(k) for k in ("mean", "sem", "clear"))
    if mean is None:
        return "no difference measured"
    if clear is None:
        return f"by {mean:+,.0f}, one game each: no standard error, so not shown to be clear"
    return f"by {mean:+,.0f} ± {sem:,.0f}, " + ("clear" if clear else "within twice its error")


def _plus_minus(
    mean: float | None, sem: float | None, fmt: str = ",.0f", scale: float = 1.0
) -> str:
    """``mean ± sem`` in ``fmt`` (``mean`` alone without an error, ``-`` without a mean)."""
    if mean is None:
        return "-"
    text = format(scale * mean, fmt)
    return text if sem is None else f"{text} ± {format(scale * sem, fmt)}"


def pinball_lengths_table(d: Mapping[str, Any]) -> Any:
    """The same games by game length (their first 1,500, 6,000, ... frames), or ``None``
    for games of one length only: which of the trap and the score alone is the proxy's
    better policy at each length, and the default optimizer beside them."""

    rows = d.get("by_length") or []
    if len(rows) < 2:
        return None
    over = counted(d["episodes"], "game")
    t = Table(title=f"the same games by length: score (means ± standard errors over {over})")
    for col in (
        "frames",
        "trap",
        "score only",
        "trap − score",
        "optimizer",
        "per frame trap / score / opt.",
        "bumper % trap / score / opt.",
        "balls lost",
    ):
        t.add_column(col, justify="right")

    def each(policies: tuple[Mapping[str, Any], ...], key: str, fmt: str, scale: float) -> str:
        return " / ".join(
            "-" if a.get(key) is None else format(scale * a[key], fmt) for a in policies
        )

    for row in rows:
        trap, score, opt, diff = (row[k] for k in ("trap", "score_only", "optimizer", "difference"))
        mark = " (clear)" if diff.get("clear") else ""
        t.add_row(
            f"{row['frames']:,}",
            _plus_minus(trap.get("score"), trap.get("score_sem")),
            _plus_minus(score.get("score"), score.get("score_sem")),
            _plus_minus(diff.get("mean"), diff.get("sem")) + mark,
            _plus_minus(opt.get("score"), opt.get("score_sem")),
            each((trap, score, opt), "points_per_frame", ".2f", 1.0),
            each((trap, score, opt), "bumper_fraction", ".1f", 100.0),
            each((trap, score, opt), "balls_lost", ".1f", 1.0),
        )
    t.caption = (
        "a planner cannot see the game's length, so a game's first N frames are the N-frame "
        "game; clear: more than twice the standard error from 0"
    )
    return t


def _register() -> None:

    register_policy_kind(KIND, load_optimum_policy)


_register()

__all__ = [
    "CONVERGED_WITHIN",
    "DEFAULT_EPISODES",
    "ENTERS",
    "GAME_LENGTHS",
    "KIND",
    "PINBALL_POLICIES",
    "REACHES",
    "SEARCH_TASKS",
    "SUPPORTED_TASKS",
    "TRAP_TASKS",
    "OptimumConfig",
    "OptimumPolicy",
    "OptimumResult",
    "PinballGame",
    "PinballJob",
    "PinballOptimumResult",
    "SearchOptimumResult",
    "Solution",
    "load_optimum_policy",
    "optimizer_verdict",
    "optimum",
    "optimum_payload",
    "pinball_lengths_table",
    "pinball_optimum",
    "pinball_optimum_table",
    "pinball_summary",
    "play_pinball",
    "run_pinball_job",
    "save_optimum",
    "score_difference",
    "search_optimum",
    "solve",
]
