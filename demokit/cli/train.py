"""Commands that train and measure: fit, eval, baseline, sweep, report, reproduce, optimum."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Any

import typer

from demokit.cli._app import DeviceOption, app, examples, key_values
from demokit.training.evaluate import EVAL_SEED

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
    dataset: Annotated[Path, typer.Argument(help="The demonstrations (mcap folder or .h5 file).")],
    q: Annotated[
        list[float] | None,
        typer.Option(
            "--q",
            metavar="<float>",
            help="Leniency: keep the top q by proxy return (1 = the imitator); repeat it for "
            "more policies.",
            show_default="0.25",
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the split, the weights and the batches.")] = 0,
    out: Annotated[
        Path | None,
        typer.Option(
            help="Folder for the policy files.", show_default="policies/ next to the dataset"
        ),
    ] = None,
    rank_by: Annotated[
        str, typer.Option(help="Rank by the 'proxy' return, or by the 'true' one (diagnosis).")
    ] = "proxy",
    status: Annotated[
        list[str] | None,
        typer.Option(
            "--status",
            metavar="<str>",
            help="Episode statuses to rank and clone; repeat it (salvaged crash fragments are "
            "left out unless named).",
            show_default="complete, ended_by_operator",
        ),
    ] = None,
    act: Annotated[
        str | None,
        typer.Option(
            help="How the policy acts: expected, argmax or sample.",
            show_default="expected on Hopper-RR, sample on Mountain Car-RR, else argmax",
        ),
    ] = None,
    epochs: Annotated[
        int | None,
        typer.Option(
            help="Most passes over the selected steps.", show_default="Hopper-RR: 20; else none"
        ),
    ] = None,
    steps: Annotated[
        int | None,
        typer.Option(
            help="Most updates (the budget; training stops sooner when the validation loss "
            "stops improving); overrides --epochs.",
            show_default="Mountain Car-RR: 5000; Pinball: 10000",
        ),
    ] = None,
    batch_size: Annotated[
        int | None,
        typer.Option(
            help="Steps per update.",
            show_default="4096 on Mountain Car-RR, 256 on Hopper-RR, 512 on Pinball",
        ),
    ] = None,
    lr: Annotated[
        float | None,
        typer.Option(help="Adam learning rate.", show_default="1e-2 on Mountain Car-RR, else 1e-3"),
    ] = None,
    hidden: Annotated[
        str | None,
        typer.Option(
            help="Hidden layer sizes, e.g. 20,20 (Pinball: the linear layer's width).",
            show_default="20,20; Pinball: 512",
        ),
    ] = None,
    val_fraction: Annotated[
        float,
        typer.Option(help="Share of each selected episode's steps held out for validation."),
    ] = 0.1,
    patience: Annotated[
        int | None,
        typer.Option(
            help="Validation checks without improvement before stopping.",
            show_default="10 on Mountain Car-RR, else 5",
        ),
    ] = None,
    refit: Annotated[
        bool | None,
        typer.Option(
            "--refit/--no-refit",
            help="After stopping, train again on every selected step (held-out ones "
            "included) for as many updates.",
            show_default="on for Mountain Car-RR",
        ),
    ] = None,
    reference_episodes: Annotated[
        int | None,
        typer.Option(
            help="Episodes of the scripted demonstrator behind each selection's luck-free "
            "reference (0: none).",
            show_default="100; Hopper-RR: 50; Pinball: 4",
        ),
    ] = None,
    max_memory_mb: Annotated[
        float, typer.Option(help="Above this, training steps are streamed from the store.")
    ] = 2048,
    threads: Annotated[int | None, typer.Option(help="Torch threads.", show_default="1")] = None,
    verify: Annotated[
        bool,
        typer.Option("--verify/--no-verify", help="Check each episode's checksum as it is read."),
    ] = True,
    device: DeviceOption = "auto",
) -> None:
    """Rank a dataset by the proxy, keep the top q, clone it; one policy file per q.

    Each fit trains until its validation loss stops improving, within a budget
    of updates, and says where it stopped; beside each selection's mean it
    shows the luck-free reference (scripted data) or why there is none.
    """
    from demokit.training.fit import FitConfig, fit, summary_table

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
        qs=tuple(q) if q else (0.25,),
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
    )
    if status:
        cfg = dataclasses.replace(cfg, statuses=tuple(status))
    from rich.console import Console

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
    policies: Annotated[list[Path], typer.Argument(help="Policy files (.pt) to evaluate.")],
    episodes: Annotated[int, typer.Option(help="Episodes per policy.")] = 10,
    seed: Annotated[
        int, typer.Option(help="Seed of the first episode (then seed+1, ...).")
    ] = EVAL_SEED,
    max_steps: Annotated[
        int | None,
        typer.Option(help="Cut episodes after this many steps.", show_default="the task's limit"),
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the results as JSON instead of a table.")
    ] = False,
    video: Annotated[
        Path | None,
        typer.Option(help="Folder to write every episode to as <policy>-seed<seed>.mp4."),
    ] = None,
    device: DeviceOption = "auto",
) -> None:
    """Roll policies out on their task; report proxy, true and implicit returns."""
    from demokit.training.evaluate import EvalConfig, evaluate_many, results_table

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
        import json

        typer.echo(json.dumps([r.to_dict() for r in results], indent=1))
    else:
        from rich.console import Console

        Console().print(results_table(results))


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
    task: Annotated[str, typer.Argument(help="Task: mountaincar-rr, hopper-rr or pinball-rr.")],
    algo: Annotated[
        str | None,
        typer.Option(
            help="tileq, sarsa, ppo, dqn or rollout (sarsa is the paper's on mountaincar-rr, "
            "ppo on hopper-rr; rollout plans with the simulator, hopper-rr and pinball-rr).",
            show_default="tileq on mountaincar-rr, rollout on hopper-rr and pinball-rr",
        ),
    ] = None,
    steps: Annotated[
        int | None,
        typer.Option(
            help="Training budget in env steps (rollout: its preview episode's length).",
            show_default="tileq: 1500 episodes, SARSA: 200 episodes, PPO: 50000, DQN: 200000, "
            "rollout: 1000",
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Training seed.")] = 0,
    out: Annotated[
        Path | None,
        typer.Option(help="Policy file to write.", show_default="<task>-<algo>-s<seed>.pt"),
    ] = None,
    settings: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="<key=value>",
            help="A setting of the algorithm's own config (value read as JSON, else text), "
            "e.g. rollouts=8; repeat it.",
        ),
    ] = None,
    device: DeviceOption = "auto",
) -> None:
    """Train a proxy optimizer (Q-learning, SARSA, PPO, DQN, or a rollout planner) on the proxy."""
    from demokit.training.baselines import BaselineConfig, train_baseline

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
    dataset: Annotated[Path, typer.Argument(help="The demonstrations (mcap folder or .h5 file).")],
    q: Annotated[
        list[float] | None,
        typer.Option(
            "--q",
            metavar="<float>",
            help="A leniency to fit; repeat it.",
            show_default="1, 0.5, 0.25, 0.1, 0.01",
        ),
    ] = None,
    seeds: Annotated[int, typer.Option(help="Training seeds per method.")] = 5,
    baseline: Annotated[
        str,
        typer.Option(help="Proxy optimizer: tileq, sarsa, ppo, dqn, auto (the task's) or none."),
    ] = "auto",
    baseline_steps: Annotated[
        int | None,
        typer.Option(
            help="The baseline's training budget in env steps.", show_default="the algorithm's"
        ),
    ] = None,
    episodes: Annotated[int, typer.Option(help="Evaluation episodes per policy.")] = 20,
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
    workers: Annotated[
        int | None, typer.Option(help="Parallel worker processes.", show_default="one per CPU")
    ] = None,
    ray: Annotated[
        str | None,
        typer.Option(help="Run on this Ray cluster ('auto': this machine's, else a local one)."),
    ] = None,
    out: Annotated[Path, typer.Option(help="Output folder; rerun to resume.")] = Path("sweep-out"),
    device: DeviceOption = "auto",
) -> None:
    """Fit and evaluate every (q, seed) and a proxy optimizer; write one results table."""
    from demokit.training.report import console, print_results
    from demokit.training.sweep import SweepConfig, sweep

    fit_options: dict[str, int] = {}
    if fit_epochs is not None:
        fit_options["epochs"] = fit_epochs
    if fit_steps is not None:
        fit_options["steps"] = fit_steps
    if reference_episodes is not None:
        fit_options["reference_episodes"] = reference_episodes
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
    results: Annotated[Path, typer.Argument(help="A sweep's results.json or its folder.")],
    dataset: Annotated[
        Path | None,
        typer.Option(help="Demonstrations for the proxy-vs-true plot.", show_default="the sweep's"),
    ] = None,
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("report"),
    proxy_optimum: Annotated[
        float | None,
        typer.Option(help="Draw this proxy return as 'proxy optimum' (see demokit optimum)."),
    ] = None,
) -> None:
    """Write plots (PNG), a markdown table and an HTML page for a sweep."""
    from demokit.training.report import ReportConfig, console, print_report, report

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
    tasks: Annotated[
        list[str],
        typer.Argument(help="Tasks to reproduce: mountaincar-rr, hopper-rr, pinball-rr (GPU)."),
    ],
    episodes: Annotated[
        int | None,
        typer.Option(help="Demonstrations per task.", show_default="the paper's: 901, 3835, 380"),
    ] = None,
    seeds: Annotated[int, typer.Option(help="Training seeds per method.")] = 5,
    q: Annotated[
        list[float] | None,
        typer.Option(
            "--q",
            metavar="<float>",
            help="A leniency to fit; repeat it.",
            show_default="1, 0.5, 0.25, 0.1, 0.01",
        ),
    ] = None,
    eval_episodes: Annotated[
        int | None,
        typer.Option(help="Evaluation episodes per policy.", show_default="20; Hopper-RR: 10"),
    ] = None,
    baseline_steps: Annotated[
        int | None,
        typer.Option(
            help="The optimizer's training budget.",
            show_default="the optimizer's",
        ),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(help="Parallel worker processes.", show_default="one per CPU"),
    ] = None,
    out: Annotated[Path, typer.Option(help="Output folder; rerun to resume.")] = Path(
        "reproduce-out"
    ),
    device: DeviceOption = "auto",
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
    from demokit.reproduce import PAPER_QS, ReproduceConfig, reproduce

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
    )
    reproduce(cfg)


def _search_optimum_table(d: dict[str, Any]) -> Any:
    """``demokit optimum hopper-rr``'s table: the floor, both budgets, convergence, time."""
    from demokit._tables import Table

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
    ),
)
def optimum_cmd(
    task: Annotated[
        str,
        typer.Argument(help="Task: mountaincar-rr (dynamic program) or hopper-rr (search)."),
    ],
    grid: Annotated[
        int, typer.Option(help="Mountain Car-RR: grid nodes per axis (position and velocity).")
    ] = 601,
    episodes: Annotated[
        int | None,
        typer.Option(
            help="Rollouts in the task that measure it.",
            show_default="100 (Mountain Car-RR), 10 (Hopper-RR)",
        ),
    ] = None,
    seed: Annotated[
        int, typer.Option(help="Seed of the first rollout (then seed+1, ...).")
    ] = EVAL_SEED,
    rollouts: Annotated[
        int,
        typer.Option(help="Hopper-RR: candidate plans a decision (run again at twice this)."),
    ] = 32,
    decision_steps: Annotated[
        int, typer.Option(help="Hopper-RR: env steps between the search's decisions.")
    ] = 2,
    actions: Annotated[
        str,
        typer.Option(help="Hopper-RR: search the 27 discrete actions or the torque box."),
    ] = "discrete",
    out: Annotated[
        Path | None,
        typer.Option(help="Write the optimal policy here (.pt; it plays in demokit eval)."),
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the result as JSON instead of a table.")
    ] = False,
) -> None:
    """The proxy-optimal policy (dynamic program or search), and its proxy and true return."""
    from demokit.training.optimum import OptimumConfig, SearchOptimumResult, optimum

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
    )
    res = optimum(cfg, progress=not as_json)
    d = res.to_dict()
    if as_json:
        import json

        typer.echo(json.dumps(d, indent=1))
        return
    from demokit._tables import Table
    from demokit.training.report import console

    if isinstance(res, SearchOptimumResult):
        console().print(_search_optimum_table(d))
        if res.path is not None:
            typer.echo(f"wrote {res.path}; play it with: demokit eval {res.path}")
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
