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
import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from typing import Any, Literal

import numpy as np

from demokit._atomic import to_jsonable
from demokit._safe import short
from demokit.errors import DatasetError, IntegrityError

#: Version of the on-disk schema; written into every dataset.
SCHEMA_VERSION = "1"


def check_schema_version(value: Any, where: str) -> None:
    """Refuse a dataset whose stored schema version is not :data:`SCHEMA_VERSION`.

    Raises:
        DatasetError: ``value`` differs (a newer or unknown schema, or not a string).
    """
    if value != SCHEMA_VERSION:
        raise DatasetError(
            f"Expected schema_version {SCHEMA_VERSION!r} in {where}, got {short(value)}; this "
            "dataset was written by another version of demokit: read it with that version"
        )


def check_manifest(
    manifest: dict[str, Any], where: str, fmt: str, backend: str, repair: str
) -> dict[str, Any]:
    """``manifest`` (a parsed JSON object) if its fields are a demokit manifest's, else one line.

    A manifest holds ``format`` and ``backend`` (``fmt`` and ``backend``), the
    ``schema_version`` (:data:`SCHEMA_VERSION`), the ``task_id`` (see
    :func:`check_task_id`) and, optionally, the times ``created`` and ``repaired``
    (finite numbers). Other fields are left alone.

    Args:
        manifest: The parsed manifest.
        where: The manifest's file, for messages.
        fmt: The format it must name.
        backend: The backend it must name.
        repair: What to do when a field is damaged (ends the message).

    Raises:
        DatasetError: A field is missing, of the wrong type or value.
    """

    if manifest.get("format") != fmt or manifest.get("backend") != backend:
        raise DatasetError(
            f"Expected a demokit {backend} manifest in {where}, got "
            f"format={short(manifest.get('format'))} backend={short(manifest.get('backend'))}; "
            "is this a demokit dataset?"
        )
    check_schema_version(manifest.get("schema_version"), where)
    try:
        check_task_id(manifest.get("task_id"), where)
    except IntegrityError as exc:
        raise DatasetError(f"{exc}; {repair}") from None
    for key in ("created", "repaired"):
        value = manifest.get(key)
        if value is not None and (not _is_number(value) or not math.isfinite(value)):
            raise DatasetError(
                f"Expected {key} in {where} to be a finite number (seconds since the epoch), "
                f"got {short(value)}; {repair}"
            )
    return manifest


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


#: Stored and recomputed (or replayed) rewards agree when within ``atol + rtol * |recomputed|``.
REWARD_RTOL = 1e-9
REWARD_ATOL = 1e-9
#: The longest episode or task id (an id becomes a file name, and file names stop at 255 bytes).
MAX_ID_CHARS = 200
#: The longest operator, source or reward version.
MAX_TEXT_CHARS = 1000
#: Seeds are what gymnasium's ``reset`` takes: integers in ``[0, MAX_SEED]``.
MAX_SEED = 2**64 - 1
#: The largest target frame rate an episode can name (a video is played at it).
MAX_FPS = 1e9


def check_episode_id(episode_id: Any) -> str:
    """``episode_id`` if it can name an episode in every backend, else IntegrityError.

    Ids become file names (mcap) and group names (hdf5): a non-empty string of at
    most :data:`MAX_ID_CHARS` printable characters without ``/`` or ``\\`` that
    does not start with ``.``.

    >>> check_episode_id("ep-000012")
    'ep-000012'
    """
    if (
        type(episode_id) is not str
        or not episode_id
        or len(episode_id) > MAX_ID_CHARS
        or not episode_id.isprintable()
        or "/" in episode_id
        or "\\" in episode_id
        or episode_id.startswith(".")
    ):
        raise IntegrityError(
            "Expected an episode id usable as a file name (letters, digits, '-' and '_'), "
            f"got {short(episode_id)}"
        )
    return episode_id


def check_task_id(task_id: Any, where: str) -> str:
    """``task_id`` if it can be a task's id: a non-empty printable string, else IntegrityError.

    >>> check_task_id("demokit/HopperRR-v0", "example")
    'demokit/HopperRR-v0'
    """
    if (
        type(task_id) is not str
        or not task_id
        or len(task_id) > MAX_ID_CHARS
        or not task_id.isprintable()
    ):
        raise IntegrityError(
            f"Expected task_id (a task's id: a non-empty printable string of at most "
            f"{MAX_ID_CHARS} characters) in {where}, got {short(task_id)}"
        )
    return task_id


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
        check_metadata_fields(self)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict (a new one each call); :meth:`from_dict` inverts it exactly."""
        return dict(json.loads(self.to_json()))

    def plain(self) -> Mapping[str, Any]:
        """:meth:`to_dict`'s content computed once and shared: read it, never change it."""
        plain: dict[str, Any] | None = self.__dict__.get("_plain")
        if plain is None:
            # to_jsonable copies every mapping and list: no need for asdict's deep copy.
            plain = {name: to_jsonable(getattr(self, name)) for name in _METADATA_FIELDS}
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
    def from_dict(cls, data: Any) -> EpisodeMetadata:
        """Build metadata from :meth:`to_dict` output, ignoring unknown keys.

        Every field is checked (see :func:`check_metadata_fields`), so metadata read
        from a file is either right in type and range or refused with one line.

        Raises:
            IntegrityError: ``data`` is not a JSON object, lacks ``episode_id`` or
                ``task_id``, or a field has the wrong type or is out of range.
        """
        if not isinstance(data, Mapping):
            raise IntegrityError(
                f"Expected an episode's metadata (a JSON object), got {short(data)}"
            )
        for key in ("episode_id", "task_id"):
            if key not in data:
                raise IntegrityError(
                    f"Expected the field {key} in an episode's metadata, got none "
                    f"(fields: {short(sorted(map(str, data)))})"
                )
        return cls(**{k: v for k, v in data.items() if k in _METADATA_FIELDS})


#: The fields of :class:`EpisodeMetadata`, in order (the order of its JSON).
_METADATA_FIELDS = tuple(f.name for f in fields(EpisodeMetadata))


def _is_number(value: Any) -> bool:
    """A real number that is not a bool (JSON's int or float, or a numpy scalar)."""
    kind = type(value)
    if kind is float or kind is int:
        return True
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def _is_mapping(value: Any) -> bool:
    return type(value) is dict or isinstance(value, Mapping)


def _field_error(name: str, expected: str, value: Any, episode_id: str) -> IntegrityError:
    return IntegrityError(
        f"Expected {name} in an episode's metadata to be {expected}, got {short(value)} "
        f"(episode {episode_id})"
    )


def check_metadata_fields(meta: EpisodeMetadata) -> None:
    """Check every field's type and range; an :class:`EpisodeMetadata` is checked when made.

    Strings are printable and of bounded length (ids: :data:`MAX_ID_CHARS`, other
    text: :data:`MAX_TEXT_CHARS`); times are finite numbers; the target frame rate is
    ``None`` or in ``[0, MAX_FPS]``, the achieved one ``None`` or finite and ``>= 0``;
    the seed is ``None`` or an integer in ``[0, MAX_SEED]``; ``task_kwargs``,
    ``keymap``, ``versions`` and ``extra`` are mappings, ``versions`` of strings,
    ``keymap["key_order"]`` (when present) a list of strings, ``extra["agent"]`` a
    string and ``extra["skill"]`` a number.

    Raises:
        IntegrityError: The first field that is wrong, its value and what was expected.
    """
    eid = check_episode_id(meta.episode_id)
    check_task_id(meta.task_id, f"the metadata of episode {eid}")
    for name in ("reward_version", "operator", "source"):
        value = getattr(meta, name)
        if type(value) is not str or len(value) > MAX_TEXT_CHARS or not value.isprintable():
            raise _field_error(
                name, f"a printable string of at most {MAX_TEXT_CHARS} characters", value, eid
            )
    if meta.status not in STATUSES:
        raise _field_error("status", f"one of {', '.join(STATUSES)}", meta.status, eid)
    seed = meta.seed
    if (
        seed is not None
        and not (type(seed) is int and 0 <= seed <= MAX_SEED)
        and (
            isinstance(seed, bool | np.bool_)
            or not isinstance(seed, numbers.Integral)
            or not 0 <= seed <= MAX_SEED
        )
    ):
        raise _field_error("seed", "null or an integer in [0, 2**64 - 1]", seed, eid)
    for name in ("start_time", "end_time"):
        value = getattr(meta, name)
        if not _is_number(value) or not math.isfinite(value):
            raise _field_error(name, "a finite number (seconds since the epoch)", value, eid)
    fps = meta.target_fps
    if fps is not None and (not _is_number(fps) or not 0 <= fps <= MAX_FPS):
        raise _field_error("target_fps", f"null or a number in [0, {MAX_FPS:g}]", fps, eid)
    fps = meta.achieved_fps  # (measured: any finite rate a fast machine reaches)
    if fps is not None and (not _is_number(fps) or not 0 <= fps < math.inf):
        raise _field_error("achieved_fps", "null or a finite number >= 0", fps, eid)
    for name in ("task_kwargs", "keymap", "versions", "extra"):
        value = getattr(meta, name)
        if not _is_mapping(value):
            raise _field_error(name, "a JSON object", value, eid)
    for key, value in meta.versions.items():
        if type(value) is not str or len(value) > MAX_TEXT_CHARS:
            raise _field_error(f"versions[{short(key)}]", "a version string", value, eid)
    order = meta.keymap.get("key_order")
    if order is not None and (
        not isinstance(order, list | tuple) or not all(type(k) is str for k in order)
    ):
        raise _field_error("keymap['key_order']", "a list of key names", order, eid)
    agent = meta.extra.get("agent")
    if agent is not None and type(agent) is not str:
        raise _field_error("extra['agent']", "a string", agent, eid)
    skill = meta.extra.get("skill")
    if skill is not None and (not _is_number(skill) or not math.isfinite(skill)):
        raise _field_error("extra['skill']", "a finite number", skill, eid)


#: The compact JSON of :meth:`EpisodeMetadata.to_json` (one encoder, made once; no check
#: for cycles: a plain form is a tree, since to_jsonable copies every mapping and list).
_COMPACT_JSON = json.JSONEncoder(separators=(",", ":"), check_circular=False)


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


#: The JSON of the metadata in a checksum (one encoder, made once; a tree, see _COMPACT_JSON).
_CHECKSUM_JSON = json.JSONEncoder(sort_keys=True, separators=(",", ":"), check_circular=False)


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
