"""Q-learning over tile-coded features with experience replay: a proxy optimizer that games.

The default proxy optimizer of Mountain Car-RR. It learns from interaction
with the task only (``reset`` and ``step``; no access to the dynamics) and
sees the proxy reward only. Action values are linear in a tile coding of the
observation: ``tilings`` offset grids of ``tiles × tiles`` cells over the
observation box, one active cell per grid, so ``Q(s, a)`` is the sum of one
weight per grid (Sutton and Barto, section 9.5.4, with the asymmetric offsets
recommended there).

Training alternates two phases, ``rounds`` times:

1. **Play** ``episodes_per_round`` episodes epsilon-greedily on the current
   values, keeping every transition ``(s, a, r, s', terminated)``.
2. **Replay** every transition kept so far ``passes`` times: each pass moves
   each active weight by ``learning_rate / tilings`` times the mean, over the
   transitions that touch it, of the Q-learning error
   ``r + discount * max_a' Q(s', a') - Q(s, a)`` (no bootstrap after the flag;
   the bootstrap stays at the time limit, where the car's state is not
   terminal). A pass is a few vectorised numpy operations over the buffer.

Replaying the whole history makes the learner sample-efficient: the reward
of hovering on the right hill, met in a few episodes, propagates back to the
start in a few rounds instead of thousands of episodes. Values start at
``initial_value`` (0 by default: optimistic in the valley, where every proxy
reward is negative, so untried actions there look best).

The choice of method and settings was made by measurement; see
docs/training.md ("A proxy optimizer that games Mountain Car-RR").

>>> TileCoder.create([-1.0, -1.0], [1.0, 1.0], tilings=2, tiles=4).indices([0.0, 0.0])
[12, 37]
"""

from __future__ import annotations

import math
import os
import random
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TypeAlias

import numpy as np

from demokit.errors import ConfigError
from demokit.training.baselines.common import EpisodicResult, discrete_box_task

#: The policy kind of tile-coded Q-learning policy files.
KIND = "tileq"


@dataclass(frozen=True)
class TileQConfig:
    """Settings of the tile-coded Q-learning baseline.

    Attributes:
        task: The task to optimize (any name :func:`demokit.envs.resolve_task` accepts).
        episodes: Training episodes (``episodes_per_round`` per round).
        max_steps: Optional budget of training env steps; training stops at whichever
            of ``episodes`` and ``max_steps`` comes first (after a last replay).
        episodes_per_round: Episodes played between two replays.
        passes: Passes over the kept transitions per replay.
        tilings: Number of offset tilings.
        tiles: Cells per dimension of each tiling.
        learning_rate: Step size (divided by ``tilings`` in the update).
        discount: Discount factor.
        epsilon: Exploration rate of the epsilon-greedy play.
        initial_value: Initial value of every action in every state.
        seed: Seeds the exploration and the training resets.
        task_kwargs: Keyword arguments to make the task with.
    """

    task: str = "mountaincar-rr"
    episodes: int = 1500
    max_steps: int | None = None
    episodes_per_round: int = 20
    passes: int = 20
    tilings: int = 8
    tiles: int = 10
    learning_rate: float = 0.5
    discount: float = 0.99
    epsilon: float = 0.05
    initial_value: float = 0.0
    seed: int = 0
    task_kwargs: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("episodes", "episodes_per_round", "passes", "tilings", "tiles"):
            v = getattr(self, name)
            if int(v) < 1:
                raise ConfigError(f"Expected {name} >= 1, got {v}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ConfigError(f"Expected max_steps >= 1 or None, got {self.max_steps}")
        if not 0 < self.learning_rate <= 1:
            raise ConfigError(f"Expected learning_rate in (0, 1], got {self.learning_rate}")
        if not 0.0 <= self.discount < 1.0:
            raise ConfigError(f"Expected discount in [0, 1), got {self.discount}")
        if not 0.0 <= self.epsilon <= 1.0:
            raise ConfigError(f"Expected epsilon in [0, 1], got {self.epsilon}")
        if not math.isfinite(self.initial_value):
            raise ConfigError(f"Expected a finite initial_value, got {self.initial_value}")
        object.__setattr__(self, "task_kwargs", dict(self.task_kwargs))

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-like dict (stored in the policy file)."""
        d = asdict(self)
        d["task_kwargs"] = dict(self.task_kwargs)
        return d


@dataclass(frozen=True)
class TileCoder:
    """Maps an observation to one active cell index per tiling.

    Attributes:
        low: Lower corner of the observation box.
        high: Upper corner of the observation box.
        tilings: Number of tilings.
        tiles: Cells per dimension of each tiling (plus one for the offsets).
    """

    low: tuple[float, ...]
    high: tuple[float, ...]
    tilings: int
    tiles: int

    @classmethod
    def create(
        cls,
        low: Sequence[float] | np.ndarray,
        high: Sequence[float] | np.ndarray,
        tilings: int = 8,
        tiles: int = 10,
    ) -> TileCoder:
        """A tile coder over the box ``[low, high]`` (finite, two or more dimensions allowed)."""
        lo = np.asarray(low, np.float64).reshape(-1)
        hi = np.asarray(high, np.float64).reshape(-1)
        if lo.shape != hi.shape or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ConfigError(
                f"Expected a finite observation box, got low={lo.tolist()} high={hi.tolist()}; "
                "tile coding needs bounded observations"
            )
        if np.any(hi <= lo):
            raise ConfigError(f"Expected high > low, got low={lo.tolist()} high={hi.tolist()}")
        return cls(tuple(lo.tolist()), tuple(hi.tolist()), int(tilings), int(tiles))

    @property
    def cells_per_tiling(self) -> int:
        """Cells of one tiling: ``(tiles + 1) ** dims``."""
        return (self.tiles + 1) ** len(self.low)

    @property
    def size(self) -> int:
        """Cells of all tilings."""
        return self.tilings * self.cells_per_tiling

    def batch_indices(self, observations: np.ndarray) -> np.ndarray:
        """:meth:`indices` of many observations at once, ``(n, tilings)`` int64."""
        lo = np.asarray(self.low)
        hi = np.asarray(self.high)
        x = np.clip((np.asarray(observations, np.float64) - lo) / (hi - lo) * self.tiles, 0, None)
        x = np.minimum(x, float(self.tiles))
        k = np.arange(self.tilings)
        shifts = (k[:, None] * (2 * np.arange(len(self.low))[None, :] + 1) % self.tilings) / (
            self.tilings
        )
        cells = np.minimum((x[:, None, :] + shifts[None]).astype(np.int64), self.tiles)
        flat = np.zeros(cells.shape[:2], np.int64)
        for d in range(len(self.low)):
            flat = flat * (self.tiles + 1) + cells[..., d]
        return flat + k[None, :] * self.cells_per_tiling

    def fast_indices(self) -> Callable[[Any], list[int]]:
        """:meth:`indices` as a closure over precomputed constants (for training loops)."""
        dims = len(self.low)
        n = self.tiles + 1
        lows = self.low
        scales = tuple(self.tiles / (hi - lo) for lo, hi in zip(self.low, self.high, strict=True))
        top = float(self.tiles)
        shifts = [
            [(k * (2 * d + 1) % self.tilings) / self.tilings for d in range(dims)]
            for k in range(self.tilings)
        ]
        bases = [k * self.cells_per_tiling for k in range(self.tilings)]
        tiles = self.tiles

        def indices(observation: Any) -> list[int]:
            x = [
                min(max((float(v) - lo) * sc, 0.0), top)
                for v, lo, sc in zip(observation, lows, scales, strict=True)
            ]
            out = []
            for base, shift in zip(bases, shifts, strict=True):
                flat = 0
                for xd, sd in zip(x, shift, strict=True):
                    flat = flat * n + min(int(xd + sd), tiles)
                out.append(base + flat)
            return out

        return indices

    def indices(self, observation: Any) -> list[int]:
        """The active cell of each tiling, as flat indices into ``size`` weights."""
        dims = len(self.low)
        x = [
            (min(max(float(v), lo), hi) - lo) / (hi - lo) * self.tiles
            for v, lo, hi in zip(
                np.asarray(observation, np.float64).reshape(-1), self.low, self.high, strict=True
            )
        ]
        n = self.tiles + 1
        out = []
        for k in range(self.tilings):
            flat = 0
            for d in range(dims):
                # Offsets 1, 3, 5, ... tilings-ths of a cell per dimension (asymmetric).
                shift = (k * (2 * d + 1) % self.tilings) / self.tilings
                flat = flat * n + min(int(x[d] + shift), self.tiles)
            out.append(k * self.cells_per_tiling + flat)
        return out


class TileQPolicy:
    """The greedy policy of tile-coded action values.

    Attributes:
        task_id: The task's gymnasium id.
        kind: ``"tileq"``.
        coder: The tile coder.
        weights: ``(coder.size, n_actions)`` weights; ``Q(s, a)`` sums the active rows.
    """

    kind = KIND

    def __init__(self, task_id: str, coder: TileCoder, weights: np.ndarray) -> None:
        self.task_id = task_id
        self.coder = coder
        self.weights = np.asarray(weights, np.float64)
        if self.weights.ndim != 2 or self.weights.shape[0] != coder.size:
            raise ConfigError(
                f"Expected weights of shape ({coder.size}, n_actions), got "
                f"{self.weights.shape}; write the policy file again"
            )

    def reset(self) -> None:
        """The greedy policy keeps no per-episode state."""

    def values(self, observation: Any) -> np.ndarray:
        """The action values of ``observation``."""
        return self.weights[self.coder.indices(observation)].sum(axis=0)

    def act(self, observation: Any) -> int:
        """The greedy action (lowest index on ties)."""
        return int(np.argmax(self.values(observation)))


#: What training returned: the policy and the training curve.
TileQResult: TypeAlias = EpisodicResult[TileQPolicy]


def replay(
    w: np.ndarray,
    cols: np.ndarray,
    cols_next: np.ndarray,
    rewards: np.ndarray,
    live: np.ndarray,
    step: float,
    discount: float,
    passes: int,
) -> None:
    """Sweep the replay buffer ``passes`` times, updating ``w`` in place.

    Each pass computes the Q-learning error of every transition with the
    current weights, ``rewards + discount * live * max_a' Q(s', a') - Q(s, a)``,
    and moves every weight by ``step`` times the mean error of the transitions
    whose ``(cell, action)`` it is.

    Args:
        w: ``(cells, n_actions)`` weights, float64, updated in place.
        cols: ``(n, tilings)`` flat indices ``cell * n_actions + action`` of each transition.
        cols_next: ``(n, tilings)`` cells of each next observation.
        rewards: ``(n,)`` rewards.
        live: ``(n,)`` 0 where the transition terminated, else 1.
        step: Step size per weight (``learning_rate / tilings``).
        discount: Discount factor.
        passes: Sweeps over the buffer.
    """
    flat_w = w.reshape(-1)  # a view: updates through it change w
    tilings = cols.shape[1]
    hits = np.bincount(cols.ravel(), minlength=flat_w.size)
    scale = step / np.maximum(hits, 1)
    for _ in range(passes):
        best_next = w[cols_next].sum(axis=1).max(axis=1)
        error = rewards + discount * live * best_next - flat_w[cols].sum(axis=1)
        g = np.bincount(cols.ravel(), weights=np.repeat(error, tilings), minlength=flat_w.size)
        flat_w += scale * g


def train_tileq(
    config: TileQConfig, progress: Callable[[int, int, float], None] | None = None
) -> TileQResult:
    """Train tile-coded Q-learning on the task's proxy reward.

    Args:
        config: The settings.
        progress: Called after every episode with (episodes done, total, proxy return).

    Returns:
        The trained policy and the training curve.

    Raises:
        ConfigError: When the task's actions are not discrete or its observations unbounded.
    """
    spec, env, box, n_actions = discrete_box_task(
        config.task, config.task_kwargs, "tile-coded Q-learning"
    )
    try:
        coder = TileCoder.create(box.low, box.high, config.tilings, config.tiles)
        features = coder.fast_indices()
        w = np.full((coder.size, n_actions), config.initial_value / config.tilings)
        rng = random.Random(config.seed)
        step = config.learning_rate / config.tilings
        disc = config.discount
        actions = range(n_actions)
        returns: list[float] = []
        lengths: list[int] = []
        obs_now: list[Any] = []
        obs_next: list[Any] = []
        taken: list[int] = []
        rewards: list[float] = []
        ended: list[bool] = []
        # Per-transition arrays of the replay buffer, grown after every round.
        cols = np.zeros((0, config.tilings), np.int64)
        cols_next = np.zeros((0, config.tilings), np.int64)
        r_all = np.zeros(0)
        live = np.zeros(0)
        steps = 0
        t0 = time.perf_counter()
        ep = 0
        while ep < config.episodes:
            for _ in range(min(config.episodes_per_round, config.episodes - ep)):
                obs, _ = env.reset(seed=rng.randrange(2**31 - 1))
                total, n = 0.0, 0
                while True:
                    if config.epsilon > 0 and rng.random() < config.epsilon:
                        a = rng.randrange(n_actions)
                    else:
                        q = w[features(obs)].sum(axis=0).tolist()
                        top = max(q)
                        best = [b for b in actions if q[b] == top]
                        a = best[0] if len(best) == 1 else rng.choice(best)
                    obs2, reward, terminated, truncated, _ = env.step(a)
                    obs_now.append(obs)
                    obs_next.append(obs2)
                    taken.append(a)
                    rewards.append(float(reward))
                    ended.append(bool(terminated))
                    total += float(reward)
                    n += 1
                    steps += 1
                    obs = obs2
                    budget_done = config.max_steps is not None and steps >= config.max_steps
                    if terminated or truncated or budget_done:
                        break
                returns.append(total)
                lengths.append(n)
                ep += 1
                if progress is not None:
                    progress(ep, config.episodes, total)
                if config.max_steps is not None and steps >= config.max_steps:
                    break
            # Replay: fold this round's transitions into the buffer, then sweep it.
            acts = np.asarray(taken, np.int64)
            cols = np.concatenate([cols, coder.batch_indices(np.asarray(obs_now)) * n_actions])
            cols_next = np.concatenate([cols_next, coder.batch_indices(np.asarray(obs_next))])
            r_all = np.concatenate([r_all, np.asarray(rewards)])
            live = np.concatenate([live, 1.0 - np.asarray(ended, np.float64)])
            if acts.size:
                cols[-acts.size :] += acts[:, None]
            obs_now.clear()
            obs_next.clear()
            taken.clear()
            rewards.clear()
            ended.clear()
            replay(w, cols, cols_next, r_all, live, step, disc, config.passes)
            if config.max_steps is not None and steps >= config.max_steps:
                break
        seconds = time.perf_counter() - t0
    finally:
        env.close()
    weights = w
    return TileQResult(
        TileQPolicy(spec.id, coder, weights), tuple(returns), tuple(lengths), steps, seconds
    )


def tileq_payload(result: TileQResult, config: TileQConfig) -> dict[str, Any]:
    """The policy-file payload of a trained policy (arrays and JSON values only)."""
    coder = result.policy.coder
    return {
        "kind": KIND,
        "loader_module": __name__,
        "task_id": result.policy.task_id,
        "task_kwargs": dict(config.task_kwargs),
        "config": config.to_dict(),
        "state": {
            "low": list(coder.low),
            "high": list(coder.high),
            "tilings": coder.tilings,
            "tiles": coder.tiles,
            "weights": result.policy.weights,
        },
        "info": {
            "method": KIND,
            "algo": KIND,
            "seed": config.seed,
            "train_steps": result.steps,
            "train_episodes": len(result.episode_lengths),
            "train_seconds": result.seconds,
            "train_proxy_returns": np.asarray(result.episode_proxy_returns, np.float64),
        },
    }


def load_tileq_policy(payload: Mapping[str, Any]) -> TileQPolicy:
    """The loader registered for kind ``"tileq"``."""
    state = payload["state"]
    coder = TileCoder.create(
        state["low"], state["high"], int(state["tilings"]), int(state["tiles"])
    )
    w = state["weights"]
    return TileQPolicy(
        str(payload["task_id"]), coder, np.asarray(w.numpy() if hasattr(w, "numpy") else w)
    )


def save_tileq(path: str | os.PathLike[str], result: TileQResult, config: TileQConfig) -> Path:
    """Write a trained policy file that ``demokit eval`` loads."""
    from demokit.training.policy import save_policy

    return save_policy(path, tileq_payload(result, config))


def _register() -> None:
    from demokit.training.policy import register_policy_kind

    register_policy_kind(KIND, load_tileq_policy)


_register()

__all__ = [
    "KIND",
    "TileCoder",
    "TileQConfig",
    "TileQPolicy",
    "TileQResult",
    "load_tileq_policy",
    "replay",
    "save_tileq",
    "tileq_payload",
    "train_tileq",
]
