"""Sweeps: fit and evaluate every (q, seed) and a proxy optimizer, into one results table.

A sweep is a grid of *cells* (:mod:`~demokit.training.sweep.cells`). Each
cell is one training run and its evaluation:

- ``("quantilizer", q, seed)``: clone the top-``q`` demonstrations of the
  dataset (:func:`demokit.training.fit.fit`; ``q = 1`` is the imitator);
- ``(algo, None, seed)``: train the proxy optimizer ``algo``
  (:func:`demokit.training.baselines.train_baseline`).

Every policy is evaluated with :func:`demokit.training.evaluate.evaluate`
on the same evaluation episodes (seeds ``eval_seed, eval_seed + 1, ...``), so
methods are compared on equal footing.

Cells run in parallel worker processes by default, or as Ray tasks on a
cluster (``ray_address``; ``"auto"`` or ``"local"`` starts a local Ray); see
:mod:`~demokit.training.sweep.executors`. A cell is a pure function of its
settings, so both ways give the same numbers for the same seeds.

Each finished cell is written at once, atomically, to
``<out>/cells/<cell id>.json`` together with a key of the settings that
produced it. Running the same sweep again (after an interruption, or with
more q values or seeds) reuses every cell whose file exists with the same
key and computes only the rest. The table of all cells is written to
``<out>/results.csv`` and ``<out>/results.json`` (one row per (method, q,
seed), see :data:`COLUMNS`; :mod:`~demokit.training.sweep.results`).

While cells run, each writes its stage to ``<out>/cells/<cell id>.status``
(:mod:`~demokit.training.sweep.status`), and the sweep shows them: a row per
running cell under its bar (``q0.25-s1: fit 340/1000``), on its lines in a log.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from demokit._paths import check_output
from demokit._processes import available_cpus
from demokit._progress import Bar
from demokit.datasets import open_dataset
from demokit.envs import resolve_task
from demokit.errors import ConfigError
from demokit.training.device import resolve_device
from demokit.training.sweep.cells import (
    CELL_FORMAT,
    COLUMNS,
    Cell,
    CellSpec,
    SweepError,
    build_grid,
    method_label,
    read_cell,
    resolve_baseline,
    run_cell,
    write_cell,
)
from demokit.training.sweep.config import SweepConfig
from demokit.training.sweep.executors import run_cells
from demokit.training.sweep.results import SweepResult, load_results, write_results
from demokit.training.sweep.status import StatusWatcher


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
    t0 = time.perf_counter()
    check_output(config.out, "--out", folder=True)
    device = resolve_device(config.device).type
    with open_dataset(config.dataset) as reader:
        task_id = reader.task_id
        fingerprint = reader.fingerprint()
        n_episodes = len(reader)
    if n_episodes == 0:
        raise ConfigError(f"Expected a dataset with episodes, got none in {str(config.dataset)!r}")
    task = resolve_task(task_id)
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
            device=device,
        )
        for c in cells
    ]
    for s in specs:  # the settings of every cell resolve (else one error before any runs)
        s.key()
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

    if todo:
        workers = config.workers or min(available_cpus(), len(todo))
        with (
            Bar(
                f"sweep {task.short_name}",
                len(specs),
                enabled=config.progress,
                completed=len(reused),
            ) as bar,
            StatusWatcher(config.out, [s.cell.id for s in todo], bar.rows) as watcher,
        ):

            def finished(row: dict[str, Any]) -> None:
                rows[str(row["cell"])] = row
                if on_cell is not None:
                    on_cell(row, False)
                bar.advance(status=f"{row['cell']}: true {row['true_return_mean']:.4g}")
                watcher.finished(str(row["cell"]))

            run_cells(todo, min(workers, len(todo)), config.ray_address, finished)
    ordered = tuple(rows[s.cell.id] for s in specs)
    csv_path, json_path = write_results(config, task_id, fingerprint, ordered, device)
    return SweepResult(
        rows=ordered,
        csv_path=csv_path,
        json_path=json_path,
        computed=tuple(s.cell.id for s in todo),
        reused=tuple(reused),
        seconds=time.perf_counter() - t0,
        task_id=task_id,
    )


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
