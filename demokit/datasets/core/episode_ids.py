"""Picking episodes of a dataset by id, with errors that list what there is."""

from __future__ import annotations

import difflib
import re
from collections.abc import Sequence

from demokit.datasets.core.api import DatasetReader
from demokit.datasets.core.schema import Episode
from demokit.errors import DatasetError


def check_episode_ids(reader: DatasetReader, wanted: Sequence[str]) -> list[str]:
    """The ids of ``wanted`` (all episodes when empty), each checked to be in the dataset.

    A bare number stands for the one id of the demokit form ``ep-000003`` with that
    number; an id not found is answered with the closest ones ("did you mean").

    Raises:
        DatasetError: When the dataset is empty or an id is not in it.
    """
    ids = reader.episode_ids
    if not ids:
        raise DatasetError(f"Expected episodes in {reader.path}, got none; record some first")
    known = set(ids)
    chosen = []
    for eid in wanted:
        if eid not in known:
            numbered = _numbered(ids, eid)
            if len(numbered) == 1:  # "3" for ep-000003, the only id of that number
                chosen.append(numbered[0])
                continue
            close = numbered or difflib.get_close_matches(eid, ids, n=3)
            hint = f"did you mean {' or '.join(close)}? " if close else ""
            raise DatasetError(
                f"Expected an episode id of {reader.path}, got {eid!r}; {hint}it has {len(ids)} "
                f"episodes, {_some(ids)} (list them with: demokit stats {reader.path} --episodes)"
            )
        chosen.append(eid)
    return chosen if wanted else list(ids)


#: demokit's episode ids: ``ep-`` and a zero-padded number.
_NUMBERED_ID = re.compile(r"ep-0*(\d+)")


def _numbered(ids: Sequence[str], wanted: str) -> list[str]:
    """The ids of the demokit form whose number is ``wanted`` (a bare number), if any.

    >>> _numbered(["ep-000002", "ep-000003", "other-3"], "3")
    ['ep-000003']
    >>> _numbered(["ep-000003"], "x")
    []
    """
    if not wanted.isdigit():
        return []
    found = []
    for eid in ids:
        m = _NUMBERED_ID.fullmatch(eid)
        if m is not None and int(m.group(1)) == int(wanted):
            found.append(eid)
    return found


def load_named_episode(reader: DatasetReader, episode_id: str) -> Episode:
    """Load the episode ``episode_id`` (or its bare number), or fail saying which ids there are."""
    (eid,) = check_episode_ids(reader, [episode_id])
    return reader.load_episode(eid)


def _some(ids: Sequence[str]) -> str:
    shown = ", ".join(ids[:3])
    return f"{shown}, ..., {ids[-1]}" if len(ids) > 4 else ", ".join(ids)
