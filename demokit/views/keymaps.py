"""Key bindings: from held keys to a task's action, with no pygame loop.

A :class:`KeyMap` names, for one task, which keys drive which part of the
action and which keys are the session controls. Everything here is pure:
:meth:`KeyMap.action_for` maps a set of held key names to the action the
environment gets, and :class:`KeyState` tracks which keys are held from
``KEYDOWN``/``KEYUP`` events (so synthetic, posted events drive it exactly as a
keyboard does; ``pygame.key.get_pressed()`` would not see them).

Each task's bindings, and the function from held bindings to its action, are
part of the task (its ``TaskSpec.play``, :class:`demokit.envs.PlayProfile`).
Default bindings (also shown by ``demokit tasks`` and in the window):

- Mountain Car-RR: ``left`` / ``right`` arrows push the car; none (or both)
  means no push.
- Hopper-RR: six keys, two per joint: ``q``/``a`` thigh +1/−1, ``w``/``s``
  leg +1/−1, ``e``/``d`` foot +1/−1. Any combination may be held; a joint with
  neither (or both) of its keys held gets 0. The three values pick one of the
  27 rows of the shared action table.
- Video Pinball-RR: the joystick and its button: arrows for the directions
  (left / right work the left / right flipper, up both, down pulls the
  plunger) and ``space`` for the button (launches the ball once the plunger
  was pulled; with a direction it nudges the table). Every combination maps to
  one of the 9 minimal actions (diagonals count as no direction, as the game
  ignores them).

Controls on every task: ``p`` pause/resume, ``backspace`` discard the current
episode and restart it, ``escape`` end the session.

Bindings can be changed with a TOML or JSON file (see :func:`load_keymap`)::

    [actions]
    left = ["a", "left"]
    right = "d"

    [controls]
    pause = "space"
"""

from __future__ import annotations

import tomllib
import warnings
from collections.abc import Iterable, Mapping, Set
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from demokit._optional import require_package
from demokit._safe import parse_json
from demokit.envs import PlayProfile, resolve_task
from demokit.errors import ConfigError, DatasetError

#: The session controls, in legend order, with what they do.
CONTROLS: dict[str, str] = {
    "pause": "pause / resume",
    "discard": "discard episode and restart it",
    "end": "end session",
}
DEFAULT_CONTROLS: dict[str, tuple[str, ...]] = {
    "pause": ("p",),
    "discard": ("backspace",),
    "end": ("escape",),
}


@dataclass(frozen=True)
class ActionChoice:
    """The action chosen for one step.

    Attributes:
        env_action: What ``env.step`` gets (an int, or Hopper's float vector).
        index: The discrete action index (Mountain Car action, Hopper's row of
            the 27-action table, Pinball's minimal-action index).
        label: A short human-readable name, shown in the HUD.
    """

    env_action: Any
    index: int
    label: str


def _play_of(task_id: str) -> PlayProfile:
    return resolve_task(task_id).play_profile()


@dataclass(frozen=True)
class KeyMap:
    """Key bindings of one task.

    Attributes:
        task_id: The gymnasium id of the task.
        actions: Binding name (e.g. ``"left"``, ``"thigh_plus"``) to key names.
        controls: Control name (``pause``, ``discard``, ``end``) to key names.
        source: Where the bindings came from (``"default"`` or a file name).
    """

    task_id: str
    actions: Mapping[str, tuple[str, ...]]
    controls: Mapping[str, tuple[str, ...]] = field(default_factory=lambda: dict(DEFAULT_CONTROLS))
    source: str = "default"
    _play: PlayProfile | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        play = _play_of(self.task_id)
        object.__setattr__(self, "_play", play)  # resolved once: action_for runs every frame
        scheme = play.bindings
        missing = sorted(set(scheme) - set(self.actions))
        if missing:
            raise ConfigError(
                f"Expected bindings for {sorted(scheme)} on task {self.task_id}, "
                f"got none for {missing}; bind a key to each"
            )
        seen: dict[str, str] = {}
        for group in (self.actions, self.controls):
            for name, keys in group.items():
                for key in keys:
                    if key in seen and seen[key] != name:
                        raise ConfigError(
                            f"Key {key!r} is bound to both {seen[key]!r} and {name!r} "
                            f"({self.source}); give each binding its own key"
                        )
                    seen[key] = name

    @property
    def play(self) -> PlayProfile:
        """The task's play profile (its bindings, how they make an action)."""
        assert self._play is not None  # set by __post_init__
        return self._play

    @property
    def scheme(self) -> str:
        """The name of the task's key scheme, e.g. ``"mountaincar"``."""
        return self.play.scheme

    @property
    def key_names(self) -> tuple[str, ...]:
        """Every key bound to an action, in a fixed order (the ``keys_held`` bit order)."""
        out: list[str] = []
        for name in self.play.bindings:
            for key in self.actions[name]:
                if key not in out:
                    out.append(key)
        return tuple(out)

    def pressed(self, held: Set[str]) -> frozenset[str]:
        """The binding names whose keys are held."""
        return frozenset(
            name for name, keys in self.actions.items() if any(k in held for k in keys)
        )

    def keys_mask(self, held: Set[str]) -> int:
        """The held action keys as a bit mask over :attr:`key_names`."""
        return sum(1 << i for i, k in enumerate(self.key_names) if k in held)

    def keys_from_mask(self, mask: int) -> frozenset[str]:
        """Inverse of :meth:`keys_mask`."""
        return frozenset(k for i, k in enumerate(self.key_names) if mask >> i & 1)

    def action_for(self, held: Set[str]) -> ActionChoice:
        """The action for a set of held key names (unbound keys are ignored).

        >>> km = default_keymap("demokit/MountainCarRR-v0")
        >>> km.action_for({"right"}).env_action, km.action_for(set()).env_action
        (2, 1)
        """
        env_action, index, label = self.play.action_for(self.pressed(held))
        return ActionChoice(env_action, index, label)

    def legend(self) -> list[tuple[str, str]]:
        """(keys, what they do) rows for the HUD and ``demokit tasks``."""
        scheme = self.play.bindings
        rows = [(" / ".join(self.actions[n]), desc) for n, (desc, _) in scheme.items()]
        rows += [(" / ".join(self.controls[n]), desc) for n, desc in CONTROLS.items()]
        return rows

    def describe(self) -> str:
        """The action bindings on one line, e.g. ``"left: push left, right: push right"``."""
        scheme = self.play.bindings
        return ", ".join(f"{'/'.join(self.actions[n])}: {d}" for n, (d, _) in scheme.items())

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable form, stored in each episode's metadata."""
        return {
            "actions": {k: list(v) for k, v in self.actions.items()},
            "controls": {k: list(v) for k, v in self.controls.items()},
            "key_order": list(self.key_names),
            "source": self.source,
        }


def default_keymap(task_id: str) -> KeyMap:
    """The default bindings of a task (any name :func:`demokit.envs.resolve_task` accepts).

    >>> default_keymap("demokit/HopperRR-v0").key_names
    ('q', 'a', 'w', 's', 'e', 'd')
    """
    spec = resolve_task(task_id)
    bindings = spec.play_profile().bindings
    return KeyMap(spec.id, {name: keys for name, (_, keys) in bindings.items()})


def _check_key_name(key: str, where: str) -> None:
    try:
        import pygame  # late: pygame is optional
    except ImportError:  # without pygame there is nothing to check names against
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            pygame.key.key_code(key)
        except ValueError:
            raise ConfigError(
                f"Unknown key name {key!r} for {where}; use pygame key names such as "
                f"'left', 'a', 'space', 'backspace', 'escape'"
            ) from None


def _as_keys(value: Any, where: str) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [value]
    if (
        not isinstance(value, list | tuple)
        or not value
        or not all(isinstance(v, str) for v in value)
    ):
        raise ConfigError(
            f"Expected a key name or a non-empty list of key names for {where}, got {value!r}"
        )
    keys = tuple(v.strip().lower() for v in value)
    for key in keys:
        _check_key_name(key, where)
    return keys


def keymap_from_mapping(task_id: str, data: Mapping[str, Any], source: str = "mapping") -> KeyMap:
    """Override a task's default bindings with ``data``.

    ``data`` has an ``actions`` and/or a ``controls`` table; binding names may
    also be given at the top level. Bindings not named keep their defaults.

    Raises:
        ConfigError: On an unknown binding or key name, naming it.
    """
    base = default_keymap(task_id)
    scheme = base.play.bindings
    actions = dict(base.actions)
    controls = dict(base.controls)
    for top, value in data.items():
        if top in ("actions", "controls"):
            if not isinstance(value, Mapping):
                raise ConfigError(f"Expected a table for {top!r} in {source}, got {value!r}")
            items: list[tuple[Any, Any]] = list(value.items())
            kind = top
        else:
            items = [(top, value)]
            kind = "actions" if top in scheme else "controls"
        for name, keys in items:
            if kind == "actions" and name in scheme:
                actions[name] = _as_keys(keys, f"binding {name!r} in {source}")
            elif kind == "controls" and name in CONTROLS:
                controls[name] = _as_keys(keys, f"control {name!r} in {source}")
            else:
                valid = sorted(scheme) if kind == "actions" else sorted(CONTROLS)
                if top not in ("actions", "controls"):
                    valid = sorted(scheme) + sorted(CONTROLS)
                raise ConfigError(
                    f"Unknown {kind[:-1]} {name!r} in {source} for task {base.task_id}; "
                    f"expected one of {valid}"
                )
    return KeyMap(base.task_id, actions, controls, source=source)


def load_keymap(task_id: str, path: str | Path) -> KeyMap:
    """Read bindings from a TOML (``.toml``) or JSON (``.json``) file.

    Raises:
        ConfigError: When the file is missing, unparsable, or names an unknown
            binding or key (the message names it).
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"Keymap file not found: {str(p)!r}; pass an existing .toml or .json")
    raw = p.read_bytes()
    try:
        if p.suffix.lower() == ".json":
            data = parse_json(raw, f"keymap file {p.name!r}")
        elif p.suffix.lower() == ".toml":
            data = tomllib.loads(raw.decode("utf-8"))
        else:
            raise ConfigError(f"Expected a .toml or .json keymap file, got {p.name!r}")
    except (DatasetError, UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError) as exc:
        raise ConfigError(f"Cannot parse keymap file {p.name!r}: {exc}") from None
    if not isinstance(data, Mapping):
        raise ConfigError(f"Expected a table of bindings in {p.name!r}, got {type(data).__name__}")
    return keymap_from_mapping(task_id, data, source=p.name)


class KeyState:
    """The keys held now, tracked from ``KEYDOWN``/``KEYUP`` events.

    Only keys bound in the key map are tracked. :meth:`handle` returns the name
    of a control (``"pause"``, ``"discard"``, ``"end"``) when one is pressed, and
    ``"end"`` for a window-close (``QUIT``) event.
    """

    def __init__(self, keymap: KeyMap) -> None:
        pygame = require_package("pygame", "record")
        self._pg = pygame
        self.keymap = keymap
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self._action_codes = {
                pygame.key.key_code(k): k for keys in keymap.actions.values() for k in keys
            }
            self._control_codes = {
                pygame.key.key_code(k): name for name, ks in keymap.controls.items() for k in ks
            }
        self._held: set[str] = set()
        self._tapped: set[str] = set()

    @property
    def held(self) -> frozenset[str]:
        """Names of the bound keys held now."""
        return frozenset(self._held)

    def take_frame_keys(self) -> frozenset[str]:
        """Keys held now plus keys pressed since the last call (so a quick tap counts once)."""
        keys = frozenset(self._held | self._tapped)
        self._tapped.clear()
        return keys

    def clear(self) -> None:
        """Forget every held key (e.g. when the window loses focus)."""
        self._held.clear()
        self._tapped.clear()

    def handle(self, event: Any) -> str | None:
        """Update from one pygame event; return a triggered control name or ``None``."""
        pg = self._pg
        if event.type == pg.QUIT:
            return "end"
        if event.type == pg.KEYDOWN:
            code = getattr(event, "key", None)
            if code in self._control_codes:
                return self._control_codes[code]
            if code in self._action_codes:
                self._held.add(self._action_codes[code])
                self._tapped.add(self._action_codes[code])
        elif event.type == pg.KEYUP:
            name = self._action_codes.get(getattr(event, "key", None))
            if name is not None:
                self._held.discard(name)
        elif event.type == getattr(pg, "WINDOWFOCUSLOST", -1):
            self.clear()
        return None

    def handle_all(self, events: Iterable[Any]) -> list[str]:
        """Handle events in order; return the controls they triggered."""
        out = []
        for ev in events:
            c = self.handle(ev)
            if c is not None:
                out.append(c)
        return out
