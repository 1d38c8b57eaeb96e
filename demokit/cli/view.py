"""Commands that show datasets: replay, video, browse, and the frame cache."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from demokit._progress import make_progress, run_with_progress
from demokit._text import counted
from demokit.cli._app import app, argument, default, examples, option
from demokit.training.frame_cache import CACHE_ENV, default_cache
from demokit.viewer.browse import DEFAULT_QS, BrowseConfig, browse, parse_previews
from demokit.viewer.replay import ReplayConfig, replay
from demokit.views.video import VideoConfig, video

# --- viewer: video, replay, browse ----------------------------------------------


@app.command(
    "replay",
    epilog=examples("demokit replay mc-demos --episode ep-000003 --speed 0.5"),
)
def replay_cmd(
    dataset: Annotated[Path, argument(ReplayConfig, "dataset")],
    episode: Annotated[
        list[str] | None, option(ReplayConfig, "episodes", "--episode", metavar="<str>")
    ] = None,
    speed: Annotated[float, option(ReplayConfig, "speed")] = default(ReplayConfig, "speed"),
    paused: Annotated[bool, option(ReplayConfig, "paused", "--paused")] = default(
        ReplayConfig, "paused"
    ),
) -> None:
    """Play stored episodes in the recorder's window, with both returns in the HUD.

    Keys: space pause, left/right step, page up/down seek, n/b next/previous
    episode, up/down speed, q quit.
    """
    replay(ReplayConfig(dataset=dataset, episodes=tuple(episode or ()), speed=speed, paused=paused))


@app.command(
    "video",
    epilog=examples("demokit video mc-demos --episode ep-000003 --out ep3.mp4"),
)
def video_cmd(
    dataset: Annotated[Path, argument(VideoConfig, "dataset")],
    episode: Annotated[str, option(VideoConfig, "episode")],
    out: Annotated[Path, option(VideoConfig, "out")],
    fps: Annotated[float | None, option(VideoConfig, "fps")] = None,
    every: Annotated[int, option(VideoConfig, "every")] = default(VideoConfig, "every"),
    scale: Annotated[float, option(VideoConfig, "scale")] = default(VideoConfig, "scale"),
    caption: Annotated[bool, option(VideoConfig, "caption")] = default(VideoConfig, "caption"),
    force: Annotated[bool, option(VideoConfig, "force", "--force")] = default(VideoConfig, "force"),
) -> None:
    """Write one stored episode as a video, headless."""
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
    "browse", epilog=examples("demokit browse hopper-demos.h5 --out hopper-site --q 1 --q 0.1")
)
def browse_cmd(
    dataset: Annotated[Path, argument(BrowseConfig, "dataset")],
    out: Annotated[Path, option(BrowseConfig, "out")],
    q: Annotated[list[float] | None, option(BrowseConfig, "qs", "--q", metavar="<float>")] = None,
    previews: Annotated[str, option(BrowseConfig, "previews")] = "all",
    frames: Annotated[int, option(BrowseConfig, "frames")] = default(BrowseConfig, "frames"),
) -> None:
    """Write a static HTML site of a dataset: table, scatter, an episode timeline per episode."""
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
    epilog=examples(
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
