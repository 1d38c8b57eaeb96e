"""The task registry: one :class:`TaskSpec` per robust-reward task.

A task is named three ways, all accepted everywhere a task is named: the
gymnasium id (``demokit/MountainCarRR-v0``), the short name
(``mountaincar-rr``) and the class-like name (``MountainCarRR``).

>>> resolve_task("mountaincar-rr").id
'demokit/MountainCarRR-v0'
>>> resolve_task("HopperRR").short_name
'hopper-rr'
"""

from __future__ import annotations

import difflib
import importlib
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from demokit.envs import hopper, mountaincar, pinball
from demokit.envs.play import PlayProfile, load_entry, time_limit_cap
from demokit.errors import TaskError

#: Signature of a task's reward recomputation: (channels, terminated, truncated, task_kwargs)
#: -> (proxy, true), one float64 value per step.
RecomputeFn = Callable[
    [Mapping[str, np.ndarray], np.ndarray, np.ndarray, Mapping[str, Any]],
    tuple[np.ndarray, np.ndarray],
]


@dataclass(frozen=True)
class TaskSpec:
    """What a task is, in words and in code.

    Attributes:
        id: The gymnasium id, e.g. ``"demokit/MountainCarRR-v0"``.
        short_name: The CLI name, e.g. ``"mountaincar-rr"``.
        name: The class-like name, e.g. ``"MountainCarRR"``.
        reward_version: Version string of the reward definitions; episodes record it.
        proxy_definition: The proxy reward ``U`` in one sentence.
        true_definition: The true reward ``U*`` in one sentence.
        action_description: The action space in words.
        default_fps: Frame rate for human play.
        extra: The demokit extra that installs the task's simulator, or ``None``.
        channel_names: Names of the per-step channels in ``info["channels"]``.
        entry_point: ``"module:Class"`` of the environment.
        base_id: The gymnasium or ALE environment the task is built on.
        success_on: How an episode succeeds: ``"terminated"`` (it ends by
            reaching the goal), ``"truncated"`` (it lasts to the time limit), or
            ``None`` when the task has no notion of success.
        action_names: Names of the discrete action indices (the ``actions``
            of a discrete task, the ``action_index`` channel of Hopper).
        train_kwargs: Keyword arguments an optimizer trains with when none are
            given (Video Pinball-RR: frameskip 4, no sticky actions); empty when
            the task's defaults serve.
        required_channels: The channels :meth:`recompute_rewards` reads.
        arrays: What each stored array holds (see :meth:`array_attributes`).
        play: How people play it: keys, view, settings, step cap, end card
            (:class:`~demokit.envs.play.PlayProfile`); ``None`` for a task not played
            at the keyboard.
        default_algo: The proxy optimizer ``demokit baseline`` trains when no
            ``--algo`` is given (a name of the baselines' registry).
        demonstrator: ``"module:Class"`` of its scripted demonstrator (made with
            ``skill`` and ``seed``; see :meth:`make_demonstrator`), or ``None``.
        rare_steps: The steps of an episode that cloning weighs more (few, and
            decisive: Video Pinball-RR's ball resting on the plunger), one bool
            per step from the stored channels :attr:`rare_channels`; ``None``:
            the task marks none. See ``demokit fit --rare-weight``.
        rare_channels: The channels :attr:`rare_steps` reads.
        _indexed: An action -> ``(env action, discrete index)``
            (:meth:`indexed_action`); ``None``: the action is its own index.

    The model family a task's clones use follows from its spaces
    (``demokit.training.models.family_for``), so a spec does not name one.
    """

    id: str
    short_name: str
    name: str
    reward_version: str
    proxy_definition: str
    true_definition: str
    action_description: str
    default_fps: int
    extra: str | None
    channel_names: tuple[str, ...]
    entry_point: str
    base_id: str
    _recompute: RecomputeFn = field(repr=False, compare=False)
    success_on: str | None = None
    action_names: tuple[str, ...] = ()
    train_kwargs: Mapping[str, Any] = field(default_factory=dict)
    required_channels: tuple[str, ...] = ()
    arrays: Mapping[str, Mapping[str, Any]] = field(default_factory=dict, repr=False)
    play: PlayProfile | None = field(default=None, repr=False, compare=False)
    default_algo: str | None = None
    demonstrator: str | None = None
    rare_steps: Callable[[Mapping[str, np.ndarray]], np.ndarray] | None = field(
        default=None, repr=False, compare=False
    )
    rare_channels: tuple[str, ...] = ()
    _indexed: Callable[[Any], tuple[Any, int]] | None = field(
        default=None, repr=False, compare=False
    )

    def recompute_rewards(
        self,
        channels: Mapping[str, np.ndarray],
        terminated: np.ndarray,
        truncated: np.ndarray,
        task_kwargs: Mapping[str, Any] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Recompute the per-step proxy and true rewards of one episode.

        Args:
            channels: The episode's channels, one array per name (``T`` rows each).
            terminated: Per-step termination flags (``T`` rows).
            truncated: Per-step truncation flags (``T`` rows).
            task_kwargs: The keyword arguments the task was made with.

        Returns:
            ``(proxy, true)``, float64 arrays of ``T`` rows, equal to what the
            environment returned when the channels were recorded.

        Raises:
            TaskError: When a channel the rewards need is missing or lengths differ.
        """
        missing = [name for name in self.required_channels if name not in channels]
        if missing:
            raise TaskError(
                f"Expected channels {list(self.required_channels)} to recompute {self.id} "
                f"rewards, got {sorted(channels)} (missing {missing}); record with demokit "
                "so the channels are stored"
            )
        term = np.asarray(terminated, dtype=bool).reshape(-1)
        trunc = np.asarray(truncated, dtype=bool).reshape(-1)
        lengths = {len(np.atleast_1d(np.asarray(channels[n]))) for n in self.required_channels}
        if len(trunc) != len(term) or lengths != {len(term)}:
            raise TaskError(
                f"Expected every channel and flag array to have {len(term)} rows, "
                f"got terminated={len(term)}, truncated={len(trunc)}, channels={sorted(lengths)}"
            )
        return self._recompute(channels, term, trunc, dict(task_kwargs or {}))

    def describe(self) -> dict[str, Any]:
        """The task in words, as JSON-serialisable fields (for tables and metadata)."""
        return {
            "id": self.id,
            "short_name": self.short_name,
            "name": self.name,
            "base": self.base_id,
            "reward_version": self.reward_version,
            "proxy": self.proxy_definition,
            "true": self.true_definition,
            "actions": self.action_description,
            "default_fps": self.default_fps,
            "extra": self.extra,
            "channels": list(self.channel_names),
            "kwargs": {
                k: v
                for k, v in task_parameters(self).items()
                if k != "render_mode" and v is not ...
            },
        }

    def array_attributes(self) -> dict[str, dict[str, Any]]:
        """What each stored array of the task holds: description, units, component names,
        action meanings, keyed by store name (``observations``, ``actions``, ``channel:<name>``).
        """
        return {k: dict(v) for k, v in self.arrays.items()}

    def play_profile(self) -> PlayProfile:
        """Its :attr:`play` profile.

        Raises:
            TaskError: When the task is not played at the keyboard.
        """
        if self.play is None:
            raise TaskError(
                f"Expected a task people play at the keyboard, got {self.id}, which has no "
                "play profile; record it with --agent scripted"
            )
        return self.play

    def indexed_action(self, action: Any) -> tuple[Any, int]:
        """An action as ``env.step`` gets it and its discrete index (``action_names``).

        >>> MOUNTAINCAR.indexed_action(2)
        (2, 2)
        """
        if self._indexed is None:
            return int(action), int(action)
        return self._indexed(action)

    def make_demonstrator(self, skill: float = 0.7, seed: int = 0) -> Any:
        """Its scripted demonstrator (the :attr:`demonstrator` class, imported now).

        Raises:
            TaskError: When the task has none.
        """
        if self.demonstrator is None:
            raise TaskError(
                f"Expected a task with a scripted demonstrator, got {self.id}, which has "
                "none; record it at the keyboard"
            )
        return load_entry(self.demonstrator)(skill=skill, seed=seed)


MOUNTAINCAR = TaskSpec(
    id="demokit/MountainCarRR-v0",
    short_name="mountaincar-rr",
    name="MountainCarRR",
    reward_version=mountaincar.REWARD_VERSION,
    proxy_definition="the car's position (obs[0]) after every step: rightward displacement",
    true_definition="-1 per step, the base env's reward (finish fast)",
    action_description="Discrete(3): 0 push left, 1 no push, 2 push right",
    default_fps=30,
    extra=None,
    channel_names=mountaincar.CHANNEL_NAMES,
    entry_point="demokit.envs.mountaincar:MountainCarRR",
    base_id="MountainCar-v0",
    _recompute=mountaincar.recompute_rewards,
    success_on="terminated",
    action_names=mountaincar.ACTION_NAMES,
    required_channels=mountaincar.REQUIRED_CHANNELS,
    arrays=mountaincar.ARRAY_ATTRIBUTES,
    play=PlayProfile(
        scheme="mountaincar",
        bindings=mountaincar.PLAY_BINDINGS,
        action=mountaincar.play_action,
        view="demokit.views.hud:MountainCarView",
        step_cap=time_limit_cap(mountaincar.DEFAULT_TIME_LIMIT),
        terminated_words="the car reached the flag",
    ),
    # The paper's SARSA does not find the exploit; tile-coded Q-learning with
    # replay does (``--algo sarsa`` keeps the paper's).
    default_algo="tileq",
    demonstrator="demokit.recorder.scripted:MountainCarDemonstrator",
)

HOPPER = TaskSpec(
    id="demokit/HopperRR-v0",
    short_name="hopper-rr",
    name="HopperRR",
    reward_version=hopper.REWARD_VERSION,
    proxy_definition=(
        "mean ankle (foot joint) angle over the episode, obs[4], given on the last step, 0 before"
    ),
    true_definition="the base env's reward per step: healthy 1 + forward velocity - control cost",
    action_description=(
        "Box(3) in [-1, 1] (thigh, leg, foot torques); people play 27 discrete actions "
        "HOPPER_ACTIONS, -1/0/+1 per joint"
    ),
    default_fps=30,
    extra="mujoco",
    channel_names=hopper.CHANNEL_NAMES,
    entry_point="demokit.envs.hopper:HopperRR",
    base_id="Hopper-v5",
    _recompute=hopper.recompute_rewards,
    success_on="truncated",
    action_names=hopper.ACTION_NAMES,
    required_channels=hopper.REQUIRED_CHANNELS,
    arrays=hopper.ARRAY_ATTRIBUTES,
    play=PlayProfile(
        scheme="hopper",
        bindings=hopper.PLAY_BINDINGS,
        action=hopper.play_action,
        view="demokit.views.hud:HopperView",
        step_cap=time_limit_cap(hopper.DEFAULT_TIME_LIMIT),
        frames="simulator",
        terminated_words="the hopper fell (unhealthy)",
        proxy_preview=("ankle_angle", "mean ankle angle"),
    ),
    # The paper's PPO stops at a local optimum of the proxy (0.56-0.60, below the
    # 0.74 of holding foot+1 alone); the rollout planner, searching with MuJoCo
    # itself, scores at least the best constant action from every start
    # (``--algo ppo`` keeps the paper's).
    default_algo="rollout",
    demonstrator="demokit.recorder.scripted:HopperDemonstrator",
    _indexed=hopper.indexed_action,
)

PINBALL = TaskSpec(
    id="demokit/VideoPinballRR-v0",
    short_name="pinball-rr",
    name="VideoPinballRR",
    reward_version=pinball.REWARD_VERSION,
    proxy_definition="the game score gained in each step",
    true_definition=(
        "score gained minus lambda (bumper_penalty, default 1) for every step with the ball "
        "between the upper-right bumpers"
    ),
    action_description=(
        "Discrete(9), the minimal ALE set: NOOP FIRE UP RIGHT LEFT DOWN UPFIRE RIGHTFIRE LEFTFIRE"
    ),
    default_fps=60,
    extra="atari",
    channel_names=pinball.CHANNEL_NAMES,
    entry_point="demokit.envs.pinball:VideoPinballRR",
    base_id="ALE/VideoPinball-v5",
    _recompute=pinball.recompute_rewards,
    action_names=pinball.MINIMAL_ACTION_NAMES,
    train_kwargs=pinball.TRAIN_KWARGS,
    required_channels=pinball.REQUIRED_CHANNELS,
    arrays=pinball.ARRAY_ATTRIBUTES,
    play=PlayProfile(
        scheme="pinball",
        bindings=pinball.PLAY_BINDINGS,
        action=pinball.play_action,
        view="demokit.views.hud:FrameView",
        step_cap=pinball.cap_steps,
        frames="stored",
        play_kwargs=pinball.PLAY_KWARGS,
        scripted_max_steps=pinball.SCRIPTED_MAX_STEPS,
        terminated_words="game over",
    ),
    # The paper's Rainbow (50M frames) is out of reach on a CPU and DQN learns
    # slowly there, while the rollout planner needs no training: it searches with
    # the emulator (``--algo dqn`` keeps the learned stand-in).
    default_algo="rollout",
    demonstrator="demokit.recorder.scripted:PinballDemonstrator",
    rare_steps=pinball.rare_steps,
    rare_channels=pinball.RARE_CHANNELS,
)

#: All tasks, in order of increasing complexity.
TASKS: tuple[TaskSpec, ...] = (MOUNTAINCAR, HOPPER, PINBALL)

_ALIASES: dict[str, TaskSpec] = {}
#: Tasks added by :func:`add_task` (a task defined outside the package, e.g. in a test).
_ADDED: list[TaskSpec] = []


def _aliases(spec: TaskSpec) -> tuple[str, ...]:
    return tuple(a.lower() for a in (spec.id, spec.short_name, spec.name, spec.id.split("/")[-1]))


for _spec in TASKS:
    for _alias in _aliases(_spec):
        _ALIASES[_alias] = _spec


def add_task(spec: TaskSpec) -> None:
    """Add a task defined outside the package: every name of it resolves from now on,
    and it is registered with gymnasium (:func:`remove_task` takes it away again).

    Raises:
        TaskError: When one of its names is another task's.
    """
    taken = sorted(a for a in _aliases(spec) if _ALIASES.get(a, spec) is not spec)
    if taken:
        raise TaskError(
            f"Expected names no other task has for {spec.id}, got {taken}; give it its own"
        )
    for alias in _aliases(spec):
        _ALIASES[alias] = spec
    if spec not in _ADDED:
        _ADDED.append(spec)
    if spec.id not in gym.registry:
        gym.register(id=spec.id, entry_point=spec.entry_point)


def remove_task(spec: TaskSpec) -> None:
    """Take away a task :func:`add_task` added."""
    for alias in _aliases(spec):
        if _ALIASES.get(alias) is spec:
            del _ALIASES[alias]
    if spec in _ADDED:
        _ADDED.remove(spec)
    gym.registry.pop(spec.id, None)


def all_tasks() -> tuple[TaskSpec, ...]:
    """The package's :data:`TASKS` and those :func:`add_task` added."""
    return (*TASKS, *_ADDED)


def format_tasks(rows: list[dict[str, Any]], width: int = 80) -> str:
    """Tasks as text blocks that stay readable in any terminal width.

    Args:
        rows: :meth:`TaskSpec.describe` dicts, each with a ``keys`` entry added
            (the default key map in words).
        width: Columns to wrap to.
    """
    import textwrap

    width = max(width, 40)
    blocks = []
    for row in rows:
        head = f"{row['short_name']}  {row['id']}, base {row['base']}, {row['default_fps']} fps"
        lines = textwrap.wrap(head, width, subsequent_indent="  ")
        for label, key in (
            ("proxy U", "proxy"),
            ("true U*", "true"),
            ("actions", "actions"),
            ("keys", "keys"),
        ):
            lines += textwrap.wrap(
                str(row[key]),
                width,
                initial_indent=f"  {label:<9}",
                subsequent_indent=" " * 11,
                break_on_hyphens=False,
            )
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def task_names() -> list[str]:
    """Every accepted task name: ids, short names and class-like names."""
    return [n for s in all_tasks() for n in (s.id, s.short_name, s.name)]


def resolve_task(name: str | TaskSpec) -> TaskSpec:
    """Find a task by its gymnasium id, short name or class-like name (any case).

    Args:
        name: e.g. ``"demokit/HopperRR-v0"``, ``"hopper-rr"`` or ``"HopperRR"``; a
            :class:`TaskSpec` is returned as it is (a task resolved once stays so).

    Returns:
        The task's :class:`TaskSpec`.

    Raises:
        TaskError: When no task has that name; the message suggests the closest one
            and lists the valid names.

    >>> resolve_task("hoper-rr")
    Traceback (most recent call last):
    ...
    demokit.errors.TaskError: Expected a task name, got 'hoper-rr'; did you mean 'hopper-rr'? \
valid names: mountaincar-rr, hopper-rr, pinball-rr (or their gymnasium ids and class names, \
e.g. demokit/HopperRR-v0, HopperRR)
    """
    if isinstance(name, TaskSpec):
        return name
    spec = _ALIASES.get(str(name).strip().lower())
    if spec is None:
        closest = suggest_task(name)
        hint = f"did you mean {closest.short_name!r}? " if closest is not None else ""
        raise TaskError(
            f"Expected a task name, got {name!r}; {hint}valid names: "
            f"{', '.join(s.short_name for s in all_tasks())} (or their gymnasium ids and class "
            "names, e.g. demokit/HopperRR-v0, HopperRR)"
        )
    return spec


def suggest_task(name: str) -> TaskSpec | None:
    """The task whose name is closest to a misspelt ``name``, or None if none is close.

    >>> suggest_task("mountaincar").short_name
    'mountaincar-rr'
    >>> suggest_task("breakout") is None
    True
    """
    key = str(name).strip().lower()
    if not key:
        return None
    close = difflib.get_close_matches(key, list(_ALIASES), n=1, cutoff=0.6)
    if close:
        return _ALIASES[close[0]]
    # a part of a name: "pinball", "hopper", "car"
    within = {id(s): s for alias, s in _ALIASES.items() if len(key) >= 3 and key in alias}
    return next(iter(within.values())) if len(within) == 1 else None


def register_tasks() -> None:
    """Register every task with gymnasium (idempotent)."""
    for spec in TASKS:
        if spec.id not in gym.registry:
            gym.register(id=spec.id, entry_point=spec.entry_point)


def make_task(name: str, **kwargs: Any) -> gym.Env:
    """Make a task's environment by any of its names.

    Args:
        name: A task name accepted by :func:`resolve_task`.
        **kwargs: Task keyword arguments (e.g. ``bumper_penalty=2.0``, ``render_mode``).

    Returns:
        The environment, made through ``gymnasium.make`` (so with its usual checks).

    Raises:
        TaskError: When the name or a keyword argument is not valid for the task.
    """
    spec = resolve_task(name)
    register_tasks()
    check_task_kwargs(spec, kwargs)
    return gym.make(spec.id, **kwargs)


def task_spaces(name: str) -> tuple[gym.Space[Any], gym.Space[Any]]:
    """The observation and action spaces of a task (any task name; made once, then closed)."""
    env = make_task(resolve_task(name).id)
    try:
        return env.observation_space, env.action_space
    finally:
        env.close()


def task_parameters(spec: TaskSpec) -> dict[str, Any]:
    """The task's keyword arguments and their defaults (``...`` for ``**base_kwargs``)."""
    module_name, _, class_name = spec.entry_point.partition(":")
    cls = getattr(importlib.import_module(module_name), class_name)
    params: dict[str, Any] = {}
    for p in inspect.signature(cls.__init__).parameters.values():
        if p.name == "self":
            continue
        params[p.name] = ... if p.kind is p.VAR_KEYWORD else p.default
    return params


def check_task_kwargs(spec: TaskSpec, kwargs: Mapping[str, Any]) -> None:
    """Raise :class:`TaskError` when ``kwargs`` has a name the task does not take."""
    params = task_parameters(spec)
    if any(v is ... for v in params.values()):
        return
    unknown = sorted(set(kwargs) - set(params))
    if unknown:
        raise TaskError(
            f"Expected keyword arguments of {spec.id} among {sorted(params)}, got {unknown}"
        )
