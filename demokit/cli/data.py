"""Commands on datasets: stats, convert, verify, tasks, record, import-agc, relabel, minari."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from demokit._text import counted
from demokit.cli._app import Group, app, examples

# --- datasets: stats, convert, verify ------------------------------------------


@app.command(
    "stats",
    epilog=examples(
        "demokit stats mc-demos",
        "demokit stats mc-demos --by operator --q 1 --q 0.25 --q 0.1 --plot mc.png",
        "demokit stats demos.h5 --json",
    ),
)
def stats_cmd(
    path: Annotated[Path, typer.Argument(help="A dataset: an mcap directory or a .h5 file.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    by: Annotated[
        list[str] | None,
        typer.Option(
            "--by",
            metavar="<str>",
            help="Break down by operator, source, status or skill; repeat it for one row per "
            "combination (--by source --by status).",
        ),
    ] = None,
    q: Annotated[
        list[float] | None,
        typer.Option(
            "--q", metavar="<float>", help="Add a top-q table row for this leniency; repeat it."
        ),
    ] = None,
    episodes: Annotated[bool, typer.Option("--episodes", help="List every episode.")] = False,
    plot: Annotated[
        Path | None,
        typer.Option(help="Write return histograms and the proxy-vs-true scatter to this PNG."),
    ] = None,
    force: Annotated[
        bool,
        typer.Option("--force", help="Replace the --plot file even if demokit did not write it."),
    ] = False,
) -> None:
    """Episodes, returns, how episodes ended, groups, top-q table, action and key usage."""
    import json

    from demokit.viewer.stats import StatsConfig, collect_stats, format_report

    cfg = StatsConfig(
        path=path, by=tuple(by or ()), qs=tuple(q or ()), episodes=episodes, plot=plot,
        force=force,
    )  # fmt: skip
    stats = collect_stats(cfg)
    typer.echo(json.dumps(stats) if as_json else format_report(stats))


@app.command(
    "convert",
    epilog=examples(
        "demokit convert demos/ demos.h5",
        "demokit convert demos.h5 demos-mcap",
        "demokit convert hopper.h5 hopper-foxglove --render",
    ),
)
def convert_cmd(
    src: Annotated[Path, typer.Argument(help="The dataset to copy.")],
    dst: Annotated[Path, typer.Argument(help="The new dataset (.h5/.hdf5 for hdf5).")],
    fmt: Annotated[
        str | None,
        typer.Option("--format", help="mcap or hdf5.", show_default="from DST's suffix"),
    ] = None,
    force: Annotated[
        bool,
        typer.Option("--force", help="Replace DST if it is a demokit dataset (nothing else)."),
    ] = False,
    render: Annotated[
        bool,
        typer.Option(
            "--render",
            help="mcap DST: add each episode's frames, drawn with the task's view, as a "
            "/render topic (foxglove.CompressedImage, PNG) for Foxglove.",
        ),
    ] = False,
) -> None:
    """Copy a dataset into the other backend, losslessly (checked before DST appears)."""
    from demokit._progress import run_with_progress
    from demokit.datasets.convert import ConvertConfig, convert

    config = ConvertConfig(src=src, dst=dst, backend=fmt, force=force)
    renderers = None
    if render:
        from demokit.views.topic import TopicRenderers

        renderers = TopicRenderers
    result = run_with_progress("converting", lambda progress: convert(config, progress, renderers))
    typer.echo(
        f"converted {counted(result.episodes, 'episode')} ({result.steps} steps) to {result.dst} "
        f"({result.backend}), fingerprint {result.fingerprint}"
    )


@app.command(
    "verify",
    epilog=examples(
        "demokit verify demos.h5",
        "demokit verify runs/alice --replay",
        "demokit verify runs/alice --repair",
    ),
)
def verify_cmd(
    path: Annotated[Path, typer.Argument(help="A dataset: an mcap directory or a .h5 file.")],
    rewards: Annotated[
        bool,
        typer.Option(
            "--rewards/--no-rewards", help="Recompute every reward from the stored channels."
        ),
    ] = True,
    replay: Annotated[
        bool,
        typer.Option("--replay", help="Re-simulate episodes from their seed and actions."),
    ] = False,
    workers: Annotated[
        int | None, typer.Option(help="Replay processes.", show_default="the CPUs available")
    ] = None,
    repair: Annotated[
        bool,
        typer.Option(
            "--repair",
            help="First rebuild a missing or damaged manifest.json and index.jsonl from the "
            "episode files, and take in what a crashed writer left.",
        ),
    ] = False,
) -> None:
    """Check checksums, files, hdf5 views and rewards; with --replay, re-simulate episodes."""
    from demokit._progress import make_progress
    from demokit.datasets.verify import VerifyConfig, format_report, verify_dataset

    config = VerifyConfig(path, rewards=rewards, replay=replay, workers=workers)
    if repair:
        from demokit.datasets.repair import format_repair, repair_dataset

        typer.echo(format_repair(repair_dataset(path)))
    with make_progress(transient=True) as bar:
        task = bar.add_task("verifying", total=None, status="")
        report = verify_dataset(
            config.path,
            lambda done, total: bar.update(task, completed=done, total=total),
            rewards=config.rewards,
            replay=config.replay,
            workers=config.workers,
            on_phase=lambda name: bar.update(
                task, description=f"verifying: {name}", completed=0, total=None
            ),
        )
    typer.echo(format_report(report))
    if not report.ok:
        raise typer.Exit(1)


# --- envs: tasks ----------------------------------------------------------------


def _task_keys(task_id: str) -> str:
    """The task's default key map in one line, or a pointer to the recorder."""
    try:
        from demokit.views.keymaps import default_keymap
    except ImportError:
        return "see the recorder (demokit record --help)"
    return default_keymap(task_id).describe()


@app.command(
    "tasks", epilog=examples("demokit tasks", "demokit tasks hopper-rr", "demokit tasks --json")
)
def tasks_command(
    task: Annotated[
        str | None, typer.Argument(help="Show one task (id, short name or class-like name).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of text.")] = False,
) -> None:
    """List the tasks: proxy and true rewards, action spaces, default key maps."""
    import json

    from demokit.envs import TASKS, resolve_task
    from demokit.envs.registry import format_tasks

    specs = [resolve_task(task)] if task else list(TASKS)
    rows = [{**spec.describe(), "keys": _task_keys(spec.id)} for spec in specs]
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return
    import shutil

    typer.echo(format_tasks(rows, shutil.get_terminal_size().columns))


# --- recorder: record -----------------------------------------------------------


@app.command(
    "record",
    epilog=examples(
        "demokit record mountaincar-rr --episodes 20",
        "demokit record hopper-rr --agent scripted --episodes 50 --out hopper.h5",
        "demokit record pinball-rr --keymap my-keys.toml --on-quit keep",
    ),
)
def record_cmd(
    task: Annotated[str, typer.Argument(help="Task id or short name, e.g. mountaincar-rr.")],
    out: Annotated[
        Path | None,
        typer.Option(
            help="Dataset to write or append to (.h5 = hdf5).", show_default="<task>-demos"
        ),
    ] = None,
    episodes: Annotated[int, typer.Option(help="Episodes to store.")] = 1,
    operator: Annotated[
        str | None,
        typer.Option(help="Who plays.", show_default="login name, or scripted:<name>"),
    ] = None,
    agent: Annotated[
        str, typer.Option(help="human (pygame window) or scripted (headless).")
    ] = "human",
    fps: Annotated[
        float | None,
        typer.Option(
            help="Target frame rate (0 = uncapped).", show_default="the task's; scripted: uncapped"
        ),
    ] = None,
    seed: Annotated[
        int | None,
        typer.Option(
            help="Seed of the first episode (then seed+1, ...).",
            show_default="one above the dataset's highest; 0 for a new dataset",
        ),
    ] = None,
    fmt: Annotated[
        str | None, typer.Option("--format", help="mcap or hdf5.", show_default="from the path")
    ] = None,
    keymap: Annotated[
        Path | None, typer.Option(help="TOML or JSON file rebinding keys (human only).")
    ] = None,
    skill: Annotated[
        float, typer.Option(help="Scripted skill in [0, 1]; 1 = deterministic, no noise.")
    ] = 0.7,
    max_steps: Annotated[
        int | None,
        typer.Option(
            help="Cap steps per episode.", show_default="the task's; scripted Pinball: 3000"
        ),
    ] = None,
    on_quit: Annotated[
        str,
        typer.Option(help="Ending mid-episode: discard it, or keep it (ended_by_operator)."),
    ] = "discard",
    countdown: Annotated[
        float | None,
        typer.Option(
            help="Human: seconds each episode waits for a key before it starts (0 = wait "
            "for a key).",
            show_default="3",
        ),
    ] = None,
    render: Annotated[
        bool,
        typer.Option(
            "--render",
            help="mcap: also store each episode's frames, drawn with the task's view, as a "
            "/render topic (foxglove.CompressedImage, PNG) for Foxglove.",
        ),
    ] = False,
) -> None:
    """Play a task at the keyboard (or run a scripted demonstrator) and store every step."""
    from demokit.recorder.record import RecordConfig, SessionSummary, record

    config = RecordConfig(
        task=task, out=out, episodes=episodes, operator=operator, agent=agent, fps=fps,
        seed=seed, format=fmt, keymap=keymap, skill=skill, max_steps=max_steps,
        on_quit=on_quit, countdown=countdown, progress=agent == "scripted", render=render,
    )  # fmt: skip
    summary = SessionSummary()
    try:
        record(config, summary)
    finally:
        if summary.path is not None:  # the session ran (normally, or until Ctrl-C / SIGTERM)
            typer.echo(summary.describe())


# --- datasets.agc: import-agc ---------------------------------------------------


@app.command(
    "import-agc",
    epilog=examples(
        "demokit import-agc atari_v2_release --out pinball.h5",
        "demokit import-agc atari_v2_release --game qbert --min-score 9000 --out qb",
    ),
)
def import_agc_command(
    root: Annotated[
        Path, typer.Argument(help="A release folder (trajectories/, screens/) or folders of them.")
    ],
    game: Annotated[
        str, typer.Option(help="Game folder: pinball, spaceinvaders, qbert, mspacman, revenge.")
    ] = "pinball",
    out: Annotated[
        Path | None,
        typer.Option(help="Dataset to write (.h5 = hdf5).", show_default="agc-<game>"),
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
        typer.Option(
            help="ale: map colours to the emulator's; keep: as stored.",
            show_default="ale for pinball, else keep",
        ),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(help="Processes decoding screens.", show_default="the cores available"),
    ] = None,
    bumper_penalty: Annotated[
        float | None,
        typer.Option(help="λ of Video Pinball's true reward.", show_default="the task's"),
    ] = None,
    all_rows: Annotated[
        bool, typer.Option("--all", help="List imported trajectories in the table too.")
    ] = False,
    limit: Annotated[
        int | None,
        typer.Option(help="Import only the first N trajectories that pass the checks."),
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print a JSON summary instead of the table.")
    ] = False,
) -> None:
    """Import Atari Grand Challenge trajectories into a dataset, checked, with both rewards.

    A re-run imports what is missing and replaces interrupted or different copies.
    Exits with status 1 when nothing could be imported.
    """
    from rich.console import Console

    from demokit._progress import make_progress
    from demokit.datasets.agc import ImportConfig, import_agc

    config = ImportConfig(
        root=root,
        game=game,
        out=out,
        strict=strict,
        max_frames=max_frames,
        min_score=min_score,
        only_terminal=only_terminal,
        palette=palette,
        workers=workers,
        bumper_penalty=bumper_penalty,
        limit=limit,
    )
    with make_progress(transient=True) as bar:
        task = bar.add_task(f"importing {config.game} (frames)", total=None, status="")
        report = import_agc(config, lambda done, n: bar.update(task, completed=done, total=n))
    if as_json:
        import json

        typer.echo(json.dumps(report.to_dict(), indent=1))
    else:
        Console().print(report.table(all_rows=all_rows))
    if not report.ok:
        from demokit.errors import DatasetError

        raise DatasetError(
            f"Expected at least one trajectory imported into {report.out}, got none "
            f"({len(report.skipped)} skipped, {len(report.by_status('filtered'))} filtered); "
            "see the reasons above"
        )


@app.command(
    "relabel",
    epilog=examples(
        "demokit relabel agc-pinball.h5 --out agc-pinball-l2.h5 --bumper-penalty 2",
    ),
)
def relabel_cmd(
    dataset: Annotated[Path, typer.Argument(help="The dataset whose rewards to recompute.")],
    out: Annotated[
        Path | None,
        typer.Option(
            help="The new dataset (.h5/.hdf5 for hdf5).",
            show_default="DATASET-relabelled, same format",
        ),
    ] = None,
    bumper_penalty: Annotated[
        float | None,
        typer.Option(
            help="New λ of Video Pinball-RR's true reward.", show_default="each episode's"
        ),
    ] = None,
    reward_version: Annotated[
        str | None,
        typer.Option(
            help="Reward definition to compute (only the task's current one).",
            show_default="the task's current",
        ),
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace OUT if it is a dataset.")] = False,
) -> None:
    """Recompute proxy, true and implicit rewards from the stored channels into a new dataset."""
    from demokit._progress import run_with_progress
    from demokit.datasets.relabel import RelabelConfig, relabel

    config = RelabelConfig(
        src=dataset,
        out=out,
        bumper_penalty=bumper_penalty,
        reward_version=reward_version,
        force=force,
    )
    result = run_with_progress("relabelling", lambda progress: relabel(config, progress))
    typer.echo(
        f"relabelled {counted(result.episodes, 'episode')} ({result.steps} steps, "
        f"{result.changed} with new returns) from {result.src} (fingerprint "
        f"{result.source_fingerprint}) to "
        f"{result.out} ({result.reward_version}), fingerprint {result.fingerprint}"
    )


export_app = typer.Typer(
    help="Write a dataset in another tool's format (minari).",
    no_args_is_help=True,
    cls=Group,
    rich_markup_mode=None,
)
import_app = typer.Typer(
    help="Read another tool's dataset into a demokit dataset (minari).",
    no_args_is_help=True,
    cls=Group,
    rich_markup_mode=None,
)
app.add_typer(export_app, name="export")
app.add_typer(import_app, name="import")


@export_app.command(
    "minari", epilog=examples("demokit export minari mc-demos --id demokit/mountaincar-human-v0")
)
def export_minari_cmd(
    dataset: Annotated[Path, typer.Argument(help="The dataset to export.")],
    dataset_id: Annotated[str, typer.Option("--id", help="The Minari id, NAMESPACE/NAME-vN.")],
    root: Annotated[
        Path | None,
        typer.Option(
            help="Minari's datasets folder.", show_default="$MINARI_DATASETS_PATH or ~/.minari"
        ),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace a Minari dataset demokit exported before.")
    ] = False,
) -> None:
    """Export a dataset to Minari: the proxy as the reward, true and implicit rewards in infos."""
    from demokit._progress import run_with_progress
    from demokit.datasets.minari_format import MinariExportConfig, export_minari

    config = MinariExportConfig(dataset=dataset, dataset_id=dataset_id, root=root, force=force)
    res = run_with_progress("exporting", lambda progress: export_minari(config, progress))
    typer.echo(
        f"exported {counted(res.episodes, 'episode')} ({res.steps} steps) to {res.path}; "
        f"load it with: minari.load_dataset({res.dataset_id!r})"
    )


@import_app.command(
    "minari",
    epilog=examples(
        "demokit import minari demokit/mountaincar-human-v0 --out mc-back.h5",
    ),
)
def import_minari_cmd(
    dataset_id: Annotated[
        str, typer.Argument(help="A Minari id (NAMESPACE/NAME-vN) or a Minari dataset folder.")
    ],
    out: Annotated[Path | None, typer.Option(help="The dataset to write (.h5 = hdf5).")] = None,
    root: Annotated[
        Path | None,
        typer.Option(
            help="Minari's datasets folder.", show_default="$MINARI_DATASETS_PATH or ~/.minari"
        ),
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace OUT if it is a dataset.")] = False,
) -> None:
    """Import a Minari dataset (hdf5 format) into a demokit dataset, reading no pickles."""
    from demokit._progress import run_with_progress
    from demokit.datasets.minari_format import MinariImportConfig, import_minari

    target = out or Path(dataset_id.rstrip("/").replace("/", "-"))
    config = MinariImportConfig(dataset_id=dataset_id, out=target, root=root, force=force)
    res = run_with_progress("importing", lambda progress: import_minari(config, progress))
    typer.echo(
        f"imported {counted(res.episodes, 'episode')} ({res.steps} steps) of {res.dataset_id} into "
        f"{res.path}, fingerprint {res.fingerprint}"
    )
