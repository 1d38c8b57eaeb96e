"""One entry point for every proxy optimizer: a config, a task, a policy file.

The registry of algorithms: the one module that imports them all. Each algorithm
module declares its :class:`~demokit.training.baselines.common.Algorithm` entry;
:data:`ALGORITHMS` lists them in ``--algo`` order, and :func:`train_baseline`
trains and saves through the entry of a :class:`BaselineConfig`'s algorithm.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from demokit._atomic import to_jsonable
from demokit._options import setting
from demokit._paths import check_output
from demokit.errors import ConfigError
from demokit.training.baselines import mujoco_rollout, rollout, sarsa, sb3, tileq
from demokit.training.baselines.common import (
    Algorithm,
    default_algo,
    install_algorithms,
)
from demokit.training.device import check_device, device_setting, resolve_device

#: Every algorithm's entry, in ``--algo`` order (variants of one name together).
ALGORITHMS: tuple[Algorithm, ...] = (
    tileq.ALGORITHM,
    sarsa.ALGORITHM,
    sb3.PPO,
    sb3.DQN,
    rollout.ALGORITHM,
    mujoco_rollout.ALGORITHM,
)
install_algorithms(ALGORITHMS)

#: The baseline algorithms.
ALGOS: tuple[str, ...] = tuple(dict.fromkeys(a.name for a in ALGORITHMS))


@dataclass(frozen=True)
class BaselineConfig:
    """Settings of ``demokit baseline``.

    Attributes:
        task: The task (any name :func:`demokit.envs.resolve_task` accepts).
        algo: ``"tileq"``, ``"sarsa"``, ``"ppo"``, ``"dqn"`` or ``"rollout"``; ``None`` =
            the task's default (``TaskSpec.default_algo``).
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

    task: str = setting("mountaincar-rr", help="Task: mountaincar-rr, hopper-rr or pinball-rr.")
    algo: str | None = setting(
        None,
        help=(
            "tileq, sarsa, ppo, dqn or rollout (sarsa is the paper's on "
            "mountaincar-rr, ppo on hopper-rr; rollout plans with the simulator, "
            "hopper-rr and pinball-rr)."
        ),
        shown="tileq on mountaincar-rr, rollout on hopper-rr and pinball-rr",
    )
    steps: int | None = setting(
        None,
        help="Training budget in env steps (rollout: its preview episode's length).",
        shown="tileq: 1500 episodes, SARSA: 200 episodes, PPO: 50000, DQN: 200000, rollout: 1000",
    )
    seed: int = setting(0, help="Training seed.")
    out: Path | None = setting(None, help="Policy file to write.", shown="<task>-<algo>-s<seed>.pt")
    options: Mapping[str, Any] = setting(
        factory=dict,
        help="A setting of the algorithm's own config (value read as JSON, else text), "
        "e.g. rollouts=8; repeat it.",
    )
    progress: bool = False
    device: str = device_setting()

    def __post_init__(self) -> None:
        from demokit.envs import resolve_task  # late: envs load gymnasium and the tasks

        spec = resolve_task(self.task)
        object.__setattr__(self, "task", spec.short_name)
        algo = self.algo or default_algo(spec)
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


def algorithm(config: BaselineConfig) -> Algorithm:
    """The entry that trains ``config``: of its algorithm, the variant for its task."""
    from demokit.envs import resolve_task  # late: envs load gymnasium and the tasks

    named = [a for a in ALGORITHMS if a.name == config.algo]
    base_id = resolve_task(config.task).base_id
    return next((a for a in named if a.bases(base_id)), named[0])


def algo_config(
    cls: type[Any],
    config: BaselineConfig,
    fixed: Mapping[str, Any],
    defaults: Mapping[str, Any] | None = None,
) -> Any:
    """An algorithm's own config: ``fixed`` settings, ``defaults``, then ``config.options``.

    Raises:
        ConfigError: For an option the algorithm's config does not have, or one that
            is set through the baseline's own fields (task, steps, seed).
    """
    allowed = sorted({f.name for f in dataclasses.fields(cls)} - set(fixed))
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
    entry = algorithm(config)
    fixed = {
        **entry.fixed,
        "task": config.task,
        entry.steps_field: config.steps,
        "seed": config.seed,
    }
    defaults = {"device": config.device} if entry.takes_device else None
    return algo_config(entry.config, config, fixed, defaults)


def resolved_settings(config: BaselineConfig) -> dict[str, Any]:
    """What decides the policy ``config`` trains: the algorithm's config, defaults applied.

    A change to any setting, passed or one of the algorithm's defaults, changes
    this dict: sweeps key their optimizer cells on it.
    """
    settings = to_jsonable(asdict(algo_settings(config)))
    for name, value in algorithm(config).unset.items():
        if settings.get(name) is None:
            settings[name] = value
    return {"algo": config.algo, "settings": settings}


def train_baseline(config: BaselineConfig) -> Path:
    """Train the proxy optimizer of ``config`` and write its policy file.

    Returns:
        The policy file written (``config.out``).
    """
    check_output(config.path, "--out", folder=False)
    resolve_device(config.device)  # "cuda" without a GPU fails before any training
    entry = algorithm(config)
    settings = algo_settings(config)
    result = entry.train(settings, config.progress)
    return entry.save(config.path, result, settings)


__all__ = [
    "ALGORITHMS",
    "ALGOS",
    "BaselineConfig",
    "algo_config",
    "algo_settings",
    "algorithm",
    "default_algo",
    "resolved_settings",
    "train_baseline",
]
