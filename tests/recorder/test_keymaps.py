"""Key handling without a pygame loop: held keys to actions, events to key state, rebinding."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pygame
import pytest

from demokit.envs.hopper import HOPPER_ACTIONS
from demokit.envs.pinball import MINIMAL_ACTION_NAMES, MINIMAL_ACTIONS
from demokit.errors import ConfigError, TaskError
from demokit.views.keymaps import KeyState, default_keymap, keymap_from_mapping, load_keymap

MC, HOP, PB = "mountaincar-rr", "hopper-rr", "pinball-rr"


def down(key: int) -> pygame.event.Event:
    return pygame.event.Event(pygame.KEYDOWN, key=key)


def up(key: int) -> pygame.event.Event:
    return pygame.event.Event(pygame.KEYUP, key=key)


@pytest.mark.parametrize(
    ("held", "expected"),
    [(set(), 1), ({"left"}, 0), ({"right"}, 2), ({"left", "right"}, 1), ({"x", "right"}, 2)],
)
def test_mountaincar_actions(held: set[str], expected: int) -> None:
    choice = default_keymap(MC).action_for(held)
    assert choice.env_action == expected == choice.index


def test_hopper_every_combination_of_the_six_keys() -> None:
    km = default_keymap(HOP)
    keys = {"thigh": ("q", "a"), "leg": ("w", "s"), "foot": ("e", "d")}
    seen = set()
    for held_bits in itertools.product((0, 1), repeat=6):
        held = {k for k, b in zip("qawsed", held_bits, strict=True) if b}
        expected = [
            int(keys[j][0] in held) - int(keys[j][1] in held) for j in ("thigh", "leg", "foot")
        ]
        choice = km.action_for(held)
        np.testing.assert_array_equal(choice.env_action, np.array(expected, np.float32))
        np.testing.assert_array_equal(HOPPER_ACTIONS[choice.index], choice.env_action)
        seen.add(choice.index)
    assert seen == set(range(27))  # every one of the 27 actions is reachable
    assert km.action_for(set()).index == 13  # nothing held: no torque


def test_pinball_covers_the_minimal_set() -> None:
    km = default_keymap(PB)
    names = {}
    for r in range(0, 6):
        for held in itertools.combinations(("left", "right", "up", "down", "space"), r):
            choice = km.action_for(set(held))
            assert 0 <= choice.index < len(MINIMAL_ACTIONS)
            names[choice.index] = choice.label
    assert set(names) == set(range(9))
    assert [names[i] for i in range(9)] == list(MINIMAL_ACTION_NAMES)
    assert km.action_for({"left"}).label == "LEFT"
    assert km.action_for({"down"}).label == "DOWN"
    assert km.action_for({"space", "right"}).label == "RIGHTFIRE"


def test_key_state_tracks_keydown_keyup_and_controls() -> None:
    km = default_keymap(HOP)
    ks = KeyState(km)
    assert ks.handle_all([down(pygame.K_q), down(pygame.K_d), down(pygame.K_z)]) == []
    assert ks.held == {"q", "d"}
    ks.handle(up(pygame.K_q))
    assert ks.held == {"d"}
    assert ks.handle(down(pygame.K_p)) == "pause"
    assert ks.handle(down(pygame.K_BACKSPACE)) == "discard"
    assert ks.handle(down(pygame.K_ESCAPE)) == "end"
    assert ks.handle(pygame.event.Event(pygame.QUIT)) == "end"
    assert ks.held == {"d"}  # controls do not count as held action keys


def test_a_quick_tap_counts_for_one_frame() -> None:
    ks = KeyState(default_keymap(MC))
    ks.handle_all([down(pygame.K_RIGHT), up(pygame.K_RIGHT)])
    assert ks.held == frozenset()
    assert ks.take_frame_keys() == {"right"}
    assert ks.take_frame_keys() == frozenset()


def test_keys_mask_round_trip() -> None:
    km = default_keymap(HOP)
    assert km.key_names == ("q", "a", "w", "s", "e", "d")
    for held in ({"q"}, {"a", "e"}, set(), set("qawsed")):
        assert km.keys_from_mask(km.keys_mask(held)) == held
    assert km.keys_mask({"d"}) == 1 << 5


def test_rebinding_from_toml_and_json(tmp_path) -> None:
    toml = tmp_path / "keys.toml"
    toml.write_text('[actions]\nleft = ["a", "left"]\nright = "d"\n[controls]\npause = "space"\n')
    km = load_keymap(MC, toml)
    assert km.action_for({"a"}).env_action == 0
    assert km.action_for({"d"}).env_action == 2
    assert km.action_for({"right"}).env_action == 1  # no longer bound
    assert km.controls["pause"] == ("space",)
    assert km.source == "keys.toml"
    js = tmp_path / "keys.json"
    js.write_text(json.dumps({"thigh_plus": "u", "foot_minus": ["j", "k"]}))
    hk = load_keymap(HOP, js)
    assert hk.action_for({"u", "k"}).env_action.tolist() == [1.0, 0.0, -1.0]
    assert hk.to_dict()["actions"]["foot_minus"] == ["j", "k"]


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        ('[actions]\njump = "space"\n', "'jump'"),
        ('[actions]\nleft = "lfet"\n', "'lfet'"),
        ('[actions]\nleft = "right"\n', "'right'"),  # bound to both left and right
        ('[controls]\npause = "left"\n', "'left'"),  # a control on an action key
        ("[actions]\nleft = []\n", "'left'"),
        ("[actions\nleft = 1\n", "Cannot parse"),
        ('speed = "x"\n', "'speed'"),
    ],
)
def test_bad_keymap_files_name_the_key(tmp_path, content: str, needle: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(content)
    with pytest.raises(ConfigError, match=needle):
        load_keymap(MC, path)


def test_bad_keymap_path_and_suffix(tmp_path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_keymap(MC, tmp_path / "missing.toml")
    other = tmp_path / "keys.yaml"
    other.write_text("left: a")
    with pytest.raises(ConfigError, match=r"\.toml or \.json"):
        load_keymap(MC, other)
    with pytest.raises(TaskError):
        default_keymap("no-such-task")


def test_legend_lists_actions_and_controls() -> None:
    km = keymap_from_mapping(PB, {"fire": "f"})
    rows = dict((desc, keys) for keys, desc in km.legend())
    assert rows["end session"] == "escape"
    assert any(keys == "f" for keys in rows.values())
    assert "left" in km.describe()
