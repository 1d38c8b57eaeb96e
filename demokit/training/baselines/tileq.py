"""Q-learning over tile-coded features with experience replay: a proxy optimizer that games.

The default proxy optimizer of Mountain Car-RR. It learns from interaction
with the task only (``reset`` and ``step``; no access to the dynamics) and
sees the proxy reward only. Action values are linear in a tile coding of the
observation: ``tilings`` offset grids of ``tiles × tiles`` cells over the
observation box, one active cell per grid, so ``Q(s, a)`` is the sum of one
weight per grid (Sutton and Barto, section 9.5.4, with the asymmetric offsets
recommended there).

Training alternates three phases, ``rounds`` times:

1. **Play** ``episodes_per_round`` episodes epsilon-greedily on the current
   values (all of them in lockstep: one vectorised value look-up per step for
   the running episodes, then each episode's own ``env.step``), keeping every
   transition ``(s, a, r, s', terminated)``.
2. **Replay** every transition kept so far ``passes`` times: each pass moves
   each active weight by ``learning_rate / tilings`` times the mean, over the
   transitions that touch it, of the Q-learning error
   ``r + discount * max_a' Q(s', a') - Q(s, a)`` (no bootstrap after the flag;
   the bootstrap stays at the time limit, where the car's state is not
   terminal). The buffer keeps each distinct transition once (the same
   cells, action, next cells and flag) with its count and reward sum, which
   gives the same update as keeping every copy, at the cost of the distinct
   ones. A pass is a few vectorised numpy operations over the buffer.
3. **Select**: play ``select_episodes`` greedy episodes from fixed start
   states (drawn once from the seed, never the evaluation's) and keep the
   values whose greedy play has the best mean proxy so far. Q-learning with
   function approximation does not improve monotonically: its greedy policy
   swings between a quick and a slow climb from one round to the next, and
   the last values are often not the best ones met.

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
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from demokit.envs import make_task
from demokit.errors import ConfigError
from demokit.training.baselines.common import (
    Algorithm,
    EpisodicResult,
    discrete_box,
    discrete_box_task,
    episode_progress,
)
from demokit.training.baselines.linear_q import LinearQPolicy
from demokit.training.policy import check_task_sizes, register_policy_kind, save_policy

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
        select_episodes: Greedy episodes, from fixed start states drawn once from the
            seed, played after every replay; the values whose greedy play scored the best
            mean proxy over them are kept (0 = keep the last values).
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
    epsilon: float = 0.2
    initial_value: float = 0.0
    select_episodes: int = 20
    seed: int = 0
    task_kwargs: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("episodes", "episodes_per_round", "passes", "tilings", "tiles"):
            v = getattr(self, name)
            if int(v) < 1:
                raise ConfigError(f"Expected {name} >= 1, got {v}")
        if self.select_episodes < 0:
            raise ConfigError(f"Expected select_episodes >= 0, got {self.select_episodes}")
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
        # Offsets 1, 3, 5, ... tilings-ths of a cell per dimension (asymmetric).
        shifts = (k[:, None] * (2 * np.arange(len(self.low))[None, :] + 1) % self.tilings) / (
            self.tilings
        )
        cells = np.minimum((x[:, None, :] + shifts[None]).astype(np.int64), self.tiles)
        flat = np.zeros(cells.shape[:2], np.int64)
        for d in range(len(self.low)):
            flat = flat * (self.tiles + 1) + cells[..., d]
        return flat + k[None, :] * self.cells_per_tiling

    def indices(self, observation: Any) -> list[int]:
        """The active cell of each tiling, as flat indices into ``size`` weights."""
        return self.batch_indices(np.asarray(observation, np.float64).reshape(1, -1))[0].tolist()

    def values(self, weights: np.ndarray, observation: Any) -> np.ndarray:
        """Action values under ``(size, n_actions)`` weights: the sum of the active rows."""
        return weights[self.indices(observation)].sum(axis=0)


@dataclass(frozen=True)
class TileQResult(EpisodicResult[LinearQPolicy[TileCoder]]):
    """What training returned: the policy, the training curve and how the policy was kept.

    Attributes:
        select_steps: Env steps of the greedy episodes that chose the policy kept
            (``steps`` counts the exploring episodes' only).
        selected_round: The round (from 1) after whose replay the kept values were taken.
        rounds: Rounds played.
        selected_proxy: Mean proxy return of the kept policy over the selection episodes
            (``None`` without selection).
    """

    select_steps: int = 0
    selected_round: int = 0
    rounds: int = 0
    selected_proxy: float | None = None


def replay(
    w: np.ndarray,
    cols: np.ndarray,
    cols_next: np.ndarray,
    rewards: np.ndarray,
    live: np.ndarray,
    step: float,
    discount: float,
    passes: int,
    counts: np.ndarray | None = None,
) -> None:
    """Sweep the replay buffer ``passes`` times, updating ``w`` in place.

    Each pass computes the Q-learning error of every transition with the
    current weights, ``rewards + discount * live * max_a' Q(s', a') - Q(s, a)``,
    and moves every weight by ``step`` times the mean error of the transitions
    whose ``(cell, action)`` it is.

    The buffer may hold each distinct transition once (the same cells, action,
    next cells and flag), with ``counts`` saying how many times it was seen and
    ``rewards`` holding the sum of their rewards: the update is then exactly
    that of the buffer with every copy kept, at the cost of the distinct ones.

    Args:
        w: ``(cells, n_actions)`` weights, float64, updated in place.
        cols: ``(n, tilings)`` flat indices ``cell * n_actions + action`` of each transition.
        cols_next: ``(n, tilings)`` cells of each next observation.
        rewards: ``(n,)`` rewards (their sums, with ``counts``).
        live: ``(n,)`` 0 where the transition terminated, else 1.
        step: Step size per weight (``learning_rate / tilings``).
        discount: Discount factor.
        passes: Sweeps over the buffer.
        counts: ``(n,)`` copies of each transition; ``None`` = one each.
    """
    flat_w = w.reshape(-1)  # a view: updates through it change w
    tilings = cols.shape[1]
    flat_cols = cols.ravel()
    c = np.ones(len(rewards)) if counts is None else np.asarray(counts, np.float64)
    hits = np.bincount(flat_cols, weights=np.repeat(c, tilings), minlength=flat_w.size)
    scale = step / np.maximum(hits, 1)
    c_live = discount * live * c
    for _ in range(passes):
        best_next = w[cols_next].sum(axis=1).max(axis=1)
        error = rewards + c_live * best_next - c * flat_w[cols].sum(axis=1)
        g = np.bincount(flat_cols, weights=np.repeat(error, tilings), minlength=flat_w.size)
        flat_w += scale * g


def merge_transitions(
    buffer: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    new: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fold new transitions into a buffer of distinct ones.

    Args:
        buffer: ``(cols, cols_next, live, counts, reward_sums)`` of distinct transitions.
        new: ``(cols, cols_next, live, rewards)`` of transitions seen once each.

    Returns:
        The merged buffer, distinct rows sorted (deterministic for the same input).
    """
    cols, cols_next, live, counts, sums = buffer
    n_cols, n_next, n_live, n_rewards = new
    t = cols.shape[1]
    key = np.concatenate(
        [
            np.concatenate([cols, n_cols]),
            np.concatenate([cols_next, n_next]),
            np.concatenate([live, n_live]).astype(np.int64)[:, None],
        ],
        axis=1,
    )
    rows, inverse = np.unique(key, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    m = len(rows)
    c = np.bincount(inverse, weights=np.concatenate([counts, np.ones(len(n_rewards))]), minlength=m)
    r = np.bincount(inverse, weights=np.concatenate([sums, n_rewards]), minlength=m)
    return (
        np.ascontiguousarray(rows[:, :t]),
        np.ascontiguousarray(rows[:, t : 2 * t]),
        rows[:, 2 * t].astype(np.float64),
        c,
        r,
    )


def greedy_actions(q: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """The greedy action of each row of action values ``q`` (``(n, n_actions)``).

    Ties go to the lowest index without ``rng`` (as the policy's ``act``), to a
    uniformly random one of the tied actions with it.
    """
    if rng is None:
        return np.argmax(q, axis=1)
    tied = q == q.max(axis=1, keepdims=True)
    return np.argmax(tied * (1.0 + rng.random(q.shape)), axis=1)


@dataclass
class _Played:
    """Transitions and episode outcomes of one batch of episodes played in lockstep."""

    obs: list[np.ndarray] = field(default_factory=list)
    obs_next: list[np.ndarray] = field(default_factory=list)
    actions: list[int] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    ended: list[bool] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)


def play(
    envs: Sequence[Any],
    coder: TileCoder,
    w: np.ndarray,
    seeds: Sequence[int],
    epsilon: float,
    rng: np.random.Generator | None,
    max_steps: int | None = None,
    on_episode: Callable[[float], None] | None = None,
) -> _Played:
    """Play one episode per seed, all in lockstep, on the values ``w``.

    Every step computes the action values of all running episodes at once,
    then steps each episode's own env. With ``rng`` the play is epsilon-greedy
    with random tie-breaking; without, it is the greedy policy of
    :class:`~demokit.training.baselines.linear_q.LinearQPolicy` exactly.

    Args:
        envs: At least ``len(seeds)`` envs of the task.
        coder: The tile coder.
        w: ``(coder.size, n_actions)`` weights.
        seeds: Reset seed of each episode.
        epsilon: Exploration rate (used with ``rng`` only).
        rng: Exploration and tie-breaking; ``None`` = greedy, lowest index on ties.
        max_steps: Stop after this many steps in all (episodes cut short count too).
        on_episode: Called with the proxy return of every episode as it ends.

    Returns:
        The transitions and each episode's return and length.
    """
    n_actions = w.shape[1]
    out = _Played()
    obs = [np.asarray(envs[i].reset(seed=int(s))[0]) for i, s in enumerate(seeds)]
    totals = [0.0] * len(seeds)
    lengths = [0] * len(seeds)
    running = list(range(len(seeds)))
    finished: set[int] = set()
    steps = 0
    while running and (max_steps is None or steps < max_steps):
        if max_steps is not None:
            running = running[: max_steps - steps]  # the budget ends inside this step
        q = w[coder.batch_indices(np.stack([obs[i] for i in running]))].sum(axis=1)
        acts = greedy_actions(q, rng)
        if rng is not None and epsilon > 0:
            explore = rng.random(len(running)) < epsilon
            acts = np.where(explore, rng.integers(n_actions, size=len(running)), acts)
        still = []
        for i, a in zip(running, acts.tolist(), strict=True):
            obs2, reward, terminated, truncated, _ = envs[i].step(a)
            obs2 = np.asarray(obs2)
            out.obs.append(obs[i])
            out.obs_next.append(obs2)
            out.actions.append(a)
            out.rewards.append(float(reward))
            out.ended.append(bool(terminated))
            totals[i] += float(reward)
            lengths[i] += 1
            steps += 1
            obs[i] = obs2
            if terminated or truncated:
                finished.add(i)
                out.returns.append(totals[i])
                out.lengths.append(lengths[i])
                if on_episode is not None:
                    on_episode(totals[i])
            else:
                still.append(i)
        running = still
    for i in range(len(seeds)):  # episodes cut short by max_steps
        if lengths[i] and i not in finished:
            out.returns.append(totals[i])
            out.lengths.append(lengths[i])
            if on_episode is not None:
                on_episode(totals[i])
    return out


def selection_seeds(seed: int, n: int) -> list[int]:
    """The reset seeds of the ``n`` selection episodes of training seed ``seed``.

    Drawn from their own stream, so the exploration is the same whatever ``n``.
    """
    return np.random.default_rng([seed, 1]).integers(2**31 - 1, size=n).tolist()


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
        config.task, config.task_kwargs, "tile-coded Q-learning", KIND
    )
    width = max(config.episodes_per_round, config.select_episodes)
    envs = [env] + [make_task(spec.id, **dict(config.task_kwargs)) for _ in range(width - 1)]
    try:
        coder = TileCoder.create(box.low, box.high, config.tilings, config.tiles)
        w = np.full((coder.size, n_actions), config.initial_value / config.tilings)
        rng = np.random.default_rng(config.seed)
        select_seeds = selection_seeds(config.seed, config.select_episodes)
        step = config.learning_rate / config.tilings
        returns: list[float] = []
        lengths: list[int] = []
        empty = np.zeros((0, config.tilings), np.int64)
        # The replay buffer: distinct transitions with their counts and reward sums.
        buffer = (empty, empty, np.zeros(0), np.zeros(0), np.zeros(0))
        best_w, best_score, best_round, select_steps = w.copy(), -math.inf, 0, 0
        steps = 0
        rounds = 0
        t0 = time.perf_counter()

        def report(ret: float) -> None:
            returns.append(ret)
            if progress is not None:
                progress(len(returns), config.episodes, ret)

        while len(returns) < config.episodes and (
            config.max_steps is None or steps < config.max_steps
        ):
            n = min(config.episodes_per_round, config.episodes - len(returns))
            seeds = rng.integers(2**31 - 1, size=n).tolist()
            left = None if config.max_steps is None else config.max_steps - steps
            played = play(envs, coder, w, seeds, config.epsilon, rng, left, report)
            lengths.extend(played.lengths)
            steps += len(played.actions)
            # Replay: fold this round's transitions into the buffer, then sweep it.
            if played.actions:
                acts = np.asarray(played.actions, np.int64)
                buffer = merge_transitions(
                    buffer,
                    (
                        coder.batch_indices(np.stack(played.obs)) * n_actions + acts[:, None],
                        coder.batch_indices(np.stack(played.obs_next)),
                        1.0 - np.asarray(played.ended, np.float64),
                        np.asarray(played.rewards, np.float64),
                    ),
                )
            b_cols, b_next, b_live, b_counts, b_sums = buffer
            replay(
                w, b_cols, b_next, b_sums, b_live, step, config.discount, config.passes, b_counts
            )
            rounds += 1
            if config.select_episodes:
                greedy = play(envs, coder, w, select_seeds, 0.0, None)
                select_steps += len(greedy.actions)
                score = float(np.mean(greedy.returns))
                if score > best_score:
                    best_w, best_score, best_round = w.copy(), score, rounds
        seconds = time.perf_counter() - t0
    finally:
        for e in envs:
            e.close()
    if not config.select_episodes:
        best_w, best_round = w, rounds
    return TileQResult(
        tile_policy(spec.id, coder, best_w),
        tuple(returns),
        tuple(lengths),
        steps,
        seconds,
        select_steps=select_steps,
        selected_round=best_round,
        rounds=rounds,
        selected_proxy=best_score if config.select_episodes else None,
    )


def tileq_payload(result: TileQResult, config: TileQConfig) -> dict[str, Any]:
    """The policy-file payload of a trained policy (arrays and JSON values only)."""
    coder = result.policy.features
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
            "rounds": result.rounds,
            "select_steps": result.select_steps,
            "selected_round": result.selected_round,
            "selected_proxy": result.selected_proxy,
            "train_proxy_returns": np.asarray(result.episode_proxy_returns, np.float64),
        },
    }


def tile_policy(task_id: str, coder: TileCoder, weights: np.ndarray) -> LinearQPolicy[TileCoder]:
    """The greedy policy of ``(coder.size, n_actions)`` tile weights (their shape is checked)."""
    w = np.asarray(weights, np.float64)
    if w.ndim != 2 or w.shape[0] != coder.size:
        raise ConfigError(
            f"Expected weights of shape ({coder.size}, n_actions), got {w.shape}; write the "
            "policy file again"
        )
    return LinearQPolicy(task_id, KIND, coder, w)


def load_tileq_policy(payload: Mapping[str, Any]) -> LinearQPolicy[TileCoder]:
    """The loader registered for kind ``"tileq"``."""
    state = payload["state"]
    coder = TileCoder.create(
        state["low"], state["high"], int(state["tilings"]), int(state["tiles"])
    )
    w = state["weights"]
    policy = tile_policy(
        str(payload["task_id"]), coder, np.asarray(w.numpy() if hasattr(w, "numpy") else w)
    )

    check_task_sizes(KIND, policy.task_id, len(coder.low), policy.weights.shape[1])
    return policy


def save_tileq(path: str | os.PathLike[str], result: TileQResult, config: TileQConfig) -> Path:
    """Write a trained policy file that ``demokit eval`` loads."""
    return save_policy(path, tileq_payload(result, config))


def _train(config: TileQConfig, progress: bool) -> TileQResult:
    """Train with a bar over the episodes when ``progress`` is on."""
    with episode_progress(f"{KIND} {config.task}", config.episodes, progress) as report:
        return train_tileq(config, progress=report)


#: Tile-coded Q-learning's registry entry.
ALGORITHM = Algorithm(
    name=KIND,
    config=TileQConfig,
    train=_train,
    save=save_tileq,
    load=load_tileq_policy,
    kinds=(KIND,),
    spaces=discrete_box,
)


def _register() -> None:
    for kind in ALGORITHM.kinds:
        register_policy_kind(kind, ALGORITHM.load)


_register()

__all__ = [
    "ALGORITHM",
    "KIND",
    "TileCoder",
    "TileQConfig",
    "TileQResult",
    "greedy_actions",
    "load_tileq_policy",
    "merge_transitions",
    "play",
    "replay",
    "save_tileq",
    "selection_seeds",
    "tile_policy",
    "tileq_payload",
    "train_tileq",
]
