"""ALE's palette, the colour mapping, the games' action tables."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from demokit.datasets.agc.games import GAME_INFO, action_table, full_to_minimal, game_info
from demokit.datasets.agc.palette import GAME_COLOURS, NTSC_PALETTE, PaletteMap
from demokit.errors import ConfigError

ale_py = pytest.importorskip("ale_py")


def _ale(rom: str) -> object:
    ale = ale_py.ALEInterface()
    ale.setLoggerMode(ale_py.LoggerMode.Error)
    ale.setInt("random_seed", 0)
    ale.setFloat("repeat_action_probability", 0.0)
    ale.loadROM(ale_py.roms.get_rom_path(rom))
    return ale


@pytest.mark.parametrize("rom", ["qbert", "video_pinball"])
def test_palette_is_the_emulators(rom: str) -> None:
    # Qbert's title screen cycles through nearly every colour of the palette.
    ale = _ale(rom)
    seen: set[int] = set()
    for i in range(600):
        ale.act(ale_py.Action(i % 6))
        if i % 3:
            continue
        idx, rgb = ale.getScreen(), ale.getScreenRGB()
        np.testing.assert_array_equal(NTSC_PALETTE[idx // 2], rgb)
        seen |= set(np.unique(idx).tolist())
    assert len(seen) > (60 if rom == "qbert" else 3)
    assert set(GAME_COLOURS["pinball" if rom == "video_pinball" else "qbert"]) & seen


@pytest.mark.parametrize("folder", sorted(GAME_INFO))
def test_minimal_action_sets_are_ales(folder: str) -> None:
    info = GAME_INFO[folder]
    ale = _ale(info.rom)
    assert tuple(int(a.value) for a in ale.getMinimalActionSet()) == info.minimal_actions
    table = action_table(info)
    assert table.shape == (18,)
    for index, full in enumerate(info.minimal_actions):
        assert table[full] == index  # minimal ids map to themselves


def test_pinball_uses_the_tasks_mapping() -> None:
    from demokit.envs.pinball import FULL_TO_MINIMAL

    np.testing.assert_array_equal(action_table(game_info("videopinball")), FULL_TO_MINIMAL)


def test_reduced_actions_never_add_a_press() -> None:
    names = ("NOOP", "FIRE", "UP", "RIGHT", "LEFT", "DOWN")
    table = full_to_minimal((0, 1, 2, 3, 4, 5))
    from demokit.datasets.agc.games import FULL_ACTION_NAMES

    for full, index in enumerate(table):
        chosen = names[index]
        if chosen != "NOOP":
            assert chosen in FULL_ACTION_NAMES[full]
    with pytest.raises(ConfigError):
        full_to_minimal((1, 2))


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(sorted(GAME_COLOURS)))
def test_small_shifts_are_restored_exactly(seed: int, game: str) -> None:
    rng = np.random.default_rng(seed)
    pm = PaletteMap.for_game(game)
    # Every palette colour, moved by up to 1 level per channel.
    shifted = np.clip(NTSC_PALETTE.astype(int) + rng.integers(-1, 2, (128, 3)), 0, 255)
    frame = shifted.astype(np.uint8).reshape(8, 16, 3)
    np.testing.assert_array_equal(pm.apply(frame), NTSC_PALETTE.reshape(8, 16, 3))
    # The game's own colours, moved by up to 2 levels per channel (6 for Video Pinball,
    # whose colours have no close neighbours in the palette).
    own = NTSC_PALETTE[np.asarray(GAME_COLOURS[game]) // 2]
    k = 6 if game == "pinball" else 2
    moved = np.clip(own.astype(int) + rng.integers(-k, k + 1, own.shape), 0, 255).astype(np.uint8)
    np.testing.assert_array_equal(pm.apply(moved[None]), own[None])
    assert not pm.unmapped


def test_far_colours_are_kept_and_counted() -> None:
    pm = PaletteMap.for_game("pinball", max_distance=3)
    frame = np.array([[[0, 0, 0], [1, 1, 1], [127, 0, 255]]], np.uint8)
    out = pm.apply(frame)
    assert out.tolist() == [[[0, 0, 0], [0, 0, 0], [127, 0, 255]]]
    assert pm.unmapped == {0x7F00FF}


def test_image_path_equals_array_path() -> None:
    from PIL import Image

    rng = np.random.default_rng(1)
    shifted = np.clip(NTSC_PALETTE.astype(int) + rng.integers(-4, 5, (128, 3)), 0, 255)
    idx = rng.integers(0, 128, (210, 160))
    frame = shifted.astype(np.uint8)[idx]
    for few in (False, True):
        f = frame.copy()
        if few:  # a frame with few colours takes PIL's per-channel table when it can
            f = shifted.astype(np.uint8)[np.where(idx < 64, 0, 7)]
        a = PaletteMap.for_game("pinball").apply(f)
        b = PaletteMap.for_game("pinball").apply_image(Image.fromarray(f))
        np.testing.assert_array_equal(a, b)


def test_table_lookup_skips_pillows_per_call_rounding(monkeypatch: pytest.MonkeyPatch) -> None:
    # Image.point rounds all 768 entries on every call, which cost more than the lookup:
    # the mapping goes to Pillow's core directly, and through Image.point only when the
    # core is not there, with the same pixels either way.
    from PIL import Image

    rng = np.random.default_rng(2)
    shifted = np.clip(NTSC_PALETTE.astype(int) + rng.integers(-4, 5, (128, 3)), 0, 255)
    f = shifted.astype(np.uint8)[np.where(rng.random((210, 160)) < 0.5, 0, 7)]
    expected = PaletteMap.for_game("pinball").apply(f)
    public = Image.Image.point
    calls = []

    def counted(self: Image.Image, *args: object, **kwargs: object) -> Image.Image:
        calls.append(1)
        return public(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(Image.Image, "point", counted)
    pm = PaletteMap.for_game("pinball")
    np.testing.assert_array_equal(pm.apply_image(Image.fromarray(f)), expected)
    assert calls == []

    class Public:  # an image that offers Pillow's public methods only
        def __init__(self, image: Image.Image) -> None:
            self.image = image

        def getcolors(self, n: int) -> object:
            return self.image.getcolors(n)

        def load(self) -> None:
            self.image.load()

        def point(self, table: list[int]) -> Image.Image:
            return self.image.point(table)

    np.testing.assert_array_equal(pm.apply_image(Public(Image.fromarray(f))), expected)
    assert calls == [1]


def test_per_channel_screens_need_no_table_of_every_colour() -> None:
    # The 32 MB table of all 24-bit colours is made only when a screen needs the array
    # path, and then holds what the per-channel path learnt before.
    from PIL import Image

    rng = np.random.default_rng(3)
    shifted = np.clip(NTSC_PALETTE.astype(int) + rng.integers(-4, 5, (128, 3)), 0, 255)
    few = shifted.astype(np.uint8)[np.where(rng.random((210, 160)) < 0.5, 0, 7)]
    many = shifted.astype(np.uint8)[rng.integers(0, 128, (210, 160))]
    pm = PaletteMap.for_game("pinball")
    pm.apply_image(Image.fromarray(few))
    assert pm._lut is None
    np.testing.assert_array_equal(pm.apply(few), PaletteMap.for_game("pinball").apply(few))
    np.testing.assert_array_equal(pm.apply(many), PaletteMap.for_game("pinball").apply(many))
    assert pm._lut is not None


def test_bad_settings() -> None:
    with pytest.raises(ConfigError):
        PaletteMap.for_game("pong")
    with pytest.raises(ConfigError):
        PaletteMap(max_distance=0)
