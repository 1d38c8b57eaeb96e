"""Proxy optimizers: the reinforcement-learning baselines a quantilizer is compared with.

Each trains on the task's proxy reward only and writes a policy file that
``demokit eval`` and the sweeps evaluate like a cloned policy:

- ``sarsa``: SARSA with linear radial-basis features (Mountain Car-RR),
- ``ppo``: stable-baselines3 PPO (Hopper-RR),
- ``dqn``: stable-baselines3 DQN, standing in for Rainbow (Video Pinball-RR).

:func:`train_baseline` picks the right one from a :class:`BaselineConfig`.
"""

from __future__ import annotations

from demokit.training.baselines.common import (
    ALGOS,
    DEFAULT_ALGO,
    BaselineConfig,
    default_algo,
    train_baseline,
)

__all__ = ["ALGOS", "DEFAULT_ALGO", "BaselineConfig", "default_algo", "train_baseline"]
