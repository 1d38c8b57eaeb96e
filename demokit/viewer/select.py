"""Picking episodes of a dataset by id, with errors that list what there is."""

from __future__ import annotations

from collections.abc import Sequence

from demokit.datasets.api import DatasetReader
from demokit.datasets.schema import Episode
from demokit.errors import DatasetError


def check_episode_ids(reader: DatasetReader, wanted: Sequence[str]) -> list[str]:
    """The ids of ``wanted`` (all episodes when empty), each checked to be in the dataset.

    Raises:
        DatasetError: When the dataset is empty or an id is not in it.
    """
    ids = reader.episode_ids
    if not ids:
        raise DatasetError(f"Expected episodes in {reader.path}, got none; record some first")
    known = set(ids)
    for eid in wanted:
        if eid not in known:
            raise DatasetError(
                f"Expected an episode id of {reader.path}, got {eid!r}; it has {len(ids)} "
                f"episodes, {_some(ids)} (list them with: demokit stats {reader.path} --episodes)"
            )
    return list(wanted) if wanted else list(ids)


def load_named_episode(reader: DatasetReader, episode_id: str) -> Episode:
    """Load the episode ``episode_id``, or fail saying which ids there are."""
    check_episode_ids(reader, [episode_id])
    return reader.load_episode(episode_id)


def _some(ids: Sequence[str]) -> str:
    shown = ", ".join(ids[:3])
    return f"{shown}, ..., {ids[-1]}" if len(ids) > 4 else ", ".join(ids)
