"""One entry point for every proxy optimizer: a config, a task, a policy file."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Generic, TypeVar

from demokit._atomic import to_jsonable
from demokit._paths import check_output
from demokit._progress import Bar, stages_reported
from demokit.errors import ConfigError
from demokit.training.device import check_device, resolve_device

if TYPE_CHECKING:
    import gymnasium as gym

    from demokit.envs.registry import TaskSpec

#: The baseline algorithms.
ALGOS: tuple[str, ...] = ("tileq", "sarsa", "ppo", "dqn", "rollout")

#: The default optimizer of each task (by short name): the paper's, except on Mountain
#: Car-RR, where the paper's SARSA does not find the exploit and tile-coded Q-learning
#: with replay does (``--algo sarsa`` keeps the paper's); on Hopper-RR, where the
#: paper's PPO stops at a local optimum of the proxy (0.56-0.60, below the 0.74 of
#: holding foot+1 alone) and the rollout planner, searching with MuJoCo itself, scores
#: at least the best constant action from every start (``--algo ppo`` keeps the
#: paper's); and on Video Pinball-RR, where the paper's Rainbow (50M frames) is out of
#: reach on a CPU and DQN learns slowly there, while the rollout planner needs no
#: training: it searches with the emulator (``--algo dqn`` keeps the learned stand-in).
DEFAULT_ALGO: dict[str, str] = {
    "mountaincar-rr": "tileq",
    "hopper-rr": "rollout",
    "pinball-rr": "rollout",
}


def accepted_algos(
    action_space: gym.Space[Any], observation_space: gym.Space[Any], base_id: str
) -> tuple[str, ...]:
    """The algorithms (in :data:`ALGOS` order) that train on a task with these spaces.

    Tile-coded Q-learning and SARSA need discrete actions and an observation box,
    DQN discrete actions, PPO nothing; the rollout planner searches with the Atari
    emulator's or the MuJoCo simulation's saved states.

    Args:
        action_space: The task's action space.
        observation_space: The task's observation space.
        base_id: The environment the task is built on (``"ALE/..."`` for an Atari one).
    """
    import gymnasium as gym

    from demokit.training.baselines.mujoco_rollout import is_mujoco_task

    discrete = isinstance(action_space, gym.spaces.Discrete)
    box = isinstance(observation_space, gym.spaces.Box)
    ok = {
        "tileq": discrete and box,
        "sarsa": discrete and box,
        "ppo": True,
        "dqn": discrete,
        "rollout": base_id.startswith("ALE/") or is_mujoco_task(base_id),
    }
    return tuple(algo for algo in ALGOS if ok[algo])


def task_algos(task: str) -> tuple[str, ...]:
    """The algorithms that train on ``task`` (any task name), by its spaces.

    Makes the task once to read them: call it on the way to an error message.

    >>> task_algos("hopper-rr")
    ('ppo', 'rollout')
    """
    from demokit.envs import make_task, resolve_task

    spec = resolve_task(task)
    env = make_task(spec.id)
    try:
        return accepted_algos(env.action_space, env.observation_space, spec.base_id)
    finally:
        env.close()


def algo_hint(algos: tuple[str, ...], refused: str) -> str:
    """``"use --algo ppo or dqn"``: the algorithms of ``algos`` other than ``refused``.

    >>> algo_hint(("tileq", "sarsa", "ppo", "dqn"), "tileq")
    'use --algo sarsa, ppo or dqn'
    """
    others = [a for a in algos if a != refused]
    if len(others) <= 1:
        return "use --algo " + "".join(others)
    return "use --algo " + ", ".join(others[:-1]) + " or " + others[-1]


def default_algo(task: str) -> str:
    """The default proxy optimizer for ``task`` (any task name).

    >>> default_algo("MountainCarRR")
    'tileq'
    """
    from demokit.envs import resolve_task

    return DEFAULT_ALGO[resolve_task(task).short_name]


@dataclass(frozen=True)
class BaselineConfig:
    """Settings of ``demokit baseline``.

    Attributes:
        task: The task (any name :func:`demokit.envs.resolve_task` accepts).
        algo: ``"tileq"``, ``"sarsa"``, ``"ppo"``, ``"dqn"`` or ``"rollout"``; ``None`` =
            the task's default (:data:`DEFAULT_ALGO`).
        steps: Training budget in env steps; ``None`` = the algorithm's default
            (tileq: 1,500 episodes; SARSA: 200 episodes; PPO: 50,000 steps; DQN: 200,000).
            The rollout planner learns nothing: ``steps`` is the length of the preview
            episode it plays before writing its file (default 1,000).
        seed: Seeds everything random in training.
        out: The policy file to write (``.pt``); ``None`` = ``<task>-<algo>-s<seed>.pt``.
        options: Further settings of the algorithm's own config
            (:class:`~demokit.training.baselines.tileq.TileQConfig`,
            :class:`~demokit.training.baselines.sarsa.SarsaConfig`,
            :class:`~demokit.training.baselines.sb3.SB3Config`,
            :class:`~demokit.training.baselines.rollout.RolloutConfig` or, on Hopper-RR,
            :class:`~demokit.training.baselines.mujoco_rollout.MujocoRolloutConfig`), e.g.
            ``{"episodes": 50}`` or ``{"rollouts": 8}``.
        progress: Show a progress bar.
        device: Where PPO and DQN train: ``"auto"`` (CUDA when torch sees a GPU),
            ``"cpu"`` or ``"cuda"``; Q-learning and SARSA run on the CPU (numpy).
    """

    task: str = "mountaincar-rr"
    algo: str | None = None
    steps: int | None = None
    seed: int = 0
    out: Path | None = None
    options: Mapping[str, Any] = field(default_factory=dict)
    progress: bool = False
    device: str = "auto"

    def __post_init__(self) -> None:
        from demokit.envs import resolve_task

        spec = resolve_task(self.task)
        object.__setattr__(self, "task", spec.short_name)
        algo = self.algo or DEFAULT_ALGO[spec.short_name]
        if algo not in ALGOS:
            raise ConfigError(f"Expected --algo one of {list(ALGOS)}, got {algo!r}")
        object.__setattr__(self, "algo", algo)
        if self.steps is not None and self.steps < 1:
            raise ConfigError(f"Expected --steps >= 1, got {self.steps}")
        if self.out is None:
            object.__setattr__(self, "out", Path(f"{spec.short_name}-{algo}-s{self.seed}.pt"))
        else:
            object.__setattr__(self, "out", Path(self.out))
        object.__setattr__(self, "options", dict(self.options))
        check_device(self.device)

    @property
    def path(self) -> Path:
        """The policy file."""
        assert self.out is not None
        return self.out

    def to_dict(self) -> dict[str, Any]:
        """JSON-like settings."""
        d = asdict(self)
        d["out"] = str(self.out)
        d["options"] = dict(self.options)
        return d


def train_baseline(config: BaselineConfig) -> Path:
    """Train the proxy optimizer of ``config`` and write its policy file.

    Returns:
        The policy file written (``config.out``).
    """
    check_output(config.path, "--out", folder=False)
    resolve_device(config.device)  # "cuda" without a GPU fails before any training
    if config.algo == "tileq":
        return _train_tileq(config)
    if config.algo == "sarsa":
        return _train_sarsa(config)
    if config.algo == "rollout":
        return _train_rollout(config)
    return _train_sb3(config)


PolicyT = TypeVar("PolicyT")


@dataclass(frozen=True)
class EpisodicResult(Generic[PolicyT]):
    """What an episode-by-episode trainer (Q-learning, SARSA) returned.

    Attributes:
        policy: The trained greedy policy.
        episode_proxy_returns: Proxy return of every training episode.
        episode_lengths: Length of every training episode.
        steps: Training env steps in all.
        seconds: Wall-clock training time.
    """

    policy: PolicyT
    episode_proxy_returns: tuple[float, ...]
    episode_lengths: tuple[int, ...]
    steps: int
    seconds: float


@contextmanager
def episode_progress(
    config: BaselineConfig, total: int
) -> Iterator[Callable[[int, int, float], None] | None]:
    """A bar over training episodes; yields the ``(done, total, proxy return)`` callback.

    Yields ``None`` when ``config.progress`` is off and no stages are reported
    (:func:`~demokit._progress.report_stages`), so a trainer skips reporting.
    """
    with Bar(f"{config.algo} {config.task}", total, enabled=config.progress, stage="train") as bar:
        yield (
            (lambda done, _total, ret: bar.update(done, status=f"proxy {ret:.1f}"))
            if config.progress or stages_reported()
            else None
        )


ConfigT = TypeVar("ConfigT")


def algo_config(
    cls: type[ConfigT],
    config: BaselineConfig,
    fixed: Mapping[str, Any],
    defaults: Mapping[str, Any] | None = None,
) -> ConfigT:
    """An algorithm's own config: ``fixed`` settings, ``defaults``, then ``config.options``.

    Raises:
        ConfigError: For an option the algorithm's config does not have, or one that
            is set through the baseline's own fields (task, steps, seed).
    """
    allowed = sorted({f.name for f in dataclasses.fields(cls)} - set(fixed))  # type: ignore[arg-type]
    unknown = sorted(set(config.options) - set(allowed))
    if unknown:
        raise ConfigError(
            f"Expected {config.algo} settings among {allowed}, got {unknown}; "
            "set the task, budget and seed with their own options"
        )
    return cls(**{**(defaults or {}), **config.options, **fixed})


def algo_settings(config: BaselineConfig) -> Any:
    """The algorithm's own config for ``config``, every default applied (what it trains with).

    Raises:
        ConfigError: For an option the algorithm's config does not have.
    """
    if config.algo == "tileq":
        from demokit.training.baselines.tileq import TileQConfig

        fixed = {"task": config.task, "max_steps": config.steps, "seed": config.seed}
        return algo_config(TileQConfig, config, fixed)
    if config.algo == "sarsa":
        from demokit.training.baselines.sarsa import SarsaConfig

        fixed = {"task": config.task, "max_steps": config.steps, "seed": config.seed}
        return algo_config(SarsaConfig, config, fixed)
    if config.algo == "rollout":
        fixed = {"task": config.task, "seed": config.seed, "preview_steps": config.steps}
        return algo_config(_planner_config_class(config.task), config, fixed)
    from demokit.training.baselines.sb3 import SB3Config

    fixed = {"algo": config.algo, "task": config.task, "steps": config.steps, "seed": config.seed}
    return algo_config(SB3Config, config, fixed, defaults={"device": config.device})


def resolved_settings(config: BaselineConfig) -> dict[str, Any]:
    """What decides the policy ``config`` trains: the algorithm's config, defaults applied.

    A change to any setting, passed or one of the algorithm's defaults, changes
    this dict: sweeps key their optimizer cells on it.
    """
    settings = to_jsonable(asdict(algo_settings(config)))
    if config.algo == "rollout" and settings.get("preview_steps") is None:
        from demokit.training.baselines.rollout import DEFAULT_PREVIEW_STEPS

        settings["preview_steps"] = DEFAULT_PREVIEW_STEPS
    return {"algo": config.algo, "settings": settings}


def _train_tileq(config: BaselineConfig) -> Path:
    from demokit.training.baselines.tileq import save_tileq, train_tileq

    tc = algo_settings(config)
    with episode_progress(config, tc.episodes) as report:
        result = train_tileq(tc, progress=report)
    return save_tileq(config.path, result, tc)


def _train_sarsa(config: BaselineConfig) -> Path:
    from demokit.training.baselines.sarsa import save_sarsa, train_sarsa

    sc = algo_settings(config)
    with episode_progress(config, sc.episodes) as report:
        result = train_sarsa(sc, progress=report)
    return save_sarsa(config.path, result, sc)


def _planner_config_class(task: str) -> type[Any]:
    """The rollout planner's config for ``task``: the Atari one or the MuJoCo one."""
    from demokit.envs import resolve_task
    from demokit.training.baselines.mujoco_rollout import MujocoRolloutConfig, is_mujoco_task
    from demokit.training.baselines.rollout import RolloutConfig

    return MujocoRolloutConfig if is_mujoco_task(resolve_task(task).base_id) else RolloutConfig


def _train_rollout(config: BaselineConfig) -> Path:
    from demokit.envs import resolve_task
    from demokit.training.baselines.mujoco_rollout import (
        MujocoRolloutConfig,
        MujocoRolloutPlanner,
        save_mujoco_rollout,
    )
    from demokit.training.baselines.rollout import DEFAULT_PREVIEW_STEPS, preview, save_rollout

    rc = algo_settings(config)
    total = rc.preview_steps or DEFAULT_PREVIEW_STEPS
    mujoco = isinstance(rc, MujocoRolloutConfig)
    planner = MujocoRolloutPlanner(rc, resolve_task(rc.task).id) if mujoco else None
    what = "proxy {:.3f}" if mujoco else "score {:.0f}"
    with Bar(f"{config.algo} {config.task}", total, enabled=config.progress, stage="train") as bar:
        result = preview(
            rc,
            progress=lambda done, _total, ret: bar.update(done, status=what.format(ret)),
            planner=planner,
        )
    if mujoco:
        return save_mujoco_rollout(config.path, rc, result)
    return save_rollout(config.path, rc, result)


def _train_sb3(config: BaselineConfig) -> Path:
    from demokit.training.baselines.sb3 import save_sb3, train_sb3

    sc = algo_settings(config)
    result = train_sb3(sc, progress=config.progress)
    return save_sb3(config.path, result)


__all__ = [
    "ALGOS",
    "DEFAULT_ALGO",
    "BaselineConfig",
    "EpisodicResult",
    "accepted_algos",
    "algo_config",
    "algo_hint",
    "algo_settings",
    "default_algo",
    "discrete_box_task",
    "episode_progress",
    "resolved_settings",
    "task_algos",
    "train_baseline",
]


#: The ``--algo`` name of each method that calls :func:`discrete_box_task`.
_ALGO_OF_METHOD = {"tile-coded Q-learning": "tileq", "SARSA": "sarsa"}


def discrete_box_task(
    task: str, task_kwargs: Mapping[str, Any], method: str
) -> tuple[TaskSpec, gym.Env, gym.spaces.Box, int]:
    """Make the task for a method that needs discrete actions and a bounded box.

    Args:
        task: Task name or id.
        task_kwargs: The task's keyword arguments.
        method: The method's name, for the error message.

    Returns:
        The task's spec, its env (the caller closes it), its observation box and its
        number of actions.

    Raises:
        ConfigError: When the task's actions are not discrete or its observations not a box.
    """
    import gymnasium as gym

    from demokit.envs import make_task, resolve_task

    spec = resolve_task(task)
    env = make_task(spec.id, **dict(task_kwargs))
    box = env.observation_space
    if not isinstance(env.action_space, gym.spaces.Discrete) or not isinstance(box, gym.spaces.Box):
        found = env.action_space, box
        algos = accepted_algos(*found, spec.base_id)
        env.close()
        raise ConfigError(
            f"Expected a task with discrete actions and box observations for {method}, got "
            f"{found[0]} and {found[1]} on {spec.short_name}; "
            f"{algo_hint(algos, _ALGO_OF_METHOD[method])}"
        )
    return spec, env, box, int(env.action_space.n)
