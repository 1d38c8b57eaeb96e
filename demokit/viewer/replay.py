"""``demokit replay``: stored episodes played back in the recorder's window.

The window is the recorder's: the task's view (:mod:`demokit.views.hud`,
drawn by :class:`~demokit.views.frames.EpisodeFrames` from what the dataset
stores) and the HUD panel, which shows the episode, the step, the proxy and
true return so far, the step's proxy, true and implicit reward, and the
action played.

Controls (:data:`CONTROLS`): ``space``/``p`` pause, ``right``/``left`` one
step forward/back (held: keeps stepping), ``page down``/``page up`` seek a
tenth of the episode, ``home``/``end`` first/last frame, ``n``/``b`` next/
previous episode, ``up``/``down`` double/halve the speed, ``escape``/``q`` or
closing the window quit.

Key handling is separate from the loop: :class:`ReplayKeys` turns pygame
events into commands (key state from ``KEYDOWN``/``KEYUP``, so posted events
drive it as a keyboard does) and :class:`ReplayState` applies them, with no
pygame at all.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demokit._optional import require_package
from demokit._options import setting
from demokit.datasets import open_dataset
from demokit.datasets.core.episode_ids import check_episode_ids
from demokit.envs import resolve_task
from demokit.errors import ConfigError
from demokit.recorder.clock import FrameClock
from demokit.recorder.session import check_display
from demokit.views.frames import EpisodeFrames
from demokit.views.hud import PANEL_WIDTH, Hud, HudState
from demokit.views.keymaps import default_keymap
from demokit.views.video import played_fps

#: Command name -> (keys, what it does), in legend order.
CONTROLS: dict[str, tuple[tuple[str, ...], str]] = {
    "pause": (("space", "p"), "pause / play"),
    "forward": (("right",), "step forward (hold: keep going)"),
    "back": (("left",), "step back (hold: keep going)"),
    "seek_forward": (("page down",), "seek +10%"),
    "seek_back": (("page up",), "seek -10%"),
    "first": (("home",), "first frame"),
    "last": (("end",), "last frame"),
    "next": (("n",), "next episode"),
    "previous": (("b",), "previous episode"),
    "faster": (("up",), "speed x2"),
    "slower": (("down",), "speed /2"),
    "quit": (("escape", "q"), "quit"),
}
#: Commands that repeat every frame while their key is held.
REPEATING: tuple[str, ...] = ("forward", "back")
#: Slowest and fastest playback speed factors.
SPEED_RANGE: tuple[float, float] = (1 / 16, 64.0)


def legend() -> list[tuple[str, str]]:
    """(keys, what they do) rows for the HUD."""
    return [(" / ".join(keys), desc) for keys, desc in CONTROLS.values()]


class ReplayKeys:
    """Replay commands from pygame events; tracks held keys from ``KEYDOWN``/``KEYUP``."""

    def __init__(self) -> None:
        pg = require_package("pygame", "record")
        self._pg = pg
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self._codes = {
                pg.key.key_code(k): name for name, (keys, _) in CONTROLS.items() for k in keys
            }
        self._held: set[str] = set()

    @property
    def held(self) -> frozenset[str]:
        """The repeating commands whose key is held."""
        return frozenset(self._held)

    def handle(self, event: Any) -> str | None:
        """Update from one event; return the command it triggers, if any."""
        pg = self._pg
        if event.type == pg.QUIT:
            return "quit"
        if event.type == pg.KEYDOWN:
            name = self._codes.get(getattr(event, "key", None))
            if name in REPEATING:
                self._held.add(name)
            return name
        if event.type == pg.KEYUP:
            name = self._codes.get(getattr(event, "key", None))
            if name is not None:
                self._held.discard(name)
        elif event.type == getattr(pg, "WINDOWFOCUSLOST", -1):
            self._held.clear()
        return None

    def handle_all(self, events: Iterable[Any]) -> list[str]:
        """The commands of ``events``, in order."""
        return [c for c in (self.handle(e) for e in events) if c is not None]


@dataclass
class ReplayState:
    """Where playback is: which episode, which frame, paused or not, how fast.

    Args:
        lengths: Steps of each episode to play (frames are ``0..length``).
        fps: Frames per second at speed 1.
        speed: Initial speed factor.

    >>> s = ReplayState([10, 4], fps=30.0)
    >>> s.apply("last"); s.frame
    10
    >>> s.apply("next"); (s.episode, s.frame)
    (1, 0)
    """

    lengths: Sequence[int]
    fps: float
    speed: float = 1.0
    episode: int = 0
    frame: int = 0
    paused: bool = False
    over: bool = False
    message: str = ""
    _carry: float = 0.0

    def __post_init__(self) -> None:
        if not self.lengths:
            raise ConfigError("Expected at least one episode to replay, got none")
        if not self.fps > 0:
            raise ConfigError(f"Expected a replay frame rate > 0, got {self.fps}")
        self.speed = _check_speed(self.speed)

    @property
    def last_frame(self) -> int:
        return int(self.lengths[self.episode])

    def apply(self, command: str) -> None:
        """Apply one command (see :data:`CONTROLS`)."""
        n = self.last_frame
        if command == "pause":
            self.paused = not self.paused
            self.message = "paused" if self.paused else "playing"
        elif command in ("forward", "back"):
            self.paused = True
            self.frame = min(n, max(0, self.frame + (1 if command == "forward" else -1)))
            self.message = f"step {self.frame}"
        elif command in ("seek_forward", "seek_back"):
            jump = max(1, round(n / 10))
            self.frame = min(n, max(0, self.frame + (jump if command == "seek_forward" else -jump)))
            self.message = f"seek to step {self.frame}"
        elif command == "first":
            self.frame = 0
        elif command == "last":
            self.frame = n
        elif command in ("next", "previous"):
            step = 1 if command == "next" else -1
            target = self.episode + step
            if 0 <= target < len(self.lengths):
                self.episode, self.frame, self._carry = target, 0, 0.0
                self.message = f"episode {target + 1}/{len(self.lengths)}"
            else:
                self.message = "no next episode" if step > 0 else "no previous episode"
        elif command in ("faster", "slower"):
            factor = 2.0 if command == "faster" else 0.5
            self.speed = float(np.clip(self.speed * factor, *SPEED_RANGE))
            self.message = f"speed x{self.speed:g}"
        elif command == "quit":
            self.over = True

    def advance(self, seconds: float, held: Iterable[str] = ()) -> None:
        """Move on by ``seconds`` of wall time: play (unless paused) and repeat held steps.

        At an episode's end playback goes on with the next one, and pauses at
        the last frame of the last.
        """
        for command in held:
            self.apply(command)
        if self.paused:
            return
        self._carry += seconds * self.fps * self.speed
        whole = int(self._carry)
        self._carry -= whole
        while whole > 0:
            room = self.last_frame - self.frame
            if whole <= room:
                self.frame += whole
                break
            if self.episode + 1 < len(self.lengths):
                whole -= room + 1
                self.episode, self.frame = self.episode + 1, 0
                self.message = f"episode {self.episode + 1}/{len(self.lengths)}"
            else:
                self.frame = self.last_frame
                self.paused = True
                self.message = "end of the last episode (b: previous, q: quit)"
                break


def _check_speed(speed: float) -> float:
    lo, hi = SPEED_RANGE
    if not (lo <= float(speed) <= hi):
        raise ConfigError(f"Expected --speed between {lo:g} and {hi:g}, got {speed}")
    return float(speed)


@dataclass(frozen=True)
class ReplayConfig:
    """Settings of ``demokit replay``.

    Attributes:
        dataset: The dataset.
        episodes: Episode ids to play, in order (empty: every episode).
        speed: Playback speed factor (1 = the rate the episode was played at).
        paused: Start paused.
    """

    dataset: Path = setting(help="A dataset: an mcap directory or a .h5 file.")
    episodes: tuple[str, ...] = setting((), help="An episode id to play; repeat it.", shown="all")
    speed: float = setting(1.0, help="Speed factor (1 = the rate it was played at).")
    paused: bool = setting(False, help="Start paused.")

    def __post_init__(self) -> None:
        object.__setattr__(self, "dataset", Path(self.dataset))
        object.__setattr__(self, "episodes", tuple(self.episodes))
        _check_speed(self.speed)


class ReplaySession:
    """Stored episodes in a pygame window; :meth:`tick` is one frame, :meth:`run` the loop.

    Args:
        reader: An open dataset.
        episode_ids: The episodes to play, in order.
        speed: Playback speed factor.
        paused: Start paused.
    """

    def __init__(
        self, reader: Any, episode_ids: Sequence[str], speed: float = 1.0, paused: bool = False
    ) -> None:
        pg = require_package("pygame", "record")
        self._pg = pg
        self.reader = reader
        self.ids = check_episode_ids(reader, episode_ids)
        lengths = {i.episode_id: i.length for i in reader.episodes}
        spec = resolve_task(reader.task_id)
        self.spec = spec
        self._frames: Any = None
        self._loaded = -1
        first = reader.episodes[[i.episode_id for i in reader.episodes].index(self.ids[0])]
        fps = played_fps(first.metadata.target_fps, reader.task_id)
        self.state = ReplayState([lengths[e] for e in self.ids], fps=fps, speed=speed)
        self.state.paused = paused
        self.keys = ReplayKeys()
        self._load(0)
        vw, vh = self.frames.view.size
        self.panel_width = PANEL_WIDTH
        self.size = (vw + PANEL_WIDTH, max(vh, 560))
        pg.font.init()
        check_display()
        self.screen = pg.display.set_mode(self.size)
        self.screen.fill((24, 26, 32))
        pg.display.set_caption(f"demokit replay: {reader.path}")
        self.hud = Hud(default_keymap(spec.id), spec.name, "", legend=legend())
        self.clock = FrameClock(min(60.0, fps))
        self.clock.tick()
        self.draw()

    def _load(self, index: int) -> None:
        if index == self._loaded:
            return
        if self._frames is not None:
            self._frames.close()
        self._frames = EpisodeFrames(self.reader.load_episode(self.ids[index]))
        self._loaded = index

    @property
    def frames(self) -> Any:
        """The :class:`~demokit.views.frames.EpisodeFrames` of the episode shown."""
        return self._frames

    def tick(self, seconds: float | None = None) -> bool:
        """Handle the events, move playback on, draw; False once the session is over.

        ``seconds`` is the wall time to play (default: since the last tick).
        """
        if self.state.over:
            return False
        for command in self.keys.handle_all(self._pg.event.get()):
            self.state.apply(command)
            if self.state.over:
                self.close()
                return False
        dt = self.clock.tick()  # waits for the frame's deadline; the time since the last
        elapsed = dt if seconds is None else seconds
        self.state.advance(elapsed, self.keys.held)
        self._load(self.state.episode)
        self.draw()
        return True

    def run(self) -> None:
        """Tick until the viewer quits."""
        try:
            while self.tick():
                pass
        finally:
            self.close()

    def hud_state(self) -> Any:
        """What the panel shows now."""
        st = self.state
        ep = self._frames.episode
        t = st.frame
        proxy, true = self._frames.returns_at(t)
        step: tuple[str, ...]
        if t > 0:
            p, u = float(ep.proxy_rewards[t - 1]), float(ep.true_rewards[t - 1])
            step = (f"step reward: proxy {p:+.4g}", f"  true {u:+.4g}  implicit {u - p:+.4g}")
            action = _action_label(ep, t - 1, self.spec.action_names)
        else:
            step, action = ("step reward: - (reset)",), "-"
        return HudState(
            episode=st.episode + 1,
            episodes=len(self.ids),
            step=t,
            proxy_return=proxy,
            true_return=true,
            fps=self.clock.achieved_fps,
            target_fps=st.fps * st.speed,
            paused=st.paused,
            action_label=action,
            message=st.message,
            details=(
                f"{ep.episode_id}  {ep.metadata.operator}",
                f"of {ep.length} steps, speed x{st.speed:g}",
                *step,
            ),
        )

    def draw(self) -> None:
        """Draw the frame and the panel, and show them."""
        self._frames.draw(self.screen, (0, 0), self.state.frame)
        vw = self._frames.view.size[0]
        self.hud.draw(self.screen, (vw, 0, self.panel_width, self.size[1]), self.hud_state())
        self._pg.display.flip()

    def screenshot(self, path: str | Path) -> None:
        """Save the window as an image (PNG by the suffix)."""
        self._pg.image.save(self.screen, str(path))

    def close(self) -> None:
        """Close the window and release the episode's simulator."""
        self.state.over = True
        if self._frames is not None:
            self._frames.close()
        if self._pg.display.get_init():
            self._pg.display.quit()


def _action_label(episode: Any, step: int, names: Sequence[str]) -> str:
    """The stored action of a step, named when it is a discrete index."""
    index: Any = None
    if "action_index" in episode.channels:
        index = int(np.asarray(episode.channels["action_index"])[step])
    else:
        a = np.asarray(episode.actions[step])
        if a.ndim == 0 and np.issubdtype(a.dtype, np.integer):
            index = int(a)
    if index is not None and 0 <= index < len(names):
        return f"{names[index]} ({index})"
    return str(np.round(np.asarray(episode.actions[step], np.float64), 3).tolist())


def replay(config: ReplayConfig) -> None:
    """Open the replay window on ``config``'s episodes and play until quit.

    Raises:
        DatasetError: The dataset cannot be read or an id is not in it.
        ConfigError: No display (the message says what to do), or bad settings.
    """
    with open_dataset(config.dataset) as reader:
        ReplaySession(reader, config.episodes, config.speed, config.paused).run()
