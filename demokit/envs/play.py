"""How people play a task: its :class:`PlayProfile`, held by the task's ``TaskSpec``.

The recorder, the replay window, the video writer and the key maps read a task's
play profile instead of branching on its name: the key scheme and its default
bindings, the function from held bindings to an action, the view that draws the
task (named ``"module:Class"`` and imported when first drawn, as gymnasium's
``entry_point``), the settings people play with, how a step cap is applied, the
words of the end card and a proxy paid on the last step only.

>>> from demokit.envs import resolve_task
>>> play = resolve_task("mountaincar-rr").play
>>> play.action_for(frozenset({"right"}))
(2, 2, 'right')
>>> play.capped({}, 50)
{'time_limit': 50}
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

#: Pressed binding names -> (what ``env.step`` gets, the discrete action index, a label).
ActionFn = Callable[[frozenset[str]], tuple[Any, int, str]]
#: (task keyword arguments, step cap) -> the keyword arguments with the cap applied.
StepCapFn = Callable[[dict[str, Any], int], dict[str, Any]]


@dataclass(frozen=True)
class time_limit_cap:
    """A step cap applied as the task's ``time_limit`` (``default`` when none is given).

    A class rather than a closure, so that a task's spec pickles (sweep cells carry it).

    >>> time_limit_cap(200)({"time_limit": 30}, 50)
    {'time_limit': 30}
    """

    default: int

    def __call__(self, kwargs: dict[str, Any], max_steps: int) -> dict[str, Any]:
        limit = kwargs.get("time_limit", self.default)
        return {**kwargs, "time_limit": min(int(limit), int(max_steps))}


def load_entry(entry: str) -> Any:
    """The object named by ``"module:attribute"`` (imported now)."""
    module, _, name = entry.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class PlayProfile:
    """What a person playing the task needs, and what draws it.

    Attributes:
        scheme: The key scheme's name (``"mountaincar"``...), shown in key maps.
        bindings: Binding name -> (what it does, its default keys), in legend order.
        action: Pressed binding names -> ``(env action, action index, label)``.
        view: ``"module:Class"`` of the view that draws the task (a
            ``demokit.views.hud.View``; its ``for_shape`` makes it).
        frames: How a stored episode is drawn again: ``"state"`` (from its
            observations), ``"simulator"`` (re-simulated from its stored states)
            or ``"stored"`` (its observations are the frames).
        play_kwargs: Task keyword arguments people play with (before any given).
        step_cap: Applies a cap on an episode's steps to the task keyword arguments.
        scripted_max_steps: The step cap of scripted recordings when none is given.
        terminated_words: What ``terminated`` means, for the end-of-episode card.
        proxy_preview: For a proxy paid on the last step only, ``(channel, label)``:
            the window shows the channel's running mean during the episode.
    """

    scheme: str
    bindings: Mapping[str, tuple[str, tuple[str, ...]]]
    action: ActionFn = field(repr=False, compare=False)
    view: str
    step_cap: StepCapFn = field(repr=False, compare=False)
    frames: str = "state"
    play_kwargs: Mapping[str, Any] = field(default_factory=dict)
    scripted_max_steps: int | None = None
    terminated_words: str = "the task ended"
    proxy_preview: tuple[str, str] | None = None

    def action_for(self, pressed: frozenset[str]) -> tuple[Any, int, str]:
        """The action for a set of pressed binding names."""
        return self.action(pressed)

    def capped(self, kwargs: Mapping[str, Any], max_steps: int) -> dict[str, Any]:
        """``kwargs`` with episodes capped at ``max_steps`` steps."""
        return self.step_cap(dict(kwargs), int(max_steps))

    def view_class(self) -> Any:
        """The class of the view that draws the task (imported now)."""
        return load_entry(self.view)
