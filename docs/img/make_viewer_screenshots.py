"""Regenerate the viewer screenshots in this folder: replay window, browse site, report page.

Run from the repository root: ``python docs/img/make_viewer_screenshots.py``. It records
40 scripted Mountain Car-RR, 8 Hopper-RR and one Video Pinball-RR episode in a temporary
folder, runs a small sweep (about two minutes on two cores) and takes the page screenshots
with headless Chromium (the ``chromium`` executable on PATH).
``python docs/img/make_viewer_screenshots.py browse`` makes only the browse pages
(``browse-hopper.png`` and the three ``browse-episode-*.png``), in well under a minute.
``python docs/img/make_viewer_screenshots.py report`` makes only ``report-mountaincar.png``
(the report page of that small sweep). With no argument it makes all of them and
``replay-hopper.png`` (the replay window at frame 40 of a Hopper-RR episode).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

from demokit.cli import main as demokit
from demokit.datasets import open_dataset
from demokit.viewer.replay import ReplaySession

HERE = Path(__file__).resolve().parent


def chromium_screenshot(page: Path, png: Path, width: int, height: int, fragment: str = "") -> None:
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        raise SystemExit("needs chromium on PATH")
    url = page.resolve().as_uri() + fragment
    subprocess.run(
        [exe, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
         f"--window-size={width},{height}", f"--screenshot={png}", url],
        check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip


def run(*argv: str) -> None:
    if demokit(list(argv)) != 0:
        raise SystemExit(f"demokit {' '.join(argv)} failed")


def episode_page(dataset: str, site: str, index: int) -> Path:
    """The page of the ``index``-th episode of ``dataset`` in its browse ``site``."""
    with open_dataset(dataset) as reader:
        name = reader.episode_ids[index]
    return Path(site) / "episodes" / f"{name}.html"


def browse_pages() -> None:
    """The browse index of Hopper-RR and the timeline of one episode of each task."""
    run("record", "hopper-rr", "--agent", "scripted", "--episodes", "8",
        "--out", "hopper-demos.h5")  # fmt: skip
    run("browse", "hopper-demos.h5", "--out", "hopper-site")
    chromium_screenshot(Path("hopper-site/index.html"), HERE / "browse-hopper.png", 1200, 1150)
    chromium_screenshot(
        episode_page("hopper-demos.h5", "hopper-site", 1),
        HERE / "browse-episode-hopper.png",
        1200,
        1500,
        "#t=30",
    )
    run("record", "mountaincar-rr", "--agent", "scripted", "--episodes", "6", "--seed", "3",
        "--out", "mc-small")  # fmt: skip
    run("browse", "mc-small", "--out", "mc-site")
    chromium_screenshot(
        episode_page("mc-small", "mc-site", 3),
        HERE / "browse-episode-mountaincar.png",
        1200,
        1250,
        "#t=70",
    )
    run("record", "pinball-rr", "--agent", "scripted", "--episodes", "1", "--seed", "2",
        "--max-steps", "1200", "--out", "pin-demos")  # fmt: skip
    run("browse", "pin-demos", "--out", "pin-site")
    chromium_screenshot(
        episode_page("pin-demos", "pin-site", 0),
        HERE / "browse-episode-pinball.png",
        1200,
        1300,
        "#t=400",
    )


def replay_window() -> None:
    """The replay window 40 frames into a Hopper-RR episode (needs ``browse_pages``' data)."""
    with open_dataset("hopper-demos.h5") as reader:
        session = ReplaySession(reader, [reader.episode_ids[1]])
        for _ in range(40):
            session.tick(1 / 30)
        session.screenshot(HERE / "replay-hopper.png")
        session.close()


def report_page() -> None:
    """The report page of a small Mountain Car-RR sweep (about two minutes on two cores)."""
    run("record", "mountaincar-rr", "--agent", "scripted", "--episodes", "40",
        "--out", "mc-demos")  # fmt: skip
    run("sweep", "mc-demos", "--q", "1", "--q", "0.5", "--q", "0.1", "--seeds", "3",
        "--baseline", "sarsa", "--baseline-steps", "4000", "--episodes", "5",
        "--fit-steps", "300", "--out", "mc-sweep")  # fmt: skip
    run("report", "mc-sweep", "--dataset", "mc-demos", "--out", "mc-report")
    chromium_screenshot(Path("mc-report/index.html"), HERE / "report-mountaincar.png", 1200, 2300)


def main() -> None:
    which = sys.argv[1:]
    if which not in ([], ["browse"], ["report"]):
        raise SystemExit(f"usage: {sys.argv[0]} [browse|report]")
    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(tmp)  # relative paths, so the pages name no folder of this machine
        if which != ["report"]:
            browse_pages()
        if which == []:
            replay_window()
        if which != ["browse"]:
            report_page()


if __name__ == "__main__":
    main()
