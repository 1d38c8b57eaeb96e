"""The episode schema: the one definition of what an episode holds.

An episode of ``T`` steps holds ``T + 1`` observations (the reset observation,
then one after each step) and ``T`` rows of everything else. Both rewards are
stored per step; returns are their sums. ``channels`` are named per-step arrays
from which the rewards can be recomputed later (car position, ankle angle,
bumper flag, ...). A discretised action keeps its index as the channel
``action_index``.

Every backend stores and returns exactly these objects, so code that reads a
dataset never needs to know how it was stored.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np

from demokit._atomic import to_jsonable
from demokit.errors import IntegrityError

#: Version of the on-disk schema; written into every dataset.
SCHEMA_VERSION = "1"


def check_schema_version(value: Any, where: str) -> None:
    """Refuse a dataset whose stored schema version is not :data:`SCHEMA_VERSION`.

    Raises:
        DatasetError: ``value`` differs (a newer or unknown schema, or not a string).
    """
    if value != SCHEMA_VERSION:
        from demokit.errors import DatasetError

        raise DatasetError(
            f"Expected schema_version {SCHEMA_VERSION!r} in {where}, got {value!r}; this "
            "dataset was written by another version of demokit: read it with that version"
        )


#: How an episode ended up in the store.
#: ``complete``: it ran to termination or truncation.
#: ``ended_by_operator``: the operator stopped it early and chose to keep it.
#: ``salvaged``: it was interrupted (crash, kill) and recovered up to its last flush.
EpisodeStatus = Literal["complete", "ended_by_operator", "salvaged"]
STATUSES: tuple[str, ...] = ("complete", "ended_by_operator", "salvaged")

#: Names of the per-step arrays, in canonical order (observations has T + 1 rows).
STEP_ARRAYS: tuple[str, ...] = (
    "actions",
    "proxy_rewards",
    "true_rewards",
    "terminated",
    "truncated",
    "timestamps",
)


def check_episode_id(episode_id: Any) -> str:
    """``episode_id`` if it can name an episode in every backend, else IntegrityError.

    Ids become file names (mcap) and group names (hdf5): a non-empty string without
    ``/`` or ``\\`` that does not start with ``.``.

    >>> check_episode_id("ep-000012")
    'ep-000012'
    """
    if (
        not isinstance(episode_id, str)
        or not episode_id
        or "/" in episode_id
        or "\\" in episode_id
        or episode_id.startswith(".")
    ):
        raise IntegrityError(
            f"Expected an episode id usable as a file name, got {episode_id!r}; "
            "use letters, digits, '-' and '_'"
        )
    return episode_id


@dataclass(frozen=True)
class EpisodeMetadata:
    """Everything about an episode that is not a per-step array.

    Attributes:
        episode_id: Unique within its dataset, e.g. ``"ep-000012"`` (see
            :func:`check_episode_id`).
        task_id: The gymnasium id of the task, e.g. ``"demokit/MountainCarRR-v0"``.
        task_kwargs: Keyword arguments the task was made with.
        reward_version: The task's reward-definition version string.
        seed: The reset seed, or ``None`` when unknown (imported data).
        operator: A person's handle, ``scripted:<name>``, ``agc`` or ``policy:<name>``.
        source: Where the episode came from, e.g. ``"record"``, ``"agc-v2"``.
        start_time: Wall-clock start (seconds since the epoch).
        end_time: Wall-clock end (seconds since the epoch).
        target_fps: The frame rate aimed at, or ``None`` when uncapped.
        achieved_fps: The frame rate achieved, or ``None`` when unknown.
        status: One of :data:`STATUSES`.
        keymap: The key bindings used, action name to key names (empty if none).
        versions: Package versions that produced the episode.
        extra: Free-form, JSON-serialisable details (source file, checksums, ...).
    """

    episode_id: str
    task_id: str
    task_kwargs: Mapping[str, Any] = field(default_factory=dict)
    reward_version: str = ""
    seed: int | None = None
    operator: str = "unknown"
    source: str = "unknown"
    start_time: float = 0.0
    end_time: float = 0.0
    target_fps: float | None = None
    achieved_fps: float | None = None
    status: str = "complete"
    keymap: Mapping[str, Any] = field(default_factory=dict)
    versions: Mapping[str, str] = field(default_factory=dict)
    extra: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_episode_id(self.episode_id)
        if self.status not in STATUSES:
            raise IntegrityError(
                f"Expected episode status in {STATUSES}, got {self.status!r} "
                f"(episode {self.episode_id})"
            )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict (a new one each call); :meth:`from_dict` inverts it exactly."""
        return dict(json.loads(self.to_json()))

    def plain(self) -> Mapping[str, Any]:
        """:meth:`to_dict`'s content computed once and shared: read it, never change it."""
        plain: dict[str, Any] | None = self.__dict__.get("_plain")
        if plain is None:
            # to_jsonable copies every mapping and list: no need for asdict's deep copy.
            plain = to_jsonable({name: getattr(self, name) for name in _METADATA_FIELDS})
            object.__setattr__(self, "_plain", plain)
        return plain

    def to_json(self) -> str:
        """:meth:`to_dict` as compact JSON, computed once (the metadata is frozen)."""
        text: str | None = self.__dict__.get("_json")
        if text is None:
            text = _COMPACT_JSON.encode(self.plain())
            object.__setattr__(self, "_json", text)
        return text

    def updated(self, changes: Mapping[str, Any]) -> EpisodeMetadata:
        """``from_dict({**to_dict(), **changes})``, its plain form derived from this one's."""
        known = {k: v for k, v in changes.items() if k in _METADATA_FIELDS}
        plain = {**self.plain(), **{k: to_jsonable(v) for k, v in known.items()}}
        out = EpisodeMetadata(**{**self.plain(), **known})  # (plain() has every field, no other)
        object.__setattr__(out, "_plain", plain)
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EpisodeMetadata:
        """Build metadata from :meth:`to_dict` output, ignoring unknown keys."""
        return cls(**{k: v for k, v in data.items() if k in _METADATA_FIELDS})


#: The fields of :class:`EpisodeMetadata`, in order (the order of its JSON).
_METADATA_FIELDS = tuple(f.name for f in fields(EpisodeMetadata))
#: The compact JSON of :meth:`EpisodeMetadata.to_json` (one encoder, made once).
_COMPACT_JSON = json.JSONEncoder(separators=(",", ":"))


@dataclass(frozen=True, repr=False)
class Episode:
    """One reset-to-end run with its steps and metadata.

    Arrays are validated on construction: a disagreement in length raises
    :class:`~demokit.errors.IntegrityError` naming the array and the episode.
    """

    observations: np.ndarray
    actions: np.ndarray
    proxy_rewards: np.ndarray
    true_rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    timestamps: np.ndarray
    metadata: EpisodeMetadata
    channels: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = len(self.actions)
        eid = self.metadata.episode_id
        if len(self.observations) != t + 1:
            raise IntegrityError(
                f"Expected {t + 1} observations for {t} actions in episode {eid}, "
                f"got {len(self.observations)}"
            )
        for name in STEP_ARRAYS[1:]:
            n = len(getattr(self, name))
            if n != t:
                raise IntegrityError(f"Expected {t} rows of {name} in episode {eid}, got {n}")
        for name, arr in self.channels.items():
            if len(arr) != t:
                raise IntegrityError(
                    f"Expected {t} rows of channel {name!r} in episode {eid}, got {len(arr)}"
                )

    # Derived values -------------------------------------------------------
    @property
    def episode_id(self) -> str:
        return self.metadata.episode_id

    @property
    def length(self) -> int:
        """Number of steps ``T``."""
        return len(self.actions)

    @property
    def proxy_return(self) -> float:
        return float(np.sum(self.proxy_rewards, dtype=np.float64))

    @property
    def true_return(self) -> float:
        return float(np.sum(self.true_rewards, dtype=np.float64))

    @property
    def implicit_rewards(self) -> np.ndarray:
        """Per-step implicit reward ``I = U* − U``."""
        true = np.asarray(self.true_rewards, np.float64)
        return true - np.asarray(self.proxy_rewards, np.float64)

    @property
    def implicit_return(self) -> float:
        return self.true_return - self.proxy_return

    def checksum(self) -> str:
        """SHA-256 of the content, see :func:`episode_checksum`."""
        return episode_checksum(self)

    def get_array(self, name: str) -> np.ndarray:
        """An array by its store name: a schema array or ``channel:<name>``."""
        if name.startswith("channel:"):
            return np.asarray(self.channels[name[len("channel:") :]])
        if name == "observations" or name in STEP_ARRAYS:
            return np.asarray(getattr(self, name))
        raise KeyError(name)

    def with_metadata(self, **changes: Any) -> Episode:
        """A copy with some metadata fields replaced."""
        return replace(self, metadata=replace(self.metadata, **changes))

    def __repr__(self) -> str:
        m = self.metadata
        return (
            f"Episode(id={m.episode_id!r}, task={m.task_id!r}, T={self.length}, "
            f"obs={self.observations.shape}{self.observations.dtype}, "
            f"proxy_return={self.proxy_return:.4g}, true_return={self.true_return:.4g}, "
            f"status={m.status!r}, channels={sorted(self.channels)})"
        )


def array_digest(arr: np.ndarray) -> str:
    """SHA-256 of an array's C-ordered bytes (the per-array part of a checksum)."""
    return hashlib.sha256(np.ascontiguousarray(arr).data).hexdigest()


def array_entry(name: str, dtype: np.dtype, shape: tuple[int, ...], digest: str) -> str:
    """One array's contribution to :func:`combine_checksum`."""
    return f"{name}|{np.dtype(dtype).str}|{tuple(int(n) for n in shape)}|{digest};"


def array_entry_parts(name: str, dtype: np.dtype, row_shape: tuple[int, ...]) -> tuple[str, str]:
    """:func:`array_entry` of a ``(rows, *row_shape)`` array, but for its rows and digest.

    Returns ``(head, tail)`` with ``array_entry(name, dtype, (rows, *row_shape), digest)
    == f"{head}{rows}{tail}{digest};"``: a streaming writer learns the rows only at
    the end, and formats the rest once per layout.

    >>> head, tail = array_entry_parts("actions", np.dtype("<f4"), (3,))
    >>> f"{head}20{tail}ab;" == array_entry("actions", np.dtype("<f4"), (20, 3), "ab")
    True
    """
    dims = "".join(f", {int(n)}" for n in row_shape) if row_shape else ","  # as tuples print
    return f"{name}|{np.dtype(dtype).str}|(", f"{dims})|"


#: The JSON of the metadata in a checksum (one encoder, made once).
_CHECKSUM_JSON = json.JSONEncoder(sort_keys=True, separators=(",", ":"))


def combine_checksum(entries: list[str], metadata: EpisodeMetadata) -> str:
    """Combine per-array entries (in canonical order) and the metadata into one checksum."""
    h = hashlib.sha256("".join(entries).encode())
    meta = dict(metadata.plain())  # (a shallow copy: only its top level changes here)
    meta.pop("status", None)
    meta["extra"] = {k: v for k, v in meta.get("extra", {}).items() if k != "checksum"}
    h.update(_CHECKSUM_JSON.encode(meta).encode())
    return h.hexdigest()


def checksum_names(channel_names: list[str] | tuple[str, ...]) -> list[str]:
    """The canonical order of arrays in a checksum: observations, step arrays, channels."""
    return ["observations", *STEP_ARRAYS, *(f"channel:{n}" for n in sorted(channel_names))]


def episode_checksum(episode: Episode) -> str:
    """SHA-256 over the arrays (dtype, shape, digest of bytes) and the metadata.

    Each array contributes its name, dtype, shape and the SHA-256 of its bytes,
    so a writer can compute the checksum while streaming (hashing rows as they
    are flushed) and know the shape only at the end. The checksum covers every
    array and every metadata field except ``status`` and ``extra["checksum"]``,
    so salvaging (which changes the status) and storing the checksum itself do
    not change it. Equal episodes in either backend have equal checksums.
    """
    entries = []
    for name in checksum_names(list(episode.channels)):
        arr = episode.get_array(name)
        entries.append(array_entry(name, arr.dtype, arr.shape, array_digest(arr)))
    return combine_checksum(entries, episode.metadata)
