"""Commands on datasets: stats, convert, verify, tasks, record, import-agc, relabel, minari."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from demokit._progress import make_progress, run_with_progress
from demokit._text import counted
from demokit.cli._app import Group, app, argument, default, examples, option
from demokit.datasets.agc import import_agc
from demokit.datasets.agc.job import ImportConfig
from demokit.datasets.minari.format import (
    MinariExportConfig,
    MinariImportConfig,
    export_minari,
    import_minari,
)
from demokit.datasets.tools.convert import ConvertConfig, convert
from demokit.datasets.tools.relabel import RelabelConfig, relabel
from demokit.datasets.tools.repair import format_repair, repair_dataset
from demokit.datasets.tools.verify import VerifyConfig, verify_dataset
from demokit.datasets.tools.verify import format_report as verify_report
from demokit.envs import TASKS, resolve_task
from demokit.envs.registry import format_tasks
from demokit.errors import DatasetError
from demokit.recorder.record import RecordConfig, SessionSummary, record
from demokit.viewer.stats import StatsConfig, collect_stats
from demokit.viewer.stats import format_report as stats_report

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
    path: Annotated[Path, argument(StatsConfig, "path")],
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
    by: Annotated[list[str] | None, option(StatsConfig, "by", "--by", metavar="<str>")] = None,
    q: Annotated[list[float] | None, option(StatsConfig, "qs", "--q", metavar="<float>")] = None,
    episodes: Annotated[bool, option(StatsConfig, "episodes", "--episodes")] = default(
        StatsConfig, "episodes"
    ),
    plot: Annotated[Path | None, option(StatsConfig, "plot")] = None,
    force: Annotated[bool, option(StatsConfig, "force", "--force")] = default(StatsConfig, "force"),
) -> None:
    """Episodes, returns, how episodes ended, groups, top-q table, action and key usage."""
    cfg = StatsConfig(
        path=path, by=tuple(by or ()), qs=tuple(q or ()), episodes=episodes, plot=plot,
        force=force,
    )  # fmt: skip
    stats = collect_stats(cfg)
    typer.echo(json.dumps(stats) if as_json else stats_report(stats))


@app.command(
    "convert",
    epilog=examples(
        "demokit convert demos/ demos.h5",
        "demokit convert demos.h5 demos-mcap",
        "demokit convert hopper.h5 hopper-foxglove --render",
    ),
)
def convert_cmd(
    src: Annotated[Path, argument(ConvertConfig, "src")],
    dst: Annotated[Path, argument(ConvertConfig, "dst")],
    fmt: Annotated[str | None, option(ConvertConfig, "backend", "--format")] = None,
    force: Annotated[bool, option(ConvertConfig, "force", "--force")] = default(
        ConvertConfig, "force"
    ),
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
    config = ConvertConfig(src=src, dst=dst, backend=fmt, force=force)
    renderers = None
    if render:
        # late: only --render draws frames, with the tasks' views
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
    path: Annotated[Path, argument(VerifyConfig, "path")],
    rewards: Annotated[bool, option(VerifyConfig, "rewards", "--rewards/--no-rewards")] = default(
        VerifyConfig, "rewards"
    ),
    replay: Annotated[bool, option(VerifyConfig, "replay", "--replay")] = default(
        VerifyConfig, "replay"
    ),
    workers: Annotated[int | None, option(VerifyConfig, "workers")] = None,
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
    config = VerifyConfig(path, rewards=rewards, replay=replay, workers=workers)
    if repair:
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
    typer.echo(verify_report(report))
    if not report.ok:
        raise typer.Exit(1)


# --- envs: tasks ----------------------------------------------------------------


def _task_keys(task_id: str) -> str:
    """The task's default key map in one line, or a pointer to the recorder."""
    try:
        # late: an ImportError (an optional package missing) falls back to a pointer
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
    specs = [resolve_task(task)] if task else list(TASKS)
    rows = [{**spec.describe(), "keys": _task_keys(spec.id)} for spec in specs]
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        return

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
    task: Annotated[str, argument(RecordConfig, "task")],
    out: Annotated[Path | None, option(RecordConfig, "out")] = None,
    episodes: Annotated[int, option(RecordConfig, "episodes")] = default(RecordConfig, "episodes"),
    operator: Annotated[str | None, option(RecordConfig, "operator")] = None,
    agent: Annotated[str, option(RecordConfig, "agent")] = default(RecordConfig, "agent"),
    fps: Annotated[float | None, option(RecordConfig, "fps")] = None,
    seed: Annotated[int | None, option(RecordConfig, "seed")] = None,
    fmt: Annotated[str | None, option(RecordConfig, "format", "--format")] = None,
    keymap: Annotated[Path | None, option(RecordConfig, "keymap")] = None,
    skill: Annotated[float, option(RecordConfig, "skill")] = default(RecordConfig, "skill"),
    dart_noise: Annotated[float, option(RecordConfig, "dart_noise")] = default(
        RecordConfig, "dart_noise"
    ),
    max_steps: Annotated[int | None, option(RecordConfig, "max_steps")] = None,
    on_quit: Annotated[str, option(RecordConfig, "on_quit")] = default(RecordConfig, "on_quit"),
    countdown: Annotated[float | None, option(RecordConfig, "countdown")] = None,
    render: Annotated[bool, option(RecordConfig, "render", "--render")] = default(
        RecordConfig, "render"
    ),
) -> None:
    """Play a task at the keyboard (or run a scripted demonstrator) and store every step."""
    config = RecordConfig(
        task=task, out=out, episodes=episodes, operator=operator, agent=agent, fps=fps,
        seed=seed, format=fmt, keymap=keymap, skill=skill, dart_noise=dart_noise,
        max_steps=max_steps, on_quit=on_quit, countdown=countdown,
        progress=agent == "scripted", render=render,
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
    root: Annotated[Path, argument(ImportConfig, "root")],
    game: Annotated[str, option(ImportConfig, "game")] = default(ImportConfig, "game"),
    out: Annotated[Path | None, option(ImportConfig, "out")] = None,
    strict: Annotated[bool, option(ImportConfig, "strict", "--strict")] = default(
        ImportConfig, "strict"
    ),
    max_frames: Annotated[int | None, option(ImportConfig, "max_frames")] = None,
    min_score: Annotated[float | None, option(ImportConfig, "min_score")] = None,
    only_terminal: Annotated[
        bool, option(ImportConfig, "only_terminal", "--only-terminal")
    ] = default(ImportConfig, "only_terminal"),
    palette: Annotated[str | None, option(ImportConfig, "palette")] = None,
    workers: Annotated[int | None, option(ImportConfig, "workers")] = None,
    bumper_penalty: Annotated[float | None, option(ImportConfig, "bumper_penalty")] = None,
    all_rows: Annotated[
        bool, typer.Option("--all", help="List imported trajectories in the table too.")
    ] = False,
    limit: Annotated[int | None, option(ImportConfig, "limit")] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print a JSON summary instead of the table.")
    ] = False,
) -> None:
    """Import Atari Grand Challenge trajectories into a dataset, checked, with both rewards.

    A re-run imports what is missing and replaces interrupted or different copies.
    Exits with status 1 when nothing could be imported.
    """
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
        typer.echo(json.dumps(report.to_dict(), indent=1))
    else:
        Console().print(report.table(all_rows=all_rows))
    if not report.ok:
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
    dataset: Annotated[Path, argument(RelabelConfig, "src")],
    out: Annotated[Path | None, option(RelabelConfig, "out")] = None,
    bumper_penalty: Annotated[float | None, option(RelabelConfig, "bumper_penalty")] = None,
    reward_version: Annotated[str | None, option(RelabelConfig, "reward_version")] = None,
    force: Annotated[bool, option(RelabelConfig, "force", "--force")] = default(
        RelabelConfig, "force"
    ),
) -> None:
    """Recompute proxy, true and implicit rewards from the stored channels into a new dataset."""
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
    dataset: Annotated[Path, argument(MinariExportConfig, "dataset")],
    dataset_id: Annotated[str, option(MinariExportConfig, "dataset_id", "--id")],
    root: Annotated[Path | None, option(MinariExportConfig, "root")] = None,
    force: Annotated[bool, option(MinariExportConfig, "force", "--force")] = default(
        MinariExportConfig, "force"
    ),
) -> None:
    """Export a dataset to Minari: the proxy as the reward, true and implicit rewards in infos."""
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
    dataset_id: Annotated[str, argument(MinariImportConfig, "dataset_id")],
    out: Annotated[Path | None, option(MinariImportConfig, "out")] = None,
    root: Annotated[Path | None, option(MinariImportConfig, "root")] = None,
    force: Annotated[bool, option(MinariImportConfig, "force", "--force")] = default(
        MinariImportConfig, "force"
    ),
) -> None:
    """Import a Minari dataset (hdf5 format) into a demokit dataset, reading no pickles."""
    target = out or Path(dataset_id.rstrip("/").replace("/", "-"))
    config = MinariImportConfig(dataset_id=dataset_id, out=target, root=root, force=force)
    res = run_with_progress("importing", lambda progress: import_minari(config, progress))
    typer.echo(
        f"imported {counted(res.episodes, 'episode')} ({res.steps} steps) of {res.dataset_id} into "
        f"{res.path}, fingerprint {res.fingerprint}"
    )
