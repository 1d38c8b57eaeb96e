"""Index rows: what a dataset lists about each episode without loading its arrays.

The mcap index line and the hdf5 ``/index/info`` entry are the same JSON
object (:func:`info_to_dict`); :func:`info_from_dict` checks every field of a
row read back, so a damaged index gives a clear error, not a wrong row.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from json.encoder import encode_basestring_ascii
from typing import Any

from demokit.datasets.api import EpisodeInfo
from demokit.datasets.schema import Episode, EpisodeMetadata
from demokit.errors import IntegrityError


def info_of_episode(episode: Episode, checksum: str, location: str) -> EpisodeInfo:
    """The index row of an episode held in memory."""
    return EpisodeInfo(
        metadata=episode.metadata,
        length=episode.length,
        proxy_return=episode.proxy_return,
        true_return=episode.true_return,
        checksum=checksum,
        location=location,
    )


def info_to_dict(info: EpisodeInfo) -> dict[str, Any]:
    """An index row as JSON-serialisable data (the mcap index line, the hdf5 info)."""
    return {
        "metadata": info.metadata.to_dict(),
        "length": info.length,
        "proxy_return": info.proxy_return,
        "true_return": info.true_return,
        "checksum": info.checksum,
        "location": info.location,
    }


def info_to_json(info: EpisodeInfo, location: str | None = None) -> str:
    """:func:`info_to_dict` as one line of JSON, built around the metadata's cached JSON.

    ``location`` replaces the row's own (a merge gives each episode its index row).
    """
    text = encode_basestring_ascii  # json.dumps of a str, without its per-call set-up
    where = info.location if location is None else location
    return (
        f'{{"metadata":{info.metadata.to_json()},"length":{int(info.length)},'
        f'"proxy_return":{_number(info.proxy_return)},"true_return":{_number(info.true_return)},'
        f'"checksum":{text(info.checksum)},"location":{text(where)}}}'
    )


def _number(value: float) -> str:
    """A float as :func:`json.dumps` writes it (``NaN`` and ``Infinity`` included)."""
    value = float(value)
    return repr(value) if math.isfinite(value) else json.dumps(value)


def info_from_dict(data: Any) -> EpisodeInfo:
    """The inverse of :func:`info_to_dict`; checks every field's type.

    Raises:
        IntegrityError: ``data`` is not an index row (wrong shape or types); the
            message shows what was found.
    """
    if not isinstance(data, Mapping):
        raise IntegrityError(f"Expected an index row (a JSON object), got {_short(data)}")
    meta = data.get("metadata")
    if not isinstance(meta, Mapping):
        raise IntegrityError(
            f"Expected an index row's metadata (a JSON object), got {_short(meta)}"
        )
    for key in ("episode_id", "task_id"):
        if not isinstance(meta.get(key), str) or not meta.get(key):
            raise IntegrityError(
                f"Expected a non-empty string {key} in an index row's metadata, got "
                f"{_short(meta.get(key))}"
            )
    length = data.get("length")
    if not isinstance(length, int) or isinstance(length, bool) or length < 0:
        raise IntegrityError(
            f"Expected an index row's length (an integer >= 0), got {_short(length)} "
            f"(episode {meta['episode_id']})"
        )
    for key in ("proxy_return", "true_return"):
        value = data.get(key)
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise IntegrityError(
                f"Expected an index row's {key} (a number), got {_short(value)} "
                f"(episode {meta['episode_id']})"
            )
    for key in ("checksum", "location"):
        value = data.get(key, "")
        if not isinstance(value, str) or (key == "checksum" and not value):
            raise IntegrityError(
                f"Expected an index row's {key} (a string), got {_short(value)} "
                f"(episode {meta['episode_id']})"
            )
    try:
        metadata = EpisodeMetadata.from_dict(meta)
    except (TypeError, ValueError) as exc:
        raise IntegrityError(
            f"Expected an index row's metadata fields, got {exc} (episode {meta['episode_id']})"
        ) from None
    return EpisodeInfo(
        metadata=metadata,
        length=length,
        proxy_return=float(data["proxy_return"]),
        true_return=float(data["true_return"]),
        checksum=str(data["checksum"]),
        location=str(data.get("location", "")),
    )


def _short(value: Any, most: int = 60) -> str:
    """``repr(value)`` cut to ``most`` characters, for error messages."""
    text = repr(value)
    return text if len(text) <= most else text[: most - 3] + "..."
