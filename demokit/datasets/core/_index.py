"""Index rows: what a dataset lists about each episode without loading its arrays.

The mcap index line and the hdf5 ``/index/info`` entry are the same JSON
object (:func:`info_to_dict`); :func:`info_from_dict` checks every field of a
row read back, so a damaged index gives a clear error, not a wrong row.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping
from json.encoder import encode_basestring_ascii
from typing import Any

import numpy as np

from demokit._safe import short
from demokit.datasets.core.api import EpisodeInfo
from demokit.datasets.core.schema import Episode, EpisodeMetadata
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


#: The most steps an index row may claim for one episode (a billion steps would be
#: gigabytes of arrays); a larger length is damage, refused before anything is allocated.
MAX_LENGTH = 10**9
#: The longest ``location`` (a file name or an hdf5 group path).
MAX_LOCATION_CHARS = 1000
#: A checksum as :func:`.schema.episode_checksum` writes it.
_CHECKSUM = re.compile(r"[0-9a-f]{64}")
#: The largest integer that is still a float (a return must be one).
_MAX_RETURN = float(np.finfo(np.float64).max)


def info_from_dict(data: Any) -> EpisodeInfo:
    """The inverse of :func:`info_to_dict`; checks every field's type, range and size.

    The row's metadata is checked by :class:`~.schema.EpisodeMetadata`; the length
    is an integer in ``[0, MAX_LENGTH]``; the returns are numbers (``NaN`` and
    infinities included: they are what a sum of such rewards gives); the checksum
    is 64 lowercase hex digits; the location a printable string.

    Raises:
        IntegrityError: ``data`` is not an index row (wrong shape, types or ranges);
            the message names the field and shows what was found.
    """
    if type(data) is not dict and not isinstance(data, Mapping):
        raise IntegrityError(f"Expected an index row (a JSON object), got {short(data)}")
    meta = data.get("metadata")
    try:
        metadata = EpisodeMetadata.from_dict(meta)
    except (TypeError, ValueError) as exc:  # (a check that missed a wrong type)
        raise IntegrityError(
            f"Expected an index row's metadata fields, got {short(meta)} ({exc})"
        ) from None
    eid = metadata.episode_id
    length = data.get("length")
    if type(length) is not int or not 0 <= length <= MAX_LENGTH:
        raise IntegrityError(
            f"Expected an index row's length (an integer in [0, {MAX_LENGTH}]), got "
            f"{short(length)} (episode {eid})"
        )
    returns = []
    for key in ("proxy_return", "true_return"):
        value: Any = data.get(key)
        kind = type(value)
        if not (kind is float or (kind is int and abs(value) <= _MAX_RETURN)):
            raise IntegrityError(
                f"Expected an index row's {key} (a number), got {short(value)} (episode {eid})"
            )
        returns.append(float(value))
    checksum = data.get("checksum")
    if type(checksum) is not str or not _CHECKSUM.fullmatch(checksum):
        raise IntegrityError(
            f"Expected an index row's checksum (64 hex digits), got {short(checksum)} "
            f"(episode {eid})"
        )
    location = data.get("location", "")
    if (
        type(location) is not str
        or len(location) > MAX_LOCATION_CHARS
        or not location.isprintable()
    ):
        raise IntegrityError(
            f"Expected an index row's location (a printable string of at most "
            f"{MAX_LOCATION_CHARS} characters), got {short(location)} (episode {eid})"
        )
    return EpisodeInfo(
        metadata=metadata,
        length=length,
        proxy_return=returns[0],
        true_return=returns[1],
        checksum=checksum,
        location=location,
    )
