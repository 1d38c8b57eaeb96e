"""Mapping Atari Grand Challenge screen colours to the emulator's.

The Atari Grand Challenge screens were captured from javatari.js, whose NTSC
palette differs from ALE's by a few levels per colour (for example
(28, 56, 144) against ALE's (24, 59, 157)). A policy trained on those screens
and run in ALE would see colours it never saw. :class:`PaletteMap` maps every
screen colour to the nearest colour of ALE's palette, preferring the colours
the game actually shows in ALE, so imported screens carry exactly the
emulator's colours.

:data:`NTSC_PALETTE` is ALE's palette as the installed ale-py renders it
(palette index ``c`` -- the even values ``ale.getScreen()`` returns -- has the
colour ``NTSC_PALETTE[c // 2]``); the tests check it against emulator frames.
:data:`GAME_COLOURS` lists the palette indices each game shows in common play
(seen in at least 2% of frames of 30,000 emulator frames of random play).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from demokit.errors import ConfigError

# fmt: off
_NTSC_HEX: tuple[int, ...] = (
    0x000000, 0x4A4A4A, 0x6F6F6F, 0x8E8E8E, 0xAAAAAA, 0xC0C0C0, 0xD6D6D6, 0xECECEC,
    0x484800, 0x69690F, 0x86861D, 0xA2A22A, 0xBBBB35, 0xD2D240, 0xE8E84A, 0xFCFC54,
    0x7C2C00, 0x904811, 0xA26221, 0xB47A30, 0xC3903D, 0xD2A44A, 0xDFB755, 0xECC860,
    0x901C00, 0xA33915, 0xB55328, 0xC66C3A, 0xD5824A, 0xE39759, 0xF0AA67, 0xFCBC74,
    0x940000, 0xA71A1A, 0xB83232, 0xC84848, 0xD65C5C, 0xE46F6F, 0xF08080, 0xFC9090,
    0x840064, 0x97197A, 0xA8308F, 0xB846A2, 0xC659B3, 0xD46CC3, 0xE07CD2, 0xEC8CE0,
    0x500084, 0x68199A, 0x7D30AD, 0x9246C0, 0xA459D0, 0xB56CE0, 0xC57CEE, 0xD48CFC,
    0x140090, 0x331AA3, 0x4E32B5, 0x6848C6, 0x7F5CD5, 0x956FE3, 0xA980F0, 0xBC90FC,
    0x000094, 0x181AA7, 0x2D32B8, 0x4248C8, 0x545CD6, 0x656FE4, 0x7580F0, 0x8490FC,
    0x001C88, 0x183B9D, 0x2D57B0, 0x4272C2, 0x548AD2, 0x65A0E1, 0x75B5EF, 0x84C8FC,
    0x003064, 0x185080, 0x2D6D98, 0x4288B0, 0x54A0C5, 0x65B7D9, 0x75CCEB, 0x84E0FC,
    0x004030, 0x18624E, 0x2D8169, 0x429E82, 0x54B899, 0x65D1AE, 0x75E7C2, 0x84FCD4,
    0x004400, 0x1A661A, 0x328432, 0x48A048, 0x5CBA5C, 0x6FD26F, 0x80E880, 0x90FC90,
    0x143C00, 0x355F18, 0x527E2D, 0x6E9C42, 0x87B754, 0x9ED065, 0xB4E775, 0xC8FC84,
    0x303800, 0x505916, 0x6D762B, 0x88923E, 0xA0AB4F, 0xB7C25F, 0xCCD86E, 0xE0EC7C,
    0x482C00, 0x694D14, 0x866A26, 0xA28638, 0xBB9F47, 0xD2B656, 0xE8CC63, 0xFCE070,
)
# fmt: on

#: ALE's NTSC palette, (128, 3) uint8: palette index ``c`` has colour ``NTSC_PALETTE[c // 2]``.
NTSC_PALETTE: np.ndarray = np.array(
    [((v >> 16) & 255, (v >> 8) & 255, v & 255) for v in _NTSC_HEX], dtype=np.uint8
)
NTSC_PALETTE.setflags(write=False)

#: Palette indices (even, as ``ale.getScreen()`` returns them) each game shows in common play.
GAME_COLOURS: dict[str, tuple[int, ...]] = {
    "pinball": (0, 14, 42, 66, 118, 248),
    "spaceinvaders": (0, 6, 20, 52, 82, 196, 226, 246),
    "qbert": (0, 26, 52, 102, 148, 184, 196, 254),
    "mspacman": (0, 24, 38, 40, 42, 68, 70, 74, 88, 144, 150, 184),
    "revenge": (0, 14, 70, 74, 76, 146, 182, 250, 252),
}

#: How far (Euclidean, in RGB levels) a screen colour may be from the ALE colour it maps to.
DEFAULT_MAX_DISTANCE = 30.0

#: A colour of the game's own is chosen over a nearer palette colour when at most this much
#: farther (the game's colours are the likelier ones).
PREFERENCE_MARGIN = 2.0

#: A mapping is *uncertain* when another palette colour lies less than this many times as far
#: from the screen colour as the chosen one. With 2, an unflagged mapping can be wrong only
#: if the screen colour moved by at least 2/3 of the distance between its true colour and
#: the chosen one (see :class:`PaletteMap`).
AMBIGUITY_RATIO = 2.0

_UNSEEN = np.uint16(0xFFFF)
_MAX_POINT_COLOURS = 256
_MAX_TABLES = 4096
_MISSING: Any = object()
_PALETTE_F = NTSC_PALETTE.astype(np.float64)


def palette_colours(indices: Sequence[int]) -> np.ndarray:
    """The RGB colours, (K, 3) uint8, of ALE palette indices (even values 0..254)."""
    idx = np.asarray(indices, dtype=np.int64)
    if idx.size and (idx.min() < 0 or idx.max() > 255):
        raise ConfigError(f"Expected ALE palette indices in 0..255, got {idx.tolist()}")
    return NTSC_PALETTE[idx // 2]


@dataclass(frozen=True)
class ColourMatch:
    """How one screen colour maps to ALE's palette (colours as ``0xRRGGBB``).

    Attributes:
        screen: The screen colour.
        ale: The ALE colour chosen.
        distance: Euclidean distance between the two, in RGB levels.
        runner_up: The nearest palette colour other than the chosen one.
        runner_up_distance: Its distance from the screen colour.
        status: ``"mapped"``, ``"uncertain"`` (the runner-up is less than
            :data:`AMBIGUITY_RATIO` times as far) or ``"unmapped"`` (farther than
            the map's ``max_distance``: the colour is kept).
    """

    screen: int
    ale: int
    distance: float
    runner_up: int
    runner_up_distance: float
    status: str

    def to_dict(self) -> dict[str, Any]:
        """The match as JSON-serialisable data, colours as ``#rrggbb``."""
        return {
            "screen": f"#{self.screen:06x}",
            "ale": f"#{self.ale:06x}",
            "distance": round(self.distance, 2),
            "runner_up": f"#{self.runner_up:06x}",
            "runner_up_distance": round(self.runner_up_distance, 2),
            "status": self.status,
        }

    def describe(self) -> str:
        """One line: ``#ecc95a -> #ecc860 (6.1 levels; #e8cc63 at 10.3)``."""
        if self.status == "unmapped":
            return (
                f"#{self.screen:06x} kept (nearest #{self.ale:06x} at {self.distance:.1f} levels)"
            )
        return (
            f"#{self.screen:06x} -> #{self.ale:06x} ({self.distance:.1f} levels; "
            f"#{self.runner_up:06x} at {self.runner_up_distance:.1f})"
        )


@dataclass
class PaletteMap:
    """Maps screen colours to ALE colours, frame by frame, remembering what it has seen.

    A colour maps to the nearest colour of ALE's palette, or to the nearest of
    ``preferred`` (the game's own colours) when that is at most
    :data:`PREFERENCE_MARGIN` farther; a colour farther than ``max_distance``
    from its match stays as it is and is counted in :attr:`unmapped`.

    A mapping is *uncertain* (the colour is counted in :attr:`ambiguous`)
    when another palette colour lies less than :data:`AMBIGUITY_RATIO` (2)
    times as far as the chosen one. The rule bounds what can go wrong
    silently: if a screen colour that truly is ALE colour ``T`` is mapped,
    unflagged, to ``N != T``, then ``T`` is at least twice as far as ``N``
    (``d(T) >= 2 d(N)``), and since ``|T - N| <= d(T) + d(N)`` the colour moved
    by ``d(T) >= 2/3 |T - N|``. ALE's colours are at least 13.1 levels apart
    except one pair (#E8CC63 and #ECC860, 6.4 apart), so an unflagged mapping
    is right for every shift under 8.7 levels, and under 4.2 for that pair.
    (A shift larger than half the distance of two colours makes the wrong one
    the nearer: no rule on the colour alone can then map it right, only say
    that it is unsure. ALE's #E8CC63 moved by (+4, -3, -9) becomes #ECC95A,
    6.1 from #ECC860 and 10.3 from #E8CC63: it maps to #ECC860, flagged.)

    The mapping is exact whenever each screen colour is nearer to its ALE
    colour than to any other: for every colour of ALE's palette when the shift
    is under 3.2 levels (half the distance of its two closest colours), for a
    game's own colours for shifts of up to 2 levels per channel, and for Video
    Pinball's own colours for shifts of up to 6 (the tests check all three).

    Args:
        preferred: (K, 3) uint8 colours tried first.
        max_distance: Largest accepted distance in RGB levels (> 0).

    >>> pm = PaletteMap.for_game("pinball")
    >>> frame = np.full((2, 2, 3), (28, 56, 144), np.uint8)  # AGC's colour of ALE's (24, 59, 157)
    >>> pm.apply(frame)[0, 0].tolist()
    [24, 59, 157]
    """

    preferred: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.uint8))
    max_distance: float = DEFAULT_MAX_DISTANCE
    #: Screen colours (as ``0xRRGGBB``) that matched nothing and were kept.
    unmapped: set[int] = field(default_factory=set, init=False)
    #: Screen colours whose match was ambiguous.
    ambiguous: set[int] = field(default_factory=set, init=False)

    def __post_init__(self) -> None:
        pref = np.asarray(self.preferred, dtype=np.uint8).reshape(-1, 3)
        if not (np.isfinite(self.max_distance) and self.max_distance > 0):
            raise ConfigError(f"Expected max_distance > 0, got {self.max_distance!r}")
        self.preferred = pref
        self._lut: np.ndarray | None = None
        self._colours = np.zeros((0, 3), np.uint8)
        self._seen: dict[int, int] = {}
        self._flagged_slots = np.zeros(0, bool)
        self._recent: set[int] = set()
        self._tables: dict[frozenset[int], list[int] | None] = {}

    @classmethod
    def for_game(cls, game: str, max_distance: float = DEFAULT_MAX_DISTANCE) -> PaletteMap:
        """The map for one of the dataset's games, preferring its :data:`GAME_COLOURS`."""
        if game not in GAME_COLOURS:
            raise ConfigError(f"Expected a game in {sorted(GAME_COLOURS)}, got {game!r}")
        return cls(palette_colours(GAME_COLOURS[game]), max_distance)

    def match(self, rgb: Sequence[int]) -> ColourMatch:
        """How one screen colour maps, with its distance and runner-up (records nothing)."""
        c = np.asarray(rgb, dtype=np.float64).reshape(3)
        d = np.sqrt(((_PALETTE_F - c) ** 2).sum(axis=1))
        order = np.argsort(d, kind="stable")
        choice = NTSC_PALETTE[order[0]]
        best = float(d[order[0]])
        if len(self.preferred):
            dp = np.sqrt(((self.preferred.astype(np.float64) - c) ** 2).sum(axis=1))
            j = int(np.argmin(dp))
            if float(dp[j]) <= best + PREFERENCE_MARGIN:
                choice, best = self.preferred[j], float(dp[j])
        others = np.flatnonzero((choice != NTSC_PALETTE).any(axis=1))
        runner = int(others[np.argmin(d[others])])
        runner_d = float(d[runner])
        if best > self.max_distance:
            status = "unmapped"
        elif best > 0 and runner_d < AMBIGUITY_RATIO * best:
            status = "uncertain"
        else:
            status = "mapped"
        return ColourMatch(
            screen=_key(rgb),
            ale=_key(choice),
            distance=best,
            runner_up=_key(NTSC_PALETTE[runner]),
            runner_up_distance=runner_d,
            status=status,
        )

    def colour_for(self, rgb: Sequence[int]) -> tuple[int, int, int]:
        """The ALE colour one screen colour maps to (itself when nothing is near).

        Records the colour in :attr:`unmapped` or :attr:`ambiguous` when it is so.
        """
        m = self.match(rgb)
        if m.status == "unmapped":
            self.unmapped.add(m.screen)
            r, g, b = (int(v) for v in rgb)
            return r, g, b
        if m.status == "uncertain":
            self.ambiguous.add(m.screen)
        return colour_of(m.ale)

    def apply(self, frame: np.ndarray) -> np.ndarray:
        """Map every pixel of an (H, W, 3) uint8 frame; returns a new array."""
        keys = (
            (frame[..., 0].astype(np.uint32) << 16)
            | (frame[..., 1].astype(np.uint32) << 8)
            | frame[..., 2].astype(np.uint32)
        )
        if self._lut is None:
            # A table of every 24-bit colour (32 MB), made on the first frame that needs it:
            # screens that take the per-channel path (the usual case) never do.
            self._lut = np.full(1 << 24, _UNSEEN, dtype=np.uint16)
            if self._seen:
                self._lut[np.fromiter(self._seen, np.int64)] = np.fromiter(
                    self._seen.values(), np.uint16
                )
        slots = self._lut[keys]
        if (slots == _UNSEEN).any():
            self._learn(np.unique(keys[slots == _UNSEEN]))
            slots = self._lut[keys]
        if self.unmapped or self.ambiguous:
            hit = self._flagged_slots[slots]
            if hit.any():
                self._recent.update(np.unique(keys[hit]).tolist())
        return np.take(self._colours, slots, axis=0)

    def take_flagged(self) -> tuple[frozenset[int], frozenset[int]]:
        """The unmapped and the ambiguous colours of the frames mapped since the last call.

        :attr:`unmapped` and :attr:`ambiguous` hold every such colour the map has
        learnt; this says which of them the recent frames showed (one episode's).
        """
        recent, self._recent = self._recent, set()
        return frozenset(recent & self.unmapped), frozenset(recent & self.ambiguous)

    def apply_image(self, image: Any) -> np.ndarray:
        """Map a PIL RGB image; the same result as :meth:`apply` on its array, faster.

        When the image's colours map channel by channel (no two of them that
        share a channel value map it differently, as is usual for the handful
        of colours of one screen), the mapping runs as a per-channel lookup
        inside PIL; otherwise it falls back to :meth:`apply`.
        """
        found = image.getcolors(_MAX_POINT_COLOURS)
        if found is None:
            return self.apply(np.asarray(image))
        keys = frozenset(_key(c) for _, c in found)
        table = self._tables.get(keys, _MISSING)
        if table is _MISSING:
            new = [k for k in keys if k not in self._seen]
            if new:
                self._learn_keys(new)
            table = self._point_table(keys)
            if len(self._tables) < _MAX_TABLES:
                self._tables[keys] = table
        if table is None:
            return self.apply(np.asarray(image))
        if self.unmapped or self.ambiguous:
            self._recent.update(keys & (self.unmapped | self.ambiguous))
        return np.asarray(_point(image, table))

    def _learn(self, keys: np.ndarray) -> None:
        self._learn_keys(keys.tolist())

    def _learn_keys(self, keys: list[int]) -> None:
        new: list[tuple[int, int, int]] = []
        for key in keys:
            if len(self._seen) >= int(_UNSEEN):
                raise ConfigError(
                    f"Expected fewer than {int(_UNSEEN)} distinct screen colours, got more; "
                    "these screens are not palette images: import them with --palette keep"
                )
            slot = len(self._colours) + len(new)
            self._seen[key] = slot
            if self._lut is not None:
                self._lut[key] = slot
            new.append(self.colour_for(colour_of(key)))
        self._colours = np.concatenate([self._colours, np.asarray(new, np.uint8).reshape(-1, 3)])
        flagged = self.unmapped | self.ambiguous
        self._flagged_slots = np.array([k in flagged for k in self._seen], bool)

    def _point_table(self, keys: frozenset[int]) -> list[int] | None:
        """A 768-entry per-channel table equal to the mapping on ``keys``, if there is one."""
        table = list(range(256)) * 3
        fixed: list[dict[int, int]] = [{}, {}, {}]
        for key in keys:
            src = ((key >> 16) & 255, (key >> 8) & 255, key & 255)
            dst = self._colours[self._seen[key]]
            for ch in range(3):
                prev = fixed[ch].setdefault(src[ch], int(dst[ch]))
                if prev != int(dst[ch]):
                    return None
                table[256 * ch + src[ch]] = prev
        return table


def _point(image: Any, table: list[int]) -> Any:
    """``image.point(table)`` for a table of ints in 0..255, without Pillow re-rounding every
    entry on every call (768 calls of ``round`` per screen cost more than the lookup itself);
    through the public method when Pillow's internals differ."""
    try:
        image.load()
        return image._new(image.im.point(table, None))
    except (AttributeError, TypeError):
        return image.point(table)


def _key(rgb: Sequence[int]) -> int:
    r, g, b = (int(v) for v in rgb)
    return (r << 16) | (g << 8) | b


def colour_of(key: int) -> tuple[int, int, int]:
    """The (R, G, B) of a colour written as ``0xRRGGBB``."""
    return (key >> 16) & 255, (key >> 8) & 255, key & 255


__all__ = [
    "AMBIGUITY_RATIO",
    "DEFAULT_MAX_DISTANCE",
    "GAME_COLOURS",
    "NTSC_PALETTE",
    "PREFERENCE_MARGIN",
    "ColourMatch",
    "PaletteMap",
    "colour_of",
    "palette_colours",
]
