"""Regenerate the viewer screenshots in this folder: replay window, browse site, report page.

Run from the repository root: ``python docs/img/make_viewer_screenshots.py``. It records
40 scripted Mountain Car-RR and 8 Hopper-RR episodes in a temporary folder, runs a small
sweep (about two minutes on two cores) and takes the page screenshots with headless
Chromium (the ``chromium`` executable on PATH).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from demokit.cli import main as demokit
from demokit.datasets import open_dataset
from demokit.viewer.replay import ReplaySession

HERE = Path(__file__).resolve().parent


def chromium_screenshot(page: Path, png: Path, width: int, height: int) -> None:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        raise SystemExit("needs chromium on PATH")
    subprocess.run(
        [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
         f"--window-size={width},{height}", f"--screenshot={png}", page.resolve().as_uri()],
        check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip


def run(*argv: str) -> None:
    if demokit(list(argv)) != 0:
        raise SystemExit(f"demokit {' '.join(argv)} failed")


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(tmp)  # relative paths, so the pages name no folder of this machine
        run(
            "record",
            "hopper-rr",
            "--agent",
            "scripted",
            "--episodes",
            "8",
            "--out",
            "hopper-demos.h5",
        )
        with open_dataset("hopper-demos.h5") as reader:
            session = ReplaySession(reader, [reader.episode_ids[1]])
            for _ in range(40):
                session.tick(1 / 30)
            session.screenshot(HERE / "replay-hopper.png")
            session.close()
        run("browse", "hopper-demos.h5", "--out", "hopper-site", "--previews", "4")
        chromium_screenshot(Path("hopper-site/index.html"), HERE / "browse-hopper.png", 1200, 1150)
        run(
            "record",
            "mountaincar-rr",
            "--agent",
            "scripted",
            "--episodes",
            "40",
            "--out",
            "mc-demos",
        )
        run("sweep", "mc-demos", "--q", "1", "--q", "0.5", "--q", "0.1", "--seeds", "3",
            "--baseline", "sarsa", "--baseline-steps", "4000", "--episodes", "5",
            "--fit-steps", "300", "--out", "mc-sweep")  # fmt: skip
        run("report", "mc-sweep", "--dataset", "mc-demos", "--out", "mc-report")
        chromium_screenshot(
            Path("mc-report/index.html"), HERE / "report-mountaincar.png", 1200, 2300
        )


if __name__ == "__main__":
    main()
