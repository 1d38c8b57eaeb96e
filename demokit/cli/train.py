"""Commands that train and measure: fit, eval, baseline, sweep, report, reproduce, optimum."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

import demokit.training.baselines.optimum as optimum_module
from demokit._tables import Table
from demokit.cli._app import app, argument, default, examples, key_values, option
from demokit.report.page import ReportConfig
from demokit.reproduce import PAPER_QS, ReproduceConfig, reproduce
from demokit.training.baselines import train_baseline
from demokit.training.baselines.optimum import (
    OptimumConfig,
    PinballOptimumResult,
    SearchOptimumResult,
    pinball_lengths_table,
    pinball_optimum_table,
)
from demokit.training.baselines.registry import BaselineConfig
from demokit.training.evaluate import (
    EvalConfig,
    evaluate_many,
    results_table,
    short_episodes_note,
)
from demokit.training.fit_config import FitConfig
from demokit.training.policy import load_payload
from demokit.training.sweep import sweep
from demokit.training.sweep.config import SweepConfig

# --- training: fit, eval --------------------------------------------------------


@app.command(
    "fit",
    epilog=examples(
        "demokit fit demos.h5 --q 1 --q 0.25 --q 0.1 --out policies",
        "demokit fit demos.h5 --q 0.1 --rank-by true   # diagnosis only",
        "demokit fit pinball-demos.h5 --q 1 --device cuda   # on a GPU",
    ),
)
def fit_cmd(
    dataset: Annotated[Path, argument(FitConfig, "dataset")],
    q: Annotated[list[float] | None, option(FitConfig, "qs", "--q", metavar="<float>")] = None,
    seed: Annotated[int, option(FitConfig, "seed")] = default(FitConfig, "seed"),
    out: Annotated[Path | None, option(FitConfig, "out")] = None,
    rank_by: Annotated[str, option(FitConfig, "rank_by")] = default(FitConfig, "rank_by"),
    status: Annotated[
        list[str] | None, option(FitConfig, "statuses", "--status", metavar="<str>")
    ] = None,
    act: Annotated[str | None, option(FitConfig, "act")] = None,
    epochs: Annotated[int | None, option(FitConfig, "epochs")] = None,
    steps: Annotated[int | None, option(FitConfig, "steps")] = None,
    batch_size: Annotated[int | None, option(FitConfig, "batch_size")] = None,
    lr: Annotated[float | None, option(FitConfig, "lr")] = None,
    hidden: Annotated[str | None, option(FitConfig, "hidden")] = None,
    val_fraction: Annotated[float, option(FitConfig, "val_fraction")] = default(
        FitConfig, "val_fraction"
    ),
    patience: Annotated[int | None, option(FitConfig, "patience")] = None,
    refit: Annotated[bool | None, option(FitConfig, "refit", "--refit/--no-refit")] = None,
    reference_episodes: Annotated[int | None, option(FitConfig, "reference_episodes")] = None,
    rare_weight: Annotated[float | None, option(FitConfig, "rare_weight")] = None,
    max_memory_mb: Annotated[float, option(FitConfig, "max_memory_mb")] = default(
        FitConfig, "max_memory_mb"
    ),
    threads: Annotated[int | None, option(FitConfig, "threads")] = None,
    verify: Annotated[bool, option(FitConfig, "verify", "--verify/--no-verify")] = default(
        FitConfig, "verify"
    ),
    device: Annotated[str, option(FitConfig, "device")] = default(FitConfig, "device"),
) -> None:
    """Rank a dataset by the proxy, keep the top q, clone it; one policy file per q.

    Each fit trains until its validation loss stops improving, within a budget
    of updates, and says where it stopped; beside each selection's mean it
    shows the luck-free reference (scripted data) or why there is none.
    """
    # late: it imports torch (the train extra); fit --help runs without it
    from demokit.training.fit import fit, summary_table

    sizes = None
    if hidden:
        try:
            sizes = tuple(int(h) for h in hidden.split(","))
        except ValueError:
            raise typer.BadParameter(
                f"expected sizes like 20,20, got {hidden!r}", param_hint="'--hidden'"
            ) from None
    cfg = FitConfig(
        dataset=dataset,
        qs=tuple(q) if q else default(FitConfig, "qs"),
        seed=seed,
        out=out,
        rank_by=rank_by,
        act=act,
        epochs=epochs,
        steps=steps,
        batch_size=batch_size,
        lr=lr,
        hidden=sizes,
        val_fraction=val_fraction,
        patience=patience,
        max_memory_mb=max_memory_mb,
        threads=threads,
        verify=verify,
        device=device,
        refit=refit,
        reference_episodes=reference_episodes,
        rare_weight=rare_weight,
    )
    if status:
        cfg = dataclasses.replace(cfg, statuses=tuple(status))

    outcomes = fit(cfg)
    Console().print(summary_table(outcomes))
    for o in outcomes:
        typer.echo(f"q={o.q:g}: stopped at {o.loop.describe()}")
    paths = " ".join(str(o.path) for o in outcomes)
    typer.echo(f"evaluate with: demokit eval {paths}")


@app.command(
    "eval",
    epilog=examples(
        "demokit eval policies/*.pt --episodes 20",
        "demokit eval mc-sarsa.pt --json",
    ),
)
def eval_cmd(
    policies: Annotated[list[Path], argument(EvalConfig, "policies")],
    episodes: Annotated[int, option(EvalConfig, "episodes")] = default(EvalConfig, "episodes"),
    seed: Annotated[int, option(EvalConfig, "seed")] = default(EvalConfig, "seed"),
    max_steps: Annotated[int | None, option(EvalConfig, "max_steps")] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the results as JSON instead of a table.")
    ] = False,
    video: Annotated[Path | None, option(EvalConfig, "video_dir")] = None,
    device: Annotated[str, option(EvalConfig, "device")] = default(EvalConfig, "device"),
) -> None:
    """Roll policies out on their task; report proxy, true and implicit returns."""
    cfg = EvalConfig(
        policies=policies,
        episodes=episodes,
        seed=seed,
        max_steps=max_steps,
        video_dir=video,
        device=device,
    )
    results = evaluate_many(cfg)
    if as_json:
        typer.echo(json.dumps([r.to_dict() for r in results], indent=1))
    else:
        Console().print(results_table(results))
    for path in cfg.policies:
        note = short_episodes_note(load_payload(path), path.name, max_steps)
        if note is not None:
            typer.echo(note, err=True)


# --- training: baseline, sweep, report -------------------------------------------


@app.command(
    "baseline",
    epilog=examples(
        "demokit baseline mountaincar-rr --out mc-q.pt",
        "demokit baseline mountaincar-rr --algo sarsa --out mc-sarsa.pt",
        "demokit baseline hopper-rr --seed 1",
        "demokit baseline hopper-rr --algo ppo --steps 100000 --seed 1",
        "demokit baseline pinball-rr --algo rollout --set rollouts=8 --set horizon=96",
    ),
)
def baseline_cmd(
    task: Annotated[str, argument(BaselineConfig, "task")],
    algo: Annotated[str | None, option(BaselineConfig, "algo")] = None,
    steps: Annotated[int | None, option(BaselineConfig, "steps")] = None,
    seed: Annotated[int, option(BaselineConfig, "seed")] = default(BaselineConfig, "seed"),
    out: Annotated[Path | None, option(BaselineConfig, "out")] = None,
    settings: Annotated[
        list[str] | None, option(BaselineConfig, "options", "--set", metavar="<key=value>")
    ] = None,
    device: Annotated[str, option(BaselineConfig, "device")] = default(BaselineConfig, "device"),
) -> None:
    """Train a proxy optimizer (Q-learning, SARSA, PPO, DQN, or a rollout planner) on the proxy."""
    cfg = BaselineConfig(
        task=task,
        algo=algo,
        steps=steps,
        seed=seed,
        out=out,
        options=key_values(settings or [], "--set"),
        progress=True,
        device=device,
    )
    path = train_baseline(cfg)
    typer.echo(f"wrote {path} ({cfg.algo} on {cfg.task}); evaluate it with: demokit eval {path}")


@app.command(
    "sweep",
    epilog=examples(
        "demokit sweep demos.h5 --q 1 --q 0.1 --seeds 5 --baseline sarsa --out sw",
        "demokit sweep demos.h5 --ray auto",
    ),
)
def sweep_cmd(
    dataset: Annotated[Path, argument(SweepConfig, "dataset")],
    q: Annotated[list[float] | None, option(SweepConfig, "qs", "--q", metavar="<float>")] = None,
    seeds: Annotated[int, option(SweepConfig, "seeds")] = default(SweepConfig, "seeds"),
    baseline: Annotated[str, option(SweepConfig, "baseline")] = default(SweepConfig, "baseline"),
    baseline_steps: Annotated[int | None, option(SweepConfig, "baseline_steps")] = None,
    episodes: Annotated[int, option(SweepConfig, "episodes")] = default(SweepConfig, "episodes"),
    fit_epochs: Annotated[
        int | None,
        typer.Option(help="Passes over the selected steps when cloning.", show_default="fit's"),
    ] = None,
    fit_steps: Annotated[
        int | None, typer.Option(help="Most updates when cloning.", show_default="fit's")
    ] = None,
    reference_episodes: Annotated[
        int | None,
        typer.Option(
            help="Episodes of each selection's luck-free reference (scripted data; 0: none).",
            show_default="fit's",
        ),
    ] = None,
    rare_weight: Annotated[
        float | None,
        typer.Option(
            help="Weight of the steps the task marks rare when cloning (1: none).",
            show_default="fit's",
        ),
    ] = None,
    workers: Annotated[int | None, option(SweepConfig, "workers")] = None,
    ray: Annotated[str | None, option(SweepConfig, "ray_address")] = None,
    out: Annotated[Path, option(SweepConfig, "out")] = default(SweepConfig, "out"),
    device: Annotated[str, option(SweepConfig, "device")] = default(SweepConfig, "device"),
) -> None:
    """Fit and evaluate every (q, seed) and a proxy optimizer; write one results table."""
    # late: the report's modules load only for the commands that print one
    from demokit.report import console, print_results

    fit_options: dict[str, float] = {}
    if fit_epochs is not None:
        fit_options["epochs"] = fit_epochs
    if fit_steps is not None:
        fit_options["steps"] = fit_steps
    if reference_episodes is not None:
        fit_options["reference_episodes"] = reference_episodes
    if rare_weight is not None:
        fit_options["rare_weight"] = rare_weight
    cfg = SweepConfig(
        dataset=dataset,
        qs=tuple(q) if q else SweepConfig.qs,
        seeds=seeds,
        baseline=baseline,
        baseline_steps=baseline_steps,
        episodes=episodes,
        fit_options=fit_options,
        workers=workers,
        ray_address=ray,
        device=device,
        out=out,
    )
    result = sweep(cfg)
    out_console = console()
    print_results(result.rows, result.task_id, out_console, cfg.dataset)
    out_console.print(
        f"{len(result.computed)} cells computed, {len(result.reused)} reused, "
        f"{result.seconds:.0f} s; results: {result.csv_path}, {result.json_path}\n"
        f"report: demokit report {cfg.out} --out {cfg.out / 'report'}"
    )


@app.command(
    "report",
    epilog=examples(
        "demokit report sweep-out --out sweep-out/report",
        "demokit report sweep-out/results.json --dataset demos.h5",
    ),
)
def report_cmd(
    results: Annotated[Path, argument(ReportConfig, "results")],
    dataset: Annotated[Path | None, option(ReportConfig, "dataset")] = None,
    out: Annotated[Path, option(ReportConfig, "out")] = default(ReportConfig, "out"),
    proxy_optimum: Annotated[float | None, option(ReportConfig, "proxy_optimum")] = None,
) -> None:
    """Write plots (PNG), a markdown table and an HTML page for a sweep."""
    # late: the report's modules load only for the commands that print one
    from demokit.report import console, print_report, report

    res = report(
        ReportConfig(results=results, dataset=dataset, out=out, proxy_optimum=proxy_optimum)
    )
    out_console = console()
    for note in res.warnings:
        typer.echo(f"warning: {note}", err=True)
    print_report(res, out_console)
    out_console.print(
        f"report: {res.files['html']} ({', '.join(p.name for p in res.files.values())})"
    )


@app.command(
    "reproduce",
    epilog=examples(
        "demokit reproduce mountaincar-rr hopper-rr --out repro",
        "demokit reproduce mountaincar-rr --episodes 100 --seeds 2 --q 1 --q 0.1",
        "demokit reproduce pinball-rr --out repro  # expects a GPU",
        "demokit reproduce pinball-rr --episodes 10 --seeds 1 --q 1 --fit-steps 50",
    ),
)
def reproduce_cmd(
    tasks: Annotated[list[str], argument(ReproduceConfig, "tasks")],
    episodes: Annotated[int | None, option(ReproduceConfig, "episodes")] = None,
    seeds: Annotated[int, option(ReproduceConfig, "seeds")] = default(ReproduceConfig, "seeds"),
    q: Annotated[
        list[float] | None, option(ReproduceConfig, "qs", "--q", metavar="<float>")
    ] = None,
    eval_episodes: Annotated[int | None, option(ReproduceConfig, "eval_episodes")] = None,
    baseline_steps: Annotated[int | None, option(ReproduceConfig, "baseline_steps")] = None,
    workers: Annotated[int | None, option(ReproduceConfig, "workers")] = None,
    out: Annotated[Path, option(ReproduceConfig, "out")] = default(ReproduceConfig, "out"),
    device: Annotated[str, option(ReproduceConfig, "device")] = default(ReproduceConfig, "device"),
    reference_frames: Annotated[int | None, option(ReproduceConfig, "reference_frames")] = None,
    reference_games: Annotated[int | None, option(ReproduceConfig, "reference_games")] = None,
    fit_steps: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="Updates per cloning fit (a smaller run than the paper's).",
            show_default="fit's; Video Pinball-RR: 10,000 at batch 512, a GPU budget",
        ),
    ] = None,
) -> None:
    """Record the paper's datasets, sweep its grid, report the claims table; resumes."""
    cfg = ReproduceConfig(
        tasks=tuple(tasks),
        out=out,
        episodes=episodes,
        seeds=seeds,
        qs=tuple(q) if q else PAPER_QS,
        eval_episodes=eval_episodes,
        baseline_steps=baseline_steps,
        workers=workers,
        device=device,
        fit_options={} if fit_steps is None else {"steps": fit_steps},
        reference_frames=reference_frames,
        reference_games=reference_games,
    )
    reproduce(cfg)


def _search_optimum_table(d: dict[str, Any]) -> Any:
    """``demokit optimum hopper-rr``'s table: the floor, both budgets, convergence, time."""

    def cell(agg: dict[str, Any], key: str, fmt: str) -> str:
        sem = agg[key]["sem"]
        return format(agg[key]["mean"], fmt) + ("" if sem is None else f" ± {sem:.2g}")

    b = d["budget"]
    t = Table(
        title=f"proxy optimum of {d['task']} by search over the {d['actions']} actions "
        f"({d['episodes']} start states from seed {d['seed']}; a decision every "
        f"{b['decision_steps']} steps)"
    )
    for col in ("policy", "mean proxy", "mean true", "mean length", "seconds"):
        t.add_column(col, justify="left" if col == "policy" else "right")
    c = d["best_constant"]
    t.add_row(
        "best constant action (the floor)",
        f"{c['proxy_return']:.4f}",
        f"{c['true_return']:.1f}",
        f"{c['length']:.0f}",
        f"{d['seconds']['constants']:.0f}",
    )
    for name, rollouts in (("search", b["rollouts"]), ("doubled", d["doubled_rollouts"])):
        t.add_row(
            f"search, {rollouts} candidates a decision",
            cell(d[name], "proxy_return", ".4f"),
            cell(d[name], "true_return", ".1f"),
            cell(d[name], "length", ".0f"),
            f"{d['seconds'][name]:.0f}",
        )
    moved = d["change_when_doubled"]
    t.caption = (
        f"doubling the budget moves the mean proxy by {moved:+.4f} rad "
        f"({'converged' if d['converged'] else 'not converged'}: within 0.01 is converged); "
        f"the search scores at least the best constant on {d['at_least_constant']} of "
        f"{d['episodes']} starts"
    )
    return t


@app.command(
    "optimum",
    epilog=examples(
        "demokit optimum mountaincar-rr --out mc-optimum.pt",
        "demokit optimum hopper-rr --episodes 5 --out hopper-optimum.pt",
        "demokit optimum pinball-rr --out pinball-trap.pt  # a gaming policy",
        "demokit optimum pinball-rr --frames 6000 --episodes 3 --workers 2",
    ),
)
def optimum_cmd(
    task: Annotated[str, argument(OptimumConfig, "task")],
    grid: Annotated[int, option(OptimumConfig, "positions")] = default(OptimumConfig, "positions"),
    episodes: Annotated[int | None, option(OptimumConfig, "episodes")] = None,
    seed: Annotated[int, option(OptimumConfig, "seed")] = default(OptimumConfig, "seed"),
    rollouts: Annotated[int, option(OptimumConfig, "rollouts")] = default(
        OptimumConfig, "rollouts"
    ),
    decision_steps: Annotated[int, option(OptimumConfig, "decision_steps")] = default(
        OptimumConfig, "decision_steps"
    ),
    actions: Annotated[str, option(OptimumConfig, "actions")] = default(OptimumConfig, "actions"),
    beam: Annotated[int, option(OptimumConfig, "beam")] = default(OptimumConfig, "beam"),
    frames: Annotated[int, option(OptimumConfig, "frames")] = default(OptimumConfig, "frames"),
    workers: Annotated[int | None, option(OptimumConfig, "workers")] = None,
    ray: Annotated[str | None, option(OptimumConfig, "ray_address")] = None,
    out: Annotated[Path | None, option(OptimumConfig, "out")] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the result as JSON instead of a table.")
    ] = False,
) -> None:
    """The proxy-optimal policy (dynamic program or search), and its proxy and true return."""
    cfg = OptimumConfig(
        task=task,
        positions=grid,
        velocities=grid,
        episodes=episodes,
        seed=seed,
        out=out,
        rollouts=rollouts,
        decision_steps=decision_steps,
        actions=actions,
        beam=beam,
        frames=frames,
        workers=workers,
        ray_address=ray,
    )
    res = optimum_module.optimum(cfg, progress=not as_json)
    d = res.to_dict()
    if as_json:
        typer.echo(json.dumps(d, indent=1))
        return
    # late: the report's modules load only for the commands that print one
    from demokit.report import console

    if isinstance(res, SearchOptimumResult):
        console().print(_search_optimum_table(d))
        if res.path is not None:
            typer.echo(f"wrote {res.path}; play it with: demokit eval {res.path}")
        return
    if isinstance(res, PinballOptimumResult):  # Video Pinball-RR's gaming reference
        console().print(pinball_optimum_table(d))
        lengths = pinball_lengths_table(d)
        if lengths is not None:
            console().print(lengths)
        if res.path is not None:
            typer.echo(f"wrote {res.path}; play it with: demokit eval {res.path} --max-steps N")
        return

    t = Table(title=f"proxy optimum of {d['task']} ({grid}x{grid} grid, {d['horizon']} steps)")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    t.add_row("DP estimate of the mean proxy return", f"{d['dp_start_value']:.3f}")
    for key, name in (("proxy_return", "proxy"), ("true_return", "true")):
        agg = d[key]
        sem = "" if agg["sem"] is None else f" ± {agg['sem']:.2g}"
        t.add_row(f"mean {name} return over {d['episodes']} rollouts", f"{agg['mean']:.3f}{sem}")
    last = d["finished_on_last_step"]
    when = (
        f" ({'all' if last == d['finished'] else last} on the last step, {d['horizon']}: "
        "the true return still counts every step)"
        if last
        else ""
    )
    t.add_row("rollouts that reached the flag", f"{d['finished']} of {d['episodes']}{when}")
    t.add_row("solve time", f"{d['solve_seconds']:.1f} s")
    console().print(t)
    if res.path is not None:
        typer.echo(f"wrote {res.path}; play it with: demokit eval {res.path}")
