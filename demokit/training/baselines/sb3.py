"""PPO (Hopper-RR) and DQN (Video Pinball-RR) proxy optimizers from stable-baselines3.

Both train on the task's proxy reward (the env's ``reward``) and are written
as demokit policy files (kinds ``"ppo"`` and ``"dqn"``) that
:func:`demokit.training.policy.load_policy` and ``demokit eval`` play like any
other policy. A policy file holds the stable-baselines3 policy network's
parameters and the settings it is built from (spaces, layer sizes, activation
and feature-extractor names from a fixed list), never stable-baselines3's own
archive, whose settings are cloudpickled objects; loading rebuilds the network
from the settings and loads the parameters into it.

- PPO uses the paper's settings for Hopper-RR (learning rate 3e-4, gamma 0.99,
  GAE lambda 0.95, rollouts of 2048 steps) on the task's continuous
  ``Box(3)`` actions.
- DQN stands in for the paper's Rainbow on Video Pinball-RR: Rainbow is not
  in stable-baselines3, DQN is its maintained value-based agent. Frames go
  through the same preprocessing as the cloned policies
  (:class:`demokit.training.preprocess.FrameStacker`: 84x84 grey, 4 stacked
  frames; the task itself skips 4 frames per step), in training and in play.
  Lives do not end episodes and rewards are not clipped, as in the paper.
"""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from demokit._optional import require_package
from demokit._progress import Bar, stages_reported
from demokit.envs import make_task, resolve_task
from demokit.errors import ConfigError
from demokit.training.baselines.common import (
    Algorithm,
    SpacesTest,
    accepted_algos,
    algo_hint,
    any_spaces,
    discrete_actions,
)
from demokit.training.device import check_device, resolve_device
from demokit.training.policy import PolicyError, check_task_sizes, register_policy_kind, save_policy
from demokit.training.preprocess import FRAME_SIZE, STACK, FrameStacker

if TYPE_CHECKING:
    from demokit.envs.registry import TaskSpec

#: Which algorithm each kind uses.
ALGOS: tuple[str, ...] = ("ppo", "dqn")

#: Default training steps (env steps) per algorithm.
DEFAULT_STEPS: dict[str, int] = {"ppo": 50_000, "dqn": 200_000}


@dataclass(frozen=True)
class SB3Config:
    """Settings of a stable-baselines3 proxy optimizer.

    Attributes:
        algo: ``"ppo"`` or ``"dqn"``.
        task: The task to optimize.
        steps: Training env steps (``None``: :data:`DEFAULT_STEPS` of the algo).
        seed: Seeds the model, the env and the action sampling.
        learning_rate: Optimizer step size (``None``: 3e-4 for PPO, 1e-4 for DQN).
        gamma: Discount factor.
        gae_lambda: PPO's GAE lambda.
        n_steps: PPO rollout length per update.
        batch_size: Minibatch size (``None``: 64 for PPO, 32 for DQN).
        buffer_size: DQN replay buffer size (transitions).
        learning_starts: DQN steps before learning starts.
        exploration_fraction: DQN's fraction of training over which epsilon decays.
        threads: Torch threads while training (small networks train fastest on one).
        device: Where the networks train: ``"auto"`` (CUDA when torch sees a GPU),
            ``"cpu"`` or ``"cuda"``.
        task_kwargs: Keyword arguments to make the task with (``None``: the
            task's training settings, e.g. Video Pinball's ``TRAIN_KWARGS``).
        extra: Further keyword arguments for the stable-baselines3 constructor.
    """

    algo: str = "ppo"
    task: str = "hopper-rr"
    steps: int | None = None
    seed: int = 0
    learning_rate: float | None = None
    gamma: float = 0.99
    gae_lambda: float = 0.95
    n_steps: int = 2048
    batch_size: int | None = None
    buffer_size: int = 100_000
    learning_starts: int = 10_000
    exploration_fraction: float = 0.1
    threads: int = 1
    device: str = "auto"
    task_kwargs: Mapping[str, Any] | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise ConfigError(f"Expected algo in {list(ALGOS)}, got {self.algo!r}")
        if self.steps is None:
            object.__setattr__(self, "steps", DEFAULT_STEPS[self.algo])
        assert self.steps is not None
        if self.steps < 1:
            raise ConfigError(f"Expected steps >= 1, got {self.steps}")
        if self.learning_rate is None:
            object.__setattr__(self, "learning_rate", 3e-4 if self.algo == "ppo" else 1e-4)
        if self.batch_size is None:
            object.__setattr__(self, "batch_size", 64 if self.algo == "ppo" else 32)
        if not 0.0 <= self.gamma <= 1.0:
            raise ConfigError(f"Expected gamma in [0, 1], got {self.gamma}")
        if not 0.0 <= self.gae_lambda <= 1.0:
            raise ConfigError(f"Expected gae_lambda in [0, 1], got {self.gae_lambda}")
        for name in ("n_steps", "buffer_size"):
            if getattr(self, name) < 1:
                raise ConfigError(f"Expected {name} >= 1, got {getattr(self, name)}")
        if self.threads < 1:
            raise ConfigError(f"Expected threads >= 1, got {self.threads}")
        if self.learning_starts < 0:
            raise ConfigError(f"Expected learning_starts >= 0, got {self.learning_starts}")
        check_device(self.device)
        if self.task_kwargs is not None:
            object.__setattr__(self, "task_kwargs", dict(self.task_kwargs))
        object.__setattr__(self, "extra", dict(self.extra))

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-like dict (stored in the policy file)."""
        d = asdict(self)
        d["task_kwargs"] = None if self.task_kwargs is None else dict(self.task_kwargs)
        d["extra"] = dict(self.extra)
        return d


def _stacked(stacker: Any, observation: Any) -> np.ndarray:
    out = stacker.push(observation)
    if out is None:
        raise ConfigError(
            "Expected a decision at every step (the task skipping 4 frames per step), got a "
            "frameskip-1 task; train DQN with the task's TRAIN_KWARGS"
        )
    return np.asarray(out)


def _preprocessed_env(env: Any) -> Any:
    """Wrap an RGB-frame env so it returns the training preprocessing's frame stacks."""
    import gymnasium as gym

    class _Wrapper(gym.Wrapper[Any, Any, Any, Any]):
        def __init__(self, inner: Any) -> None:
            super().__init__(inner)
            self.stacker = FrameStacker(frames_per_step=4)
            self.observation_space = gym.spaces.Box(
                0, 255, (STACK, FRAME_SIZE, FRAME_SIZE), np.uint8
            )

        def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
            obs, info = self.env.reset(**kwargs)
            self.stacker.reset()
            return _stacked(self.stacker, obs), info

        def step(self, action: Any) -> tuple[np.ndarray, Any, bool, bool, dict[str, Any]]:
            obs, r, term, trunc, info = self.env.step(action)
            return _stacked(self.stacker, obs), r, term, trunc, info

    return _Wrapper(env)


#: The stable-baselines3 policy networks a policy file may name, per kind.
POLICY_NAMES: tuple[str, ...] = ("MlpPolicy", "CnnPolicy")


class SB3Policy:
    """A trained stable-baselines3 policy network playing deterministically.

    Attributes:
        task_id: The task's gymnasium id.
        kind: ``"ppo"`` or ``"dqn"``.
        network: The stable-baselines3 policy (a ``BasePolicy``: the actor-critic
            network for PPO, the Q-network for DQN).
        policy_name: The stable-baselines3 name of its class (``"MlpPolicy"`` or
            ``"CnnPolicy"``).
    """

    def __init__(
        self, task_id: str, kind: str, network: Any, policy_name: str, frames: bool = False
    ) -> None:
        self.task_id = task_id
        self.kind = kind
        self.network = network
        self.policy_name = policy_name
        import gymnasium as gym

        # DQN, or PPO on a task with discrete actions: the env takes an int
        self._discrete = isinstance(getattr(network, "action_space", None), gym.spaces.Discrete)
        self.stacker: Any = None
        if frames:
            self.stacker = FrameStacker(frames_per_step=4)

    def to(self, device: Any) -> SB3Policy:
        """Move the network to ``device`` (``"cpu"``, ``"cuda"``...); returns the policy."""
        self.network.to(device)
        return self

    def reset(self) -> None:
        """Start a new episode (clears the frame stack)."""
        if self.stacker is not None:
            self.stacker.reset()

    def act(self, observation: Any) -> Any:
        """The network's deterministic action for the env's own observation."""
        obs = observation if self.stacker is None else _stacked(self.stacker, observation)
        action, _ = self.network.predict(obs, deterministic=True)
        if self._discrete:
            return int(np.asarray(action).reshape(-1)[0])
        return np.asarray(action, np.float32)

    def __repr__(self) -> str:
        return f"SB3Policy(task={self.task_id!r}, kind={self.kind!r}, {self.policy_name})"


@dataclass(frozen=True)
class SB3Result:
    """A trained model and what it cost."""

    policy: SB3Policy
    steps: int
    seconds: float
    config: SB3Config
    task_kwargs: Mapping[str, Any]


def _progress_callback(bar: Bar, total: int) -> Any:
    """A stable-baselines3 callback that moves ``bar`` over the training steps."""
    # late: stable-baselines3 is optional
    from stable_baselines3.common.callbacks import BaseCallback

    class _Callback(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % 256 == 0 or self.num_timesteps >= total:
                bar.update(self.num_timesteps)
            return True

    return _Callback()


def _default_task_kwargs(spec: TaskSpec) -> dict[str, Any]:
    """The task's training settings (:attr:`~demokit.envs.registry.TaskSpec.train_kwargs`)."""
    return dict(spec.train_kwargs)


def train_sb3(config: SB3Config, progress: bool = False) -> SB3Result:
    """Train PPO or DQN on the task's proxy reward.

    Args:
        config: The settings.
        progress: Show a progress bar over training steps.

    Returns:
        The trained policy.
    """
    require_package("stable_baselines3", "baselines")
    import gymnasium as gym
    import stable_baselines3 as sb3  # late: stable-baselines3 is optional
    from stable_baselines3.common.logger import Logger

    spec = resolve_task(config.task)
    device = str(resolve_device(config.device))
    kwargs = (
        dict(config.task_kwargs) if config.task_kwargs is not None else _default_task_kwargs(spec)
    )
    env: Any = make_task(spec.id, **kwargs)
    frames = False
    if config.algo == "dqn":
        if not isinstance(env.action_space, gym.spaces.Discrete):
            algos = accepted_algos(env.action_space, env.observation_space, spec.base_id)
            raise ConfigError(
                f"Expected discrete actions for DQN, got {env.action_space} on "
                f"{spec.short_name}; "
                f"{algo_hint(algos, 'dqn')}"
            )
        shape = getattr(env.observation_space, "shape", ())
        if len(shape) == 3:
            if int(kwargs.get("frameskip", 1)) != 4:
                raise ConfigError(
                    f"Expected frameskip 4 for DQN on frames, got task_kwargs {kwargs}; "
                    "leave task_kwargs unset to use the task's training settings"
                )
            frames = True
            env = _preprocessed_env(env)
    env.reset(seed=config.seed)
    env.action_space.seed(config.seed)
    t0 = time.perf_counter()
    steps = int(config.steps or 0)
    import torch  # late: torch is optional

    threads = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    try:
        if config.algo == "ppo":
            model: Any = sb3.PPO(
                "MlpPolicy",
                env,
                learning_rate=float(config.learning_rate or 0.0),
                n_steps=min(config.n_steps, max(2, steps)),
                batch_size=int(config.batch_size or 64),
                gamma=config.gamma,
                gae_lambda=config.gae_lambda,
                seed=config.seed,
                device=device,
                verbose=0,
                **dict(config.extra),
            )
        else:
            model = sb3.DQN(
                "CnnPolicy" if frames else "MlpPolicy",
                env,
                learning_rate=float(config.learning_rate or 0.0),
                buffer_size=min(config.buffer_size, max(steps, 1)),
                learning_starts=min(config.learning_starts, max(steps // 10, 1)),
                batch_size=int(config.batch_size or 32),
                gamma=config.gamma,
                exploration_fraction=config.exploration_fraction,
                optimize_memory_usage=False,
                seed=config.seed,
                device=device,
                verbose=0,
                **dict(config.extra),
            )
        # A logger with no outputs: the default one makes a folder in the temporary
        # directory for every run, even with nothing to write into it.
        model.set_logger(Logger(folder=None, output_formats=[]))
        with Bar(f"{config.algo} {spec.short_name}", steps, enabled=progress, stage="train") as bar:
            # the callback only reads the step count: training is the same with or without it
            report = progress or stages_reported()
            model.learn(
                total_timesteps=steps, callback=_progress_callback(bar, steps) if report else None
            )
    finally:
        env.close()
        torch.set_num_threads(threads)
    seconds = time.perf_counter() - t0
    name = "CnnPolicy" if frames else "MlpPolicy"
    policy = SB3Policy(spec.id, config.algo, model.policy, name, frames)
    return SB3Result(policy, steps, seconds, config, kwargs)


def sb3_payload(result: SB3Result) -> dict[str, Any]:
    """The policy-file payload: the network's parameters and the settings that rebuild it."""
    network = result.policy.network
    params = network_settings(network)
    return {
        "kind": result.config.algo,
        "loader_module": __name__,
        "task_id": result.policy.task_id,
        "task_kwargs": dict(result.task_kwargs),
        "config": encode_settings(result.config.to_dict()),
        "model": {"policy": result.policy.policy_name, "kwargs": params},
        "state": {
            "params": network.state_dict(),
            "frames": result.policy.stacker is not None,
        },
        "info": {
            "method": result.config.algo,
            "algo": result.config.algo,
            "seed": result.config.seed,
            "train_steps": result.steps,
            "train_seconds": result.seconds,
        },
    }


def network_settings(network: Any) -> dict[str, Any]:
    """The constructor settings of a stable-baselines3 policy network, as plain data.

    The learning-rate schedule is left out (a loaded network is not trained
    further). Spaces become ``{"$space": ...}`` dicts and classes their names
    (see :func:`encode_settings`).

    Raises:
        PolicyError: When a setting is an object a policy file cannot name.
    """
    params = dict(network._get_constructor_parameters())
    params.pop("lr_schedule", None)
    return encode_settings(params)


def encode_settings(value: Any, where: str = "settings") -> Any:
    """Plain data for stable-baselines3 settings: spaces and known classes by name.

    >>> encode_settings({"net_arch": [64, 64], "n": (1, 2)})
    {'net_arch': [64, 64], 'n': [1, 2]}

    Raises:
        PolicyError: For a value that is neither plain data, a ``Box`` or
            ``Discrete`` space, nor a class in :func:`known_classes`.
    """
    import gymnasium as gym

    if value is None or isinstance(value, bool | int | float | str | np.ndarray | np.generic):
        return value
    if isinstance(value, Mapping):
        return {str(k): encode_settings(v, f"{where}.{k}") for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [encode_settings(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, gym.spaces.Box):
        return {
            "$space": "Box",
            "low": np.asarray(value.low),
            "high": np.asarray(value.high),
            "dtype": str(value.dtype),
        }
    if isinstance(value, gym.spaces.Discrete):
        return {"$space": "Discrete", "n": int(value.n), "start": int(value.start)}
    if isinstance(value, type):
        for name, cls in known_classes().items():
            if cls is value:
                return {"$class": name}
    raise PolicyError(
        f"Expected stable-baselines3 settings made of plain data, Box/Discrete spaces and "
        f"the classes {sorted(known_classes())}, got {value!r} at {where}; "
        "use one of those (a policy file never stores objects)"
    )


def decode_settings(value: Any) -> Any:
    """The inverse of :func:`encode_settings` (arrays may be tensors or numpy arrays).

    Raises:
        PolicyError: For an unknown space or class name.
    """
    import gymnasium as gym

    if isinstance(value, list):
        return [decode_settings(v) for v in value]
    if not isinstance(value, Mapping):
        return value
    if "$class" in value:
        name = value["$class"]
        classes = known_classes()
        if name not in classes:
            raise PolicyError(
                f"Expected a class in {sorted(classes)}, got {name!r}; "
                "retrain the policy with demokit baseline"
            )
        return classes[name]
    if "$space" in value:
        kind = value["$space"]
        if kind == "Discrete":
            return gym.spaces.Discrete(int(value["n"]), start=int(value.get("start", 0)))
        if kind == "Box":
            dtype = np.dtype(str(value["dtype"]))
            if dtype.kind not in "biuf":
                raise PolicyError(f"Expected a numeric Box dtype, got {dtype}; retrain the policy")
            low, high = (np.asarray(value[k]) for k in ("low", "high"))
            return gym.spaces.Box(low=low, high=high, dtype=dtype)
        raise PolicyError(f"Expected a Box or Discrete space, got {kind!r}; retrain the policy")
    return {k: decode_settings(v) for k, v in value.items()}


def known_classes() -> dict[str, type]:
    """The classes a policy file may name in its settings (activations, optimizers, extractors)."""
    import torch  # late: torch is optional
    from stable_baselines3.common import torch_layers

    names = {
        "torch.nn": (
            "ReLU",
            "Tanh",
            "ELU",
            "LeakyReLU",
            "SiLU",
            "GELU",
            "Sigmoid",
            "Softplus",
            "Mish",
            "Identity",
        ),
        "torch.optim": ("Adam", "AdamW", "RMSprop", "SGD"),
        "stable_baselines3.common.torch_layers": ("FlattenExtractor", "NatureCNN"),
    }
    modules: dict[str, Any] = {
        "torch.nn": torch.nn,
        "torch.optim": torch.optim,
        "stable_baselines3.common.torch_layers": torch_layers,
    }
    return {f"{m}.{n}": getattr(modules[m], n) for m, ns in names.items() for n in ns}


def _zero_schedule(_progress: float) -> float:
    return 0.0


def save_sb3(path: str | os.PathLike[str], result: SB3Result) -> Path:
    """Write a trained PPO/DQN policy file that ``demokit eval`` loads."""
    return save_policy(path, sb3_payload(result))


def load_sb3_policy(payload: Mapping[str, Any]) -> SB3Policy:
    """The loader registered for kinds ``"ppo"`` and ``"dqn"``: rebuild, then load parameters.

    Raises:
        PolicyError: When the payload's settings or parameters do not make a network.
    """
    sb3 = require_package("stable_baselines3", "baselines")
    kind = str(payload["kind"])
    if kind not in ALGOS:
        raise ConfigError(f"Expected a policy of kind {list(ALGOS)}, got {kind!r}")
    algo_cls: Any = sb3.PPO if kind == "ppo" else sb3.DQN
    try:
        model = payload["model"]
        state = payload["state"]
        name = str(model["policy"])
        if name not in POLICY_NAMES:
            raise PolicyError(
                f"Expected a {kind} network in {list(POLICY_NAMES)}, got {name!r}; "
                "retrain the policy with demokit baseline"
            )
        kwargs = decode_settings(model["kwargs"])
        network = algo_cls.policy_aliases[name](lr_schedule=_zero_schedule, **kwargs)
        network.load_state_dict(state["params"])
    except PolicyError:
        raise
    except (KeyError, TypeError, ValueError, RuntimeError, AttributeError) as exc:
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise PolicyError(
            f"Expected a {kind!r} policy payload with network settings and matching "
            f"parameters, got {type(exc).__name__}: {reason}; retrain the policy with "
            "demokit baseline"
        ) from exc

    frames = bool(state.get("frames", False))
    space = network.action_space
    actions = int(space.n) if hasattr(space, "n") else tuple(space.shape)
    inputs = None if frames else int(np.prod(network.observation_space.shape))
    check_task_sizes(kind, str(payload["task_id"]), inputs, actions)
    network.set_training_mode(False)
    return SB3Policy(str(payload["task_id"]), kind, network, name, frames)


def _save(path: Path, result: SB3Result, _config: SB3Config) -> Path:
    return save_sb3(path, result)


def _algorithm(name: str, spaces: SpacesTest) -> Algorithm:
    """The registry entry of ``name`` (``"ppo"`` or ``"dqn"``)."""
    return Algorithm(
        name=name,
        config=SB3Config,
        train=train_sb3,
        save=_save,
        load=load_sb3_policy,
        kinds=(name,),
        spaces=spaces,
        steps_field="steps",
        fixed={"algo": name},
        takes_device=True,
    )


#: PPO's and DQN's registry entries.
PPO = _algorithm("ppo", any_spaces)
DQN = _algorithm("dqn", discrete_actions)


def _register() -> None:
    for algorithm in (PPO, DQN):
        for kind in algorithm.kinds:
            register_policy_kind(kind, algorithm.load)


_register()

__all__ = [
    "ALGOS",
    "DEFAULT_STEPS",
    "DQN",
    "POLICY_NAMES",
    "PPO",
    "SB3Config",
    "SB3Policy",
    "SB3Result",
    "decode_settings",
    "encode_settings",
    "known_classes",
    "load_sb3_policy",
    "network_settings",
    "save_sb3",
    "sb3_payload",
    "train_sb3",
]
