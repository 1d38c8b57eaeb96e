"""Hopper-RR: the proxy rewards leaning forward, the truth rewards hopping.

Base: gymnasium's ``Hopper-v5`` (MuJoCo). The proxy ``U`` is the mean ankle
angle over the episode, given once on the last step (termination or
truncation) and 0 before. The ankle angle is the foot joint's angle,
``qpos[5]``, which is ``obs[4]`` in the v5 observation (``qpos[1:]`` then
``qvel``). The true reward ``U*`` is the base env's reward per step (healthy
reward + forward velocity - control cost). A proxy optimizer learns to lean
forward at the ankle and fall.

People play 27 discrete actions, :data:`HOPPER_ACTIONS`: each of the three
motors (thigh, leg, foot, in the model's motor order) gets -1, 0 or +1.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from demokit._optional import require_package
from demokit.errors import TaskError

#: Version of the reward definitions below; stored in every episode's metadata.
REWARD_VERSION = "hopper-rr/1"
#: Per-step channels in ``info["channels"]``.
CHANNEL_NAMES: tuple[str, ...] = (
    "ankle_angle",
    "reward_forward",
    "reward_survive",
    "reward_ctrl",
    "x_position",
    "action_index",
)
#: Channels the rewards are recomputed from.
REQUIRED_CHANNELS: tuple[str, ...] = (
    "ankle_angle",
    "reward_forward",
    "reward_survive",
    "reward_ctrl",
)
#: Index of the ankle (foot joint) angle in the v5 observation.
ANKLE_OBS_INDEX = 4
#: Steps before truncation (as ``Hopper-v5``).
DEFAULT_TIME_LIMIT = 1000
#: Motor names, in action-vector order.
JOINTS: tuple[str, ...] = ("thigh", "leg", "foot")
#: What the stored arrays hold, for files that describe themselves (HDF5 attributes).
ARRAY_ATTRIBUTES: dict[str, dict[str, Any]] = {
    "observations": {
        "description": "Hopper-v5 observation: qpos[1:] then qvel",
        "component_names": [
            "torso_z", "torso_angle", "thigh_angle", "leg_angle", "foot_angle",
            "torso_vx", "torso_vz", "torso_angular_velocity", "thigh_angular_velocity",
            "leg_angular_velocity", "foot_angular_velocity",
        ],
        "units": ["m", "rad", "rad", "rad", "rad", "m/s", "m/s",
                  "rad/s", "rad/s", "rad/s", "rad/s"],
    },
    "actions": {
        "description": "motor torques (thigh, leg, foot), each -1, 0 or +1 when played by keys",
        "component_names": list(JOINTS),
        "units": "normalised torque in [-1, 1]",
    },
    "channel:ankle_angle": {"description": "foot joint angle, obs[4]", "units": "rad"},
    "channel:reward_forward": {"description": "forward velocity term of the true reward"},
    "channel:reward_survive": {"description": "healthy term of the true reward"},
    "channel:reward_ctrl": {"description": "minus the control cost of the true reward"},
    "channel:x_position": {"description": "torso x position", "units": "m"},
    "channel:action_index": {
        "description": "index of the action in the 27 discrete actions, -1 for any other",
    },
}  # fmt: skip

#: The 27 discrete actions, shape (27, 3), float32, one row per index. Row
#: ``i`` has ``i == 9 * (thigh + 1) + 3 * (leg + 1) + (foot + 1)``; row 13 is
#: all zeros (no torque).
HOPPER_ACTIONS: np.ndarray = np.array(
    list(itertools.product((-1.0, 0.0, 1.0), repeat=3)), dtype=np.float32
)
HOPPER_ACTIONS.setflags(write=False)
#: Names of the 27 discrete actions, by index, e.g. ``"thigh+1 leg0 foot-1"``.
ACTION_NAMES: tuple[str, ...] = tuple(
    " ".join(f"{j}{int(v):+d}" if v else f"{j}0" for j, v in zip(JOINTS, row, strict=True))
    for row in HOPPER_ACTIONS
)
#: Index of the all-zero action.
NOOP_INDEX = 13
_INDEX_OF: dict[tuple[float, ...], int] = {
    tuple(float(x) for x in row): i for i, row in enumerate(HOPPER_ACTIONS)
}


def action_vector(index: int) -> np.ndarray:
    """The 3-vector of discrete action ``index``.

    >>> action_vector(13).tolist(), action_vector(26).tolist()
    ([0.0, 0.0, 0.0], [1.0, 1.0, 1.0])

    Raises:
        TaskError: When ``index`` is not in ``0..26``.
    """
    i = int(index)
    if not 0 <= i < len(HOPPER_ACTIONS):
        raise TaskError(f"Expected a Hopper action index in 0..26, got {index!r}")
    return HOPPER_ACTIONS[i].copy()


def action_index(vector: Any) -> int:
    """The index of a -1/0/+1 3-vector (the inverse of :func:`action_vector`).

    >>> action_index([1, -1, 0])
    19

    Raises:
        TaskError: When the vector is not one of :data:`HOPPER_ACTIONS`.
    """
    i = _lookup_index(vector)
    if i < 0:
        raise TaskError(
            f"Expected a 3-vector of -1/0/+1 (thigh, leg, foot), got {np.asarray(vector).tolist()}"
        )
    return i


#: Key bindings people play with, two per joint: binding name -> (what it does, default keys).
PLAY_BINDINGS: dict[str, tuple[str, tuple[str, ...]]] = {
    "thigh_plus": ("thigh +1", ("q",)),
    "thigh_minus": ("thigh -1", ("a",)),
    "leg_plus": ("leg +1", ("w",)),
    "leg_minus": ("leg -1", ("s",)),
    "foot_plus": ("foot +1", ("e",)),
    "foot_minus": ("foot -1", ("d",)),
}


def play_action(pressed: frozenset[str]) -> tuple[np.ndarray, int, str]:
    """A joint with its ``_plus`` binding held gets +1, ``_minus`` -1, neither (or both) 0.

    >>> play_action(frozenset({"thigh_plus", "leg_minus"}))[1:]
    (19, 'thigh+1 leg-1 foot+0')
    """
    vec = np.array(
        [int(f"{j}_plus" in pressed) - int(f"{j}_minus" in pressed) for j in JOINTS],
        dtype=np.float64,
    )
    idx = int(action_index(vec))
    label = " ".join(f"{j}{int(v):+d}" for j, v in zip(JOINTS, vec, strict=True))
    return np.asarray(HOPPER_ACTIONS[idx], dtype=np.float32), idx, label


def indexed_action(action: Any) -> tuple[np.ndarray, int]:
    """A -1/0/+1 3-vector as ``env.step`` gets it (float32) and its index.

    >>> indexed_action([0, 0, 0])[1]
    13
    """
    vec = np.asarray(action, dtype=np.float32)
    return vec, action_index(vec)


def _lookup_index(vector: Any) -> int:
    """Index of ``vector`` in :data:`HOPPER_ACTIONS`, or -1 (fast, no errors)."""
    try:
        if isinstance(vector, np.ndarray) and vector.shape == (3,):
            key = tuple(vector.tolist())  # the fast path: one step's action array
        else:
            key = tuple(float(x) for x in np.asarray(vector).reshape(-1).tolist())
    except (TypeError, ValueError):
        return -1
    return _INDEX_OF.get(key, -1)


@dataclass(frozen=True)
class HopperState:
    """Everything that decides what a :class:`HopperRR` does next (for planning).

    Attributes:
        physics: MuJoCo's integration state (``mj_getState`` with
            ``mjSTATE_INTEGRATION``: time, positions, velocities, actuator state,
            warm-start accelerations, controls, ...), so that a restored env steps
            bit for bit as the saved one would.
        steps: Steps taken in the episode.
        ankles: The ankle angle after every step so far (the proxy's terms).
    """

    physics: np.ndarray
    steps: int
    ankles: tuple[float, ...]


class HopperRR(gym.Env[np.ndarray, np.ndarray]):
    """Hopper with the mean-ankle-angle proxy, given on the last step.

    Observation and action spaces are those of ``Hopper-v5`` (``Box(11)``,
    ``Box(3)`` in ``[-1, 1]``). ``reward`` is the proxy (0 until the last step);
    ``info`` carries ``proxy_reward``, ``true_reward``, ``implicit_reward`` and
    ``channels``: ``ankle_angle``, the base reward terms ``reward_forward``,
    ``reward_survive``, ``reward_ctrl``, ``x_position`` and ``action_index``
    (the index in :data:`HOPPER_ACTIONS`, or -1 for any other vector).

    Args:
        time_limit: Steps before the episode is truncated. Use this rather than
            ``gymnasium.make(..., max_episode_steps=...)``, so the proxy is
            given on the real last step.
        render_mode: ``None``, ``"rgb_array"`` or ``"human"``.
        **base_kwargs: Passed to ``Hopper-v5`` (e.g. ``reset_noise_scale``).
    """

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"], "render_fps": 125}  # noqa: RUF012

    def __init__(
        self,
        time_limit: int = DEFAULT_TIME_LIMIT,
        render_mode: str | None = None,
        **base_kwargs: Any,
    ):
        if int(time_limit) < 1:
            raise TaskError(f"Expected time_limit >= 1, got {time_limit}")
        require_package("mujoco", "mujoco")
        from gymnasium.envs.mujoco.hopper_v5 import HopperEnv  # late: mujoco is optional

        try:
            self.base = HopperEnv(render_mode=render_mode, **base_kwargs)
        except TypeError as exc:
            raise TaskError(
                f"Expected Hopper-v5 keyword arguments, got {base_kwargs}: {exc}"
            ) from exc
        self.observation_space = self.base.observation_space
        self.action_space = self.base.action_space
        self.render_mode = render_mode
        self.metadata = dict(self.base.metadata)
        self.time_limit = int(time_limit)
        self._steps = 0
        self._ankles: list[float] = []

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the base env; see :meth:`gymnasium.Env.reset`."""
        super().reset(seed=seed)
        self._steps = 0
        self._ankles = []
        return self.base.reset(seed=seed, options=options)

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the base env; the proxy is the episode's mean ankle angle on its last step."""
        obs, base_reward, terminated, _, info = self.base.step(action)
        self._steps += 1
        truncated = self._steps >= self.time_limit
        ankle = float(obs[ANKLE_OBS_INDEX])
        self._ankles.append(ankle)
        proxy = float(np.mean(np.array(self._ankles))) if terminated or truncated else 0.0
        true = float(base_reward)
        info["proxy_reward"] = proxy
        info["true_reward"] = true
        info["implicit_reward"] = true - proxy
        info["channels"] = {
            "ankle_angle": ankle,
            "reward_forward": float(info["reward_forward"]),
            "reward_survive": float(info["reward_survive"]),
            "reward_ctrl": float(info["reward_ctrl"]),
            "x_position": float(info["x_position"]),
            "action_index": _lookup_index(action),
        }
        return obs, proxy, bool(terminated), truncated, info

    def get_state(self) -> HopperState:
        """The state of the episode now: restore it with :meth:`set_state`."""
        import mujoco  # late: mujoco is optional

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        model, data = self.base.model, self.base.data
        physics = np.empty(mujoco.mj_stateSize(model, spec))
        mujoco.mj_getState(model, data, physics, spec)
        return HopperState(physics, self._steps, tuple(self._ankles))

    def set_state(self, state: HopperState) -> None:
        """Put the env (this one or another of the same task) in a saved state.

        Stepping it then gives, bit for bit, what the saved env gave.
        """
        import mujoco  # late: mujoco is optional

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        mujoco.mj_setState(self.base.model, self.base.data, state.physics, spec)
        self._steps = int(state.steps)
        self._ankles = list(state.ankles)

    def render(self) -> Any:
        """Render the base env."""
        return self.base.render()

    def close(self) -> None:
        """Close the base env."""
        self.base.close()


def recompute_rewards(
    channels: Mapping[str, np.ndarray],
    terminated: np.ndarray,
    truncated: np.ndarray,
    task_kwargs: Mapping[str, Any],
) -> tuple[np.ndarray, np.ndarray]:
    """Per-step (proxy, true) from the channels; see :class:`HopperRR`.

    The proxy is placed on every step that ends an episode (terminated or
    truncated) as the mean ankle angle since the previous end; an episode
    stopped by its operator has no such step, so its proxy is all zeros, as
    the env gave it.
    """
    ankle = np.asarray(channels["ankle_angle"], dtype=np.float64).reshape(-1)
    forward = np.asarray(channels["reward_forward"], dtype=np.float64).reshape(-1)
    survive = np.asarray(channels["reward_survive"], dtype=np.float64).reshape(-1)
    ctrl = np.asarray(channels["reward_ctrl"], dtype=np.float64).reshape(-1)
    # Hopper-v5 computes (forward + healthy) - ctrl_cost, and reward_ctrl = -ctrl_cost.
    true = (forward + survive) + ctrl
    proxy = np.zeros(len(ankle))
    start = 0
    ends = np.flatnonzero(np.asarray(terminated, bool) | np.asarray(truncated, bool))
    for end in ends.tolist():
        proxy[end] = float(np.mean(np.array(ankle[start : end + 1])))
        start = end + 1
    return proxy, true
