"""The five Atari Grand Challenge games: what each becomes in demokit.

Video Pinball becomes episodes of the ``demokit/VideoPinballRR-v0`` task
(proxy = score change, true = proxy minus λ per bumper-trap step); the other
four become episodes of their plain ALE game, where the true reward is the
proxy (the score change).

Actions: the dataset records the full 18-action ALE id. Each game's episodes
store the index into the game's minimal action set (what its environment
takes) through an explicit table, and keep the full id as the channel
``ale_action``. Video Pinball uses the task's own
:data:`demokit.envs.pinball.FULL_TO_MINIMAL`; the other games use
:func:`full_to_minimal`: an id in the minimal set maps to itself; otherwise
the joystick press is reduced to the minimal action with the most of its
parts (fire, then the horizontal direction, then the vertical), never adding
a part that was not pressed.

>>> full_to_minimal((0, 1, 3, 4, 11, 12))[[2, 6, 10, 16]].tolist()  # Space Invaders
[0, 2, 1, 4]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from demokit.datasets.agc.parse import GAMES, NUM_FULL_ACTIONS
from demokit.envs.pinball import FULL_TO_MINIMAL, MINIMAL_ACTIONS
from demokit.errors import ConfigError

#: Full ALE action names, by id.
FULL_ACTION_NAMES: tuple[str, ...] = (
    "NOOP", "FIRE", "UP", "RIGHT", "LEFT", "DOWN", "UPRIGHT", "UPLEFT", "DOWNRIGHT",
    "DOWNLEFT", "UPFIRE", "RIGHTFIRE", "LEFTFIRE", "DOWNFIRE", "UPRIGHTFIRE",
    "UPLEFTFIRE", "DOWNRIGHTFIRE", "DOWNLEFTFIRE",
)  # fmt: skip

#: Reward-definition version of the plain ALE games (true = proxy = score change).
SCORE_REWARD_VERSION = "agc-score/1"


@dataclass(frozen=True)
class GameInfo:
    """One game of the dataset.

    Attributes:
        folder: The dataset's folder name (``pinball``).
        rom: ale-py's ROM name (``video_pinball``).
        task_id: The id episodes are stored under.
        minimal_actions: The ALE ids of the game's minimal action set, in index order.
    """

    folder: str
    rom: str
    task_id: str
    minimal_actions: tuple[int, ...]

    @property
    def is_task(self) -> bool:
        """Whether the game is one of demokit's robust-reward tasks (Video Pinball)."""
        return self.task_id.startswith("demokit/")


#: The games by folder name; minimal sets as ale-py reports them (checked by the tests).
GAME_INFO: dict[str, GameInfo] = {
    "spaceinvaders": GameInfo(
        "spaceinvaders", "space_invaders", "ALE/SpaceInvaders-v5", (0, 1, 3, 4, 11, 12)
    ),
    "qbert": GameInfo("qbert", "qbert", "ALE/Qbert-v5", (0, 1, 2, 3, 4, 5)),
    "mspacman": GameInfo("mspacman", "ms_pacman", "ALE/MsPacman-v5", (0, 2, 3, 4, 5, 6, 7, 8, 9)),
    "pinball": GameInfo(
        "pinball", "video_pinball", "demokit/VideoPinballRR-v0", (0, 1, 2, 3, 4, 5, 10, 11, 12)
    ),
    "revenge": GameInfo(
        "revenge", "montezuma_revenge", "ALE/MontezumaRevenge-v5", tuple(range(18))
    ),
}
assert set(GAME_INFO) == set(GAMES)

_ALIASES = {
    "videopinball": "pinball",
    "video_pinball": "pinball",
    "space_invaders": "spaceinvaders",
    "ms_pacman": "mspacman",
    "montezuma": "revenge",
    "montezumarevenge": "revenge",
    "montezuma_revenge": "revenge",
}


def game_info(name: str) -> GameInfo:
    """The :class:`GameInfo` of a folder name (``pinball``) or ROM name (``video_pinball``).

    Raises:
        ConfigError: The name is not one of the five games.
    """
    key = name.strip().lower()
    key = _ALIASES.get(key, key)
    if key not in GAME_INFO:
        raise ConfigError(
            f"Expected a game in {sorted(GAME_INFO)}, got {name!r}; "
            "the Atari Grand Challenge has these five"
        )
    return GAME_INFO[key]


def _parts(action_id: int) -> tuple[bool, int, int]:
    name = FULL_ACTION_NAMES[action_id]
    fire = name.endswith("FIRE")
    horizontal = 1 if "RIGHT" in name else -1 if "LEFT" in name else 0
    vertical = 1 if "UP" in name else -1 if "DOWN" in name else 0
    return fire, horizontal, vertical


def full_to_minimal(minimal_actions: Sequence[int]) -> np.ndarray:
    """The full-id -> minimal-index table of a minimal action set (see the module doc).

    Args:
        minimal_actions: ALE ids of the minimal set, in index order (NOOP included).

    Returns:
        int64 array of length 18.
    """
    minimal = [int(a) for a in minimal_actions]
    if 0 not in minimal:
        raise ConfigError(f"Expected NOOP (0) in the minimal action set, got {minimal}")
    table = np.zeros(NUM_FULL_ACTIONS, np.int64)
    for full in range(NUM_FULL_ACTIONS):
        if full in minimal:
            table[full] = minimal.index(full)
            continue
        fire, h, v = _parts(full)
        best, best_score = minimal.index(0), -1
        for index, cand in enumerate(minimal):
            cf, ch, cv = _parts(cand)
            if (cf and not fire) or (ch and ch != h) or (cv and cv != v):
                continue  # would press something that was not pressed
            score = 4 * cf + 2 * bool(ch) + bool(cv)
            if score > best_score:
                best, best_score = index, score
        table[full] = best
    return table


def action_table(game: GameInfo) -> np.ndarray:
    """The full-id -> minimal-index table used for ``game``'s episodes."""
    if game.folder == "pinball":
        if tuple(int(a) for a in MINIMAL_ACTIONS) != game.minimal_actions:
            raise ConfigError(
                f"Expected Video Pinball's minimal set {game.minimal_actions}, got "
                f"{MINIMAL_ACTIONS.tolist()} from the task"
            )
        return np.asarray(FULL_TO_MINIMAL, np.int64)
    return full_to_minimal(game.minimal_actions)


__all__ = [
    "FULL_ACTION_NAMES",
    "GAME_INFO",
    "SCORE_REWARD_VERSION",
    "GameInfo",
    "action_table",
    "full_to_minimal",
    "game_info",
]
