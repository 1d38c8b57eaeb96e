"""The ``demokit`` command line: parse, build a config, call the library.

Nothing else happens here. Every :class:`~demokit.errors.DemokitError` is
printed as one line on stderr with exit status 1, never as a traceback.
Imports of heavy modules happen inside the commands, so ``demokit --help``
stays fast.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Annotated

import typer

from demokit import __version__
from demokit.errors import DemokitError

app = typer.Typer(
    name="demokit",
    help="Human demonstrations with a proxy and a true reward: record, import, rank, fit.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"demokit {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version."),
    ] = False,
) -> None:
    """demokit: demonstrations with more than one reward."""


# --- datasets: stats, convert, verify ------------------------------------------


@app.command("stats")
def stats_cmd(
    path: Annotated[Path, typer.Argument(help="A dataset: an mcap directory or a .h5 file.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Episodes, steps, operators, sources; length and return summaries; proxy/true correlation."""
    import json

    from demokit.datasets import open_dataset
    from demokit.datasets.stats import dataset_stats, format_stats

    with open_dataset(path) as ds:
        stats = dataset_stats(ds)
    typer.echo(json.dumps(stats) if as_json else format_stats(stats))


@app.command("convert")
def convert_cmd(
    src: Annotated[Path, typer.Argument(help="The dataset to copy.")],
    dst: Annotated[Path, typer.Argument(help="The new dataset (.h5/.hdf5 for hdf5).")],
    fmt: Annotated[
        str | None,
        typer.Option("--format", help="mcap or hdf5 (default: from DST's suffix)."),
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace DST if it exists.")] = False,
) -> None:
    """Copy a dataset into the other backend, losslessly (checked before DST appears)."""
    from demokit._progress import make_progress
    from demokit.datasets.convert import ConvertConfig, convert

    config = ConvertConfig(src=src, dst=dst, backend=fmt, force=force)
    with make_progress(transient=True) as bar:
        task = bar.add_task("converting", total=None, status="")
        result = convert(config, lambda done, total: bar.update(task, completed=done, total=total))
    typer.echo(
        f"converted {result.episodes} episodes ({result.steps} steps) to {result.dst} "
        f"({result.backend}), fingerprint {result.fingerprint}"
    )


@app.command("verify")
def verify_cmd(
    path: Annotated[Path, typer.Argument(help="A dataset: an mcap directory or a .h5 file.")],
) -> None:
    """Recompute every checksum; report truncated files, interrupted and damaged episodes."""
    from demokit._progress import make_progress
    from demokit.datasets.verify import format_report, verify_dataset

    with make_progress(transient=True) as bar:
        task = bar.add_task("verifying", total=None, status="")
        report = verify_dataset(
            path, lambda done, total: bar.update(task, completed=done, total=total)
        )
    typer.echo(format_report(report))
    if not report.ok:
        raise typer.Exit(1)


# --- envs: tasks ----------------------------------------------------------------


def _task_keys(task_id: str) -> str:
    """The task's default key map in one line, or a pointer to the recorder."""
    try:
        from demokit.recorder.keymaps import default_keymap
    except ImportError:
        return "see the recorder (demokit record --help)"
    return default_keymap(task_id).describe()


@app.command("tasks")
def tasks_command(
    task: Annotated[
        str | None, typer.Argument(help="Show one task (id, short name or class-like name).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """List the tasks: proxy and true rewards, action spaces, default key maps."""
    import json

    from demokit.envs import TASKS, resolve_task

    specs = [resolve_task(task)] if task else list(TASKS)
    rows = [{**spec.describe(), "keys": _task_keys(spec.id)} for spec in specs]
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title="demokit tasks", show_lines=True)
    for column in ("task", "proxy reward U", "true reward U*", "actions", "default keys", "fps"):
        table.add_column(column, overflow="fold")
    for row in rows:
        table.add_row(
            f"{row['short_name']}\n{row['id']}\nbase {row['base']}",
            row["proxy"],
            row["true"],
            row["actions"],
            row["keys"],
            str(row["default_fps"]),
        )
    Console().print(table)


# --- recorder: record -----------------------------------------------------------


@app.command("record")
def record_cmd(
    task: Annotated[str, typer.Argument(help="Task id or short name, e.g. mountaincar-rr.")],
    out: Annotated[
        Path | None,
        typer.Option(help="Dataset to write or append to (default <task>-demos; .h5 = hdf5)."),
    ] = None,
    episodes: Annotated[int, typer.Option(help="Episodes to store.")] = 1,
    operator: Annotated[
        str | None, typer.Option(help="Who plays (default: login name, or scripted:<name>).")
    ] = None,
    agent: Annotated[
        str, typer.Option(help="human (pygame window) or scripted (headless).")
    ] = "human",
    fps: Annotated[
        float | None,
        typer.Option(help="Target frame rate (default: the task's; scripted: uncapped; 0 = off)."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the first episode (then seed+1, ...).")] = 0,
    fmt: Annotated[
        str | None, typer.Option("--format", help="mcap or hdf5 (default: from the path).")
    ] = None,
    keymap: Annotated[
        Path | None, typer.Option(help="TOML or JSON file rebinding keys (human only).")
    ] = None,
    skill: Annotated[
        float, typer.Option(help="Scripted skill in [0, 1]; 1 = deterministic, no noise.")
    ] = 0.7,
    max_steps: Annotated[
        int | None, typer.Option(help="Cap steps per episode (scripted Pinball: 3000).")
    ] = None,
    on_quit: Annotated[
        str,
        typer.Option(help="Ending mid-episode: discard it, or keep it (ended_by_operator)."),
    ] = "discard",
) -> None:
    """Play a task at the keyboard (or run a scripted demonstrator) and store every step."""
    from demokit.recorder.record import RecordConfig, record

    config = RecordConfig(
        task=task, out=out, episodes=episodes, operator=operator, agent=agent, fps=fps,
        seed=seed, format=fmt, keymap=keymap, skill=skill, max_steps=max_steps,
        on_quit=on_quit, progress=agent == "scripted",
    )  # fmt: skip
    infos = record(config)
    kept = sum(i.metadata.status == "complete" for i in infos)
    typer.echo(
        f"stored {len(infos)} episodes ({kept} complete, "
        f"{sum(i.length for i in infos)} steps) in {config.out_path()} ({config.backend()})"
    )


# --- datasets.agc: import-agc ---------------------------------------------------


@app.command("import-agc")
def import_agc_command(
    root: Annotated[
        str, typer.Argument(help="A release folder (trajectories/, screens/) or folders of them.")
    ],
    game: Annotated[
        str, typer.Option(help="Game folder: pinball, spaceinvaders, qbert, mspacman, revenge.")
    ] = "pinball",
    out: Annotated[
        str | None, typer.Option(help="Dataset to write (default agc-<game>; .h5 = hdf5).")
    ] = None,
    strict: Annotated[
        bool, typer.Option("--strict", help="Stop at the first problem instead of skipping.")
    ] = False,
    max_frames: Annotated[
        int | None, typer.Option(help="Keep at most N rows of each trajectory.")
    ] = None,
    min_score: Annotated[
        float | None, typer.Option(help="Import only trajectories with a final score >= S.")
    ] = None,
    only_terminal: Annotated[
        bool, typer.Option("--only-terminal", help="Import only trajectories that end the game.")
    ] = False,
    palette: Annotated[
        str | None,
        typer.Option(help="ale: map colours to the emulator's (pinball default); keep: as stored."),
    ] = None,
    workers: Annotated[
        int | None, typer.Option(help="Processes decoding screens (default: cores available).")
    ] = None,
    bumper_penalty: Annotated[
        float | None, typer.Option(help="λ of Video Pinball's true reward (default: the task's).")
    ] = None,
    all_rows: Annotated[
        bool, typer.Option("--all", help="List imported trajectories in the table too.")
    ] = False,
) -> None:
    """Import Atari Grand Challenge trajectories into a dataset, checked, with both rewards."""
    from pathlib import Path

    from rich.console import Console

    from demokit._progress import make_progress
    from demokit.datasets.agc import ImportConfig, import_agc

    config = ImportConfig(
        root=Path(root),
        game=game,
        out=Path(out) if out else None,
        strict=strict,
        max_frames=max_frames,
        min_score=min_score,
        only_terminal=only_terminal,
        palette=palette,
        workers=workers,
        bumper_penalty=bumper_penalty,
    )
    with make_progress(transient=True) as bar:
        task = bar.add_task(f"importing {config.game} (frames)", total=None, status="")
        report = import_agc(config, lambda done, n: bar.update(task, completed=done, total=n))
    Console().print(report.table(all_rows=all_rows))


# --- training: fit, eval --------------------------------------------------------


@app.command("fit")
def fit_cmd(
    dataset: Annotated[Path, typer.Argument(help="The demonstrations (mcap folder or .h5 file).")],
    q: Annotated[
        list[float] | None,
        typer.Option(
            "--q",
            help="Leniency: keep the top q by proxy return; repeat for more "
            "policies (default 0.25; 1 is the imitator).",
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the split, the weights and the batches.")] = 0,
    out: Annotated[
        Path | None,
        typer.Option(help="Folder for the policy files (default: policies/ next to the dataset)."),
    ] = None,
    rank_by: Annotated[
        str, typer.Option(help="Rank by the 'proxy' return, or by the 'true' one (diagnosis).")
    ] = "proxy",
    status: Annotated[
        list[str] | None,
        typer.Option(
            "--status",
            help="Episode statuses to rank and clone; repeat it (default: complete and "
            "ended_by_operator, leaving out salvaged crash fragments).",
        ),
    ] = None,
    act: Annotated[
        str | None,
        typer.Option(
            help="How the policy acts: expected (Hopper default), argmax (default "
            "otherwise) or sample."
        ),
    ] = None,
    epochs: Annotated[int | None, typer.Option(help="Most passes over the selected steps.")] = None,
    steps: Annotated[
        int | None, typer.Option(help="Most updates; overrides --epochs (Pinball: 10000).")
    ] = None,
    batch_size: Annotated[
        int | None, typer.Option(help="Steps per update (default 256; Pinball 512).")
    ] = None,
    lr: Annotated[float | None, typer.Option(help="Adam learning rate (default 1e-3).")] = None,
    hidden: Annotated[
        str | None,
        typer.Option(help="Hidden layer sizes, e.g. 20,20 (Pinball: the linear width, 512)."),
    ] = None,
    val_fraction: Annotated[
        float, typer.Option(help="Share of the selected episodes held out for validation.")
    ] = 0.1,
    patience: Annotated[
        int | None, typer.Option(help="Validation checks without improvement before stopping.")
    ] = None,
    max_memory_mb: Annotated[
        float, typer.Option(help="Above this, training steps are streamed from the store.")
    ] = 2048,
    threads: Annotated[int | None, typer.Option(help="Torch threads.")] = None,
) -> None:
    """Rank a dataset by the proxy, keep the top q, clone it; one policy file per q."""
    from demokit.training.fit import FitConfig, fit_outcomes, summary_table

    sizes = None
    if hidden:
        try:
            sizes = tuple(int(h) for h in hidden.split(","))
        except ValueError:
            raise typer.BadParameter(f"expected sizes like 20,20, got {hidden!r}") from None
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
    )
    if status:
        cfg = dataclasses.replace(cfg, statuses=tuple(status))
    from rich.console import Console

    outcomes = fit_outcomes(cfg)
    Console().print(summary_table(outcomes))
    paths = " ".join(str(o.path) for o in outcomes)
    typer.echo(f"evaluate with: demokit eval {paths}")


@app.command("eval")
def eval_cmd(
    policies: Annotated[list[Path], typer.Argument(help="Policy files (.pt) to evaluate.")],
    episodes: Annotated[int, typer.Option(help="Episodes per policy.")] = 10,
    seed: Annotated[int, typer.Option(help="Seed of the first episode (then seed+1, ...).")] = 0,
    max_steps: Annotated[
        int | None, typer.Option(help="Cut episodes after this many steps.")
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the results as JSON instead of a table.")
    ] = False,
) -> None:
    """Roll policies out on their task; report proxy, true and implicit returns."""
    from demokit.training.evaluate import EvalConfig, evaluate_many, results_table

    cfg = EvalConfig(policies=policies, episodes=episodes, seed=seed, max_steps=max_steps)
    results = evaluate_many(cfg)
    if as_json:
        import json

        typer.echo(json.dumps([r.to_dict() for r in results], indent=1))
    else:
        from rich.console import Console

        Console().print(results_table(results))


# --- training: baseline, sweep, report -------------------------------------------


@app.command("baseline")
def baseline_cmd(
    task: Annotated[str, typer.Argument(help="Task: mountaincar-rr, hopper-rr or pinball-rr.")],
    algo: Annotated[
        str | None,
        typer.Option(help="sarsa, ppo or dqn (default: the paper's optimizer for the task)."),
    ] = None,
    steps: Annotated[
        int | None,
        typer.Option(
            help="Training budget in env steps (default: SARSA 200 episodes, PPO 50,000, "
            "DQN 200,000)."
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Training seed.")] = 0,
    out: Annotated[
        Path | None, typer.Option(help="Policy file to write (default: <task>-<algo>-s<seed>.pt).")
    ] = None,
) -> None:
    """Train a proxy optimizer (SARSA, PPO or DQN) on the task's proxy reward."""
    from demokit.training.baselines import BaselineConfig, train_baseline

    cfg = BaselineConfig(task=task, algo=algo, steps=steps, seed=seed, out=out, progress=True)
    path = train_baseline(cfg)
    typer.echo(f"wrote {path} ({cfg.algo} on {cfg.task}); evaluate it with: demokit eval {path}")


@app.command("sweep")
def sweep_cmd(
    dataset: Annotated[Path, typer.Argument(help="The demonstrations (mcap folder or .h5 file).")],
    q: Annotated[
        list[float] | None,
        typer.Option("--q", help="A leniency to fit; repeat it (default: 1 0.5 0.25 0.1 0.01)."),
    ] = None,
    seeds: Annotated[int, typer.Option(help="Training seeds per method.")] = 5,
    baseline: Annotated[
        str,
        typer.Option(help="Proxy optimizer: sarsa, ppo, dqn, auto (the task's) or none."),
    ] = "auto",
    baseline_steps: Annotated[
        int | None, typer.Option(help="The baseline's training budget in env steps.")
    ] = None,
    episodes: Annotated[int, typer.Option(help="Evaluation episodes per policy.")] = 20,
    fit_epochs: Annotated[
        int | None, typer.Option(help="Passes over the selected steps when cloning.")
    ] = None,
    fit_steps: Annotated[int | None, typer.Option(help="Most updates when cloning.")] = None,
    workers: Annotated[
        int | None, typer.Option(help="Parallel worker processes (default: one per CPU).")
    ] = None,
    ray: Annotated[
        str | None,
        typer.Option(help="Run on this Ray cluster ('auto': this machine's, else a local one)."),
    ] = None,
    out: Annotated[Path, typer.Option(help="Output folder; rerun to resume.")] = Path("sweep-out"),
) -> None:
    """Fit and evaluate every (q, seed) and a proxy optimizer; write one results table."""
    from demokit.training.report import console, print_results
    from demokit.training.sweep import SweepConfig, sweep

    fit_options: dict[str, int] = {}
    if fit_epochs is not None:
        fit_options["epochs"] = fit_epochs
    if fit_steps is not None:
        fit_options["steps"] = fit_steps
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
        out=out,
    )
    result = sweep(cfg)
    out_console = console()
    print_results(result.rows, result.task_id, out_console)
    out_console.print(
        f"{len(result.computed)} cells computed, {len(result.reused)} reused, "
        f"{result.seconds:.0f} s; results: {result.csv_path}, {result.json_path}\n"
        f"report: demokit report {cfg.out} --out {cfg.out / 'report'}"
    )


@app.command("report")
def report_cmd(
    results: Annotated[Path, typer.Argument(help="A sweep's results.json or its folder.")],
    dataset: Annotated[
        Path | None,
        typer.Option(help="Demonstrations for the proxy-vs-true plot (default: the sweep's)."),
    ] = None,
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("report"),
) -> None:
    """Write plots (PNG), a markdown table and an HTML page for a sweep."""
    from demokit.training.report import ReportConfig, console, print_report, report

    res = report(ReportConfig(results=results, dataset=dataset, out=out))
    out_console = console()
    print_report(res, out_console)
    out_console.print(
        f"report: {res.files['html']} ({', '.join(p.name for p in res.files.values())})"
    )


@app.command("reproduce")
def reproduce_cmd(
    tasks: Annotated[
        list[str], typer.Argument(help="Tasks to reproduce: mountaincar-rr, hopper-rr.")
    ],
    episodes: Annotated[
        int | None,
        typer.Option(help="Demonstrations per task (default: the paper's, 901 and 3835)."),
    ] = None,
    seeds: Annotated[int, typer.Option(help="Training seeds per method.")] = 5,
    q: Annotated[
        list[float] | None,
        typer.Option("--q", help="A leniency to fit; repeat it (default: 1 0.5 0.25 0.1 0.01)."),
    ] = None,
    eval_episodes: Annotated[int, typer.Option(help="Evaluation episodes per policy.")] = 20,
    baseline_steps: Annotated[
        int | None, typer.Option(help="The optimizer's training budget (default: its own).")
    ] = None,
    workers: Annotated[
        int | None, typer.Option(help="Parallel worker processes (default: one per CPU).")
    ] = None,
    out: Annotated[Path, typer.Option(help="Output folder; rerun to resume.")] = Path(
        "reproduce-out"
    ),
) -> None:
    """Record the paper's datasets, sweep its grid, report the claims table; resumes.

    Example: demokit reproduce mountaincar-rr hopper-rr --out repro
    (a small run: demokit reproduce mountaincar-rr --episodes 100 --seeds 2 --q 1 --q 0.1)
    """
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
    )
    reproduce(cfg)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    try:
        rc = app(args=argv, standalone_mode=False)
    except DemokitError as exc:
        typer.secho(f"error: {exc}", err=True, fg=typer.colors.RED)
        return 1
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except typer.Abort:
        typer.echo("aborted", err=True)
        return 130
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        return 130
    except Exception as exc:  # click usage errors
        import click

        if isinstance(exc, click.exceptions.ClickException):
            exc.show()
            return exc.exit_code
        raise
    return rc if isinstance(rc, int) else 0


if __name__ == "__main__":
    sys.exit(main())
