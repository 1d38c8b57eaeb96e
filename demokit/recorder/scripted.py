"""Scripted demonstrators: headless stand-ins for a person at the keyboard.

Each task has one demonstrator with a ``skill`` in ``[0, 1]`` and its own
seeded random generator. Below ``skill = 1`` every episode draws a *style*
(how it plays this time) and the play has noise (random actions held for a few
steps, like a slipped finger) and a reaction delay, so a dataset has the
variety of human play and ranking it by the proxy matters. ``skill = 1`` is
the deterministic variant: no noise, no delay, one style, and the action is a
function of the current observation (Mountain Car, Hopper) or of the ball's
track (Pinball), so an imitator can be checked to reproduce it.

- Mountain Car-RR (``mc-pump``): energy pumping (push in the direction of the
  velocity). Each episode draws a style: *finishers* (about 45%) pump to the
  flag; *lingerers* (about 40%) pump only enough to reach the right hill, then
  stall the car below the flag by braking against the velocity (high proxy:
  the position is large; poor true return), and half of them let it creep up
  slowly so they finish late; *clumsy* pumpers (about 15%) push only when the
  car clearly moves and seldom finish. Lingering is a function of the
  observation (a clone that sees only position and velocity can learn it); the
  noise and the delay are what knocks a stalled car back down the hill.
- Hopper-RR (``hopper-gait``): a posture controller over the 27 discrete
  actions (each joint pushed towards a target angle, with a dead band), with
  an optional rhythmic thigh/leg swing. Each episode draws its ankle target
  (leaning forward more gives a higher proxy), swing and noise, so falls come
  at varied times.
- Video Pinball-RR (``pinball-flipper``): pulls the plunger for a drawn
  time and launches with the button, then flips the flipper on the ball's side
  when the falling ball gets low (ball position from the emulator's RAM, via
  the task's ``ball_x``/``ball_y`` channels), with misses and a reaction delay.
  *Nudgers* (about a third of episodes) nudge the table upwards (UPFIRE)
  while the ball is near the upper-right bumpers, which sends it into the gap
  between them more often; most episodes of either kind spend no or few steps
  there, a few spend some dozens to hundreds. At ``skill = 1`` the launch
  is the one thing drawn: each ball's plunger pull lasts 10 to 50 frames
  (from the seeded generator), so games differ from seed to seed while the
  play after the launch stays a function of the ball's track (the emulator
  itself is deterministic: without the draw every skill-1 game was the same).
  A launch that does not take is tried again: with the ball still on the
  plunger 8 steps after the FIRE, it pulls again. (The game ignores the
  plunger while it serves the next ball, and the ball can rest there before
  a lost ball is counted. Without the retry the player played FIRE on an
  unpulled plunger for the rest of the game.)

Recording can perturb what a demonstrator plays (DART, ``dart_noise``:
:class:`Perturbation`): now and then a random action is played for a few
steps instead of the demonstrator's, and every step stores the action the
demonstrator meant in its :data:`EXPERT_CHANNEL`, which cloning takes as its
target. The stored ``actions`` are what was played, so the episode replays
bit for bit; the clone then sees states off the demonstrator's own track
(the ball resting on an unpulled plunger, a flip come late) with the action
that recovers from them.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np

from demokit._progress import make_progress
from demokit.envs import TaskSpec, resolve_task
from demokit.envs.hopper import HOPPER_ACTIONS
from demokit.envs.pinball import PLUNGER_BALL
from demokit.errors import ConfigError
from demokit.recorder.clock import FrameClock
from demokit.views.keymaps import ActionChoice

#: The ``keys_held`` channel of steps not played at the keyboard (a keyboard
#: step stores a bit mask >= 0), so scripted and human episodes of one dataset
#: have the same channels.
NOT_FROM_KEYS: dict[str, int] = {"keys_held": -1}


class Demonstrator(Protocol):
    """What the scripted recorder needs from a demonstrator."""

    name: str

    def reset(self, obs: Any, info: Mapping[str, Any]) -> None:
        """Start a new episode from its reset observation."""

    def act(self, obs: Any, info: Mapping[str, Any]) -> Any:
        """The env action for the current observation (``info`` of the last step)."""


def _check_skill(skill: float) -> float:
    s = float(skill)
    if not 0.0 <= s <= 1.0:
        raise ConfigError(f"Expected skill in [0, 1], got {skill!r}")
    return s


class MountainCarDemonstrator:
    """Energy pumping with noise, reaction delay and hovering on the right hill.

    Every decision is a function of the (possibly delayed) observation and the
    episode's style, so a policy that sees only (position, velocity) can learn
    each style; the noise (random actions held for a few steps) and the delay
    are what makes a hover break down and the car cross the flag.

    Args:
        skill: In ``[0, 1]``; 1 is deterministic pumping (``right if v >= 0``).
        seed: Seeds the styles and the noise.
    """

    name = "mc-pump"
    _G = 0.0025 / 3.0  # potential energy scale of the hill: U(x) = _G * sin(3x)
    #: Episode styles below ``skill = 1`` and how often each is drawn.
    STYLES: tuple[tuple[str, float], ...] = (("finish", 0.45), ("linger", 0.4), ("clumsy", 0.15))

    def __init__(self, skill: float = 0.7, seed: int = 0) -> None:
        self.skill = _check_skill(skill)
        self.rng = np.random.default_rng(seed)
        self.style = "finish"
        self._history: deque[np.ndarray] = deque(maxlen=8)

    def reset(self, obs: Any, info: Mapping[str, Any]) -> None:
        rng, noise = self.rng, 1.0 - self.skill
        names, weights = zip(*self.STYLES, strict=True)
        self.style = str(rng.choice(names, p=weights)) if noise else "finish"
        self.eps = float(0.3 * noise * rng.uniform(0.5, 1.5))
        self.delay = int(rng.integers(0, 1 + round(4 * noise))) if noise else 0
        self.hover_x = float(rng.uniform(0.46, 0.49))  # where a lingerer hovers
        self.hover_on = float(rng.uniform(0.40, 0.44))  # right of this it stalls
        self.margin = float(rng.uniform(0.6, 0.9))  # energy aimed for before the hill
        # half the lingerers let the stalled car creep up at this speed, so finish late
        self.creep = float(rng.uniform(0.001, 0.004)) if rng.random() < 0.5 else 0.0
        self.deadband = float(rng.uniform(0.004, 0.012))  # clumsy: |v| below it, no push
        self._held_action: int | None = None
        self._hold = 0
        self._history.clear()
        self._history.append(np.asarray(obs, dtype=np.float64))

    def _energy(self, pos: float, vel: float) -> float:
        return 0.5 * vel * vel + self._G * math.sin(3 * pos)

    def policy(self, pos: float, vel: float) -> int:
        """The action of this episode's style at (``pos``, ``vel``), without noise or delay."""
        pump = 2 if vel >= 0 else 0
        if self.style == "clumsy":  # pumps only when clearly moving
            return pump if abs(vel) > self.deadband else 1
        if self.style != "linger":
            return pump
        if pos > self.hover_on:  # high on the right hill: brake both ways, so the car stalls
            return 0 if vel > self.creep else 2
        if pos > 0.0 and vel < 0:  # sliding back off the hill: lean on it
            return 2
        s = math.sin(3 * self.hover_x)
        if self._energy(pos, vel) < self._G * (s + self.margin * (1 - s)):
            return pump
        return 2 - pump  # enough energy to climb to the hover point: brake

    def act(self, obs: Any, info: Mapping[str, Any]) -> int:
        self._history.append(np.asarray(obs, dtype=np.float64))
        seen = self._history[max(0, len(self._history) - 1 - self.delay)]
        if self._hold > 0 and self._held_action is not None:
            self._hold -= 1
            return self._held_action
        pos, vel = float(seen[0]), float(seen[1])
        hovering = self.style == "linger" and pos > self.hover_on
        eps = 0.1 * self.eps if hovering else self.eps  # a hover takes care
        if eps and self.rng.random() < eps:
            self._held_action = int(self.rng.integers(3))
            self._hold = int(self.rng.integers(0, 5))
            return self._held_action
        return self.policy(pos, vel)


class HopperDemonstrator:
    """A posture controller with a rhythmic swing over the 27 discrete actions.

    Args:
        skill: In ``[0, 1]``; 1 is the deterministic posture controller.
        seed: Seeds the styles and the noise.
    """

    name = "hopper-gait"
    _KP, _KD, _KT, _KTD, _DEADBAND = 10.0, 0.5, -3.0, -1.0, 0.3

    def __init__(self, skill: float = 0.7, seed: int = 0) -> None:
        self.skill = _check_skill(skill)
        self.rng = np.random.default_rng(seed)
        self._actions = HOPPER_ACTIONS

    def reset(self, obs: Any, info: Mapping[str, Any]) -> None:
        rng, noise = self.rng, 1.0 - self.skill
        if noise:
            self.ankle_target = float(rng.uniform(-0.1, 0.6))
            self.swing = float(rng.choice([0.0, 0.0, 0.3, 0.5]))
            self.period = int(rng.integers(15, 35))
            self.eps = float(rng.uniform(0.01, 0.03) + 0.1 * noise)
        else:
            self.ankle_target, self.swing, self.period, self.eps = 0.2, 0.0, 20, 0.0
        self.steps = 0
        self._hold = 0
        self._held: np.ndarray | None = None

    def act(self, obs: Any, info: Mapping[str, Any]) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64)
        self.steps += 1
        if self._hold > 0 and self._held is not None:
            self._hold -= 1
            return self._held
        if self.eps and self.rng.random() < self.eps:
            self._held = self._actions[int(self.rng.integers(27))].copy()
            self._hold = int(self.rng.integers(0, 4))
            return self._held
        torso, thigh, leg, foot = o[1], o[2], o[3], o[4]
        v_torso, v_thigh, v_leg, v_foot = o[7], o[8], o[9], o[10]
        phase = math.sin(2 * math.pi * self.steps / self.period) if self.swing else 0.0
        t_thigh, t_leg = -self.swing * max(phase, 0.0), -self.swing * max(-phase, 0.0)
        u = np.array(
            [
                self._KP * (t_thigh - thigh) - self._KD * v_thigh,
                self._KP * (t_leg - leg) - self._KD * v_leg,
                self._KP * (self.ankle_target - foot) - self._KD * v_foot,
            ]
        )
        u[0] += self._KT * torso + self._KTD * v_torso
        a = np.where(u > self._DEADBAND, 1.0, np.where(u < -self._DEADBAND, -1.0, 0.0))
        return a.astype(np.float32)


class PinballDemonstrator:
    """Plunger, then flippers on the ball's side, with misses; nudging in the bumpers.

    Args:
        skill: In ``[0, 1]``; 1 never misses and never nudges, and draws only
            each ball's plunger pull (:data:`SKILL_ONE_PULL`).
        seed: Seeds the styles, the noise and the pulls.
    """

    name = "pinball-flipper"
    # minimal action indices
    NOOP, FIRE, UP, RIGHT, LEFT, DOWN, UPFIRE, RIGHTFIRE, LEFTFIRE = range(9)
    #: Where the ball rests in the plunger lane (RAM x, y).
    PLUNGER_BALL = PLUNGER_BALL
    #: Frames the plunger is pulled at ``skill = 1``, drawn for each ball: (low, high).
    SKILL_ONE_PULL = (10, 50)
    #: Steps it plays FIRE with the ball still resting on the plunger before it pulls
    #: again (a launch that takes moves the ball on its first FIRE).
    FIRE_FRAMES = 8
    #: Its recordings can be perturbed (``dart_noise``): its task's clones read
    #: :data:`EXPERT_CHANNEL`. Other demonstrators lack the attribute.
    dart = True

    def __init__(self, skill: float = 0.7, seed: int = 0) -> None:
        self.skill = _check_skill(skill)
        self.rng = np.random.default_rng(seed)

    def reset(self, obs: Any, info: Mapping[str, Any]) -> None:
        rng, noise = self.rng, 1.0 - self.skill
        self.miss = float(0.15 + 0.5 * noise * rng.random()) if noise else 0.0
        self.delay = int(rng.integers(0, 1 + round(6 * noise))) if noise else 0
        self.flip_y = int(rng.integers(145, 160)) if noise else 150
        self.nudger = bool(noise and rng.random() < 0.35)
        self.nudge_rate = float(rng.uniform(0.4, 0.9))
        self.pull_frames = int(rng.integers(10, 50)) if noise else 30
        self._track: deque[tuple[int, int]] = deque(maxlen=8)
        self._pulled = 0
        self._hold = 0
        self._action = self.NOOP
        self._decided_drop = False

    def act(self, obs: Any, info: Mapping[str, Any]) -> int:
        chans = info.get("channels", {})
        x = int(chans.get("ball_x", self.PLUNGER_BALL[0]))
        y = int(chans.get("ball_y", self.PLUNGER_BALL[1]))
        self._track.append((x, y))
        if (x, y) == self.PLUNGER_BALL:  # ball waiting: pull the plunger, then launch
            if self._pulled > self.pull_frames + self.FIRE_FRAMES:
                # The launch did not take (the game ignores the plunger while it
                # serves the next ball, and the ball can rest there before a lost
                # ball is counted): pull again.
                self._pulled = 0
            if self._pulled == 0 and self.skill == 1.0:  # a new ball: its own launch
                low, high = self.SKILL_ONE_PULL
                self.pull_frames = int(self.rng.integers(low, high + 1))
            self._pulled += 1
            self._hold = 0
            return self.DOWN if self._pulled <= self.pull_frames else self.FIRE
        self._pulled = 0
        if self._hold > 0:
            self._hold -= 1
            return self._action
        near_bumpers = 95 <= x <= 130 and 30 <= y <= 95
        if self.nudger and near_bumpers and self.rng.random() < self.nudge_rate:
            self._action = self.UPFIRE
            self._hold = int(self.rng.integers(2, 8))
            return self._action
        i = max(0, len(self._track) - 1 - self.delay)
        sx, sy = self._track[i]
        py = self._track[i - 1][1] if i > 0 else sy
        falling = sy > py
        if sy > self.flip_y and falling:
            if not self._decided_drop:
                self._decided_drop = True
                self._miss_this = bool(self.miss and self.rng.random() < self.miss)
            if not self._miss_this:
                self._action = self.LEFT if sx < 80 else self.RIGHT
                self._hold = 8
                return self._action
        else:
            self._decided_drop = False
        return self.NOOP


def make_demonstrator(task: str | TaskSpec, skill: float = 0.7, seed: int = 0) -> Demonstrator:
    """The scripted demonstrator of ``task``: the class its spec names (``TaskSpec.demonstrator``).

    Args:
        task: A task (its spec, or any name :func:`demokit.envs.resolve_task` accepts).
        skill: In ``[0, 1]``: lower is noisier and more varied; 1 is deterministic.
        seed: Seeds the demonstrator's random generator.

    >>> make_demonstrator("mountaincar-rr", skill=1.0).name
    'mc-pump'
    """
    spec = task if isinstance(task, TaskSpec) else resolve_task(task)
    demonstrator: Demonstrator = spec.make_demonstrator(skill=skill, seed=seed)
    return demonstrator


#: Key of the episode metadata's ``extra`` that holds what the demonstrator drew at
#: reset (its style: :func:`episode_settings`).
SETTINGS_KEY = "demonstrator_settings"


def episode_settings(demonstrator: Demonstrator) -> dict[str, bool | int | float | str]:
    """What ``demonstrator`` drew at its last reset: its public scalar attributes.

    That is the episode's style (Mountain Car: style, noise rate, delay, hover
    point...; Pinball: miss rate, delay, nudger...), without the random
    generator, so the same style can be played again with fresh draws
    (:func:`use_settings`, :mod:`demokit.training.reference`).
    """
    out: dict[str, bool | int | float | str] = {}
    for name, value in vars(demonstrator).items():
        if name.startswith("_"):
            continue
        if isinstance(value, np.generic):
            value = value.item()
        if isinstance(value, bool | int | float | str):
            out[name] = value
    return out


def use_settings(demonstrator: Demonstrator, settings: Mapping[str, Any]) -> None:
    """Give a reset ``demonstrator`` the style ``settings`` records (:func:`episode_settings`)."""
    for name, value in settings.items():
        if not name.startswith("_"):
            setattr(demonstrator, name, value)


def choice_of(task_id: str | TaskSpec, action: Any) -> ActionChoice:
    """Wrap a demonstrator's env action as an :class:`ActionChoice` (with its index,
    ``TaskSpec.indexed_action``)."""
    env_action, idx = resolve_task(task_id).indexed_action(action)
    return ActionChoice(env_action, idx, str(idx))


#: The step channel of a perturbed recording (``dart_noise > 0``) that holds the
#: discrete index of the action the demonstrator meant; cloning takes it as the
#: target (:mod:`demokit.training.data`).
EXPERT_CHANNEL = "expert_action"


class Perturbation:
    """DART noise: with probability ``noise`` a step starts a random action held for ``hold`` steps.

    The random action is drawn uniformly from the ``n_actions`` discrete
    actions, from a generator of its own (``seed``), so a recording without
    noise draws exactly what it drew before. Held for ``hold`` steps (4: one
    decision of a Pinball clone, which acts every 4 frames), a perturbation
    looks like a clone's wrong decision.

    >>> p = Perturbation(0.0, 9, seed=0)
    >>> p(5)
    5
    """

    def __init__(self, noise: float, n_actions: int, seed: int, hold: int = 4) -> None:
        if not 0.0 <= float(noise) < 1.0:
            raise ConfigError(f"Expected dart_noise in [0, 1), got {noise!r}")
        self.noise = float(noise)
        self.n_actions = int(n_actions)
        self.hold = int(hold)
        self.rng = np.random.default_rng([int(seed), 0xDA27])
        self._left = 0
        self._action = 0

    def reset(self) -> None:
        """A new episode: no perturbation under way."""
        self._left = 0

    def __call__(self, meant: int) -> int:
        """The discrete action to play at a step whose demonstrator meant ``meant``."""
        if self._left == 0 and self.noise and self.rng.random() < self.noise:
            self._action = int(self.rng.integers(self.n_actions))
            self._left = self.hold
        if self._left > 0:
            self._left -= 1
            return self._action
        return int(meant)


def run_scripted(stream: Any, demonstrator: Demonstrator, config: Any, fps: float | None) -> list:
    """Play and store ``config.episodes`` episodes with ``demonstrator`` (no window).

    Episode ``i`` is reset with seed ``config.first_seed() + i``. With ``fps`` the loop is
    paced like a person's; otherwise it runs as fast as the task allows. With
    ``config.dart_noise > 0`` the played actions are perturbed (:class:`Perturbation`)
    and each step stores the demonstrator's own in :data:`EXPERT_CHANNEL`.
    """
    clock = FrameClock(fps)
    task = config.spec
    noise = float(getattr(config, "dart_noise", 0.0) or 0.0)
    perturb = None
    if noise:
        perturb = Perturbation(noise, int(stream.env.action_space.n), config.first_seed())
    infos = []
    progress = _progress(config.progress, int(config.episodes), demonstrator.name)
    try:
        for i in range(int(config.episodes)):
            obs = stream.begin(config.first_seed() + i, extra={"episode_in_session": i})
            demonstrator.reset(obs, stream.info)
            settings = episode_settings(demonstrator)
            if perturb is not None:
                perturb.reset()
            done = False
            while not done:
                choice = choice_of(task, demonstrator.act(stream.observation, stream.info))
                channels = NOT_FROM_KEYS
                if perturb is not None:
                    channels = {**NOT_FROM_KEYS, EXPERT_CHANNEL: choice.index}
                    choice = choice_of(task, perturb(choice.index))
                done = stream.step(choice, channels)
                if fps:
                    clock.tick()
            infos.append(stream.finish("complete", {SETTINGS_KEY: settings}))
            if progress is not None:
                progress.advance(i, infos[-1])
    except BaseException:
        stream.discard()
        raise
    finally:
        if progress is not None:
            progress.close()
    return infos


class _Progress:
    def __init__(self, total: int, name: str) -> None:
        self._p = make_progress()
        self._p.start()
        self._task = self._p.add_task(f"recording ({name})", total=total, status="")

    def advance(self, i: int, info: Any) -> None:
        self._p.update(
            self._task,
            advance=1,
            description=(
                f"recording ep {i + 1}: T={info.length} proxy={info.proxy_return:.3g} "
                f"true={info.true_return:.3g}"
            ),
        )

    def close(self) -> None:
        self._p.stop()


def _progress(enabled: bool, total: int, name: str) -> _Progress | None:
    return _Progress(total, name) if enabled else None
