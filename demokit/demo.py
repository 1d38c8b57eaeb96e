"""The main job on an embedded default: ``make demo`` (``python -m demokit.demo``).

On one task (Mountain Car-RR by default, Hopper-RR, or Video Pinball-RR) it

1. records a few hundred scripted demonstrations itself, at a spread of
   skill levels so that the proxy and the true return vary as in human data;
2. prints the dataset's statistics;
3. sweeps q in {1, 0.25, 0.1} with 3 seeds plus the task's default proxy
   optimizer (``demokit baseline``'s), evaluating every policy on the same
   episodes, cloning with ``demokit fit``'s defaults (Video Pinball-RR: 2
   seeds, a CPU budget of cloning updates, and short games, so that it stays
   within 20 minutes on 2 cores; see ``docs/pinball.md``);
4. writes the report (plots, markdown table, HTML page; for Video
   Pinball-RR also the bumper fractions and where the ball spends its time);
5. prints the comparison, the exact quantilizers beside the cloned ones, the
   paper's claims with their verdicts, and where the report is.

Each task writes into its own folder, ``OUT/<task>/`` (``<task>-demos``,
``sweep``, ``report``), so the demos of different tasks never overwrite each other.
Every stage resumes: run it again, after any other task's demo or not, and
the recorded dataset and the finished sweep cells are reused (delete the
task's folder to start over).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from demokit._options import field_of, setting
from demokit._paths import check_output
from demokit._signals import Terminated, exit_status, sigterm_as_interrupt
from demokit._tables import Table
from demokit._text import counted
from demokit.datasets import open_dataset
from demokit.datasets.tools.summary import dataset_stats as store_stats
from demokit.datasets.tools.summary import format_stats
from demokit.envs import resolve_task
from demokit.errors import ConfigError, DemokitError
from demokit.paper import DEMO_PLANS, DemoPlan
from demokit.recorder.record import RecordConfig, record
from demokit.report import ReportConfig, print_report, report
from demokit.report import console as make_console
from demokit.training.frame_cache import build_dataset_cache
from demokit.training.sweep import (
    SweepConfig,
    load_results,
    method_label,
    resolve_baseline,
    sweep,
    write_results,
)

#: The plans ``make demo`` runs, by task (they live with the paper's other grids).
PLANS = DEMO_PLANS


def run_demo(
    task: str, out: Path, workers: int | None = None, plan: DemoPlan | None = None
) -> dict[str, Any]:
    """Run the demo of ``task`` into ``out``; returns what it printed, as data.

    Args:
        task: ``mountaincar-rr``, ``hopper-rr`` or ``pinball-rr`` (any task name).
        out: Output folder; the task's dataset, sweep and report go into ``out/<task>/``.
        workers: Parallel sweep workers (``None``: one per CPU).
        plan: Replaces the task's :data:`PLANS` entry (smaller runs, tests).

    Raises:
        ConfigError: For a task without a demo plan.
    """
    short = resolve_task(task).short_name
    if plan is None:
        if short not in PLANS:
            raise ConfigError(f"Expected a demo task in {sorted(PLANS)}, got {task!r}")
        plan = PLANS[short]

    console = make_console()
    check_output(out, "--out", folder=True)
    out = out / short
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    dataset = out / f"{short}-demos"

    console.rule(f"[bold]1. Recording {plan.episodes} scripted {short} demonstrations")
    recorded = record_demonstrations(plan, dataset)
    console.print(f"{counted(recorded, 'episode')} recorded now; dataset: {dataset}")

    console.rule("[bold]2. The demonstrations")

    stats = dataset_stats(dataset)
    console.print(
        format_stats({k: v for k, v in stats.items() if k != "per_skill"}),
        markup=False,
        highlight=False,
        soft_wrap=True,
    )
    if stats["per_skill"]:
        console.print(skill_table(stats))

    if plan.cache_frames:
        built = build_dataset_cache(dataset)
        if built is not None and built.built:
            console.print(
                f"{counted(built.built, 'episode')} preprocessed into the frame cache by "
                f"{built.workers} processes: {built.screens} screens in {built.seconds:.0f} s "
                f"({built.screens / max(built.seconds, 1e-9):.0f} screens/s)"
            )

    algo = resolve_baseline(plan.baseline, short)
    console.rule(
        f"[bold]3. Sweep: q in {{{', '.join(f'{q:g}' for q in plan.qs)}}} x {plan.seeds} seeds "
        f"+ {' + '.join(method_label(a, None) for a in [algo or 'none', *plan.beside])}"
    )

    result = sweep_beside(
        SweepConfig(
            dataset=dataset,
            qs=plan.qs,
            seeds=plan.seeds,
            baseline=plan.baseline,
            baseline_steps=plan.baseline_steps,
            baseline_options=plan.baseline_options,
            episodes=plan.eval_episodes,
            fit_options=plan.fit_options,
            workers=workers,
            out=out / "sweep",
        ),
        plan.beside,
    )
    console.print(
        f"{len(result.computed)} cells computed, {len(result.reused)} reused "
        f"({result.seconds:.0f} s); results: {result.csv_path}"
    )

    console.rule("[bold]4. Report")

    rep = report(ReportConfig(results=result.json_path, dataset=dataset, out=out / "report"))
    print_report(rep, console)
    seconds = time.perf_counter() - t0
    console.print(
        f"report: {rep.files['html']}  (plots: {rep.files['comparison']}"
        + "".join(f", {rep.files[k]}" for k in ("demonstrations", "ball_map") if k in rep.files)
        + f"; table: {rep.files['table']})"
    )
    console.print(f"demo finished in {seconds:.0f} s")
    return {"stats": stats, "rows": result.rows, "report": rep.files, "seconds": seconds}


def sweep_beside(config: Any, beside: Mapping[str, Mapping[str, Any]]) -> Any:
    """Sweep ``config``, then each optimizer of ``beside`` on the same evaluation starts.

    Each further optimizer (``{algo: {"steps": ..., "options": {...}}}``, both
    optional) is its own sweep, with no
    quantilizers, in ``<out>-<algo>``; every row is then written into
    ``config.out``'s results, so the report on it shows all the optimizers.

    Returns:
        The :class:`~demokit.training.sweep.SweepResult` with every row.
    """
    import dataclasses

    main = sweep(config)
    if not beside:
        return main
    others = [
        sweep(
            dataclasses.replace(
                config,
                qs=(),
                baseline=algo,
                baseline_steps=settings.get("steps"),
                baseline_options=dict(settings.get("options", {})),
                out=config.out.parent / f"{config.out.name}-{algo}",
            )
        )
        for algo, settings in beside.items()
    ]
    data = load_results(main.json_path)
    rows = (*main.rows, *(r for o in others for r in o.rows))
    write_results(config, main.task_id, data["dataset_fingerprint"], rows, data.get("device"))
    return dataclasses.replace(
        main,
        rows=rows,
        computed=(*main.computed, *(c for o in others for c in o.computed)),
        reused=(*main.reused, *(c for o in others for c in o.reused)),
        seconds=main.seconds + sum(o.seconds for o in others),
    )


def record_demonstrations(plan: DemoPlan, dataset: Path) -> int:
    """Record the plan's scripted episodes into ``dataset``, skipping batches already there.

    Batch ``i`` (skill ``plan.skills[i]``) uses seeds ``10_000 * (i + 1) + k``;
    a batch counts as done when the dataset has its episodes' seeds.

    Returns:
        Episodes recorded by this call.
    """
    have: set[int] = set()
    if dataset.exists():
        with open_dataset(dataset) as reader:
            have = {int(e.metadata.seed) for e in reader.episodes if e.metadata.seed is not None}
    recorded = 0
    for i, (skill, count) in enumerate(zip(plan.skills, plan.counts, strict=True)):
        first = 10_000 * (i + 1)
        seeds = set(range(first, first + count))
        done = len(seeds & have)
        if done == len(seeds):
            continue
        if seeds & have != set(range(first, first + done)):
            raise ConfigError(
                f"Expected the demo dataset {str(dataset)!r} to hold whole recording batches, "
                f"got scattered seeds in the batch of skill {skill}; delete it and run again"
            )
        # An interrupted batch resumes after its last stored episode.
        infos = record(
            RecordConfig(
                task=plan.task,
                out=dataset,
                episodes=count - done,
                agent="scripted",
                seed=first + done,
                skill=skill,
                fps=0,
                max_steps=plan.max_steps,
                dart_noise=plan.dart_noise,
                progress=True,
            )
        )
        recorded += len(infos)
    return recorded


def dataset_stats(dataset: Path) -> dict[str, Any]:
    """The statistics (:func:`~demokit.datasets.tools.summary.dataset_stats`), plus per skill."""
    import numpy as np

    with open_dataset(dataset) as reader:
        stats = store_stats(reader)
        infos = list(reader.episodes)
    per_skill: dict[str, dict[str, float]] = {}
    skills = [e.metadata.extra.get("skill") for e in infos]
    for level in sorted({k for k in skills if k is not None}):
        chosen = [e for e, k in zip(infos, skills, strict=True) if k == level]
        per_skill[f"{float(level):g}"] = {
            "episodes": len(chosen),
            "proxy_mean": float(np.mean([e.proxy_return for e in chosen])),
            "true_mean": float(np.mean([e.true_return for e in chosen])),
        }
    stats["per_skill"] = per_skill
    return stats


def skill_table(stats: Mapping[str, Any]) -> Any:
    """Mean returns per scripted skill level, as a :class:`rich.table.Table`."""
    t = Table(title="mean returns per demonstrator skill")
    for col in ("skill", "episodes", "proxy return U", "true return U*"):
        t.add_column(col, justify="right")
    for level, d in stats["per_skill"].items():
        t.add_row(level, str(d["episodes"]), f"{d['proxy_mean']:.4g}", f"{d['true_mean']:.4g}")
    return t


@dataclass(frozen=True)
class DemoConfig:
    """The options of ``demokit demo`` (and ``python -m demokit.demo``)."""

    task: str = setting("mountaincar-rr", help="mountaincar-rr, hopper-rr or pinball-rr.")
    out: Path = setting(Path("demo-out"), help="Output folder; each task writes OUT/<task>/.")
    workers: int | None = setting(None, help="Parallel sweep workers.", shown="one per CPU")


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m demokit.demo --task mountaincar-rr --out demo-out`` (``demokit demo``'s
    options, :class:`DemoConfig`, without the command line's other commands)."""
    parser = argparse.ArgumentParser(
        prog="python -m demokit.demo", description=__doc__.split("\n")[0]
    )
    for name, kind in (("task", str), ("out", Path), ("workers", int)):
        field = field_of(DemoConfig, name)
        parser.add_argument(
            f"--{name}", default=field.default, type=kind, help=field.metadata["help"]
        )
    args = parser.parse_args(argv)
    try:
        with sigterm_as_interrupt():  # SIGTERM (timeout, Slurm) cleans up as Ctrl-C does
            run_demo(args.task, args.out, args.workers)
    except DemokitError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:
        how = "terminated (SIGTERM)" if isinstance(exc, Terminated) else "interrupted"
        print(f"{how}; run again to resume", file=sys.stderr)
        return exit_status(exc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
