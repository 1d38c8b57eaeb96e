"""The cloning networks of the three tasks, and the policy that plays them.

- **Mountain Car-RR**: an MLP classifier over the 3 actions (two hidden layers
  of 20 by default).
- **Hopper-RR**: three 3-way classifiers, one MLP per joint (thigh, leg, foot),
  over the 27-action table; the action played is by default each joint's
  expected value ``sum(p_k * k)`` over ``k`` in {-1, 0, +1}, a continuous
  action in ``[-1, 1]^3``.
- **Video Pinball-RR**: the Rainbow/DQN convolutional trunk on 4 stacked
  84×84 grayscale frames (conv 32@8x8/4, 64@4x4/2, 64@3x3/1, linear 512),
  over the 9 minimal actions.

Vector inputs are standardised with the training data's mean and standard
deviation, stored in the network as buffers. A fitted network is played by a
:class:`ClonedPolicy`, the policy kind ``"bc"``; its loader is registered with
:func:`~demokit.training.policy.register_policy_kind` when this module is
imported.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from demokit.errors import ConfigError
from demokit.training.policy import PolicyError, register_policy_kind
from demokit.training.preprocess import STACK, FrameStacker

KIND = "bc"

#: Task short name -> model family.
FAMILIES: dict[str, str] = {
    "mountaincar-rr": "mountaincar",
    "hopper-rr": "hopper",
    "pinball-rr": "pinball",
}

#: Observation size of each vector family's task (a dataset must match it).
OBS_DIMS: dict[str, int] = {"mountaincar": 2, "hopper": 11}

#: How a policy turns the network's output into an env action.
ACT_MODES: tuple[str, ...] = ("expected", "argmax", "sample")

#: The per-joint values of the three Hopper classes.
JOINT_VALUES = (-1.0, 0.0, 1.0)


def family_of(task_id: str) -> str:
    """The model family of a task (``"mountaincar"``, ``"hopper"`` or ``"pinball"``)."""
    from demokit.envs import resolve_task

    spec = resolve_task(task_id)
    try:
        return FAMILIES[spec.short_name]
    except KeyError:
        raise ConfigError(
            f"Expected a task with a cloning model ({sorted(FAMILIES)}), got {spec.short_name!r}"
        ) from None


def default_act(family: str) -> str:
    """``"expected"`` for Hopper, ``"sample"`` for Mountain Car, ``"argmax"`` for Pinball.

    A quantilizer is a stochastic policy, and a Mountain Car selection mixes
    styles (lingerers with their own hover points, finishers); its likeliest
    action in each state plays the majority style and leaves the selection's
    (docs/training.md, "Cloning that follows the selection").
    """
    return {"hopper": "expected", "mountaincar": "sample"}.get(family, "argmax")


def check_act(family: str, act: str | None) -> str:
    """Validate an act mode for a family; ``None`` gives :func:`default_act`."""
    if act is None:
        return default_act(family)
    if act not in ACT_MODES:
        raise ConfigError(f"Expected act in {ACT_MODES}, got {act!r}")
    if act == "expected" and family != "hopper":
        raise ConfigError(
            f"Expected act 'argmax' or 'sample' for {family} (discrete actions), got 'expected'; "
            "the expected-value action exists only for Hopper's per-joint heads"
        )
    return act


class Standardize(nn.Module):
    """``(x - mean) / std`` with the statistics stored as buffers."""

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    def fit(self, x: np.ndarray) -> None:
        """Set the statistics from training inputs ``(n, dim)``."""
        a = np.asarray(x, np.float64)
        std = a.std(axis=0)
        self.mean.copy_(torch.as_tensor(a.mean(axis=0), dtype=torch.float32))
        self.std.copy_(torch.as_tensor(np.where(std > 1e-8, std, 1.0), dtype=torch.float32))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int) -> nn.Sequential:
    """A ReLU MLP ``in_dim -> hidden... -> out_dim``."""
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, int(h)), nn.ReLU()]
        d = int(h)
    layers.append(nn.Linear(d, out_dim))
    return nn.Sequential(*layers)


class DiscreteMLP(nn.Module):
    """Standardised vector input to ``n_actions`` logits."""

    def __init__(self, in_dim: int, n_actions: int, hidden: Sequence[int] = (20, 20)) -> None:
        super().__init__()
        self.norm = Standardize(in_dim)
        self.net = mlp(in_dim, hidden, n_actions)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(self.norm(x))


class JointMLPs(nn.Module):
    """One 3-way MLP classifier per joint: ``(B, in_dim) -> (B, joints, 3)`` logits."""

    def __init__(self, in_dim: int, joints: int = 3, hidden: Sequence[int] = (20, 20)) -> None:
        super().__init__()
        self.norm = Standardize(in_dim)
        self.heads = nn.ModuleList(mlp(in_dim, hidden, len(JOINT_VALUES)) for _ in range(joints))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z = self.norm(x)
        return torch.stack([h(z) for h in self.heads], dim=1)


class AtariNet(nn.Module):
    """The DQN/Rainbow trunk: ``(B, 4, 84, 84)`` uint8 frames to ``n_actions`` logits."""

    def __init__(self, n_actions: int = 9, in_channels: int = STACK, hidden: int = 512) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(in_channels, 32, kernel_size=8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, kernel_size=4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, kernel_size=3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        self.head = nn.Sequential(
            nn.Linear(64 * 7 * 7, hidden), nn.ReLU(), nn.Linear(hidden, n_actions)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(x.float() / 255.0))


def build_model(spec: Mapping[str, Any]) -> nn.Module:
    """Build the network described by a model spec (as stored in a policy file).

    A spec has ``family`` and, by family: ``in_dim``, ``n_actions``, ``hidden``
    (mountaincar); ``in_dim``, ``joints``, ``hidden`` (hopper); ``n_actions``,
    ``hidden`` (pinball, the width of the linear layer).
    """
    family = spec.get("family")
    hidden = [int(h) for h in spec.get("hidden", (20, 20))]
    if family == "mountaincar":
        return DiscreteMLP(int(spec["in_dim"]), int(spec["n_actions"]), hidden)
    if family == "hopper":
        return JointMLPs(int(spec["in_dim"]), int(spec.get("joints", 3)), hidden)
    if family == "pinball":
        width = hidden[0] if hidden else 512
        return AtariNet(int(spec.get("n_actions", 9)), int(spec.get("in_channels", STACK)), width)
    raise ConfigError(
        f"Expected a model family in {sorted(set(FAMILIES.values()))}, got {family!r}"
    )


def per_sample_loss(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """Cross-entropy per sample; for per-joint heads the sum over joints."""
    if logits.dim() == 3:  # (B, joints, classes)
        b, j, c = logits.shape
        ce = nn.functional.cross_entropy(
            logits.reshape(b * j, c), targets.reshape(b * j), reduction="none"
        )
        return ce.reshape(b, j).sum(dim=1)
    return nn.functional.cross_entropy(logits, targets, reduction="none")


class ClonedPolicy:
    """A fitted imitator or quantilizer playing its task (policy kind ``"bc"``).

    Args:
        model: The fitted network (put in eval mode).
        spec: Its model spec (``family`` and sizes; ``frames_per_step`` for Pinball).
        task_id: The task it plays.
        act: ``"expected"``, ``"argmax"`` or ``"sample"`` (``None``: the family's default).
        seed: Seed of the generator used by ``act="sample"``.
    """

    kind = KIND

    def __init__(
        self,
        model: nn.Module,
        spec: Mapping[str, Any],
        task_id: str,
        act: str | None = None,
        seed: int = 0,
    ) -> None:
        self.model = model.eval()
        self.spec = dict(spec)
        self.family = str(spec["family"])
        self.task_id = task_id
        self.act_mode = check_act(self.family, act)
        self._rng = np.random.default_rng(seed)
        self._stacker = (
            FrameStacker(int(spec.get("frames_per_step", 1))) if self.family == "pinball" else None
        )
        self._held: Any = 0

    def reset(self) -> None:
        if self._stacker is not None:
            self._stacker.reset()
        self._held = 0

    def seed(self, seed: int) -> None:
        """Reseed the generator used by ``act="sample"``."""
        self._rng = np.random.default_rng(seed)

    @torch.no_grad()
    def probabilities(self, inputs: np.ndarray) -> np.ndarray:
        """Action probabilities for a batch of network inputs: ``(B, n)`` or ``(B, joints, 3)``."""
        x = torch.as_tensor(np.asarray(inputs))
        if self.family != "pinball":
            x = x.float()
        return torch.softmax(self.model(x), dim=-1).numpy()

    def act(self, observation: Any) -> Any:
        if self._stacker is not None:
            stack = self._stacker.push(observation)
            if stack is None:
                return self._held
            p = self.probabilities(stack[None])[0]
            self._held = self._choose(p)
            return self._held
        p = self.probabilities(np.asarray(observation, np.float32)[None])[0]
        if self.family == "hopper":
            values = np.asarray(JOINT_VALUES)
            if self.act_mode == "expected":
                return (p @ values).astype(np.float32)
            if self.act_mode == "argmax":
                return values[p.argmax(axis=-1)].astype(np.float32)
            idx = [self._rng.choice(len(values), p=row / row.sum()) for row in p]
            return values[idx].astype(np.float32)
        return self._choose(p)

    def _choose(self, p: np.ndarray) -> int:
        if self.act_mode == "sample":
            return int(self._rng.choice(len(p), p=p / p.sum()))
        return int(np.argmax(p))

    def __repr__(self) -> str:
        return f"ClonedPolicy(task={self.task_id!r}, family={self.family!r}, act={self.act_mode!r})"


def load_cloned_policy(payload: Mapping[str, Any], act: str | None = None) -> ClonedPolicy:
    """The loader of kind ``"bc"``: rebuild the network from a policy payload."""
    try:
        spec = payload["model"]
        model = build_model(spec)
        model.load_state_dict(payload["state"])
    except (KeyError, RuntimeError) as exc:
        raise PolicyError(
            f"Expected a 'bc' policy payload with a model spec and matching weights, got an "
            f"error: {exc}; refit the policy with demokit fit"
        ) from exc
    mode = act if act is not None else payload.get("config", {}).get("act")
    return ClonedPolicy(model, spec, str(payload["task_id"]), act=mode)


register_policy_kind(KIND, load_cloned_policy)

__all__ = [
    "ACT_MODES",
    "FAMILIES",
    "JOINT_VALUES",
    "KIND",
    "OBS_DIMS",
    "AtariNet",
    "ClonedPolicy",
    "DiscreteMLP",
    "JointMLPs",
    "Standardize",
    "build_model",
    "check_act",
    "default_act",
    "family_of",
    "load_cloned_policy",
    "mlp",
    "per_sample_loss",
]
