"""``demokit demo``: the main job on an embedded default (what ``make demo`` runs)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from demokit.cli._app import app, default, examples, option
from demokit.demo import DemoConfig, run_demo


@app.command(
    "demo",
    epilog=examples(
        "demokit demo",
        "demokit demo --task hopper-rr --out demo-out",
        "demokit demo --task pinball-rr --workers 2",
    ),
)
def demo_cmd(
    task: Annotated[str, option(DemoConfig, "task")] = default(DemoConfig, "task"),
    out: Annotated[Path, option(DemoConfig, "out")] = default(DemoConfig, "out"),
    workers: Annotated[int | None, option(DemoConfig, "workers")] = None,
) -> None:
    """Record scripted demonstrations, sweep q, report: the main job; rerun to resume."""
    run_demo(task, out, workers)
