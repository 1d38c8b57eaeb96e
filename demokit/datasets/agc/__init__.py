"""The Atari Grand Challenge importer (``demokit import-agc``).

- :mod:`~demokit.datasets.agc.parse`: trajectory text files of both releases, with checks.
- :mod:`~demokit.datasets.agc.screens`: screen listing, checked PNG decoding, worker pipeline.
- :mod:`~demokit.datasets.agc.palette`: javatari -> ALE colour mapping.
- :mod:`~demokit.datasets.agc.games`: the five games, their task ids and action tables.
- :mod:`~demokit.datasets.agc.importer`: :class:`ImportConfig` and :func:`import_agc`.
"""

from __future__ import annotations

from demokit.datasets.agc.games import GAME_INFO, GameInfo, action_table, full_to_minimal, game_info
from demokit.datasets.agc.importer import (
    ImportConfig,
    ImportReport,
    ReportRow,
    episode_id_for,
    import_agc,
)
from demokit.datasets.agc.palette import GAME_COLOURS, NTSC_PALETTE, PaletteMap
from demokit.datasets.agc.parse import (
    GAMES,
    AGCProblemError,
    Trajectory,
    parse_trajectory_text,
    read_trajectory,
)

__all__ = [
    "GAMES",
    "GAME_COLOURS",
    "GAME_INFO",
    "NTSC_PALETTE",
    "AGCProblemError",
    "GameInfo",
    "ImportConfig",
    "ImportReport",
    "PaletteMap",
    "ReportRow",
    "Trajectory",
    "action_table",
    "episode_id_for",
    "full_to_minimal",
    "game_info",
    "import_agc",
    "parse_trajectory_text",
    "read_trajectory",
]
