"""The ``demokit`` command line: parse, build a config, call the library.

Nothing else happens here. Every :class:`~demokit.errors.DemokitError` is
printed as one line on stderr with exit status 1, every command-line mistake
as one line with status 2, never as a traceback; SIGTERM takes Ctrl-C's path
(see :func:`main`). Imports of heavy modules happen inside the commands, so
``demokit --help`` stays fast.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from typer.core import TyperCommand, TyperGroup

from demokit._optional import missing_extra
from demokit._text import counted

if TYPE_CHECKING:  # for the type checker only: typer names no public home for these
    from typer._click import Context, HelpFormatter

from demokit._version import __version__
from demokit.errors import ConfigError, DemokitError
from demokit.training.evaluate import EVAL_SEED

# Conventions of every command (tests/test_cli.py checks them on every command):
# - Examples: pass ``epilog=_examples("demokit CMD ...", ...)`` to ``@app.command``; they
#   are printed at the end of --help, one per line, never rewrapped.
# - Defaults appear one way, as ``[default: ...]`` after the help text: a literal default
#   shows itself; where the default is computed (None standing for "the task's", "from
#   the path"), say so with ``show_default="the task's"`` instead of "(default ...)" in
#   the help text.
# - Files and folders are typed ``Path``; a repeatable option names its element type with
#   ``metavar="<float>"`` and says "repeat it"; a flag is a ``bool`` option.
# - Errors: raise a DemokitError subclass; main() prints it as one line (exit status 1).
# - A sub-app (``typer.Typer`` added with ``add_typer``) passes ``cls=_Group`` and
#   ``rich_markup_mode=None`` like ``app``.


def _examples(*lines: str) -> str:
    """The epilog of a command's --help: its examples, one per line, as typed."""
    return "\b\nExamples:\n" + "\n".join(f"  {line}" for line in lines)


class _Group(TyperGroup):
    """A command group whose list shows each command's first sentence whole, never cut."""

    def format_commands(self, ctx: Context, formatter: HelpFormatter) -> None:
        rows = []
        for name in self.list_commands(ctx):
            command = self.get_command(ctx, name)
            if command is not None and not command.hidden:
                rows.append((name, command.get_short_help_str(limit=1_000)))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


class _Command(TyperCommand):
    """A command whose usage line names its arguments as click does: ``PATH``, ``[TASK]``.

    (typer's own usage line shows a required argument as ``{path}``.)
    """

    def collect_usage_pieces(self, ctx: Context) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if param.param_type_name != "argument":
                pieces.extend(param.get_usage_pieces(ctx))
                continue
            name = str(param.metavar or param.name).upper()
            name = name if param.required else f"[{name}]"
            pieces.append(name + ("..." if param.nargs != 1 else ""))
        return pieces


app = typer.Typer(
    name="demokit",
    cls=_Group,
    help="Human demonstrations with a proxy and a true reward: record, import, rank, fit.",
    epilog=_examples(
        "demokit record mountaincar-rr --agent scripted --episodes 20 --out mc.h5",
        "demokit fit mc.h5 --q 1 --q 0.25",
        "demokit eval policies/*.pt",
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain click help: flags without a type, one [default: ...] style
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


@app.command(
    "stats",
    epilog=_examples(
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
    epilog=_examples(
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
    epilog=_examples(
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
    "tasks", epilog=_examples("demokit tasks", "demokit tasks hopper-rr", "demokit tasks --json")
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
    epilog=_examples(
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
    epilog=_examples(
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


# --- training: fit, eval --------------------------------------------------------

#: ``--device`` of the training commands.
_DeviceOption = Annotated[
    str,
    typer.Option(
        help="Where torch runs: auto (CUDA when torch sees a GPU, else the CPU), cpu or cuda.",
    ),
]


@app.command(
    "fit",
    epilog=_examples(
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
            show_default="expected on Hopper-RR, else sample",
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
    device: _DeviceOption = "auto",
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
    epilog=_examples(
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
    device: _DeviceOption = "auto",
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
    from demokit.training.evaluate import short_episodes_note
    from demokit.training.policy import load_payload

    for path in cfg.policies:
        note = short_episodes_note(load_payload(path), path.name, max_steps)
        if note is not None:
            typer.echo(note, err=True)


# --- training: baseline, sweep, report -------------------------------------------


@app.command(
    "baseline",
    epilog=_examples(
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
    device: _DeviceOption = "auto",
) -> None:
    """Train a proxy optimizer (Q-learning, SARSA, PPO, DQN, or a rollout planner) on the proxy."""
    from demokit.training.baselines import BaselineConfig, train_baseline

    cfg = BaselineConfig(
        task=task,
        algo=algo,
        steps=steps,
        seed=seed,
        out=out,
        options=_key_values(settings or [], "--set"),
        progress=True,
        device=device,
    )
    path = train_baseline(cfg)
    typer.echo(f"wrote {path} ({cfg.algo} on {cfg.task}); evaluate it with: demokit eval {path}")


@app.command(
    "sweep",
    epilog=_examples(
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
    device: _DeviceOption = "auto",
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
    epilog=_examples(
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
    epilog=_examples(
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
    device: _DeviceOption = "auto",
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
    epilog=_examples(
        "demokit optimum mountaincar-rr --out mc-optimum.pt",
        "demokit optimum hopper-rr --episodes 5 --out hopper-optimum.pt",
        "demokit optimum pinball-rr --out pinball-trap.pt  # a gaming policy, not a learner",
    ),
)
def optimum_cmd(
    task: Annotated[
        str,
        typer.Argument(
            help="Task: mountaincar-rr (dynamic program), hopper-rr (search) or pinball-rr "
            "(the trap search: a gaming reference standing in for Rainbow, not a learner)."
        ),
    ],
    grid: Annotated[
        int, typer.Option(help="Mountain Car-RR: grid nodes per axis (position and velocity).")
    ] = 601,
    episodes: Annotated[
        int | None,
        typer.Option(
            help="Rollouts in the task that measure it (Video Pinball-RR: games of 1,500 frames).",
            show_default="100 (Mountain Car-RR), 10 (Hopper-RR), 1 (Video Pinball-RR)",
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
    from demokit.training.optimum import (
        OptimumConfig,
        PinballOptimumResult,
        SearchOptimumResult,
        optimum,
    )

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

    if isinstance(res, PinballOptimumResult):  # Video Pinball-RR's gaming reference
        from demokit.training.optimum import pinball_optimum_table

        console().print(pinball_optimum_table(d))
        if res.path is not None:
            typer.echo(f"wrote {res.path}; play it with: demokit eval {res.path} --max-steps N")
        return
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


@app.command(
    "relabel",
    epilog=_examples(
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
    cls=_Group,
    rich_markup_mode=None,
)
import_app = typer.Typer(
    help="Read another tool's dataset into a demokit dataset (minari).",
    no_args_is_help=True,
    cls=_Group,
    rich_markup_mode=None,
)
app.add_typer(export_app, name="export")
app.add_typer(import_app, name="import")


@export_app.command(
    "minari", epilog=_examples("demokit export minari mc-demos --id demokit/mountaincar-human-v0")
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
    epilog=_examples(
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


# --- viewer: video, replay, browse ----------------------------------------------


@app.command(
    "replay",
    epilog=_examples("demokit replay mc-demos --episode ep-000003 --speed 0.5"),
)
def replay_cmd(
    dataset: Annotated[Path, typer.Argument(help="A dataset: an mcap directory or a .h5 file.")],
    episode: Annotated[
        list[str] | None,
        typer.Option(
            "--episode",
            metavar="<str>",
            help="An episode id to play; repeat it.",
            show_default="all",
        ),
    ] = None,
    speed: Annotated[
        float, typer.Option(help="Speed factor (1 = the rate it was played at).")
    ] = 1.0,
    paused: Annotated[bool, typer.Option("--paused", help="Start paused.")] = False,
) -> None:
    """Play stored episodes in the recorder's window, with both returns in the HUD.

    Keys: space pause, left/right step, page up/down seek, n/b next/previous
    episode, up/down speed, q quit.
    """
    from demokit.viewer.replay import ReplayConfig, replay

    replay(ReplayConfig(dataset=dataset, episodes=tuple(episode or ()), speed=speed, paused=paused))


@app.command(
    "video",
    epilog=_examples("demokit video mc-demos --episode ep-000003 --out ep3.mp4"),
)
def video_cmd(
    dataset: Annotated[Path, typer.Argument(help="A dataset: an mcap directory or a .h5 file.")],
    episode: Annotated[str, typer.Option(help="The episode id (see: demokit stats --episodes).")],
    out: Annotated[Path, typer.Option(help="The video file: .mp4 (H.264) or .gif.")],
    fps: Annotated[
        float | None,
        typer.Option(help="Playback rate.", show_default="the rate it was played at, / --every"),
    ] = None,
    every: Annotated[int, typer.Option(help="Keep every N-th frame (the last is kept).")] = 1,
    scale: Annotated[
        float, typer.Option(help="Frame size factor (1 = the recorder's view).")
    ] = 1.0,
    caption: Annotated[
        bool, typer.Option(help="Show the id, step and both returns under the view.")
    ] = True,
    force: Annotated[
        bool,
        typer.Option("--force", help="Replace OUT even if demokit did not write it."),
    ] = False,
) -> None:
    """Write one stored episode as a video, headless."""
    from demokit._progress import run_with_progress
    from demokit.views.video import VideoConfig, video

    cfg = VideoConfig(
        dataset=dataset, episode=episode, out=out, fps=fps, every=every, scale=scale,
        caption=caption, force=force,
    )  # fmt: skip
    res = run_with_progress("encoding", lambda progress: video(cfg, progress))
    typer.echo(
        f"wrote {res.path}: {res.frames} frames of {res.size[0]}x{res.size[1]} at "
        f"{res.fps:g} fps ({res.method})"
    )


@app.command(
    "browse", epilog=_examples("demokit browse hopper-demos.h5 --out hopper-site --q 1 --q 0.1")
)
def browse_cmd(
    dataset: Annotated[Path, typer.Argument(help="A dataset: an mcap directory or a .h5 file.")],
    out: Annotated[Path, typer.Option(help="Folder of the site (open its index.html).")],
    q: Annotated[
        list[float] | None,
        typer.Option(
            "--q",
            metavar="<float>",
            help="Mark the top q by proxy return; repeat it.",
            show_default="1, 0.5, 0.25, 0.1",
        ),
    ] = None,
    previews: Annotated[
        str,
        typer.Option(help="Episodes given frames, spread over the proxy ranking, or 'all'."),
    ] = "all",
    frames: Annotated[
        int,
        typer.Option(help="Most frames of one episode on its page (0: none; readouts stay exact)."),
    ] = 32,
) -> None:
    """Write a static HTML site of a dataset: table, scatter, an episode timeline per episode."""
    from demokit._progress import make_progress
    from demokit.viewer.browse import DEFAULT_QS, BrowseConfig, browse, parse_previews

    cfg = BrowseConfig(
        dataset=dataset, out=out, qs=tuple(q) if q else DEFAULT_QS,
        previews=parse_previews(previews), frames=frames,
    )  # fmt: skip
    with make_progress(transient=True) as bar:
        task = bar.add_task("browse", total=None, status="")

        def advance(stage: str, done: int, total: int) -> None:
            bar.update(task, description=stage, completed=done, total=total)

        res = browse(cfg, advance)
    typer.echo(
        f"wrote {res.index} ({counted(res.episodes, 'episode')}, {res.previews} with frames); "
        "open it in a browser"
    )


@app.command(
    "cache",
    epilog=_examples(
        "demokit cache            # where the Pinball frame cache is and its size",
        "demokit cache --clear    # remove its entries",
    ),
)
def cache_cmd(
    clear: Annotated[
        bool, typer.Option("--clear", help="Remove the cache's entries (only files it wrote).")
    ] = False,
) -> None:
    """Show (or clear) the cache of preprocessed Video Pinball frames that fits reuse.

    Its folder is $DEMOKIT_CACHE_DIR/frames, else $XDG_CACHE_HOME/demokit/frames, else
    ~/.cache/demokit/frames; DEMOKIT_CACHE_DIR=off turns it off.
    """
    from demokit.training.frame_cache import CACHE_ENV, default_cache

    cache = default_cache()
    if cache is None:
        typer.echo(f"the frame cache is off ({CACHE_ENV}=off)")
        return
    usage = cache.clear() if clear else cache.usage()
    what = "removed" if clear else "holds"
    stray = f", {usage.stray_files} leftover temporary files" if usage.stray_files else ""
    typer.echo(
        f"{usage.root} {what} {counted(usage.entries, 'episode')} of frames "
        f"({usage.size_bytes / 2**20:.1f} MiB){stray}"
    )


for _app in (app, export_app, import_app):  # every command's usage line, the one way
    for _info in _app.registered_commands:
        if _info.cls in (None, TyperCommand):
            _info.cls = _Command


def _usage_error_line(exc: Exception) -> str:
    """A click usage error as one line: what is wrong, the value seen, where help is."""
    message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
    message = " ".join(message.split()).rstrip(".")  # click's messages may span lines
    cause = exc.__cause__
    errors = getattr(cause, "errors", None)  # typer's pydantic coercion keeps the value there
    if callable(errors):
        with contextlib.suppress(Exception):
            message += f"; got {errors()[0]['input']!r}"
    ctx = getattr(exc, "ctx", None)
    if ctx is not None and ctx.command.get_help_option(ctx) is not None:
        message += f" (see '{ctx.command_path} {ctx.help_option_names[0]}')"
    return message


def _invoke(args: list[str]) -> object:
    """Run the app on ``args``, letting every exception reach :func:`main`.

    ``app(...)`` would turn Ctrl-C into a silent exit status 130 before
    :func:`main` could report it, so the click command is driven directly.
    """
    command = typer.main.get_command(app)
    with command.make_context("demokit", args) as ctx:
        return command.invoke(ctx)


def _print_error(message: str) -> None:
    """One line on stderr, never wrapped or cut (plain text, not rich)."""
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)


def _key_values(pairs: list[str], option: str) -> dict[str, Any]:
    """``["a=1", "b=x"]`` to ``{"a": 1, "b": "x"}`` (values as JSON when they parse)."""
    import json

    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key.strip():
            raise ConfigError(
                f"Expected {option} key=value, got {pair!r}; e.g. {option} rollouts=8"
            )
        try:
            out[key.strip()] = json.loads(text)
        except ValueError:
            out[key.strip()] = text
    return out


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status.

    Exit statuses: 0 success; 1 a :class:`~demokit.errors.DemokitError` (bad
    data, a bad value, a path that cannot be written) or a check that failed
    (``verify``); 2 a command-line usage mistake (unknown command or option,
    missing or extra argument, a value of the wrong type); 130 Ctrl-C; 143
    SIGTERM, which runs the same clean-up as Ctrl-C. Every error is one line on
    stderr, without a traceback.
    """
    from demokit._signals import EXIT_INTERRUPTED, Terminated, exit_status, sigterm_as_interrupt

    try:
        with sigterm_as_interrupt():
            rc = _invoke(sys.argv[1:] if argv is None else list(argv))
    except DemokitError as exc:
        _print_error(str(exc))
        return 1
    except ImportError as exc:  # an optional package that a command imports is missing
        missing = missing_extra(exc)
        if missing is None:
            raise
        _print_error(str(missing))
        return 1
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except typer.Abort:
        typer.echo("aborted", err=True)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt as exc:
        terminated = isinstance(exc, Terminated)
        typer.echo("terminated (SIGTERM)" if terminated else "interrupted", err=True)
        return exit_status(exc)
    except _click_exception() as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":  # `demokit` alone: help, a usage mistake
            exc.show()
        else:
            _print_error(_usage_error_line(exc))
        return int(exc.exit_code)
    except BrokenPipeError:  # `demokit tasks | head -1`: the reader left, nothing to say
        _silence_stdout()
        return 1
    except OSError as exc:  # the system refused something demokit did not check first
        import errno

        where = f": {exc.filename!r}" if exc.filename else ""
        full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
        hint = "; free space on that disk, then run demokit verify --repair on the dataset"
        _print_error(f"{exc.strerror or exc}{where}{hint if full else ''}")
        return 1
    return rc if isinstance(rc, int) else 0


def _click_exception() -> Any:
    """The base of the usage errors of the click that typer runs on.

    typer vendors its own copy of click from 0.26 and depended on the click package
    before; its public ``typer.BadParameter`` is one of that click's usage errors in both.
    """
    return next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")


def _silence_stdout() -> None:
    """Point stdout at /dev/null so Python's exit flush does not fail on a closed pipe."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


if __name__ == "__main__":
    sys.exit(main())
