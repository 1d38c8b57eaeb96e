"""The greedy policy of linear action values: SARSA's and tile-coded Q-learning's.

Both optimizers of Mountain Car-RR learn action values linear in features of the
observation; they differ only in the features (random radial-basis ones for SARSA,
:class:`~demokit.training.baselines.sarsa.RBFFeaturizer`; tiles for Q-learning,
:class:`~demokit.training.baselines.tileq.TileCoder`). Each feature map computes
the action values from its weights, in the layout that suits it (a dense product,
or a sum over the active tiles), so that the values are those its training used.
"""

from __future__ import annotations

from typing import Any, Generic, Protocol, TypeVar

import numpy as np


class Features(Protocol):
    """A feature map that turns weights and an observation into action values."""

    def values(self, weights: np.ndarray, observation: Any) -> np.ndarray:
        """The action values of ``observation``, ``(n_actions,)``."""
        ...


FeaturesT = TypeVar("FeaturesT", bound=Features)


class LinearQPolicy(Generic[FeaturesT]):
    """The greedy policy of linear action values.

    Attributes:
        task_id: The task's gymnasium id.
        kind: The policy kind of its file (``"sarsa"``, ``"tileq"``).
        features: The feature map.
        weights: The weights, in the layout ``features`` takes.
    """

    def __init__(self, task_id: str, kind: str, features: FeaturesT, weights: np.ndarray) -> None:
        self.task_id = task_id
        self.kind = kind
        self.features = features
        self.weights = np.asarray(weights, np.float64)

    def reset(self) -> None:
        """The greedy policy keeps no per-episode state."""

    def values(self, observation: Any) -> np.ndarray:
        """The action values of ``observation``."""
        return self.features.values(self.weights, observation)

    def act(self, observation: Any) -> int:
        """The greedy action (lowest index on ties)."""
        return int(np.argmax(self.values(observation)))


__all__ = ["Features", "LinearQPolicy"]
