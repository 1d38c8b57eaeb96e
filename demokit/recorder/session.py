"""The keyboard session: a pygame window, a fixed-rate loop, episodes streamed to the store.

One :meth:`HumanSession.tick` is one frame: read the pygame events (key
state from ``KEYDOWN``/``KEYUP``, controls), play one step with the action
the held keys map to (unless paused), store it, draw the view and the HUD, and
wait for the next frame deadline. :meth:`HumanSession.run` ticks until the
session is over; tests post events and call :meth:`tick` themselves.

Controls (defaults; see :mod:`demokit.recorder.keymaps`):

- ``p``: pause / resume. While paused nothing is stepped or stored and the
  paused time does not count towards the achieved frame rate.
- ``backspace``: discard the current episode (nothing of it stays in the
  dataset) and restart it with the same seed.
- ``escape`` or closing the window: end the session. A finished episode is
  always kept. The episode being played is dropped when ``on_quit="discard"``
  (the default: a partial episode's returns are not comparable with whole
  ones) and kept with status ``ended_by_operator`` when ``on_quit="keep"``; an
  episode with no steps yet is always dropped.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

from demokit._optional import require_package
from demokit.datasets.api import EpisodeInfo
from demokit.errors import ConfigError
from demokit.recorder.clock import FrameClock
from demokit.recorder.hud import PANEL_WIDTH, Hud, HudState, make_view
from demokit.recorder.keymaps import KeyMap, KeyState
from demokit.recorder.stream import EpisodeStream

ON_QUIT = ("keep", "discard")
_ON_QUIT_WORDS = {"keep": "kept as ended_by_operator", "discard": "discarded"}


#: SDL video drivers that open no visible window.
HEADLESS_DRIVERS = ("offscreen", "dummy")


def check_display() -> None:
    """Start pygame's display, or fail with a one-line error saying what to do.

    Raises:
        ConfigError: When no window can be opened (no display, bad SDL driver).
    """
    pg = require_package("pygame", "record")
    try:
        pg.display.init()
    except pg.error as exc:
        raise ConfigError(
            f"Expected a display to open the recording window, got {exc}; "
            "run on a desktop session, or record headless with --agent scripted"
        ) from exc
    # With no display SDL falls back to a window nobody sees; only take that on request.
    driver = pg.display.get_driver()
    if driver in HEADLESS_DRIVERS and os.environ.get("SDL_VIDEODRIVER") != driver:
        pg.display.quit()
        raise ConfigError(
            f"Expected a display to open the recording window, got only SDL's {driver!r} "
            "driver (no window anyone can see); run on a desktop session, record headless "
            "with --agent scripted, or set SDL_VIDEODRIVER=dummy to play blind on purpose"
        )


class HumanSession:
    """A keyboard recording session in a pygame window.

    Args:
        stream: The episode stream (task env + dataset writer).
        keymap: The key bindings.
        task_name: Shown in the window title and the HUD.
        episodes: Stop after this many stored episodes (``None``: until ended).
        seed_of: Episode number (0-based, in this session) to reset seed.
        fps: Target frame rate; ``None`` or 0 for no cap.
        on_quit: ``"keep"`` or ``"discard"``: what ending the session does to
            the episode being played.
    """

    def __init__(
        self,
        stream: EpisodeStream,
        keymap: KeyMap,
        task_name: str,
        episodes: int | None,
        seed_of: Callable[[int], int | None],
        fps: float | None,
        on_quit: str = "discard",
    ) -> None:
        if on_quit not in ON_QUIT:
            raise ConfigError(f"Expected on_quit in {ON_QUIT}, got {on_quit!r}")
        pg = require_package("pygame", "record")
        self._pg = pg
        pg.font.init()
        self.stream = stream
        self.keymap = keymap
        self.task_name = task_name
        self.episodes = episodes
        self.seed_of = seed_of
        self.on_quit = on_quit
        self.keys = KeyState(keymap)
        self.clock = FrameClock(fps)
        self.infos: list[EpisodeInfo] = []
        self.paused = False
        self.over = False
        self.frames = 0
        self.message = ""
        self.last_action = "-"
        shape = tuple(getattr(stream.env.observation_space, "shape", None) or (2,))
        self.view = make_view(keymap.scheme, shape)
        vw, vh = self.view.size
        self.size = (vw + PANEL_WIDTH, max(vh, 520))
        check_display()
        self.screen = pg.display.set_mode(self.size)
        self.screen.fill((24, 26, 32))  # once: view and panel redraw their own areas
        pg.display.set_caption(f"demokit record: {task_name}")
        self.hud = Hud(keymap, task_name, _ON_QUIT_WORDS[on_quit])
        stream.begin(seed_of(0), extra={"episode_in_session": 0})
        self.draw()

    # One frame -----------------------------------------------------------
    def tick(self) -> bool:
        """Run one frame; return False once the session is over."""
        if self.over:
            return False
        for control in self.keys.handle_all(self._pg.event.get()):
            if control == "pause":
                self.paused = not self.paused
                self.stream.mark_pause()
                self.message = "paused" if self.paused else "resumed"
            elif control == "discard":
                self._restart_episode()
            elif control == "end":
                self.end()
                return False
        held = self.keys.take_frame_keys()
        if not self.paused:
            choice = self.keymap.action_for(held)
            self.last_action = choice.label
            done = self.stream.step(choice, {"keys_held": self.keymap.keys_mask(held)})
            if done:
                self.infos.append(self.stream.finish("complete"))
                self.message = f"episode {len(self.infos)} stored ({self.stream.steps} steps)"
                if self.episodes is not None and len(self.infos) >= self.episodes:
                    self.end()
                    return False
                n = len(self.infos)
                self.stream.begin(self.seed_of(n), extra={"episode_in_session": n})
        self.draw()
        self.clock.tick()
        self.frames += 1
        return True

    def run(self) -> list[EpisodeInfo]:
        """Tick until the session ends; return the stored episodes' index rows."""
        try:
            while self.tick():
                pass
        except BaseException:
            self.end()
            raise
        return self.infos

    # Controls ------------------------------------------------------------
    def _restart_episode(self) -> None:
        n = len(self.infos)
        self.stream.discard()
        self.stream.begin(self.seed_of(n), extra={"episode_in_session": n})
        self.message = "episode discarded, restarted"

    def end(self) -> None:
        """End the session: keep or drop the episode being played, close the window."""
        if self.over:
            return
        self.over = True
        if self.stream.active:
            if self.on_quit == "keep" and self.stream.steps > 0:
                self.infos.append(self.stream.finish("ended_by_operator"))
            else:
                self.stream.discard()
        self._pg.display.quit()

    # Drawing -------------------------------------------------------------
    def hud_state(self) -> HudState:
        """What the HUD shows now."""
        return HudState(
            episode=len(self.infos) + 1,
            episodes=self.episodes,
            step=self.stream.steps,
            proxy_return=self.stream.proxy_return,
            true_return=self.stream.true_return,
            fps=self.clock.achieved_fps,
            target_fps=self.clock.fps,
            paused=self.paused,
            action_label=self.last_action,
            message=self.message,
        )

    def draw(self) -> None:
        """Draw the view and the HUD and show them."""
        pg = self._pg
        self.view.draw(self.screen, (0, 0), self.stream.env, self.stream.observation)
        vw = self.view.size[0]
        self.hud.draw(self.screen, (vw, 0, PANEL_WIDTH, self.size[1]), self.hud_state())
        pg.display.flip()

    def screenshot(self, path: str) -> None:
        """Save the window's surface as an image (PNG by the file's suffix)."""
        self._pg.image.save(self.screen, path)

    @property
    def surface(self) -> Any:
        """The window's surface."""
        return self.screen
