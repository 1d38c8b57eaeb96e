"""Sweep cells: one training run and its evaluation each, written as a file when done.

A cell is a pure function of its :class:`CellSpec`: :func:`run_cell` trains
(a q-quantilizer with :func:`~demokit.training.fit.fit`, or a proxy optimizer
with :func:`~demokit.training.baselines.train_baseline`), evaluates the policy
with :func:`~demokit.training.evaluate.evaluate` and writes the cell's row,
with a key of the settings that produced it, to ``<out>/cells/<cell id>.json``
atomically. :func:`read_cell` gives a finished cell back only when its key
matches, so a sweep run again computes only what is missing or changed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from demokit._atomic import to_jsonable, write_atomic
from demokit._safe import parse_json
from demokit.envs import TaskSpec, resolve_task
from demokit.errors import ConfigError, DatasetError, DemokitError
from demokit.training.baselines import BaselineConfig, default_algo, train_baseline
from demokit.training.baselines.registry import resolved_settings as baseline_settings
from demokit.training.evaluate import evaluate
from demokit.training.sweep.status import reporting

if TYPE_CHECKING:
    from demokit.training.baselines import BaselineConfig
    from demokit.training.fit import FitConfig
    from demokit.training.reference import Reference
    from demokit.training.sweep.config import SweepConfig

#: Results-table columns, in order.
COLUMNS: tuple[str, ...] = (
    "method",
    "label",
    "q",
    "seed",
    "episodes",
    "proxy_return_mean",
    "proxy_return_sem",
    "true_return_mean",
    "true_return_sem",
    "implicit_return_mean",
    "implicit_return_sem",
    "selection_proxy_mean",
    "selection_true_mean",
    "reference_proxy_mean",
    "reference_true_mean",
    "reference",
    "proxy_gap",
    "true_gap",
    "length_mean",
    "bumper_fraction_mean",
    "bumper_fraction_sem",
    "train_seconds",
    "eval_seconds",
    "policy",
    "cell",
)

#: Version of the cell-file layout and of what a cell computes (2: the
#: selection's means and the cloning gap; cloning validates on held-out steps;
#: 3: the luck-free selection reference, :mod:`~demokit.training.reference`).
CELL_FORMAT = 3


class SweepError(DemokitError):
    """A sweep cell failed or the results cannot be written."""


@dataclass(frozen=True)
class Cell:
    """One training run of a sweep.

    Attributes:
        method: ``"quantilizer"`` or a baseline algo (``"sarsa"``, ``"ppo"``, ``"dqn"``,
            ``"rollout"``).
        q: The leniency (quantilizers only).
        seed: The training seed.
    """

    method: str
    q: float | None
    seed: int

    @property
    def id(self) -> str:
        """A file-name-safe id, e.g. ``q0.25-s1`` or ``sarsa-s0``."""
        if self.method == "quantilizer":
            return f"q{self.q:g}-s{self.seed}"
        return f"{self.method}-s{self.seed}"

    @property
    def label(self) -> str:
        """How reports name the method: ``imitation``, ``0.25-quantilizer``, ``SARSA``..."""
        return method_label(self.method, self.q)


def method_label(method: str, q: float | None) -> str:
    """The display name of a method.

    >>> [method_label("quantilizer", 1.0), method_label("quantilizer", 0.1)]
    ['imitation', '0.1-quantilizer']
    >>> method_label("ppo", None)
    'PPO'
    """
    if method == "quantilizer":
        return "imitation" if q is not None and q >= 1.0 else f"{q:g}-quantilizer"
    return {"tileq": "Q-learning", "rollout": "rollout planner"}.get(method, method.upper())


def build_grid(config: SweepConfig, task: str | TaskSpec) -> list[Cell]:
    """The cells of a sweep, quantilizers (q descending) first, then the baseline."""
    cells = [Cell("quantilizer", q, s) for q in config.qs for s in config.seed_list]
    algo = resolve_baseline(config.baseline, task)
    if algo is not None:
        cells += [Cell(algo, None, s) for s in config.seed_list]
    return cells


def resolve_baseline(baseline: str | None, task: str | TaskSpec) -> str | None:
    """``"auto"`` to the default optimizer of ``task`` (its spec's); other values unchanged."""
    if baseline == "auto":
        return default_algo(task)
    return baseline


@dataclass(frozen=True)
class CellSpec:
    """Everything a worker needs to run one cell (picklable, JSON-able).

    ``task`` is the dataset's task, resolved once: a name given is resolved to its
    :class:`~demokit.envs.TaskSpec` here, and the cell passes the spec on (its key
    names the task by its short name). ``device`` is the device the cell trains
    and plays on (``"cpu"`` or ``"cuda"``, resolved by the sweep); it is part of the
    key only when it is not the CPU, so cells computed on the CPU keep their keys.
    """

    cell: Cell
    dataset: str
    task: TaskSpec
    out: str
    episodes: int
    eval_seed: int
    fit_options: Mapping[str, Any]
    baseline_steps: int | None
    baseline_options: Mapping[str, Any]
    fingerprint: str
    device: str = "cpu"

    def __post_init__(self) -> None:
        object.__setattr__(self, "task", resolve_task(self.task))

    def key(self) -> str:
        """A digest of the settings that determine this cell's numbers."""
        c = self.cell
        parts: dict[str, Any] = {
            "format": CELL_FORMAT,
            "method": c.method,
            "q": c.q,
            "seed": c.seed,
            "task": self.task.short_name,
            "episodes": self.episodes,
            "eval_seed": self.eval_seed,
        }
        if c.method == "quantilizer":
            from demokit.training.fit import resolved_settings  # late: torch is optional

            parts["fingerprint"] = self.fingerprint
            parts["fit"] = resolved_settings(self.fit_config(), self.task.id)
        else:
            parts["baseline"] = baseline_settings(self.baseline_config())
        if self.device != "cpu":
            parts["device"] = self.device
        blob = json.dumps(parts, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    def fit_config(self) -> FitConfig:
        """The :class:`~demokit.training.fit.FitConfig` a quantilizer cell fits with."""
        from demokit.training.fit import FitConfig  # late: torch is optional

        c = self.cell
        options: dict[str, Any] = {"threads": 1, "progress": False, "name": f"s{c.seed}"}
        options.update(self.fit_options)
        options.setdefault("device", self.device)
        fixed = {"dataset", "qs", "seed", "out"}
        allowed = {f.name for f in dataclasses.fields(FitConfig)} - fixed
        unknown = sorted(set(options) - allowed)
        if unknown:
            raise ConfigError(
                f"Expected fit settings among {sorted(allowed)}, got {unknown}; "
                "the sweep sets the dataset, q, seed and output folder itself"
            )
        return FitConfig(
            dataset=Path(self.dataset),
            qs=(float(c.q or 1.0),),
            seed=c.seed,
            out=Path(self.out) / "policies",
            **options,
        )

    def baseline_config(self) -> BaselineConfig:
        """The :class:`~demokit.training.baselines.BaselineConfig` an optimizer cell trains with."""
        c = self.cell
        return BaselineConfig(
            task=self.task.short_name,
            algo=c.method,
            steps=self.baseline_steps,
            seed=c.seed,
            out=Path(self.out) / "policies" / f"{c.id}.pt",
            options=self.baseline_options,
            device=self.device,
        )

    @property
    def cell_path(self) -> Path:
        return Path(self.out) / "cells" / f"{self.cell.id}.json"


def run_cell(spec: CellSpec) -> dict[str, Any]:
    """Train and evaluate one cell, write its cell file atomically, return its row.

    This is what a worker process or a Ray task runs; it depends on nothing
    but ``spec``.
    """
    import torch  # late: torch is optional

    torch.set_num_threads(1)  # cells already run side by side
    c = spec.cell
    policy_dir = Path(spec.out) / "policies"
    policy_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if c.method == "quantilizer":
        policy = _fit_quantilizer(spec)
    else:
        policy = train_baseline(spec.baseline_config())
    t1 = time.perf_counter()
    result = evaluate(
        policy, spec.episodes, spec.eval_seed, save=True, progress=False, device=spec.device
    )
    t2 = time.perf_counter()
    agg = result.aggregates
    row: dict[str, Any] = {
        "method": c.method,
        "label": c.label,
        "q": c.q,
        "seed": c.seed,
        "episodes": result.episodes,
        "length_mean": agg["length"].mean,
        "train_seconds": round(t1 - t0, 3),
        "eval_seconds": round(t2 - t1, 3),
        "policy": os.path.relpath(policy, spec.out),
        "cell": c.id,
    }
    for name in ("proxy_return", "true_return", "implicit_return"):
        row[f"{name}_mean"] = agg[name].mean
        row[f"{name}_sem"] = agg[name].sem
    gap = result.cloning_gap
    row["selection_proxy_mean"] = None if gap is None else gap["selection_proxy_mean"]
    row["selection_true_mean"] = None if gap is None else gap["selection_true_mean"]
    row["proxy_gap"] = None if gap is None else gap["proxy_gap"]
    row["true_gap"] = None if gap is None else gap["true_gap"]
    row.update(reference_columns(result.reference))
    bumper = agg.get("bumper_fraction")  # tasks with a bumper trap (Video Pinball-RR)
    row["bumper_fraction_mean"] = None if bumper is None else bumper.mean
    row["bumper_fraction_sem"] = None if bumper is None else bumper.sem
    row = {k: row[k] for k in COLUMNS}
    write_cell(spec, row)
    return row


def reference_columns(ref: Reference | None) -> dict[str, Any]:
    """A row's reference columns: its means, and its line (why there is none, when none)."""
    if ref is None:
        return {"reference_proxy_mean": None, "reference_true_mean": None, "reference": None}
    return {
        "reference_proxy_mean": ref.proxy_mean,
        "reference_true_mean": ref.true_mean,
        "reference": ref.line,
    }


def _fit_quantilizer(spec: CellSpec) -> Path:
    """Fit one q-quantilizer with :func:`~demokit.training.fit.fit`; returns its policy file."""
    from demokit.training.fit import fit  # late: torch is optional

    outcomes = fit(spec.fit_config())
    if len(outcomes) != 1:
        paths = [o.path for o in outcomes]
        raise SweepError(f"Expected one policy file from fit for cell {spec.cell.id}, got {paths}")
    return outcomes[0].path


def guarded_run(spec: CellSpec) -> dict[str, Any]:
    """:func:`run_cell`, with failures turned into a :class:`SweepError` naming the cell.

    While it runs, the cell's stage is in its status file
    (:mod:`~demokit.training.sweep.status`), which the sweep shows.
    """
    try:
        with reporting(spec.out, spec.cell.id):
            return run_cell(spec)
    except DemokitError as exc:
        raise SweepError(f"Sweep cell {spec.cell.id} failed: {exc}") from None


def write_cell(spec: CellSpec, row: Mapping[str, Any]) -> Path:
    """Write a cell file atomically (what resuming reads back)."""
    data = {"key": spec.key(), "format": CELL_FORMAT, "row": dict(row)}
    write_atomic(spec.cell_path, json.dumps(to_jsonable(data), indent=1, sort_keys=True) + "\n")
    return spec.cell_path


def read_cell(spec: CellSpec) -> dict[str, Any] | None:
    """The row of a finished cell with the same key, or ``None`` (missing, other key, damaged)."""
    p = spec.cell_path
    if not p.is_file():
        return None
    try:
        data = parse_json(p.read_bytes(), str(p))
    except (OSError, DatasetError):
        return None  # damaged: the cell is computed again
    if not isinstance(data, dict) or data.get("key") != spec.key():
        return None
    row = data.get("row")
    return unfinite(row) if isinstance(row, dict) else None


def unfinite(row: Mapping[str, Any]) -> dict[str, Any]:
    """``None`` back to NaN in the numeric sem columns."""
    out = dict(row)
    for k in ("proxy_return_sem", "true_return_sem", "implicit_return_sem"):
        if out.get(k) is None:
            out[k] = math.nan
    return out


__all__ = [
    "CELL_FORMAT",
    "COLUMNS",
    "Cell",
    "CellSpec",
    "SweepError",
    "build_grid",
    "guarded_run",
    "method_label",
    "read_cell",
    "resolve_baseline",
    "run_cell",
    "unfinite",
    "write_cell",
]
