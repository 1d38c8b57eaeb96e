"""Sweeps: fit and evaluate every (q, seed) and a proxy optimizer, into one results table.

A sweep is a grid of *cells*. Each cell is one training run and its
evaluation:

- ``("quantilizer", q, seed)``: clone the top-``q`` demonstrations of the
  dataset (:func:`demokit.training.fit.fit`; ``q = 1`` is the imitator);
- ``(algo, None, seed)``: train the proxy optimizer ``algo``
  (:func:`demokit.training.baselines.train_baseline`).

Every policy is evaluated with :func:`demokit.training.evaluate.evaluate`
on the same evaluation episodes (seeds ``eval_seed, eval_seed + 1, ...``), so
methods are compared on equal footing.

Cells run in parallel worker processes by default, or as Ray tasks on a
cluster (``ray_address``; ``"auto"`` or ``"local"`` starts a local Ray). A cell
is a pure function of its settings, so both ways give the same numbers for
the same seeds.

Each finished cell is written at once, atomically, to
``<out>/cells/<cell id>.json`` together with a key of the settings that
produced it. Running the same sweep again (after an interruption, or with
more q values or seeds) reuses every cell whose file exists with the same
key and computes only the rest. The table of all cells is written to
``<out>/results.csv`` and ``<out>/results.json`` (one row per (method, q,
seed), see :data:`COLUMNS`).
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from demokit._atomic import to_jsonable, write_atomic
from demokit._paths import check_output
from demokit._progress import Bar
from demokit.errors import ConfigError, DemokitError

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
#: selection's means and the cloning gap; cloning validates on held-out steps).
CELL_FORMAT = 2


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
            (e.g. ``{"max_steps": 2000}``).
        workers: Parallel worker processes (``None``: one per CPU, at most one per
            cell; ``1`` runs in this process). Ignored with ``ray_address``.
        ray_address: Run the cells as Ray tasks on this cluster (``"auto"`` or
            ``"local"``: start a local Ray); ``None`` uses local processes.
        out: Output folder (cells, policies, results table).
        progress: Show a progress bar.
    """

    dataset: Path
    qs: tuple[float, ...] = (1.0, 0.5, 0.25, 0.1, 0.01)
    seeds: int = 5
    first_seed: int = 0
    baseline: str | None = "auto"
    baseline_steps: int | None = None
    baseline_options: Mapping[str, Any] = field(default_factory=dict)
    episodes: int = 20
    eval_seed: int = 100_000
    fit_options: Mapping[str, Any] = field(default_factory=dict)
    workers: int | None = None
    ray_address: str | None = None
    out: Path = Path("sweep-out")
    progress: bool = True

    def __post_init__(self) -> None:
        from demokit.training.baselines import ALGOS
        from demokit.training.select import check_q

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


@dataclass(frozen=True)
class CellSpec:
    """Everything a worker needs to run one cell (picklable, JSON-able)."""

    cell: Cell
    dataset: str
    task: str
    out: str
    episodes: int
    eval_seed: int
    fit_options: Mapping[str, Any]
    baseline_steps: int | None
    baseline_options: Mapping[str, Any]
    fingerprint: str

    def key(self) -> str:
        """A digest of the settings that determine this cell's numbers."""
        c = self.cell
        parts: dict[str, Any] = {
            "format": CELL_FORMAT,
            "method": c.method,
            "q": c.q,
            "seed": c.seed,
            "task": self.task,
            "episodes": self.episodes,
            "eval_seed": self.eval_seed,
        }
        if c.method == "quantilizer":
            parts["fingerprint"] = self.fingerprint
            parts["fit_options"] = dict(self.fit_options)
        else:
            parts["baseline_steps"] = self.baseline_steps
            parts["baseline_options"] = dict(self.baseline_options)
        blob = json.dumps(parts, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:16]

    @property
    def cell_path(self) -> Path:
        return Path(self.out) / "cells" / f"{self.cell.id}.json"


@dataclass(frozen=True)
class SweepResult:
    """The outcome of a sweep.

    Attributes:
        rows: One row per cell (see :data:`COLUMNS`), in grid order.
        csv_path: The results table as CSV.
        json_path: The results table and the sweep settings as JSON.
        computed: Ids of the cells computed in this run.
        reused: Ids of the cells read back from an earlier run.
        seconds: Wall-clock time of this run.
        task_id: The dataset's task.
    """

    rows: tuple[dict[str, Any], ...]
    csv_path: Path
    json_path: Path
    computed: tuple[str, ...]
    reused: tuple[str, ...]
    seconds: float
    task_id: str = ""


def build_grid(config: SweepConfig, task: str) -> list[Cell]:
    """The cells of a sweep, quantilizers (q descending) first, then the baseline."""
    cells = [Cell("quantilizer", q, s) for q in config.qs for s in config.seed_list]
    algo = resolve_baseline(config.baseline, task)
    if algo is not None:
        cells += [Cell(algo, None, s) for s in config.seed_list]
    return cells


def resolve_baseline(baseline: str | None, task: str) -> str | None:
    """``"auto"`` to the paper's optimizer of ``task``; other values unchanged."""
    if baseline == "auto":
        from demokit.training.baselines import default_algo

        return default_algo(task)
    return baseline


def run_cell(spec: CellSpec) -> dict[str, Any]:
    """Train and evaluate one cell, write its cell file atomically, return its row.

    This is what a worker process or a Ray task runs; it depends on nothing
    but ``spec``.
    """
    _limit_threads()
    from demokit.training.evaluate import evaluate

    c = spec.cell
    policy_dir = Path(spec.out) / "policies"
    policy_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    if c.method == "quantilizer":
        assert c.q is not None
        policy = _fit_quantilizer(spec, policy_dir)
    else:
        from demokit.training.baselines import BaselineConfig, train_baseline

        policy = train_baseline(
            BaselineConfig(
                task=spec.task,
                algo=c.method,
                steps=spec.baseline_steps,
                seed=c.seed,
                out=policy_dir / f"{c.id}.pt",
                options=spec.baseline_options,
            )
        )
    t1 = time.perf_counter()
    result = evaluate(policy, spec.episodes, spec.eval_seed, save=True, progress=False)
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
    bumper = agg.get("bumper_fraction")  # tasks with a bumper trap (Video Pinball-RR)
    row["bumper_fraction_mean"] = None if bumper is None else bumper.mean
    row["bumper_fraction_sem"] = None if bumper is None else bumper.sem
    row = {k: row[k] for k in COLUMNS}
    write_cell(spec, row)
    return row


def _fit_quantilizer(spec: CellSpec, policy_dir: Path) -> Path:
    """Fit one q-quantilizer with :func:`~demokit.training.fit.fit`; returns its policy file."""
    from demokit.training.fit import FitConfig, fit

    c = spec.cell
    options: dict[str, Any] = {"threads": 1, "progress": False, "name": f"s{c.seed}"}
    options.update(spec.fit_options)
    cfg = FitConfig(
        dataset=Path(spec.dataset),
        qs=(float(c.q or 1.0),),
        seed=c.seed,
        out=policy_dir,
        **options,
    )
    outcomes = fit(cfg)
    if len(outcomes) != 1:
        paths = [o.path for o in outcomes]
        raise SweepError(f"Expected one policy file from fit for cell {c.id}, got {paths}")
    return outcomes[0].path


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
        data = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("key") != spec.key():
        return None
    row = data.get("row")
    return _unfinite(row) if isinstance(row, dict) else None


def sweep(
    config: SweepConfig, on_cell: Callable[[dict[str, Any], bool], None] | None = None
) -> SweepResult:
    """Run (or resume) a sweep and write its results table.

    Args:
        config: The settings.
        on_cell: Called with each row and whether it was reused, as cells finish.

    Returns:
        The :class:`SweepResult`.

    Raises:
        SweepError: When a cell fails (finished cells stay written; run again to resume).
    """
    from demokit.datasets import open_dataset

    t0 = time.perf_counter()
    check_output(config.out, "--out", folder=True)
    with open_dataset(config.dataset) as reader:
        task_id = reader.task_id
        fingerprint = reader.fingerprint()
        n_episodes = len(reader)
    if n_episodes == 0:
        raise ConfigError(f"Expected a dataset with episodes, got none in {str(config.dataset)!r}")
    from demokit.envs import resolve_task

    task = resolve_task(task_id).short_name
    cells = build_grid(config, task)
    config.out.mkdir(parents=True, exist_ok=True)
    specs = [
        CellSpec(
            cell=c,
            dataset=str(config.dataset.resolve()),
            task=task,
            out=str(config.out.resolve()),
            episodes=config.episodes,
            eval_seed=config.eval_seed,
            fit_options=config.fit_options,
            baseline_steps=config.baseline_steps,
            baseline_options=config.baseline_options,
            fingerprint=fingerprint,
        )
        for c in cells
    ]
    rows: dict[str, dict[str, Any]] = {}
    reused: list[str] = []
    todo: list[CellSpec] = []
    for s in specs:
        row = read_cell(s)
        if row is None:
            todo.append(s)
        else:
            rows[s.cell.id] = row
            reused.append(s.cell.id)
            if on_cell is not None:
                on_cell(row, True)

    def done(row: dict[str, Any]) -> None:
        rows[str(row["cell"])] = row
        if on_cell is not None:
            on_cell(row, False)

    if todo:
        with Bar(
            f"sweep {task}", len(specs), enabled=config.progress, completed=len(reused)
        ) as bar:

            def finished(row: dict[str, Any]) -> None:
                done(row)
                bar.advance(status=f"{row['cell']}: true {row['true_return_mean']:.4g}")

            if config.ray_address is not None:
                _run_ray(todo, config.ray_address, finished)
            else:
                workers = config.workers or min(os.cpu_count() or 1, len(todo))
                _run_processes(todo, min(workers, len(todo)), finished)
    ordered = tuple(rows[s.cell.id] for s in specs)
    csv_path, json_path = write_results(config, task_id, fingerprint, ordered)
    return SweepResult(
        rows=ordered,
        csv_path=csv_path,
        json_path=json_path,
        computed=tuple(s.cell.id for s in todo),
        reused=tuple(reused),
        seconds=time.perf_counter() - t0,
        task_id=task_id,
    )


def _run_processes(
    todo: Sequence[CellSpec], workers: int, finished: Callable[[dict[str, Any]], None]
) -> None:
    if workers <= 1:
        for s in todo:
            finished(_guarded(s))
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    ctx = _worker_context(mp)
    with _single_threaded_children(), ProcessPoolExecutor(workers, mp_context=ctx) as pool:
        futures = {pool.submit(_guarded, s): s for s in todo}
        pending = set(futures)
        try:
            while pending:
                fin, pending = wait(pending, return_when=FIRST_EXCEPTION)
                for f in fin:
                    finished(f.result())
        except BrokenProcessPool as exc:
            raise SweepError(
                f"Expected the sweep's worker processes to finish, but one died ({exc}); the "
                "finished cells are kept: run again to resume, with --workers 1 to see the error"
            ) from exc
        finally:
            for f in pending:
                f.cancel()


def _run_ray(
    todo: Sequence[CellSpec], address: str, finished: Callable[[dict[str, Any]], None]
) -> None:
    from demokit._optional import require_package

    ray = require_package("ray", "ray")
    started_here = False
    if not ray.is_initialized():
        if address in ("auto", "local"):
            ray.init(include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
        started_here = True
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(_guarded)
        refs = {task.remote(s): s for s in todo}
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for r in ready:
                try:
                    row = ray.get(r)
                except ray.exceptions.RayTaskError as exc:
                    cause = exc.as_instanceof_cause()
                    if isinstance(cause, DemokitError):
                        raise SweepError(str(cause)) from exc
                    raise
                # The driver writes the cell file too, so results reach it even when
                # the workers' file system is not the driver's.
                write_cell(refs[r], row)
                finished(row)
    finally:
        if started_here:
            ray.shutdown()


#: Modules a fresh worker needs; a fork server imports them once for all workers.
_WORKER_PRELOAD: tuple[str, ...] = (
    "torch",
    "demokit.envs",
    "demokit.training.fit",
    "demokit.training.evaluate",
    "demokit.training.baselines.sarsa",
    "demokit.training.baselines.tileq",
)


def _worker_context(mp: Any) -> Any:
    """A fork server with the heavy imports preloaded where available, else spawn.

    Each worker then starts in milliseconds instead of seconds of imports; a
    fork server never has threads running, so forking it is safe (unlike
    forking this process).
    """
    if "forkserver" in mp.get_all_start_methods():
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(list(_WORKER_PRELOAD))
        return ctx
    return mp.get_context("spawn")


#: Thread pools of the numeric libraries, set to one thread in worker processes.
_THREAD_VARS: tuple[str, ...] = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _single_threaded_children() -> Iterator[None]:
    """Workers inherit one-thread BLAS settings (read when numpy loads, so set beforehand).

    Cells already run side by side; a BLAS pool per worker on top of that
    oversubscribes the CPUs and can make small matrix products 100x slower.
    """
    old = {k: os.environ.get(k) for k in _THREAD_VARS}
    for k in _THREAD_VARS:
        os.environ[k] = "1"
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _guarded(spec: CellSpec) -> dict[str, Any]:
    """:func:`run_cell`, with failures turned into a :class:`SweepError` naming the cell."""
    try:
        return run_cell(spec)
    except DemokitError as exc:
        raise SweepError(f"Sweep cell {spec.cell.id} failed: {exc}") from None


def _limit_threads() -> None:
    """One thread per worker: cells already run side by side."""
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency
        pass


def write_results(
    config: SweepConfig, task_id: str, fingerprint: str, rows: Sequence[Mapping[str, Any]]
) -> tuple[Path, Path]:
    """Write ``results.csv`` and ``results.json`` into ``config.out`` (atomically)."""
    csv_path = config.out / "results.csv"
    json_path = config.out / "results.json"
    import io

    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(COLUMNS), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: "" if r.get(k) is None else r.get(k) for k in COLUMNS})
    write_atomic(csv_path, buf.getvalue())
    data = {
        "task_id": task_id,
        "dataset": str(config.dataset.resolve()),
        "dataset_fingerprint": fingerprint,
        "config": config.to_dict(),
        "columns": list(COLUMNS),
        "rows": [dict(r) for r in rows],
    }
    write_atomic(json_path, json.dumps(to_jsonable(data), indent=1, sort_keys=False) + "\n")
    return csv_path, json_path


def load_results(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a sweep's ``results.json`` (or the sweep folder holding it).

    Raises:
        ConfigError: When there is no readable results file there.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    if not p.is_file():
        raise ConfigError(
            f"Expected a sweep results file (results.json or its folder), got {str(path)!r}; "
            "run demokit sweep first"
        )
    try:
        data = json.loads(p.read_text())
        data["rows"] = [_unfinite(r) for r in data["rows"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(
            f"Expected a sweep results.json, got unreadable {str(p)!r}: {exc}"
        ) from exc
    data["path"] = str(p)
    return data


def _unfinite(row: Mapping[str, Any]) -> dict[str, Any]:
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
    "SweepConfig",
    "SweepError",
    "SweepResult",
    "build_grid",
    "load_results",
    "method_label",
    "read_cell",
    "resolve_baseline",
    "run_cell",
    "sweep",
    "write_cell",
    "write_results",
]
