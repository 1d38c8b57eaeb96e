"""Regenerate the recorder window screenshots in this folder.

Run from the repository root::

    python docs/img/make_screenshots.py            # headless: saves the window's surface
    xvfb-run -s "-screen 0 1280x800x24" python docs/img/make_screenshots.py --x11

With ``--x11`` the session opens a real X window (under Xvfb, or on a desktop)
and every picture is grabbed from the X server's screen, so it shows what a
player sees. Key presses are posted pygame events in both cases; the start
countdown runs on a clock the script moves, so the same pictures come out on
a loaded machine (only the fps numbers differ).

Pictures: ``record-<task>.png`` (play, with the HUD), and for Mountain Car-RR
and Hopper-RR ``record-<task>-ready.png`` (the wait before an episode, with its
countdown) and ``record-<task>-card.png`` (the end-of-episode card);
``record-mountaincar-rr-confirm.png`` shows what escape asks mid-episode. That is:
``record-mountaincar-rr.png``, ``record-mountaincar-rr-ready.png``,
``record-mountaincar-rr-card.png``, ``record-mountaincar-rr-confirm.png``,
``record-hopper-rr.png``, ``record-hopper-rr-ready.png``, ``record-hopper-rr-card.png``
and ``record-pinball-rr.png``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).parent


class Clock:
    """The countdown clock, moved by the script."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


# Per task: (frame, event type, key name) to post while playing, frames to play, and
# whether to play the episode to its end for the card (with the keys that end it soon).
SCRIPTS: dict[str, tuple[list[tuple[int, str, str]], int, list[str] | None]] = {
    "mountaincar-rr": ([(0, "down", "left"), (25, "up", "left"), (25, "down", "right")], 70,
                       ["left"]),
    "hopper-rr": ([(0, "down", "e"), (6, "down", "q"), (9, "up", "q")], 14, ["a", "s", "d"]),
    "pinball-rr": ([(0, "down", "down"), (30, "up", "down"), (30, "down", "space"),
                    (34, "up", "space")], 140, None),
}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--x11", action="store_true", help="grab a real X window's screen")
    args = parser.parse_args()
    if args.x11:
        os.environ["SDL_VIDEODRIVER"] = "x11"
        os.environ["SDL_VIDEO_WINDOW_POS"] = "0,0"
    else:
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    for task, script in SCRIPTS.items():
        shoot(task, *script, x11=args.x11)


def shoot(
    task: str,
    events: list[tuple[int, str, str]],
    n: int,
    card_keys: list[str] | None,
    x11: bool,
) -> None:
    import pygame

    from demokit.datasets import open_writer
    from demokit.envs import make_task
    from demokit.recorder.record import RecordConfig, human_session

    def save(session: Any, name: str) -> None:
        path = HERE / name
        if x11:
            from PIL import ImageGrab

            time.sleep(0.3)  # let the X server draw the last frame
            w, h = session.size
            ImageGrab.grab(xdisplay=os.environ.get("DISPLAY")).crop((0, 0, w, h)).save(path)
        else:
            session.screenshot(str(path))
        print("wrote", path)

    def post(kind: str, key: str) -> None:
        etype = pygame.KEYDOWN if kind == "down" else pygame.KEYUP
        pygame.event.post(pygame.event.Event(etype, key=pygame.key.key_code(key)))

    clock = Clock()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = RecordConfig(
            task=task, out=Path(tmp) / "ds", seed=0, operator="docs", episodes=3, countdown=5
        )
        env = make_task(cfg.spec.id, **cfg.resolved_task_kwargs())
        with open_writer(cfg.out_path(), cfg.spec.id) as writer:
            session = human_session(cfg, writer, env, now=clock)
            clock.t = 1.2  # "or wait: 4"
            session.tick()
            if card_keys is not None:
                save(session, f"record-{task}-ready.png")
            post("down", "return")
            session.tick()
            for frame in range(n):
                for at, kind, key in events:
                    if at == frame:
                        post(kind, key)
                session.tick()
            save(session, f"record-{task}.png")
            if task == "mountaincar-rr":
                post("down", "escape")
                session.tick()
                save(session, f"record-{task}-confirm.png")
                post("down", "n")  # go on
                session.tick()
            if card_keys is not None:
                for key in {k for _, kind, k in events if kind == "down"}:
                    post("up", key)
                for key in card_keys:  # keys that end the episode soon (or never: a time-out)
                    post("down", key)
                while session.phase == "play":
                    session.tick()
                clock.t += 1.0
                session.tick()
                save(session, f"record-{task}-card.png")
            session.end()
        env.close()


if __name__ == "__main__":
    main()
