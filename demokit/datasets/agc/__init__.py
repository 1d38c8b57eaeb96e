"""The Atari Grand Challenge importer (``demokit import-agc``).

- :mod:`~demokit.datasets.agc.parse`: trajectory text files of both releases, with checks.
- :mod:`~demokit.datasets.agc.screens`: screen listing, checked PNG decoding, worker pipeline.
- :mod:`~demokit.datasets.agc.palette`: javatari -> ALE colour mapping.
- :mod:`~demokit.datasets.agc.games`: the five games, their task ids and action tables.
- :mod:`~demokit.datasets.agc.job`: :class:`ImportConfig` and the :class:`ImportReport`.
- :mod:`~demokit.datasets.agc.scan`: finding, checking and filtering the trajectories.
- :mod:`~demokit.datasets.agc.importer`: :func:`import_agc`, streaming screens into a dataset.
"""

from __future__ import annotations

from demokit.datasets.agc.games import GAME_INFO, GameInfo, action_table, full_to_minimal, game_info
from demokit.datasets.agc.importer import import_agc
from demokit.datasets.agc.job import ImportConfig, ImportReport, ReportRow
from demokit.datasets.agc.palette import GAME_COLOURS, NTSC_PALETTE, ColourMatch, PaletteMap
from demokit.datasets.agc.parse import (
    GAMES,
    AGCProblemError,
    Trajectory,
    parse_trajectory_text,
    read_trajectory,
)
from demokit.datasets.agc.scan import episode_id_for

__all__ = [
    "GAMES",
    "GAME_COLOURS",
    "GAME_INFO",
    "NTSC_PALETTE",
    "AGCProblemError",
    "ColourMatch",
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
