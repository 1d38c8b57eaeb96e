"""The keyboard session: a pygame window, a fixed-rate loop, episodes streamed to the store.

One :meth:`HumanSession.tick` is one frame: read the pygame events (key
state from ``KEYDOWN``/``KEYUP``, controls), play one step with the action
the held keys map to (while an episode is being played), store it, draw the
view, the HUD and any card over the view, and wait for the next frame
deadline. :meth:`HumanSession.run` ticks until the session is over; tests post
events and call :meth:`tick` themselves.

A session moves through these phases (:attr:`HumanSession.phase`):

- ``"ready"``: before every episode, the first one too. The task shows its
  start state under a card ("press any key to start", a countdown) and
  nothing is stepped. Any key that is not a control starts the episode (an
  action key also acts from the first step); so does the end of the
  countdown, unless it is 0 (then only a key starts); the first step is
  played on the next frame, with the keys held then. After an episode the
  card also shows how it ended: its proxy and true return, its length, and
  why it ended (terminated, time-out, discarded), and keys pressed in the
  first :data:`CARD_LOCK_S` seconds do not skip it.
- ``"play"``: one step per frame.
- ``"confirm"``: ``escape`` while an episode is being played asks first; play
  is held. ``escape`` again, ``y`` or ``return`` ends the session, any other
  key goes back to the episode.
- ``"finished"``: every episode asked for is stored; the last card shows
  until a key is pressed or the countdown ends, then the session ends.

Controls (defaults; see :mod:`demokit.views.keymaps`):

- ``p``: pause / resume. While paused nothing is stepped or stored, the
  countdown stops, and the paused time does not count towards the achieved
  frame rate.
- ``backspace``: discard the current episode (nothing of it stays in the
  dataset); the card says so and the episode starts again with the same seed.
- ``escape``: end the session (asking first while an episode is being
  played); closing the window ends it at once. A finished episode is always
  kept. The episode being played is dropped when ``on_quit="discard"`` (the
  default: a partial episode's returns are not comparable with whole ones)
  and kept with status ``ended_by_operator`` when ``on_quit="keep"``; an
  episode with no steps yet is always dropped.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from demokit._optional import require_package
from demokit.datasets.core.api import EpisodeInfo
from demokit.errors import ConfigError
from demokit.recorder.clock import FrameClock
from demokit.recorder.stream import EpisodeStream
from demokit.views.hud import (
    PANEL_WIDTH,
    Card,
    Hud,
    HudState,
    make_view,
)
from demokit.views.keymaps import KeyMap, KeyState

ON_QUIT = ("keep", "discard")
_ON_QUIT_WORDS = {"keep": "kept as ended_by_operator", "discard": "discarded"}


#: Seconds a start countdown lasts by default.
DEFAULT_COUNTDOWN_S = 3.0

#: Seconds after an episode ends during which keys do not skip its card.
CARD_LOCK_S = 0.6


@dataclass(frozen=True)
class EpisodeEnd:
    """How one episode of the session ended (what its card shows).

    Attributes:
        episode: Its number in the session (1-based).
        outcome: ``"stored"`` or ``"discarded"``.
        reason: Why it ended, in words (``"terminated: reached the flag"``,
            ``"time-out after 200 steps"``, ``"discarded with backspace"``).
        steps: Steps played.
        proxy_return: Its proxy return.
        true_return: Its true return.
    """

    episode: int
    outcome: str
    reason: str
    steps: int
    proxy_return: float
    true_return: float


#: SDL video drivers that open no visible window.
HEADLESS_DRIVERS = ("offscreen", "dummy")


def check_display() -> str:
    """Start pygame's display, or fail with a one-line error saying what to do.

    Returns:
        SDL's video driver: one of :data:`HEADLESS_DRIVERS` only when
        ``SDL_VIDEODRIVER`` asks for it (see :func:`blind_warning`).

    Raises:
        ConfigError: When no window can be opened (no display, bad SDL driver).
    """
    pg = require_package("pygame", "record")
    _private_runtime_dir()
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
    return str(driver)


def _private_runtime_dir() -> None:
    """Give this process a private, empty ``XDG_RUNTIME_DIR`` when it has no usable one.

    SDL probes Wayland while it looks for a display, and libwayland prints "error:
    XDG_RUNTIME_DIR is invalid or not set" on stderr when the variable is unset or not
    an absolute folder: noise before demokit's own message. No Wayland server can be
    reached without that folder anyway (unless ``WAYLAND_DISPLAY`` is a full path), so
    an empty one of our own changes nothing but the noise; it is removed at exit.
    """
    import atexit
    import tempfile

    current = os.environ.get("XDG_RUNTIME_DIR", "")
    if (current.startswith("/") and os.path.isdir(current)) or os.environ.get(
        "WAYLAND_DISPLAY", ""
    ).startswith("/"):
        return
    folder = tempfile.mkdtemp(prefix="demokit-runtime-")  # mode 0700, as the spec asks
    os.environ["XDG_RUNTIME_DIR"] = folder
    atexit.register(_remove_empty_folder, folder)


def _remove_empty_folder(folder: str) -> None:
    with contextlib.suppress(OSError):
        os.rmdir(folder)


def blind_warning(driver: str) -> str | None:
    """The one-line warning of a human session on a driver that opens no window, or None.

    >>> blind_warning("x11") is None
    True
    """
    if driver not in HEADLESS_DRIVERS:
        return None
    return (
        f"warning: SDL_VIDEODRIVER={driver}: the recording window is invisible and no key "
        "reaches it, so every step is stored as played with no key held; record "
        "headless data with --agent scripted instead"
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
        countdown: Seconds before an episode starts by itself; 0 = only a key
            starts it.
        now: The clock countdowns are measured with (seconds, monotonic).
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
        countdown: float = DEFAULT_COUNTDOWN_S,
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        if on_quit not in ON_QUIT:
            raise ConfigError(f"Expected on_quit in {ON_QUIT}, got {on_quit!r}")
        if not countdown >= 0:
            raise ConfigError(f"Expected countdown >= 0 seconds, got {countdown}")
        pg = require_package("pygame", "record")
        self._pg = pg
        pg.font.init()
        self.stream = stream
        self.keymap = keymap
        self.task_name = task_name
        self.episodes = episodes
        self.seed_of = seed_of
        self.on_quit = on_quit
        self.countdown = float(countdown)
        self._now = now
        self.keys = KeyState(keymap)
        self.clock = FrameClock(fps)
        self.infos: list[EpisodeInfo] = []
        self.ends: list[EpisodeEnd] = []
        self.phase = "ready"
        self.paused = False
        self.over = False
        self.frames = 0
        self.message = ""
        self.last_action = "-"
        self._wait_left = self.countdown
        self._wait_mark = now()
        self._lock_until = 0.0
        self._preview = keymap.play.proxy_preview
        self._preview_sum = 0.0
        shape = tuple(getattr(stream.env.observation_space, "shape", None) or (2,))
        self.view = make_view(keymap.play, shape)
        vw, vh = self.view.size
        self.size = (vw + PANEL_WIDTH, max(vh, 560))
        check_display()
        self.screen = pg.display.set_mode(self.size)
        self.screen.fill((24, 26, 32))  # once: view and panel redraw their own areas
        pg.display.set_caption(f"demokit record: {task_name}")
        self.hud = Hud(keymap, task_name, _ON_QUIT_WORDS[on_quit], self.view.segment_colours)
        self._begin()
        self.draw()

    # One frame -----------------------------------------------------------
    def tick(self) -> bool:
        """Run one frame; return False once the session is over."""
        if self.over:
            return False
        start = False
        pg = self._pg
        for event in pg.event.get():
            control = self.keys.handle(event)
            if event.type == pg.QUIT:
                self.end()
                return False
            pressed = event.type == pg.KEYDOWN and control is None
            if self.phase == "confirm":
                if control == "end" or (pressed and event.key in (pg.K_y, pg.K_RETURN)):
                    self.end()
                    return False
                if event.type == pg.KEYDOWN:
                    self.phase = "play"
                    self.message = "go on"
                continue
            if control == "pause":
                self._toggle_pause()
            elif control == "discard" and self.phase == "play":
                self._restart_episode()
            elif control == "end":
                if self.phase == "play" and self.stream.steps > 0:
                    self.phase = "confirm"
                    self.stream.mark_pause()
                else:
                    self.end()
                    return False
            elif pressed and self.phase in ("ready", "finished"):
                start = start or self._now() >= self._lock_until
        if self.phase == "finished":
            if start or self._countdown_done():
                self.end()
                return False
        elif self.phase == "play" and not self.paused:
            self._step()
        elif self.phase == "ready" and (start or self._countdown_done()):
            self.phase = "play"  # the first step is played on the next frame
            self.paused = False
            self.stream.mark_pause()  # the wait does not count towards the achieved fps
            self.message = f"episode {len(self.infos) + 1} started"
            self.keys.take_frame_keys()
        else:
            self.keys.take_frame_keys()  # taps while waiting do not carry into play (held keys do)
        if self.over:
            return False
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

    def _step(self) -> None:
        held = self.keys.take_frame_keys()
        choice = self.keymap.action_for(held)
        self.last_action = choice.label
        done = self.stream.step(choice, {"keys_held": self.keymap.keys_mask(held)})
        if self._preview is not None:
            self._preview_sum += float(self.stream.info.get("channels", {})[self._preview[0]])
        if not done:
            return
        steps = self.stream.steps
        proxy, true = self.stream.proxy_return, self.stream.true_return
        terminated = self.stream.terminated
        self.infos.append(self.stream.finish("complete"))
        n = len(self.infos)
        if terminated:
            reason = f"terminated: {self.keymap.play.terminated_words}"
        else:
            reason = f"time-out after {steps} steps"
        self.ends.append(EpisodeEnd(n, "stored", reason, steps, proxy, true))
        self.message = f"episode {n} stored ({steps} steps)"
        if self.episodes is not None and n >= self.episodes:
            self._wait(final=True)
        else:
            self._begin()

    # Waiting -------------------------------------------------------------
    def _begin(self) -> None:
        """Reset the task for the next episode and wait for the player."""
        n = len(self.infos)
        self.stream.begin(self.seed_of(n), extra={"episode_in_session": n})
        self._preview_sum = 0.0
        self._wait(final=False)

    def _wait(self, final: bool) -> None:
        self.phase = "finished" if final else "ready"
        self.paused = False
        self._wait_left = self.countdown
        self._wait_mark = self._now()
        self._lock_until = self._wait_mark + (CARD_LOCK_S if self.ends else 0.0)
        self.keys.take_frame_keys()

    def _countdown_done(self) -> bool:
        return self.countdown > 0 and not self.paused and self.seconds_left() <= 0

    def seconds_left(self) -> float:
        """Seconds until the episode starts by itself (the countdown; inf when there is none)."""
        if self.countdown <= 0:
            return math.inf
        if self.paused:
            return self._wait_left
        return self._wait_left - (self._now() - self._wait_mark)

    def _toggle_pause(self) -> None:
        if self.phase in ("ready", "finished") and not self.paused:
            self._wait_left = self.seconds_left()
        self.paused = not self.paused
        self._wait_mark = self._now()
        self.stream.mark_pause()
        self.message = "paused" if self.paused else "resumed"

    # Controls ------------------------------------------------------------
    def _restart_episode(self) -> None:
        n = len(self.infos)
        end = EpisodeEnd(
            n + 1,
            "discarded",
            "discarded with backspace",
            self.stream.steps,
            self.stream.proxy_return,
            self.stream.true_return,
        )
        self.stream.discard()
        self.ends.append(end)
        self.message = "episode discarded, restarted"
        self._begin()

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
    def proxy_note(self) -> str:
        """What the HUD shows for a proxy paid at the end (Hopper: the mean ankle angle so far)."""
        if self._preview is None:
            return ""
        steps = self.stream.steps
        mean = self._preview_sum / steps if steps else 0.0
        return f"{self._preview[1]} {mean:8.3f}"

    def hud_state(self) -> HudState:
        """What the HUD shows now."""
        return HudState(
            episode=min(len(self.infos) + 1, self.episodes or len(self.infos) + 1),
            episodes=self.episodes,
            step=self.stream.steps,
            proxy_return=self.stream.proxy_return,
            true_return=self.stream.true_return,
            fps=self.clock.achieved_fps,
            target_fps=self.clock.fps,
            paused=self.paused,
            action_label=self.last_action,
            message=self.message,
            proxy_note=self.proxy_note(),
        )

    def card(self) -> Card | None:
        """The card over the view now, or ``None`` while an episode is being played."""
        if self.phase == "play":
            return None
        if self.phase == "confirm":
            lost = "kept as ended_by_operator" if self.on_quit == "keep" else "discarded"
            return Card(
                "End the session?",
                [f"this episode ({self.stream.steps} steps) will be {lost}"],
                "escape / y: end the session   any other key: go on",
            )
        lines: list[str] = []
        if self.ends:
            last = self.ends[-1]
            lines = [
                f"episode {last.episode} {last.outcome}: {last.reason}",
                f"proxy return {last.proxy_return:.3f}   true return {last.true_return:.3f}",
                f"{last.steps} steps",
            ]
        left = self.seconds_left()
        if self.phase == "finished":
            title = f"All {len(self.infos)} episodes stored"
            prompt = "press any key to close"
        else:
            n = len(self.infos) + 1
            title = f"Episode {n}" + (f" of {self.episodes}" if self.episodes else "")
            prompt = "press any key to start"
        if self.paused:
            prompt += " (paused: p resumes the countdown)"
        elif math.isfinite(left):
            prompt += f", or wait: {max(1, math.ceil(left))}"
        return Card(title, lines, prompt)

    def draw(self) -> None:
        """Draw the view, the HUD and the card, and show them."""
        pg = self._pg
        self.view.draw(self.screen, (0, 0), self.stream.env, self.stream.observation)
        vw, vh = self.view.size
        card = self.card()
        if card is not None:
            self.hud.draw_card(self.screen, (0, 0, vw, vh), card)
        self.hud.draw(self.screen, (vw, 0, PANEL_WIDTH, self.size[1]), self.hud_state())
        pg.display.flip()

    def screenshot(self, path: str) -> None:
        """Save the window's surface as an image (PNG by the file's suffix)."""
        self._pg.image.save(self.screen, path)

    @property
    def surface(self) -> Any:
        """The window's surface."""
        return self.screen
