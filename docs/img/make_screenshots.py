"""Regenerate the recorder window screenshots in this folder (headless).

Run from the repository root: ``python docs/img/make_screenshots.py``.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import pygame

from demokit.datasets import open_writer
from demokit.envs import make_task
from demokit.recorder.record import RecordConfig, human_session

HERE = Path(__file__).parent

# (task, [(frame, event type, key)], frames to play)
SCRIPTS = {
    "mountaincar-rr": ([(0, pygame.KEYDOWN, pygame.K_LEFT), (25, pygame.KEYUP, pygame.K_LEFT),
                        (25, pygame.KEYDOWN, pygame.K_RIGHT)], 70),
    "hopper-rr": ([(0, pygame.KEYDOWN, pygame.K_e), (6, pygame.KEYDOWN, pygame.K_q),
                   (9, pygame.KEYUP, pygame.K_q)], 14),
    "pinball-rr": ([(0, pygame.KEYDOWN, pygame.K_DOWN), (30, pygame.KEYUP, pygame.K_DOWN),
                    (30, pygame.KEYDOWN, pygame.K_SPACE), (34, pygame.KEYUP, pygame.K_SPACE)], 140),
}  # fmt: skip


def main() -> None:
    for task, (events, n) in SCRIPTS.items():
        with tempfile.TemporaryDirectory() as tmp:
            cfg = RecordConfig(task=task, out=Path(tmp) / "ds", seed=0, operator="docs")
            env = make_task(cfg.spec.id, **cfg.resolved_task_kwargs())
            with open_writer(cfg.out_path(), cfg.spec.id) as writer:
                session = human_session(cfg, writer, env)
                for frame in range(n):
                    for at, kind, key in events:
                        if at == frame:
                            pygame.event.post(pygame.event.Event(kind, key=key))
                    session.tick()
                session.screenshot(str(HERE / f"record-{task}.png"))
                session.end()
            env.close()
        print("wrote", HERE / f"record-{task}.png")


if __name__ == "__main__":
    main()
