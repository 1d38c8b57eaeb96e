"""Proxy optimizers: the reinforcement-learning baselines a quantilizer is compared with.

Each trains on the task's proxy reward only and writes a policy file that
``demokit eval`` and the sweeps evaluate like a cloned policy:

- ``sarsa``: SARSA with linear radial-basis features (Mountain Car-RR),
- ``tileq``: tile-coded Q-learning with replay (Mountain Car-RR's default),
- ``ppo``: stable-baselines3 PPO (Hopper-RR, the paper's),
- ``dqn``: stable-baselines3 DQN, standing in for Rainbow (Video Pinball-RR),
- ``rollout``: a rollout planner that searches with the simulator's saved states
  (Hopper-RR's and Video Pinball-RR's default; :mod:`.mujoco_rollout`, :mod:`.rollout`).

:func:`train_baseline` picks the right one from a :class:`BaselineConfig`.

Three floors: :mod:`.common` (what the algorithms share; it imports none of them),
the algorithm modules (each declares its registry entry), and :mod:`.registry`
(imports them all: the config, the entry point). Importing any module of this
package imports the registry first, so every entry is installed before one runs.
"""

from __future__ import annotations

from demokit.training.baselines.registry import (
    ALGOS,
    BaselineConfig,
    default_algo,
    train_baseline,
)

__all__ = ["ALGOS", "BaselineConfig", "default_algo", "train_baseline"]
