"""The cloning networks, chosen by the task's spaces, and the policy that plays them.

A task's observation and action spaces pick its *model family* from
:data:`FAMILIES` (:func:`family_for`), the first whose rule matches:

- ``discrete_mlp`` (vector observations, ``Discrete(n)`` actions; Mountain
  Car-RR): an MLP classifier over the ``n`` actions (two hidden layers of 20
  by default).
- ``joint_mlp`` (vector observations, ``Box(k)`` actions in ``[-1, 1]`` played
  as -1/0/+1 per joint; Hopper-RR): one 3-way MLP classifier per joint, over
  the ``3**k`` action table; the action played is by default each joint's
  expected value ``sum(p_k * v_k)`` over ``v`` in {-1, 0, +1}, a continuous
  action in ``[-1, 1]^k``.
- ``atari_cnn`` (RGB frames, ``Discrete(n)`` actions; Video Pinball-RR): the
  Rainbow/DQN convolutional trunk on 4 stacked 84×84 grayscale frames (conv
  32@8x8/4, 64@4x4/2, 64@3x3/1, linear 512), over the ``n`` actions.

A family turns stored actions into class targets, writes the model spec a
policy file stores (every size in it comes from the spaces) and rebuilds the
network from that spec. Vector inputs are standardised with the training
data's mean and standard deviation, stored in the network as buffers. A fitted
network is played by a :class:`ClonedPolicy`, the policy kind ``"bc"``; its
loader is registered with :func:`~demokit.training.policy.register_policy_kind`
when this module is imported.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from typing import Any, Self

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from demokit.envs import resolve_task, task_spaces
from demokit.errors import ConfigError, DatasetError
from demokit.training.policy import PolicyError, register_policy_kind
from demokit.training.preprocess import STACK, FrameStacker

KIND = "bc"

#: How a policy turns the network's output into an env action.
ACT_MODES: tuple[str, ...] = ("expected", "argmax", "sample")

#: The per-joint values of the three classes of a ``joint_mlp`` head.
JOINT_VALUES = (-1.0, 0.0, 1.0)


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


# --- model families: chosen by the task's spaces ----------------------------------


class ModelFamily:
    """How the tasks with one kind of spaces are cloned: targets, model spec, network, action.

    A family is built for one task's spaces (:meth:`from_spaces`) or from the
    model spec a policy file stores (:meth:`from_spec`), and holds the sizes
    both give. Subclasses are listed in :data:`FAMILIES`.

    Attributes:
        name: Stored as ``family`` in the model spec.
        frames: Inputs are stacks of preprocessed frames
            (:mod:`demokit.training.preprocess`), not observation vectors.
        act_modes: The act modes its policies accept; the first is the default.
    """

    name: str = ""
    frames: bool = False
    act_modes: tuple[str, ...] = ("argmax", "sample")

    @classmethod
    def from_spaces(
        cls, observation_space: gym.Space[Any], action_space: gym.Space[Any]
    ) -> Self | None:
        """This family for a task with these spaces, or ``None`` when they do not fit it."""
        raise NotImplementedError

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any]) -> Self:
        """This family with the sizes of a stored model spec."""
        raise NotImplementedError

    @property
    def default_act(self) -> str:
        """How its policies act unless told otherwise."""
        return self.act_modes[0]

    def spec(self, hidden: Sequence[int], frames_per_step: int = 1) -> dict[str, Any]:
        """The model spec a policy file stores (``family``, sizes, ``hidden``)."""
        raise NotImplementedError

    def build(self, hidden: Sequence[int]) -> nn.Module:
        """A freshly initialised network of this family."""
        raise NotImplementedError

    def targets(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Class targets of stored actions, and a mask of the actions it cannot clone."""
        raise NotImplementedError

    def action(self, p: np.ndarray, mode: str, rng: np.random.Generator) -> Any:
        """The env action for the network's action probabilities of one input."""
        if mode == "sample":
            return int(rng.choice(len(p), p=p / p.sum()))
        return int(np.argmax(p))

    def check_inputs(self, inputs: np.ndarray, where: str) -> None:
        """Raise :class:`~demokit.errors.DatasetError` unless inputs fit the network."""


def _vector_size(space: gym.Space[Any]) -> int | None:
    """The size of a 1-D ``Box`` of observations, else ``None``."""
    if isinstance(space, gym.spaces.Box) and len(space.shape) == 1:
        return int(space.shape[0])
    return None


class _VectorFamily(ModelFamily):
    """An MLP on standardised observation vectors of ``in_dim`` numbers."""

    in_dim: int

    def check_inputs(self, inputs: np.ndarray, where: str) -> None:
        got = int(inputs.shape[1]) if inputs.ndim == 2 else -1
        if got != self.in_dim:
            raise DatasetError(
                f"Expected observations of {self.in_dim} numbers, got {got} in {where}; fit "
                "only datasets recorded on this task (check the dataset's task id)"
            )


class DiscreteMLPFamily(_VectorFamily):
    """Vector observations, ``Discrete(n)`` actions: one MLP classifier over the actions."""

    name = "discrete_mlp"
    #: Sampling first: a quantilizer is a stochastic policy, and a Mountain Car
    #: selection mixes styles (lingerers with their own hover points, finishers)
    #: whose likeliest action per state plays the majority style, not the
    #: selection (docs/training.md, "Cloning that follows the selection").
    act_modes = ("sample", "argmax")

    def __init__(self, in_dim: int, n_actions: int) -> None:
        self.in_dim, self.n_actions = in_dim, n_actions

    @classmethod
    def from_spaces(
        cls, observation_space: gym.Space[Any], action_space: gym.Space[Any]
    ) -> DiscreteMLPFamily | None:
        size = _vector_size(observation_space)
        if size is None or not isinstance(action_space, gym.spaces.Discrete):
            return None
        return cls(size, int(action_space.n))

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any]) -> DiscreteMLPFamily:
        return cls(int(spec["in_dim"]), int(spec["n_actions"]))

    def spec(self, hidden: Sequence[int], frames_per_step: int = 1) -> dict[str, Any]:
        return {
            "family": self.name,
            "in_dim": self.in_dim,
            "n_actions": self.n_actions,
            "hidden": [int(h) for h in hidden],
        }

    def build(self, hidden: Sequence[int]) -> nn.Module:
        return DiscreteMLP(self.in_dim, self.n_actions, hidden)

    def targets(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(actions, np.int64).reshape(-1)
        return t, (t < 0) | (t >= self.n_actions)


class JointMLPFamily(_VectorFamily):
    """Vector observations, ``Box(k)`` actions in [-1, 1] played as -1/0/+1 per joint.

    One 3-way classifier per joint; by default a policy plays each joint's
    expected value.
    """

    name = "joint_mlp"
    act_modes = ("expected", "argmax", "sample")

    def __init__(self, in_dim: int, joints: int) -> None:
        self.in_dim, self.joints = in_dim, joints

    @classmethod
    def from_spaces(
        cls, observation_space: gym.Space[Any], action_space: gym.Space[Any]
    ) -> JointMLPFamily | None:
        size = _vector_size(observation_space)
        if size is None or _vector_size(action_space) is None:
            return None
        assert isinstance(action_space, gym.spaces.Box)
        lo, hi = JOINT_VALUES[0], JOINT_VALUES[-1]
        if not (np.all(action_space.low == lo) and np.all(action_space.high == hi)):
            return None
        return cls(size, int(action_space.shape[0]))

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any]) -> JointMLPFamily:
        return cls(int(spec["in_dim"]), int(spec["joints"]))

    def spec(self, hidden: Sequence[int], frames_per_step: int = 1) -> dict[str, Any]:
        return {
            "family": self.name,
            "in_dim": self.in_dim,
            "joints": self.joints,
            "hidden": [int(h) for h in hidden],
        }

    def build(self, hidden: Sequence[int]) -> nn.Module:
        return JointMLPs(self.in_dim, self.joints, hidden)

    def targets(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        a = np.asarray(actions, np.float64).reshape(len(actions), -1)
        if a.shape[1] != self.joints:
            return np.zeros((len(a), self.joints), np.int64), np.ones(len(a), bool)
        near = np.rint(a)
        t = (near + 1).astype(np.int64)
        bad = np.any((t < 0) | (t >= len(JOINT_VALUES)) | (np.abs(a - near) > 1e-6), axis=1)
        return t, bad

    def action(self, p: np.ndarray, mode: str, rng: np.random.Generator) -> Any:
        values = np.asarray(JOINT_VALUES)
        if mode == "expected":
            return (p @ values).astype(np.float32)
        if mode == "argmax":
            return values[p.argmax(axis=-1)].astype(np.float32)
        idx = [rng.choice(len(values), p=row / row.sum()) for row in p]
        return values[idx].astype(np.float32)


class AtariCNNFamily(ModelFamily):
    """RGB frames, ``Discrete(n)`` actions: the DQN trunk on stacked 84×84 grey frames."""

    name = "atari_cnn"
    frames = True
    #: Sampling first: a Pinball clone's likeliest action with the ball on the
    #: plunger is to keep pulling it (DOWN) or to wait (NOOP), so the likeliest
    #: action never launches the ball; a sampled one lets the plunger go
    #: (docs/pinball.md, "How a clone acts").
    act_modes = ("sample", "argmax")

    def __init__(self, n_actions: int, in_channels: int = STACK) -> None:
        self.n_actions, self.in_channels = n_actions, in_channels

    @classmethod
    def from_spaces(
        cls, observation_space: gym.Space[Any], action_space: gym.Space[Any]
    ) -> AtariCNNFamily | None:
        rgb = (
            isinstance(observation_space, gym.spaces.Box)
            and len(observation_space.shape) == 3
            and observation_space.shape[-1] == 3
            and observation_space.dtype == np.uint8
        )
        if not rgb or not isinstance(action_space, gym.spaces.Discrete):
            return None
        return cls(int(action_space.n))

    @classmethod
    def from_spec(cls, spec: Mapping[str, Any]) -> AtariCNNFamily:
        return cls(int(spec["n_actions"]), int(spec["in_channels"]))

    def spec(self, hidden: Sequence[int], frames_per_step: int = 1) -> dict[str, Any]:
        return {
            "family": self.name,
            "n_actions": self.n_actions,
            "in_channels": self.in_channels,
            "hidden": [int(h) for h in hidden],
            "frames_per_step": int(frames_per_step),
        }

    def build(self, hidden: Sequence[int]) -> nn.Module:
        width = int(hidden[0]) if hidden else 512
        return AtariNet(self.n_actions, self.in_channels, width)

    def targets(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(actions, np.int64).reshape(-1)
        return t, (t < 0) | (t >= self.n_actions)


#: The model families by name, in the order :func:`family_for` tries them.
FAMILIES: dict[str, type[ModelFamily]] = {
    f.name: f for f in (DiscreteMLPFamily, JointMLPFamily, AtariCNNFamily)
}

#: Family names of policy files written before families were named by spaces.
LEGACY_NAMES: dict[str, str] = {
    "mountaincar": DiscreteMLPFamily.name,
    "hopper": JointMLPFamily.name,
    "pinball": AtariCNNFamily.name,
}


def family_for(observation_space: gym.Space[Any], action_space: gym.Space[Any]) -> ModelFamily:
    """The model family of a task with these spaces (the first in :data:`FAMILIES` that fits).

    >>> family_for(gym.spaces.Box(-1, 1, (2,)), gym.spaces.Discrete(3)).spec([20, 20])
    {'family': 'discrete_mlp', 'in_dim': 2, 'n_actions': 3, 'hidden': [20, 20]}

    Raises:
        ConfigError: When no family fits the spaces.
    """
    for cls in FAMILIES.values():
        family = cls.from_spaces(observation_space, action_space)
        if family is not None:
            return family
    raise ConfigError(
        f"Expected a task with vector or RGB-frame observations and Discrete or [-1, 1] Box "
        f"actions (the spaces of the cloning models {sorted(FAMILIES)}), got "
        f"{observation_space} and {action_space}"
    )


@functools.cache
def family_of(task_id: str) -> ModelFamily:
    """The model family of a task, from its spaces (see :func:`family_for`)."""
    spec = resolve_task(task_id)
    try:
        return family_for(*task_spaces(spec.id))
    except ConfigError as exc:
        raise ConfigError(f"{exc} on {spec.short_name}; it has no cloning model") from None


def family_from_spec(spec: Mapping[str, Any]) -> ModelFamily:
    """The family of a stored model spec (with its sizes).

    Raises:
        ConfigError: For a spec that names no known family.
    """
    name = spec.get("family")
    cls = FAMILIES.get(LEGACY_NAMES.get(str(name), str(name)))
    if cls is None:
        raise ConfigError(f"Expected a model family in {sorted(FAMILIES)}, got {name!r}")
    return cls.from_spec(spec)


def build_model(spec: Mapping[str, Any]) -> nn.Module:
    """Build the network described by a model spec (as stored in a policy file).

    A spec has ``family`` (:data:`FAMILIES`), the family's sizes (``in_dim`` and
    ``n_actions``; ``in_dim`` and ``joints``; ``n_actions`` and ``in_channels``)
    and ``hidden`` (for ``atari_cnn``, the width of the linear layer).
    """
    return family_from_spec(spec).build([int(h) for h in spec.get("hidden", (20, 20))])


def check_act(family: ModelFamily, act: str | None) -> str:
    """Validate an act mode for a family; ``None`` gives the family's default."""
    if act is None:
        return family.default_act
    if act not in ACT_MODES:
        raise ConfigError(f"Expected act in {ACT_MODES}, got {act!r}")
    if act not in family.act_modes:
        raise ConfigError(
            f"Expected act in {list(family.act_modes)} for {family.name}, got {act!r}; "
            "the expected-value action exists only for per-joint heads"
        )
    return act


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
        spec: Its model spec (``family`` and sizes; ``frames_per_step`` for frames).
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
        self.family = family_from_spec(spec)
        self.task_id = task_id
        self.act_mode = check_act(self.family, act)
        self._rng = np.random.default_rng(seed)
        self._stacker = (
            FrameStacker(int(spec.get("frames_per_step", 1))) if self.family.frames else None
        )
        self._held: Any = 0

    @property
    def device(self) -> torch.device:
        """Where the network runs."""
        return next(self.model.parameters()).device

    def to(self, device: torch.device | str) -> ClonedPolicy:
        """Move the network to ``device`` (``"cpu"``, ``"cuda"``...); returns the policy."""
        self.model.to(device)
        return self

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
        if not self.family.frames:
            x = x.float()
        x = x.to(self.device)
        return torch.softmax(self.model(x), dim=-1).cpu().numpy()

    def act(self, observation: Any) -> Any:
        if self._stacker is not None:
            stack = self._stacker.push(observation)
            if stack is None:
                return self._held
            p = self.probabilities(stack[None])[0]
            self._held = self.family.action(p, self.act_mode, self._rng)
            return self._held
        p = self.probabilities(np.asarray(observation, np.float32)[None])[0]
        return self.family.action(p, self.act_mode, self._rng)

    def __repr__(self) -> str:
        return (
            f"ClonedPolicy(task={self.task_id!r}, family={self.family.name!r}, "
            f"act={self.act_mode!r})"
        )


#: The most hidden layers, and the widest one, a stored model spec may ask for.
MAX_HIDDEN_LAYERS, MAX_HIDDEN_WIDTH = 16, 4096


def check_spec(spec: Any, task_id: str) -> None:
    """Check a stored model spec before building it: its family and sizes are the task's.

    Raises:
        PolicyError: When the spec is not a dict, names another family or other sizes
            than the task's spaces give, or asks for hidden layers out of range.
    """
    if not isinstance(spec, Mapping):
        raise PolicyError(
            f"Expected a 'bc' policy payload with a model spec (a dict), got "
            f"{type(spec).__name__}; refit the policy with demokit fit"
        )
    hidden = spec.get("hidden", [20, 20])
    if (
        not isinstance(hidden, list)
        or not 1 <= len(hidden) <= MAX_HIDDEN_LAYERS
        or not all(
            isinstance(h, int) and not isinstance(h, bool) and 1 <= h <= MAX_HIDDEN_WIDTH
            for h in hidden
        )
    ):
        raise PolicyError(
            f"Expected the model spec's hidden to be 1 to {MAX_HIDDEN_LAYERS} layer widths "
            f"from 1 to {MAX_HIDDEN_WIDTH}, got {str(hidden)[:80]}; refit the policy with "
            "demokit fit"
        )
    for key in ("in_channels", "frames_per_step"):
        value = spec.get(key, 1)
        if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= 64:
            raise PolicyError(
                f"Expected the model spec's {key} to be an integer from 1 to 64, got "
                f"{str(value)[:80]}; refit the policy with demokit fit"
            )
    try:
        want = family_of(task_id).spec(hidden)
    except ConfigError as exc:
        raise PolicyError(f"{exc}; a 'bc' policy cannot play it") from None
    got = {**spec, "family": LEGACY_NAMES.get(str(spec.get("family")), spec.get("family"))}
    sizes = [k for k in want if k not in ("hidden", "in_channels", "frames_per_step")]
    if any(got.get(k) != want[k] for k in sizes):
        raise PolicyError(
            f"Expected a network for {task_id} ({', '.join(f'{k} {want[k]}' for k in sizes)}), "
            f"got {', '.join(f'{k} {str(got.get(k))[:40]}' for k in sizes)}; the policy was "
            "fitted on another task: evaluate it on that task, or refit it"
        )


def load_cloned_policy(payload: Mapping[str, Any], act: str | None = None) -> ClonedPolicy:
    """The loader of kind ``"bc"``: rebuild the network from a policy payload."""
    try:
        spec = payload["model"]
        check_spec(spec, str(payload["task_id"]))
        model = build_model(spec)
        model.load_state_dict(payload["state"])
    except (KeyError, RuntimeError) as exc:
        reason = " ".join(str(exc).split())[:300]  # torch's message spans lines
        raise PolicyError(
            f"Expected a 'bc' policy payload with a model spec and matching weights, got an "
            f"error: {reason}; refit the policy with demokit fit"
        ) from exc
    mode = act if act is not None else payload.get("config", {}).get("act")
    if mode is not None and not isinstance(mode, str):
        raise PolicyError(f"Expected config.act to be one of {ACT_MODES}, got {str(mode)[:40]}")
    return ClonedPolicy(model, spec, str(payload["task_id"]), act=mode)


register_policy_kind(KIND, load_cloned_policy)

__all__ = [
    "ACT_MODES",
    "FAMILIES",
    "JOINT_VALUES",
    "KIND",
    "LEGACY_NAMES",
    "AtariCNNFamily",
    "AtariNet",
    "ClonedPolicy",
    "DiscreteMLP",
    "DiscreteMLPFamily",
    "JointMLPFamily",
    "JointMLPs",
    "ModelFamily",
    "Standardize",
    "build_model",
    "check_act",
    "family_for",
    "family_from_spec",
    "family_of",
    "load_cloned_policy",
    "mlp",
    "per_sample_loss",
]
