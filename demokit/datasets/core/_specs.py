"""Array layouts: the dtype and row shape of every array of an episode.

A *layout* names every array of an episode (observations, the step arrays and
``channel:<name>``) with its :class:`ArraySpec`, in the canonical order the
checksum uses. The streaming writer infers it from the first observation and
the first step; an hdf5 dataset holds one layout, an mcap file one per episode.
:meth:`ArraySpec.is_frame` is the one rule for what is stored as a frame.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from demokit._safe import parse_json_object, short
from demokit.datasets.core.schema import (
    STEP_ARRAYS,
    Episode,
    EpisodeMetadata,
    array_entry_parts,
    checksum_names,
)
from demokit.errors import DatasetError, IntegrityError

#: Fixed dtypes of the schema's step arrays (observations, actions and channels keep theirs).
FIXED_DTYPES: dict[str, np.dtype] = {
    "proxy_rewards": np.dtype("<f8"),
    "true_rewards": np.dtype("<f8"),
    "terminated": np.dtype("?"),
    "truncated": np.dtype("?"),
    "timestamps": np.dtype("<f8"),
}

_KINDS = "biuf"
#: The most sides a row of a stored array has, and the most bytes it holds (checked
#: when a layout is read, before anything is allocated for it).
MAX_DIMS = 8
MAX_ROW_BYTES = 1 << 30


#: Channels a frame may have (grayscale, RGB, RGBA), last axis of an (H, W, C) array.
FRAME_CHANNELS: tuple[int, ...] = (1, 3, 4)
#: The smallest height and width of a frame.
FRAME_MIN_SIDE = 8


@dataclass(frozen=True)
class ArraySpec:
    """The dtype and per-row shape of one stored array."""

    dtype: np.dtype
    shape: tuple[int, ...]

    @functools.cached_property
    def row_bytes(self) -> int:
        """Bytes of one row (computed once: merges and readers ask for it per batch)."""
        return int(self.dtype.itemsize * math.prod(self.shape))

    @property
    def is_frame(self) -> bool:
        """Whether rows of this spec are image frames: uint8 (H, W) or (H, W, C).

        The one rule of the store for frames: mcap stores them as Foxglove
        ``RawImage`` messages, the hdf5 journal deflates them row by row, and
        hdf5 keeps them one gzip-compressed frame a chunk. C is 1, 3 or 4, and H
        and W are at least :data:`FRAME_MIN_SIDE`.

        >>> ArraySpec(np.dtype(np.uint8), (210, 160, 3)).is_frame
        True
        >>> ArraySpec(np.dtype(np.float32), (84, 84)).is_frame
        False
        """
        if self.dtype != np.uint8 or len(self.shape) not in (2, 3):
            return False
        if len(self.shape) == 3 and self.shape[2] not in FRAME_CHANNELS:
            return False
        return min(self.shape[:2]) >= FRAME_MIN_SIDE

    def to_json(self) -> list[Any]:
        return [self.dtype.str, list(self.shape)]

    @classmethod
    def from_json(cls, data: Any, what: str = "an array spec") -> ArraySpec:
        """The inverse of :meth:`to_json`, checked: a storable dtype and a row shape of
        at most :data:`MAX_DIMS` sides whose row is at most :data:`MAX_ROW_BYTES`.

        Raises:
            IntegrityError: ``data`` is not such a spec (``what`` says where it was read).

        >>> ArraySpec.from_json(["<f4", [2]])
        ArraySpec(dtype=dtype('float32'), shape=(2,))
        >>> ArraySpec.from_json(["|O", []], "layout of d.h5")
        Traceback (most recent call last):
        ...
        demokit.errors.IntegrityError: Expected [dtype, [sides]] in layout of d.h5 with a ...
        """
        dtype: np.dtype | None = None
        shape: list[int] = []
        if isinstance(data, list | tuple) and len(data) == 2 and isinstance(data[0], str):
            sides = data[1]
            if (
                isinstance(sides, list | tuple)
                and len(sides) <= MAX_DIMS
                and all(type(n) is int and 0 <= n <= MAX_ROW_BYTES for n in sides)
            ):
                shape = list(sides)
                with contextlib.suppress(TypeError, ValueError):
                    dtype = np.dtype(data[0])
        if (
            dtype is None
            or dtype.kind not in _KINDS
            or dtype.itemsize > 8
            or dtype.itemsize * math.prod(shape) > MAX_ROW_BYTES
        ):
            raise IntegrityError(
                f"Expected [dtype, [sides]] in {what} with a boolean, integer or float dtype "
                f"and rows of at most {MAX_ROW_BYTES} bytes, got {short(data)}; the file is "
                "damaged or was not written by demokit"
            )
        return cls(dtype, tuple(shape))

    @classmethod
    def of_rows(cls, name: str, arr: np.ndarray) -> ArraySpec:
        """The spec of an array whose first axis is rows."""
        return cls(_storable_dtype(name, arr.dtype), tuple(int(n) for n in arr.shape[1:]))

    @classmethod
    def of_value(cls, name: str, value: Any) -> ArraySpec:
        """The spec of one row, from a value (scalar or array)."""
        arr = np.asarray(value)
        return cls(_storable_dtype(name, arr.dtype), tuple(int(n) for n in arr.shape))


def _storable_dtype(name: str, dtype: np.dtype) -> np.dtype:
    if dtype.kind not in _KINDS or dtype.itemsize > 8:
        raise DatasetError(
            f"Expected {name} of a boolean, integer or float dtype, got {dtype}; "
            "convert it to a numeric numpy array before storing"
        )
    return dtype.newbyteorder("<") if dtype.itemsize > 1 else dtype


class Layout:
    """Name to :class:`ArraySpec` for every array of an episode, in canonical order.

    A layout does not change once made: its JSON, hash and checksum entry parts
    are computed once.
    """

    def __init__(self, specs: Mapping[str, ArraySpec]) -> None:
        missing = [n for n in ("observations", "actions", *FIXED_DTYPES) if n not in specs]
        if missing:
            raise DatasetError(f"Expected a layout with {missing}, got {sorted(specs)}")
        self.specs: dict[str, ArraySpec] = {n: specs[n] for n in self.canonical_names(specs)}
        self._json: str | None = None
        self._entry_parts: list[tuple[str, str, str]] | None = None
        self._hash: int | None = None

    @staticmethod
    def canonical_names(names: Sequence[str] | Mapping[str, Any]) -> list[str]:
        """Schema arrays in checksum order, then the channels of ``names`` by name."""
        channels = sorted(n[len("channel:") :] for n in names if n.startswith("channel:"))
        return checksum_names(channels)

    @property
    def channel_names(self) -> list[str]:
        return [n[len("channel:") :] for n in self.specs if n.startswith("channel:")]

    @property
    def step_names(self) -> list[str]:
        """Every array but observations (those with T rows)."""
        return [n for n in self.specs if n != "observations"]

    def to_json(self) -> str:
        if self._json is None:
            self._json = json.dumps({n: s.to_json() for n, s in self.specs.items()})
        return self._json

    def entry_parts(self) -> list[tuple[str, str, str]]:
        """Each array's name with the head and tail of its checksum entry, computed once.

        See :func:`~demokit.datasets.core.schema.array_entry_parts`.
        """
        if self._entry_parts is None:
            self._entry_parts = [
                (n, *array_entry_parts(n, s.dtype, s.shape)) for n, s in self.specs.items()
            ]
        return self._entry_parts

    @classmethod
    def from_json(cls, text: str | bytes, what: str = "a layout") -> Layout:
        """The inverse of :meth:`to_json`, checked (``what`` says where it was read).

        Raises:
            DatasetError: ``text`` is not JSON (see :func:`demokit._safe.parse_json`).
            IntegrityError: It is not a layout: an object of array names (observations,
                the step arrays, ``channel:<name>``) to specs (:meth:`ArraySpec.from_json`).
        """
        data = parse_json_object(text, what)
        allowed = {"observations", *STEP_ARRAYS}
        for name in data:
            channel = name.startswith("channel:") and len(name) > len("channel:")
            if name not in allowed and not channel:
                raise IntegrityError(
                    f"Expected array names like 'actions' or 'channel:<name>' in {what}, got "
                    f"{short(name)}; the file is damaged or was not written by demokit"
                )
        missing = [n for n in ("observations", *STEP_ARRAYS) if n not in data]
        if missing:
            raise IntegrityError(
                f"Expected a layout with {missing} in {what}, got {sorted(data)}; the file is "
                "damaged or was not written by demokit"
            )
        return cls({n: ArraySpec.from_json(v, f"{what} ({n})") for n, v in data.items()})

    @classmethod
    def of_episode(cls, episode: Episode) -> Layout:
        """The layout of an episode held in memory."""
        specs = {"observations": ArraySpec.of_rows("observations", episode.observations)}
        for name in STEP_ARRAYS:
            specs[name] = ArraySpec.of_rows(name, getattr(episode, name))
        for cname, arr in episode.channels.items():
            specs[f"channel:{cname}"] = ArraySpec.of_rows(f"channel {cname!r}", np.asarray(arr))
        return cls(specs)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Layout) and self.specs == other.specs

    def __hash__(self) -> int:
        if self._hash is None:
            self._hash = hash(tuple(self.specs.items()))  # (specs are in canonical order)
        return self._hash

    def __repr__(self) -> str:
        inner = ", ".join(f"{n}={s.dtype}{s.shape}" for n, s in self.specs.items())
        return f"Layout({inner})"


def episode_arrays(episode: Episode, layout: Layout) -> dict[str, np.ndarray]:
    """The episode's arrays by store name, cast to the layout's dtypes."""
    out: dict[str, np.ndarray] = {}
    for name, spec in layout.specs.items():
        arr = episode.get_array(name)
        out[name] = np.ascontiguousarray(arr, dtype=spec.dtype)
    return out


def build_episode(
    metadata: EpisodeMetadata, arrays: Mapping[str, np.ndarray], layout: Layout
) -> Episode:
    """An :class:`Episode` from arrays keyed by store name."""
    return Episode(
        observations=arrays["observations"],
        actions=arrays["actions"],
        proxy_rewards=arrays["proxy_rewards"],
        true_rewards=arrays["true_rewards"],
        terminated=arrays["terminated"],
        truncated=arrays["truncated"],
        timestamps=arrays["timestamps"],
        metadata=metadata,
        channels={n: arrays[f"channel:{n}"] for n in layout.channel_names},
    )


def unknown_array(name: str, where: str, names: Sequence[str]) -> DatasetError:
    """The error for an array name that ``where`` (holding arrays ``names``) lacks."""
    return DatasetError(
        f"Expected an array name like 'actions' or 'channel:<name>', got {name!r} "
        f"({where} has {sorted(names)})"
    )


def array_of(episode: Episode, name: str, where: str) -> np.ndarray:
    """``episode.get_array(name)``, or a DatasetError naming the arrays ``where`` has."""
    try:
        return episode.get_array(name)
    except KeyError:
        names = ["observations", *STEP_ARRAYS, *(f"channel:{c}" for c in episode.channels)]
        raise unknown_array(name, where, names) from None


def fit_spec(
    name: str, spec: ArraySpec, layout: Layout, weak: bool = False, episode_id: str = ""
) -> ArraySpec:
    """The dataset's spec for ``name`` if values of ``spec`` fit it without loss, else an error.

    Values with a numpy dtype must cast to the dataset's under numpy's ``"safe"`` rule,
    as :meth:`DatasetWriter.add_episode` requires. Plain Python numbers (``weak``) have
    no dtype of their own: they are checked one by one as they are stored (see
    :class:`~demokit.datasets.core._streaming.SafeCast`).
    """
    want = layout.specs[name]
    fits = np.can_cast(spec.dtype, want.dtype, "same_kind" if weak else "safe")
    if spec.shape != want.shape or not fits:
        where = f" in episode {episode_id}" if episode_id else ""
        raise DatasetError(
            f"Expected {name} of {want.dtype}{want.shape}{where} as in the rest of the dataset, "
            f"got {spec.dtype}{spec.shape}; store episodes of one layout in a dataset"
        )
    return want


def check_episode_layout(layout: Layout, dataset_layout: Layout | None, episode_id: str) -> Layout:
    """The layout to store an episode with, given the dataset's (hdf5 needs one layout)."""
    if dataset_layout is None:
        return layout
    if set(layout.specs) != set(dataset_layout.specs):
        raise DatasetError(
            f"Expected episode {episode_id} to have the arrays of the dataset "
            f"({sorted(dataset_layout.specs)}), got {sorted(layout.specs)}"
        )
    for name, spec in layout.specs.items():
        fit_spec(name, spec, dataset_layout, episode_id=episode_id)
    return dataset_layout
