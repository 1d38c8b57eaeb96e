"""SARSA with a linear approximator over random radial-basis features.

The proxy optimizer of Mountain Car-RR, as in the paper: on-policy SARSA(0)
whose action values are linear in random Fourier features that approximate
four Gaussian (RBF) kernels, ``exp(-gamma * |x - y|^2)`` with gamma 5, 2, 1
and 0.5, 100 features each, over the standardised observation. It is trained
on the proxy reward (the env's ``reward``) only; the true reward is never seen.

The featurizer is written here in numpy: for a kernel of width ``gamma`` the
features are ``sqrt(2 / n) * cos(x @ W + b)`` with ``W ~ N(0, 2 * gamma)`` and
``b ~ U(0, 2 pi)`` (Rahimi and Recht's random Fourier features), so that the
inner product of two feature vectors approximates the kernel. Observations are
standardised with the mean and standard deviation of points drawn uniformly
from the observation box.

>>> f = RBFFeaturizer.create(low=[-1.0, -1.0], high=[1.0, 1.0], seed=0)
>>> f.transform([0.0, 0.0]).shape
(401,)
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TypeAlias

import numpy as np

from demokit.errors import ConfigError
from demokit.training.baselines.common import (
    Algorithm,
    EpisodicResult,
    discrete_box,
    discrete_box_task,
    episode_progress,
)
from demokit.training.baselines.linear_q import LinearQPolicy
from demokit.training.policy import PolicyError, check_task_sizes, register_policy_kind, save_policy

#: The policy kind of SARSA policy files.
KIND = "sarsa"


@dataclass(frozen=True)
class SarsaConfig:
    """Settings of the SARSA baseline.

    The paper gives the kernels, the feature count, the learning rate and the
    number of episodes; those are the defaults. It does not give the discount,
    the exploration or the initial values. The defaults here are a discount of
    0.99, epsilon-greedy exploration decaying linearly from 0.1 to 0 over the
    episodes, and optimistic initial values of 50 (the bias weight of every
    action): above the discounted proxy return of any state (at most about 45,
    for hovering just below the flag), so that the actions not yet tried, on the
    right hill in particular, look better than those tried in the valley. With
    zero initial values and no exploration SARSA learns to push right and sit
    in the valley (true -200, proxy about -76) in each seed we tried; with
    these it climbs the right hill in about half the seeds and then mostly
    reaches the flag late or falls back (true about -180 over 8 seeds, as the
    2019 code's -180.2; proxy about -69). It does not find the proxy-optimal
    hover: stalling the car below the flag needs its energy managed many steps
    before the top (from the top the car cannot brake in time), which SARSA(0)
    with these features does not discover in 200 episodes.

    Attributes:
        task: The task to optimize (any name :func:`demokit.envs.resolve_task` accepts).
        episodes: Training episodes (the paper: 200).
        max_steps: Optional budget of training env steps; training stops at
            whichever of ``episodes`` and ``max_steps`` comes first.
        learning_rate: Step size of the linear update (the paper: 0.01).
        kernel_gammas: Widths of the RBF kernels (the paper: 5, 2, 1, 0.5).
        components: Random features per kernel (the paper: 100).
        discount: Discount factor of the action values.
        epsilon: Exploration rate of the epsilon-greedy behaviour policy at the
            first episode; it decays linearly to ``epsilon_final`` at the last.
        epsilon_final: Exploration rate at the last episode.
        initial_value: Initial action value of every state (the bias weight);
            values above the returns seen make unvisited states attractive.
        scaler_samples: Observation samples used to fit the standardisation.
        seed: Seeds the features, the exploration and the training resets.
        task_kwargs: Keyword arguments to make the task with.
    """

    task: str = "mountaincar-rr"
    episodes: int = 200
    max_steps: int | None = None
    learning_rate: float = 0.01
    kernel_gammas: tuple[float, ...] = (5.0, 2.0, 1.0, 0.5)
    components: int = 100
    discount: float = 0.99
    epsilon: float = 0.1
    epsilon_final: float = 0.0
    initial_value: float = 50.0
    scaler_samples: int = 10_000
    seed: int = 0
    task_kwargs: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"Expected episodes >= 1, got {self.episodes}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ConfigError(f"Expected max_steps >= 1 or None, got {self.max_steps}")
        if not self.learning_rate > 0:
            raise ConfigError(f"Expected learning_rate > 0, got {self.learning_rate}")
        if not self.kernel_gammas or any(not g > 0 for g in self.kernel_gammas):
            raise ConfigError(f"Expected positive kernel gammas, got {self.kernel_gammas}")
        if self.components < 1:
            raise ConfigError(f"Expected components >= 1, got {self.components}")
        if not 0.0 <= self.discount <= 1.0:
            raise ConfigError(f"Expected discount in [0, 1], got {self.discount}")
        for name in ("epsilon", "epsilon_final"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"Expected {name} in [0, 1], got {v}")
        if self.scaler_samples < 2:
            raise ConfigError(f"Expected scaler_samples >= 2, got {self.scaler_samples}")
        object.__setattr__(self, "kernel_gammas", tuple(float(g) for g in self.kernel_gammas))
        object.__setattr__(self, "task_kwargs", dict(self.task_kwargs))

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-like dict (stored in the policy file)."""
        d = asdict(self)
        d["kernel_gammas"] = list(self.kernel_gammas)
        d["task_kwargs"] = dict(self.task_kwargs)
        return d


@dataclass(frozen=True)
class RBFFeaturizer:
    """Standardise an observation, then map it to random Fourier RBF features plus a bias.

    Attributes:
        mean: Per-dimension mean used for standardisation.
        scale: Per-dimension standard deviation used for standardisation.
        weights: ``(obs_dim, n_features)`` random projection, one block per kernel.
        offsets: ``(n_features,)`` random phases.
        norm: ``sqrt(2 / components)``, the features' scale.
    """

    mean: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    offsets: np.ndarray
    norm: float

    @classmethod
    def create(
        cls,
        low: Sequence[float] | np.ndarray,
        high: Sequence[float] | np.ndarray,
        gammas: Sequence[float] = (5.0, 2.0, 1.0, 0.5),
        components: int = 100,
        samples: int = 10_000,
        seed: int = 0,
    ) -> RBFFeaturizer:
        """Draw a featurizer for observations in the box ``[low, high]``.

        Args:
            low: Lower corner of the observation box (finite).
            high: Upper corner of the observation box (finite).
            gammas: Kernel widths, one block of ``components`` features each.
            components: Features per kernel.
            samples: Uniform samples of the box used to fit the standardisation.
            seed: Seeds the samples and the random projection.
        """
        lo = np.asarray(low, np.float64).reshape(-1)
        hi = np.asarray(high, np.float64).reshape(-1)
        if lo.shape != hi.shape or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ConfigError(
                f"Expected a finite observation box, got low={lo.tolist()} high={hi.tolist()}; "
                "SARSA's features need bounded observations"
            )
        rng = np.random.default_rng(seed)
        pts = rng.uniform(lo, hi, size=(samples, lo.size))
        mean = pts.mean(axis=0)
        scale = pts.std(axis=0)
        scale[scale == 0] = 1.0
        blocks = [rng.normal(0.0, math.sqrt(2.0 * g), size=(lo.size, components)) for g in gammas]
        weights = np.concatenate(blocks, axis=1)
        offsets = np.asarray(rng.uniform(0.0, 2.0 * math.pi, size=weights.shape[1]))
        return cls(mean, scale, weights, offsets, math.sqrt(2.0 / components))

    @property
    def size(self) -> int:
        """Length of a feature vector (the random features plus one bias)."""
        return int(self.weights.shape[1]) + 1

    def transform(self, observation: Any) -> np.ndarray:
        """Features of one observation, ``(size,)``, the last entry the constant 1."""
        x = (np.asarray(observation, np.float64).reshape(-1) - self.mean) / self.scale
        phi = np.empty(self.size)
        np.cos(x @ self.weights + self.offsets, out=phi[:-1])
        phi[:-1] *= self.norm
        phi[-1] = 1.0
        return phi

    def values(self, weights: np.ndarray, observation: Any) -> np.ndarray:
        """Action values under ``(n_actions, size)`` weights."""
        return weights @ self.transform(observation)

    def state(self) -> dict[str, Any]:
        """The arrays, for a policy file."""
        return {
            "mean": self.mean,
            "scale": self.scale,
            "weights": self.weights,
            "offsets": self.offsets,
            "norm": self.norm,
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> RBFFeaturizer:
        """Inverse of :meth:`state` (accepts tensors or arrays)."""

        def arr(x: Any) -> np.ndarray:
            return np.asarray(x.numpy() if hasattr(x, "numpy") else x, np.float64)

        return cls(
            arr(state["mean"]),
            arr(state["scale"]),
            arr(state["weights"]),
            arr(state["offsets"]),
            float(state["norm"]),
        )


#: What training returned: the policy and the training curve.
SarsaResult: TypeAlias = EpisodicResult[LinearQPolicy[RBFFeaturizer]]


def train_sarsa(
    config: SarsaConfig, progress: Callable[[int, int, float], None] | None = None
) -> SarsaResult:
    """Train SARSA(0) on the task's proxy reward.

    Args:
        config: The settings.
        progress: Called after every episode with (episodes done, total, proxy return).

    Returns:
        The trained policy and the training curve.

    Raises:
        ConfigError: When the task's actions are not discrete or its observations unbounded.
    """
    spec, env, box, n_actions = discrete_box_task(config.task, config.task_kwargs, "SARSA", KIND)
    try:
        feat = RBFFeaturizer.create(
            box.low,
            box.high,
            config.kernel_gammas,
            config.components,
            config.scaler_samples,
            seed=config.seed,
        )
        w = np.zeros((n_actions, feat.size))
        w[:, -1] = config.initial_value
        rng = np.random.default_rng([config.seed, 1])
        returns: list[float] = []
        lengths: list[int] = []
        steps = 0
        t0 = time.perf_counter()

        def choose(phi: np.ndarray, eps: float) -> int:
            if eps > 0 and rng.random() < eps:
                return int(rng.integers(n_actions))
            q = w @ phi
            best = np.flatnonzero(q == q.max())
            return int(best[0] if best.size == 1 else rng.choice(best))

        lr, disc = config.learning_rate, config.discount
        for ep in range(config.episodes):
            frac = ep / max(1, config.episodes - 1)
            eps = config.epsilon + (config.epsilon_final - config.epsilon) * frac
            obs, _ = env.reset(seed=int(rng.integers(2**31 - 1)))
            phi = feat.transform(obs)
            a = choose(phi, eps)
            total, n = 0.0, 0
            while True:
                obs, reward, terminated, truncated, _ = env.step(a)
                r = float(reward)
                total += r
                n += 1
                steps += 1
                if terminated:
                    target = r
                    phi2, a2 = phi, a
                else:
                    phi2 = feat.transform(obs)
                    a2 = choose(phi2, eps)
                    target = r + disc * float(w[a2] @ phi2)
                w[a] += lr * (target - float(w[a] @ phi)) * phi
                phi, a = phi2, a2
                budget_done = config.max_steps is not None and steps >= config.max_steps
                if terminated or truncated or budget_done:
                    break
            returns.append(total)
            lengths.append(n)
            if progress is not None:
                progress(ep + 1, config.episodes, total)
            if config.max_steps is not None and steps >= config.max_steps:
                break
        seconds = time.perf_counter() - t0
    finally:
        env.close()
    policy = LinearQPolicy(spec.id, KIND, feat, w)
    return SarsaResult(policy, tuple(returns), tuple(lengths), steps, seconds)


def sarsa_payload(result: SarsaResult, config: SarsaConfig) -> dict[str, Any]:
    """The policy-file payload of a trained SARSA policy."""
    return {
        "kind": KIND,
        "loader_module": __name__,
        "task_id": result.policy.task_id,
        "task_kwargs": dict(config.task_kwargs),
        "config": config.to_dict(),
        "state": {
            "featurizer": result.policy.features.state(),
            "q_weights": result.policy.weights,
        },
        "info": {
            "method": "sarsa",
            "algo": "sarsa",
            "seed": config.seed,
            "train_steps": result.steps,
            "train_episodes": len(result.episode_lengths),
            "train_seconds": result.seconds,
            "train_proxy_returns": list(result.episode_proxy_returns),
        },
    }


def load_sarsa_policy(payload: Mapping[str, Any]) -> LinearQPolicy[RBFFeaturizer]:
    """The loader registered for kind ``"sarsa"``."""
    state = payload["state"]
    w = state["q_weights"]
    w = np.asarray(w.numpy() if hasattr(w, "numpy") else w)
    featurizer = RBFFeaturizer.from_state(state["featurizer"])
    dim, n = featurizer.weights.shape if featurizer.weights.ndim == 2 else (-1, -1)
    shapes = (featurizer.mean.shape, featurizer.scale.shape, featurizer.offsets.shape, w.ndim)
    if shapes != ((dim,), (dim,), (n,), 2) or w.shape[1] != featurizer.size:
        raise PolicyError(
            f"Expected a 'sarsa' feature map and Q weights of matching shapes, got weights "
            f"{featurizer.weights.shape} and Q weights {w.shape}; train the policy again"
        )
    check_task_sizes(KIND, str(payload["task_id"]), dim, w.shape[0])
    return LinearQPolicy(str(payload["task_id"]), KIND, featurizer, w)


def save_sarsa(path: str | os.PathLike[str], result: SarsaResult, config: SarsaConfig) -> Path:
    """Write a trained SARSA policy file that ``demokit eval`` loads."""
    return save_policy(path, sarsa_payload(result, config))


def _train(config: SarsaConfig, progress: bool) -> SarsaResult:
    """Train with a bar over the episodes when ``progress`` is on."""
    with episode_progress(f"{KIND} {config.task}", config.episodes, progress) as report:
        return train_sarsa(config, progress=report)


#: SARSA's registry entry.
ALGORITHM = Algorithm(
    name=KIND,
    config=SarsaConfig,
    train=_train,
    save=save_sarsa,
    load=load_sarsa_policy,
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
    "RBFFeaturizer",
    "SarsaConfig",
    "SarsaResult",
    "load_sarsa_policy",
    "sarsa_payload",
    "save_sarsa",
    "train_sarsa",
]
