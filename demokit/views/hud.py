"""What the window shows: the task's frame (a view) and the heads-up display.

A *view* draws the task's current state into a rectangle: Video Pinball-RR
shows the emulator frame scaled up (x3); Mountain Car-RR and Hopper-RR are
drawn directly from the simulator state as a side view (the car on its hill;
the hopper's body segments projected on the x-z plane), which costs well under
a millisecond where MuJoCo's offscreen renderer would cost tens of
milliseconds without a GPU.

The :class:`Hud` draws a panel beside the view: task, episode number, step,
proxy and true return so far (and, for a proxy paid only on the last step,
what it would be now: Hopper-RR's mean ankle angle), achieved and target fps,
the paused state, the action being played, what ending the session does to
the current episode, and the key legend (naming the colour of each body
segment on Hopper-RR). :meth:`Hud.draw_card` draws a card over the view: the
start prompt and countdown, how the last episode ended, the quit question.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from demokit._optional import require_package
from demokit.envs import PlayProfile
from demokit.errors import ConfigError
from demokit.views.keymaps import KeyMap

BACKGROUND = (24, 26, 32)
PANEL = (36, 39, 48)
TEXT = (225, 228, 235)
DIM = (150, 155, 168)
ACCENT = (255, 196, 64)
PAUSED = (255, 96, 96)
PANEL_WIDTH = 330
CARD = (16, 18, 24)

#: Colours of Hopper-RR's body segments, by MuJoCo geom name without ``_geom``.
HOPPER_SEGMENTS: dict[str, tuple[int, int, int]] = {
    "torso": (200, 90, 60),
    "thigh": (220, 170, 40),
    "leg": (80, 150, 210),
    "foot": (90, 180, 110),
}


class View:
    """Draws a task's state; :attr:`size` is the drawing's (width, height) in pixels.

    A task names its view in its play profile (``PlayProfile.view``,
    ``"module:Class"``); :func:`make_view` makes it with :meth:`for_shape`.
    """

    size: tuple[int, int] = (480, 480)
    #: Names of the parts drawn in their own colour (for the legend); empty when none.
    segment_colours: Mapping[str, tuple[int, int, int]] = {}

    @classmethod
    def for_shape(cls, observation_shape: tuple[int, ...]) -> View:
        """The view of a task whose observations have this shape."""
        return cls()

    def draw(self, surface: Any, origin: tuple[int, int], env: Any, obs: Any) -> None:
        raise NotImplementedError


class MountainCarView(View):
    """The car on its sinusoidal hill, with the flag at the goal."""

    size = (600, 400)
    _MIN_X, _MAX_X, _GOAL = -1.2, 0.6, 0.5

    def __init__(self) -> None:
        self._pg = require_package("pygame", "record")
        w, h = self.size
        xs = np.linspace(self._MIN_X, self._MAX_X, 120)
        self._curve = [self._to_px(x, w, h) for x in xs]
        self._background = self._draw_background()

    def _draw_background(self) -> Any:
        """The hill and the flag, drawn once (blitting is far cheaper than drawing)."""
        pg = self._pg
        w, h = self.size
        bg = pg.Surface((w, h))
        bg.fill((235, 238, 242))
        pg.draw.lines(bg, (40, 40, 40), False, self._curve, 3)
        fx, fy = self._to_px(self._GOAL, w, h)
        pg.draw.line(bg, (40, 40, 40), (fx, fy), (fx, fy - 50), 2)
        pg.draw.polygon(bg, (230, 180, 20), [(fx, fy - 50), (fx, fy - 36), (fx + 24, fy - 43)])
        return bg

    def _to_px(self, x: float, w: int, h: int) -> tuple[int, int]:
        sx = (x - self._MIN_X) / (self._MAX_X - self._MIN_X) * (w - 40) + 20
        y = math.sin(3 * x) * 0.45 + 0.55
        return int(sx), int(h - 40 - y * (h - 120))

    def draw(self, surface: Any, origin: tuple[int, int], env: Any, obs: Any) -> None:
        pg = self._pg
        w, h = self.size
        ox, oy = origin
        surface.blit(self._background, (ox, oy))
        pos = float(np.asarray(obs)[0])
        cx, cy = self._to_px(pos, w, h)
        angle = math.atan(3 * math.cos(3 * pos) * 0.45 * (h - 120) / ((w - 40) / 1.8))
        nx, ny = -math.sin(angle), -math.cos(angle)
        center = (ox + cx + nx * 12, oy + cy + ny * 12)
        dx, dy = math.cos(angle) * 20, -math.sin(angle) * 20
        body = [
            (center[0] - dx + nx * 8, center[1] - dy + ny * 8),
            (center[0] + dx + nx * 8, center[1] + dy + ny * 8),
            (center[0] + dx - nx * 8, center[1] + dy - ny * 8),
            (center[0] - dx - nx * 8, center[1] - dy - ny * 8),
        ]
        pg.draw.polygon(surface, (60, 110, 200), body)
        for s in (-0.6, 0.6):
            wx, wy = center[0] + dx * s - nx * 9, center[1] + dy * s - ny * 9
            pg.draw.circle(surface, (30, 30, 30), (int(wx), int(wy)), 5)


class HopperView(View):
    """The hopper's capsules projected on the x-z plane, the camera following the torso."""

    size = (480, 480)
    segment_colours = HOPPER_SEGMENTS
    _PX_PER_M = 210.0

    def __init__(self) -> None:
        pg = require_package("pygame", "record")
        self._pg = pg
        w, h = self.size
        self._background = pg.Surface((w, h))
        self._background.fill((228, 234, 240))
        pg.draw.rect(self._background, (170, 160, 140), (0, h - 50, w, 50))

    def draw(self, surface: Any, origin: tuple[int, int], env: Any, obs: Any) -> None:
        pg = self._pg
        w, h = self.size
        ox, oy = origin
        base = env.unwrapped.base
        model, data = base.model, base.data
        surface.blit(self._background, (ox, oy))
        ground = oy + h - 50
        cam_x = float(data.qpos[0])
        s = self._PX_PER_M
        # ground marks every 0.5 m so forward progress is visible
        first = math.floor((cam_x - w / 2 / s) * 2) / 2
        mark = first
        while mark < cam_x + w / 2 / s:
            px = ox + w / 2 + (mark - cam_x) * s
            pg.draw.line(surface, (120, 110, 95), (px, ground), (px, ground + 10), 2)
            mark += 0.5
        for g in range(model.ngeom):
            if int(model.geom_type[g]) != 3:  # capsules only (the floor is a plane)
                continue
            name = str(model.geom(g).name).removesuffix("_geom")
            col = self.segment_colours.get(name, (90, 90, 90))
            radius, half = float(model.geom_size[g][0]), float(model.geom_size[g][1])
            pos = data.geom_xpos[g]
            axis = np.asarray(data.geom_xmat[g]).reshape(3, 3)[:, 2]
            a = pos - axis * half
            b = pos + axis * half
            pa = (ox + w / 2 + (a[0] - cam_x) * s, ground - a[2] * s)
            pb = (ox + w / 2 + (b[0] - cam_x) * s, ground - b[2] * s)
            r = max(2, int(radius * s))
            pg.draw.line(surface, col, pa, pb, 2 * r)
            pg.draw.circle(surface, col, (int(pa[0]), int(pa[1])), r)
            pg.draw.circle(surface, col, (int(pb[0]), int(pb[1])), r)


class FrameView(View):
    """An RGB observation (H, W, 3) uint8, scaled up by an integer factor."""

    def __init__(self, shape: tuple[int, int], scale: int = 3) -> None:
        self._pg = require_package("pygame", "record")
        self.scale = scale
        self._src = self._pg.Surface((shape[1], shape[0]))
        self.size = (shape[1] * scale, shape[0] * scale)

    @classmethod
    def for_shape(cls, observation_shape: tuple[int, ...]) -> View:
        """The frames, scaled up x3."""
        return cls((int(observation_shape[0]), int(observation_shape[1])), scale=3)

    def draw(self, surface: Any, origin: tuple[int, int], env: Any, obs: Any) -> None:
        pg = self._pg
        frame = np.asarray(obs)
        pg.surfarray.blit_array(self._src, frame.swapaxes(0, 1))
        sub = surface.subsurface((origin[0], origin[1], *self.size))
        pg.transform.scale(self._src, self.size, sub)


def make_view(play: PlayProfile, observation_shape: tuple[int, ...]) -> View:
    """The view a task's play profile names, for observations of this shape."""
    cls = play.view_class()
    if not (isinstance(cls, type) and issubclass(cls, View)):
        raise ConfigError(f"Expected a View class for the task's view, got {play.view!r}")
    view: View = cls.for_shape(tuple(observation_shape))
    return view


@dataclass
class HudState:
    """The numbers the HUD shows this frame."""

    episode: int
    episodes: int | None
    step: int
    proxy_return: float
    true_return: float
    fps: float | None
    target_fps: float | None
    paused: bool
    action_label: str
    message: str = ""
    #: More lines under the message (replay: the step's rewards).
    details: tuple[str, ...] = ()
    proxy_note: str = ""


@dataclass
class Card:
    """A card drawn over the view: a title, a few lines, and what to press.

    Attributes:
        title: The first, large line.
        lines: Lines below it.
        prompt: The last line, in the accent colour.
    """

    title: str
    lines: Sequence[str] = field(default_factory=list)
    prompt: str = ""


class Hud:
    """The heads-up display panel.

    Args:
        keymap: The bindings (for the legend).
        task_name: Shown as the title.
        on_quit: What ending the session does to the current episode, in words
            (empty: not shown).
        colours: Part name to colour (a view's ``segment_colours``): legend rows
            about a part get a swatch of its colour, and a row names them all.
        legend: (keys, what they do) rows to show instead of the key map's.
    """

    def __init__(
        self,
        keymap: KeyMap,
        task_name: str,
        on_quit: str,
        colours: Mapping[str, tuple[int, int, int]] | None = None,
        legend: list[tuple[str, str]] | None = None,
    ) -> None:
        pg = require_package("pygame", "record")
        self._pg = pg
        if not pg.font.get_init():
            pg.font.init()
        self.font = pg.font.Font(None, 24)
        self.small = pg.font.Font(None, 20)
        self.big = pg.font.Font(None, 40)
        self.keymap = keymap
        self.task_name = task_name
        self.on_quit = on_quit
        self.colours = dict(colours or {})
        self._rows = legend if legend is not None else keymap.legend()
        self._legend = self._render_legend()
        self._panel: Any = None
        self._text_cache: dict[tuple[int, str, tuple[int, int, int]], Any] = {}

    def _render_legend(self) -> Any:
        pg = self._pg
        swatch = 12
        lines: list[tuple[Any, tuple[int, int, int] | None]] = [
            (self.small.render("keys", True, ACCENT), None)
        ]
        for keys, desc in self._rows:
            colour = self.colours.get(desc.split(" ")[0])
            lines.append((self.small.render(f"{keys:>11}  {desc}", True, TEXT), colour))
        if self.colours:
            lines.append((self.small.render("segments (colour in the view)", True, ACCENT), None))
            for name, colour in self.colours.items():
                lines.append((self.small.render(f"{'':>11}  {name}", True, TEXT), colour))
        if self.on_quit:
            lines.append((self.small.render(f"end mid-episode: {self.on_quit}", True, DIM), None))
        height = sum(s.get_height() + 3 for s, _ in lines)
        surf = pg.Surface((PANEL_WIDTH - 20, height))
        surf.fill(PANEL)
        y = 0
        for text, colour in lines:
            surf.blit(text, (swatch + 6, y))
            if colour is not None:
                pg.draw.rect(surf, colour, (0, y + 1, swatch, swatch))
            y += text.get_height() + 3
        return surf

    def _text(self, font: Any, text: str, colour: tuple[int, int, int]) -> Any:
        """A rendered line, cached (most lines change rarely)."""
        key = (id(font), text, colour)
        surf = self._text_cache.get(key)
        if surf is None:
            if len(self._text_cache) > 512:
                self._text_cache.clear()
            surf = self._text_cache[key] = font.render(text, True, colour)
        return surf

    def draw(self, surface: Any, rect: tuple[int, int, int, int], state: HudState) -> None:
        """Draw the panel into ``rect`` (x, y, width, height) of ``surface``."""
        pg = self._pg
        x, y, w, h = rect
        if self._panel is None or self._panel.get_size() != (w, h):
            self._panel = pg.Surface((w, h))
            self._panel.fill(PANEL)
        surface.blit(self._panel, (x, y))
        eps = f"{state.episode}/{state.episodes}" if state.episodes else f"{state.episode}"
        fps = "-" if state.fps is None else f"{state.fps:5.1f}"
        target = "uncapped" if not state.target_fps else f"{state.target_fps:g}"
        lines = [
            (self.font, self.task_name, ACCENT),
            (self.font, f"episode {eps}   step {state.step}", TEXT),
            (self.font, f"proxy return {state.proxy_return:10.3f}", TEXT),
            (self.font, f"true return  {state.true_return:10.3f}", TEXT),
            *(
                [
                    (self.small, "  (paid on the last step; so far:)", DIM),
                    (self.font, state.proxy_note, ACCENT),
                ]
                if state.proxy_note
                else []
            ),
            (self.font, f"fps {fps} (target {target})", TEXT),
            (self.font, f"action {state.action_label}", TEXT),
        ]
        cy = y + 10
        for font, text, col in lines:
            surface.blit(self._text(font, text, col), (x + 10, cy))
            cy += font.get_linesize() + 2
        if state.paused:
            surface.blit(self.big.render("PAUSED", True, PAUSED), (x + 10, cy + 4))
        cy += self.big.get_linesize() + 8
        if state.message:
            surface.blit(self.small.render(state.message, True, ACCENT), (x + 10, cy))
        cy += self.small.get_linesize() + 8
        for line in state.details:
            surface.blit(self._text(self.font, line, TEXT), (x + 10, cy))
            cy += self.font.get_linesize() + 2
        if state.details:
            cy += 6
        surface.blit(self._legend, (x + 10, max(cy, y + h - self._legend.get_height() - 10)))

    def draw_card(self, surface: Any, rect: tuple[int, int, int, int], card: Card) -> None:
        """Draw ``card`` centred in ``rect`` (x, y, width, height), over what is there."""
        pg = self._pg
        x, y, w, h = rect
        rows = [(self.big, card.title, ACCENT)]
        rows += [(self.font, line, TEXT) for line in card.lines]
        if card.prompt:
            rows.append((self.font, card.prompt, ACCENT))
        texts = [(font.render(text, True, col), font) for font, text, col in rows]
        width = min(w - 20, max(t.get_width() for t, _ in texts) + 40)
        height = sum(font.get_linesize() + 6 for _, font in texts) + 30
        box = pg.Surface((width, height), pg.SRCALPHA)
        box.fill((*CARD, 225))
        pg.draw.rect(box, ACCENT, (0, 0, width, height), 2)
        cy = 15
        for text, font in texts:
            box.blit(text, ((width - text.get_width()) // 2, cy))
            cy += font.get_linesize() + 6
        surface.blit(box, (x + (w - width) // 2, y + (h - height) // 2))
