"""One entry point for every proxy optimizer: a config, a task, a policy file."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from demokit._paths import check_output
from demokit.errors import ConfigError

#: The baseline algorithms.
ALGOS: tuple[str, ...] = ("sarsa", "ppo", "dqn")

#: The paper's optimizer for each task (by short name).
DEFAULT_ALGO: dict[str, str] = {"mountaincar-rr": "sarsa", "hopper-rr": "ppo", "pinball-rr": "dqn"}


def default_algo(task: str) -> str:
    """The paper's proxy optimizer for ``task`` (any task name).

    >>> default_algo("MountainCarRR")
    'sarsa'
    """
    from demokit.envs import resolve_task

    return DEFAULT_ALGO[resolve_task(task).short_name]


@dataclass(frozen=True)
class BaselineConfig:
    """Settings of ``demokit baseline``.

    Attributes:
        task: The task (any name :func:`demokit.envs.resolve_task` accepts).
        algo: ``"sarsa"``, ``"ppo"`` or ``"dqn"``; ``None`` = the paper's for the task.
        steps: Training budget in env steps; ``None`` = the algorithm's default
            (SARSA: 200 episodes; PPO: 50,000 steps; DQN: 200,000 steps).
        seed: Seeds everything random in training.
        out: The policy file to write (``.pt``); ``None`` = ``<task>-<algo>-s<seed>.pt``.
        options: Further settings of the algorithm's own config
            (:class:`~demokit.training.baselines.sarsa.SarsaConfig` or
            :class:`~demokit.training.baselines.sb3.SB3Config`), e.g. ``{"episodes": 50}``.
        progress: Show a progress bar.
    """

    task: str = "mountaincar-rr"
    algo: str | None = None
    steps: int | None = None
    seed: int = 0
    out: Path | None = None
    options: Mapping[str, Any] = field(default_factory=dict)
    progress: bool = False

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
    if config.algo == "sarsa":
        return _train_sarsa(config)
    return _train_sb3(config)


def _train_sarsa(config: BaselineConfig) -> Path:
    from demokit.training.baselines.sarsa import SarsaConfig, save_sarsa, train_sarsa

    sc = SarsaConfig(task=config.task, max_steps=config.steps, seed=config.seed, **config.options)
    report: Callable[[int, int, float], None] | None = None
    bar: Any = None
    if config.progress:
        from demokit._progress import make_progress

        bar = make_progress()
        bar.__enter__()
        tid = bar.add_task(f"sarsa {config.task}", total=sc.episodes, status="")

        def report(done: int, total: int, ret: float) -> None:
            bar.update(tid, completed=done, status=f"proxy {ret:.1f}")

    try:
        result = train_sarsa(sc, progress=report)
    finally:
        if bar is not None:
            bar.__exit__(None, None, None)
    return save_sarsa(config.path, result, sc)


def _train_sb3(config: BaselineConfig) -> Path:
    from demokit.training.baselines.sb3 import SB3Config, save_sb3, train_sb3

    sc = SB3Config(
        algo=str(config.algo),
        task=config.task,
        steps=config.steps,
        seed=config.seed,
        **config.options,
    )
    result = train_sb3(sc, progress=config.progress)
    return save_sb3(config.path, result)


__all__ = ["ALGOS", "DEFAULT_ALGO", "BaselineConfig", "default_algo", "train_baseline"]
