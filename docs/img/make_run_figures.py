"""Make the figures of whole runs in this folder again: the demos' and reproductions' plots.

Run from the repository root: ``python docs/img/make_run_figures.py NAME ...``, with
one or more of these names (each runs the command it names in a temporary folder and
copies the report's plots here; the minutes are those measured on two cores, see
docs/reproducing.md and docs/pinball.md):

- ``demo-mountaincar``: ``python -m demokit.demo --task mountaincar-rr`` (12 s to
  1 minute) makes ``demo-mountaincar-demonstrations.png`` and
  ``demo-mountaincar-comparison.png``.
- ``demo-hopper``: ``python -m demokit.demo --task hopper-rr`` (36 s to 5 minutes)
  makes ``demo-hopper-demonstrations.png`` and ``demo-hopper-comparison.png``.
- ``demo-pinball``: ``python -m demokit.demo --task pinball-rr`` (10 to 25 minutes)
  makes ``demo-pinball-ball-map-1000.png``, the ball map of its clones' 1,000 updates.
- ``demo-pinball-300``: the same demo with 300 cloning updates (its plan's
  ``fit_options["steps"] = 300``) makes ``demo-pinball-ball-map.png``.
- ``repro-mountaincar``: ``demokit reproduce mountaincar-rr`` (about 6 minutes)
  makes ``repro-mountaincar-demonstrations.png`` and ``repro-mountaincar-comparison.png``.
- ``repro-hopper``: ``demokit reproduce hopper-rr`` (about 33 minutes) makes
  ``repro-hopper-demonstrations.png`` and ``repro-hopper-comparison.png``.

The docs' tables beside these figures are the numbers those runs printed: rerun a
figure together with its table.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

HERE = Path(__file__).resolve().parent


def demo(task: str, fit_steps: int | None = None) -> Callable[[Path], Path]:
    """A run of the demo of ``task`` into a folder; returns its report folder."""

    def run(out: Path) -> Path:
        from demokit.demo import PLANS, run_demo

        plan = PLANS[task]
        if fit_steps is not None:
            plan = dataclasses.replace(plan, fit_options={**plan.fit_options, "steps": fit_steps})
        run_demo(task, out, plan=plan)
        return out / task / "report"

    return run


def reproduce(task: str) -> Callable[[Path], Path]:
    """A run of ``demokit reproduce task`` into a folder; returns its report folder."""

    def run(out: Path) -> Path:
        from demokit.cli import main

        if main(["reproduce", task, "--out", str(out)]) != 0:
            raise SystemExit(f"demokit reproduce {task} failed")
        return out / task / "report"

    return run


#: name: (the run, {plot in its report: image here}).
FIGURES: dict[str, tuple[Callable[[Path], Path], dict[str, str]]] = {
    "demo-mountaincar": (demo("mountaincar-rr"), {
        "demonstrations.png": "demo-mountaincar-demonstrations.png",
        "comparison.png": "demo-mountaincar-comparison.png"}),
    "demo-hopper": (demo("hopper-rr"), {
        "demonstrations.png": "demo-hopper-demonstrations.png",
        "comparison.png": "demo-hopper-comparison.png"}),
    "demo-pinball": (demo("pinball-rr"), {"ball_map.png": "demo-pinball-ball-map-1000.png"}),
    "demo-pinball-300": (demo("pinball-rr", fit_steps=300), {
        "ball_map.png": "demo-pinball-ball-map.png"}),
    "repro-mountaincar": (reproduce("mountaincar-rr"), {
        "demonstrations.png": "repro-mountaincar-demonstrations.png",
        "comparison.png": "repro-mountaincar-comparison.png"}),
    "repro-hopper": (reproduce("hopper-rr"), {
        "demonstrations.png": "repro-hopper-demonstrations.png",
        "comparison.png": "repro-hopper-comparison.png"}),
}  # fmt: skip


def main(names: list[str]) -> None:
    unknown = [n for n in names if n not in FIGURES]
    if not names or unknown:
        raise SystemExit(f"usage: {sys.argv[0]} NAME ...; names: {', '.join(FIGURES)}")
    for name in names:
        run, images = FIGURES[name]
        with tempfile.TemporaryDirectory() as tmp:
            report = run(Path(tmp) / "out")
            for plot, image in images.items():
                shutil.copyfile(report / plot, HERE / image)
                print(HERE / image)


if __name__ == "__main__":
    main(sys.argv[1:])
