"""The settings of a sweep: :class:`SweepConfig`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from demokit._options import setting
from demokit.errors import ConfigError
from demokit.training.baselines import ALGOS
from demokit.training.device import check_device, device_setting
from demokit.training.evaluate import EVAL_SEED
from demokit.training.select import check_q


@dataclass(frozen=True)
class SweepConfig:
    """Settings of ``demokit sweep``.

    Attributes:
        dataset: The demonstrations (any dataset :func:`demokit.datasets.open_dataset` opens).
        qs: Leniencies to fit (``1`` is the imitator).
        seeds: Training seeds per method: ``first_seed, ..., first_seed + seeds - 1``.
        first_seed: The first training seed.
        baseline: A proxy optimizer to add (``"sarsa"``, ``"ppo"``, ``"dqn"``),
            ``"auto"`` for the paper's optimizer of the dataset's task, or ``None``.
        baseline_steps: The baseline's training budget (``None``: its default).
        baseline_options: Further settings of the baseline's own config.
        episodes: Evaluation episodes per cell.
        eval_seed: Seed of the first evaluation episode (the same for every cell).
        fit_options: Further settings of :class:`demokit.training.fit.FitConfig`
            (e.g. ``{"steps": 2000}``).
        workers: Parallel worker processes (``None``: one per CPU, at most one per
            cell; ``1`` runs in this process). Ignored with ``ray_address``.
        ray_address: Run the cells as Ray tasks on this cluster (``"auto"`` or
            ``"local"``: start a local Ray); ``None`` uses local processes.
        device: Where cells train and play: ``"auto"`` (CUDA when torch sees a
            GPU, else the CPU), ``"cpu"`` or ``"cuda"``.
        out: Output folder (cells, policies, results table).
        progress: Show a progress bar.
    """

    dataset: Path = setting(help="The demonstrations (mcap folder or .h5 file).")
    qs: tuple[float, ...] = setting(
        (1.0, 0.5, 0.25, 0.1, 0.01),
        help="A leniency to fit; repeat it.",
    )
    seeds: int = setting(5, help="Training seeds per method.")
    first_seed: int = 0
    baseline: str | None = setting(
        "auto", help="Proxy optimizer: tileq, sarsa, ppo, dqn, auto (the task's) or none."
    )
    baseline_steps: int | None = setting(
        None, help="The baseline's training budget in env steps.", shown="the algorithm's"
    )
    baseline_options: Mapping[str, Any] = field(default_factory=dict)
    episodes: int = setting(20, help="Evaluation episodes per policy.")
    eval_seed: int = EVAL_SEED
    fit_options: Mapping[str, Any] = field(default_factory=dict)
    workers: int | None = setting(None, help="Parallel worker processes.", shown="one per CPU")
    ray_address: str | None = setting(
        None, help="Run on this Ray cluster ('auto': this machine's, else a local one)."
    )
    device: str = device_setting()
    out: Path = setting(Path("sweep-out"), help="Output folder; rerun to resume.")
    progress: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "dataset", Path(self.dataset))
        object.__setattr__(self, "out", Path(self.out))
        if not self.qs and self.baseline is None:
            raise ConfigError("Expected at least one --q or a --baseline, got neither")
        qs = tuple(sorted({check_q(float(q)) for q in self.qs}, reverse=True))
        object.__setattr__(self, "qs", qs)
        if self.seeds < 1:
            raise ConfigError(f"Expected --seeds >= 1, got {self.seeds}")
        if self.first_seed < 0:
            raise ConfigError(f"Expected first_seed >= 0, got {self.first_seed}")
        if self.baseline is not None and self.baseline not in (*ALGOS, "auto", "none"):
            raise ConfigError(
                f"Expected --baseline one of {[*ALGOS, 'auto', 'none']}, got {self.baseline!r}"
            )
        if self.baseline == "none":
            object.__setattr__(self, "baseline", None)
        if self.baseline_steps is not None and self.baseline_steps < 1:
            raise ConfigError(f"Expected baseline steps >= 1, got {self.baseline_steps}")
        if self.episodes < 1:
            raise ConfigError(f"Expected --episodes >= 1, got {self.episodes}")
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f"Expected --workers >= 1, got {self.workers}")
        check_device(self.device)
        object.__setattr__(self, "fit_options", dict(self.fit_options))
        object.__setattr__(self, "baseline_options", dict(self.baseline_options))

    @property
    def seed_list(self) -> list[int]:
        """The training seeds."""
        return list(range(self.first_seed, self.first_seed + self.seeds))

    def to_dict(self) -> dict[str, Any]:
        """JSON-like settings (stored in ``results.json``)."""
        d = asdict(self)
        d["dataset"] = str(self.dataset)
        d["out"] = str(self.out)
        d["qs"] = list(self.qs)
        d["fit_options"] = dict(self.fit_options)
        d["baseline_options"] = dict(self.baseline_options)
        return d


__all__ = ["SweepConfig"]
