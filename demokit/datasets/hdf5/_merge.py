"""Merging finished journal episodes into the hdf5 main file, and rebuilding it without some.

A merge appends the episodes' rows to the flat arrays, their index rows (and,
in schema 1 files, their episode groups) to the main file in place, under an
undo file (:mod:`demokit.datasets.hdf5._undo`): a kill at any moment leaves the
file as it was before the merge or as it is after it, and the merge costs what
it appends, not the size of the file. Removing episodes writes a new file and
``os.replace``-s it over the main file.
"""

from __future__ import annotations

import contextlib
import os
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import fsync_dir
from demokit.datasets.core._index import info_to_json
from demokit.datasets.core._specs import Layout, check_episode_layout
from demokit.datasets.core.api import EpisodeInfo
from demokit.datasets.hdf5._file import (
    array_path,
    check_root,
    create_empty,
    file_version,
    fsync_file,
    h5py_module,
    index_arrays,
    open_h5,
    read_index,
    read_layout,
    temporary_path,
)
from demokit.datasets.hdf5._undo import append_in_place
from demokit.envs import resolve_task
from demokit.errors import DemokitError, IntegrityError


class Source:
    """One episode to merge: batches of rows plus its index row."""

    def __init__(
        self,
        info: EpisodeInfo,
        layout: Layout,
        batches: Iterable[Mapping[str, Any]],
        journal: Path | None,
    ) -> None:
        self.info = info
        self.layout = layout
        self.batches = batches
        self.journal = journal


def merge_into(path: Path, sources: Sequence[Source]) -> None:
    """Append episodes to the main file in place, durably (see the module docstring)."""
    with append_in_place(path, rdcc_nbytes=64 << 20) as f:
        append_sources(f, sources, path)


def append_sources(f: Any, sources: Sequence[Source], path: Path) -> None:
    """Append episodes to an open dataset file.

    The rows of all the episodes go into each flat array in a few large writes
    (bounded by :data:`MERGE_WRITE_BYTES`), and the index in one write per
    index array, so a merge costs a number of HDF5 calls that does not grow with
    its episodes, except one per frame (frames are copied chunk by chunk, as the
    journal compressed them). Version 1 files also get a group of views per
    episode, as they always had.
    """
    layout = read_layout(f, path)
    groups = file_version(f) == "1"
    ids, offsets, infos = index_arrays(f, path)  # (the writer checked the index on opening)
    n_ep = ids.shape[0]
    step_total = int(offsets[-1])
    new_ids: list[str] = []
    new_offsets: list[int] = []
    new_infos: list[str] = []
    rows: _Rows | None = None
    for src in sources:
        if layout is None:
            layout = src.layout
            _create_arrays(f, layout)
            f.attrs["layout"] = layout.to_json()
        if rows is None:
            rows = _Rows(f, layout)
        if src.layout is not layout and src.layout != layout:
            check_episode_layout(src.layout, layout, src.info.episode_id)
        obs_start = step_total + n_ep + len(new_ids)
        written = rows.add(src.batches)
        if written["actions"] != src.info.length or written["observations"] != src.info.length + 1:
            raise IntegrityError(
                f"Expected {src.info.length} steps in episode {src.info.episode_id}, "
                f"got {written['actions']} steps and {written['observations']} observations"
            )
        if groups:
            rows.flush()  # the views need the rows in place
            _episode_group(f, layout, src.info, step_total, obs_start)
        step_total += src.info.length
        k = len(new_ids)
        new_ids.append(src.info.episode_id)
        new_offsets.append(step_total)
        new_infos.append(info_to_json(src.info, None if groups else f"index row {n_ep + k}"))
    if rows is not None:
        rows.flush()
    k = len(new_ids)
    ids.resize((n_ep + k,))
    ids[n_ep:] = new_ids
    infos.resize((n_ep + k,))
    infos[n_ep:] = new_infos
    offsets.resize((n_ep + k + 1,))
    offsets[n_ep + 1 :] = new_offsets


#: Bytes of rows a merge gathers before it writes them to the flat arrays.
MERGE_WRITE_BYTES = 64 << 20


class _Rows:
    """Rows waiting to be appended to the flat arrays, written in large pieces."""

    def __init__(self, f: Any, layout: Layout) -> None:
        self._arrays = {name: f[array_path(name)] for name in layout.specs}
        self._parts: dict[str, list[Any]] = {name: [] for name in layout.specs}
        self._bytes = 0

    def add(self, batches: Iterable[Mapping[str, Any]]) -> dict[str, int]:
        """Take one episode's batches; returns the rows it had of each array."""
        counts = dict.fromkeys(self._parts, 0)
        for batch in batches:
            for name, part in batch.items():
                if not len(part):
                    continue
                self._parts[name].append(part)
                counts[name] += len(part)
                self._bytes += sum(len(c) for c in part) if isinstance(part, list) else part.nbytes
            if self._bytes >= MERGE_WRITE_BYTES:
                self.flush()
        return counts

    def flush(self) -> None:
        """Append every row taken so far: one resize and a few writes per array."""
        for name, parts in self._parts.items():
            if parts:
                _append(self._arrays[name], parts)
                parts.clear()
        self._bytes = 0


def _append(ds: Any, parts: list[Any]) -> None:
    """Append ``parts`` (arrays of rows, or lists of deflated rows) to ``ds`` in order."""
    n = ds.shape[0]
    ds.resize((n + sum(len(p) for p in parts), *ds.shape[1:]))
    framed = _framed(ds)
    zeros = (0,) * (ds.ndim - 1)
    pending: list[np.ndarray] = []

    def write_pending() -> None:
        nonlocal n
        if pending:
            block = pending[0] if len(pending) == 1 else np.concatenate(pending)
            ds[n : n + len(block)] = np.asarray(block, dtype=ds.dtype)
            n += len(block)
            pending.clear()

    for part in parts:
        if not isinstance(part, list):
            pending.append(part)
            continue
        if framed:  # deflated rows from the journal: written as the chunks they are
            write_pending()
            for chunk in part:
                ds.id.write_direct_chunk((n, *zeros), chunk)
                n += 1
        else:  # a file whose arrays were made under another rule: inflate the rows
            raw = [np.frombuffer(zlib.decompress(c), ds.dtype) for c in part]
            pending.append(np.stack(raw).reshape(len(part), *ds.shape[1:]))
    write_pending()


#: Attributes every dataset's arrays carry, whatever the task.
SCHEMA_ATTRIBUTES: dict[str, dict[str, Any]] = {
    "observations": {"description": "observation after each step; T + 1 rows an episode"},
    "actions": {"description": "the action of each step"},
    "proxy_rewards": {"description": "proxy (explicit) reward U of each step"},
    "true_rewards": {"description": "true reward U* of each step"},
    "terminated": {"description": "the step ended the episode (gymnasium's terminated)"},
    "truncated": {"description": "the step cut the episode short (gymnasium's truncated)"},
    "timestamps": {"description": "wall-clock time of each step", "units": "s since 1970 (UTC)"},
}


def array_attributes(task_id: str, layout: Layout) -> dict[str, dict[str, Any]]:
    """The HDF5 attributes of each array of ``layout``: the schema's, then the task's.

    Every array gets ``description`` (and ``rows_per_episode``); the task adds
    ``units``, ``component_names`` and ``action_meanings`` where it defines them.
    """
    task: dict[str, dict[str, Any]] = {}
    with contextlib.suppress(DemokitError):  # not a demokit task: the schema's descriptions only
        task = resolve_task(task_id).array_attributes()
    out: dict[str, dict[str, Any]] = {}
    for name in layout.specs:
        attrs = dict(SCHEMA_ATTRIBUTES.get(name, {"description": "per-step channel " + name}))
        attrs.update(task.get(name, {}))
        attrs["rows_per_episode"] = "T + 1" if name == "observations" else "T"
        out[name] = attrs
    return out


def _create_arrays(f: Any, layout: Layout) -> None:
    described = array_attributes(str(f.attrs.get("task_id", "")), layout)
    for name, spec in layout.specs.items():
        kwargs: dict[str, Any] = {}
        if spec.is_frame:
            kwargs = {"chunks": (1, *spec.shape), "compression": "gzip", "compression_opts": 1}
        else:
            rows = max(1024, (64 << 10) // max(1, spec.row_bytes))
            kwargs = {"chunks": (rows, *spec.shape)}
        ds = f.create_dataset(
            array_path(name),
            (0, *spec.shape),
            dtype=spec.dtype,
            maxshape=(None, *spec.shape),
            **kwargs,
        )
        ds.attrs.update(described[name])


def _framed(ds: Any) -> bool:
    """Whether an array is stored one gzip-compressed row a chunk (as frames are)."""
    return ds.chunks == (1, *ds.shape[1:]) and ds.compression == "gzip"


def _episode_group(
    f: Any, layout: Layout, info: EpisodeInfo, step_start: int, obs_start: int
) -> None:
    g = f["episodes"].create_group(info.episode_id)
    g.attrs["info"] = info_to_json(info)
    g.attrs["step_start"] = step_start
    g.attrs["step_stop"] = step_start + info.length
    g.attrs["obs_start"] = obs_start
    g.attrs["obs_stop"] = obs_start + info.length + 1
    h5py = h5py_module()
    for name in layout.specs:
        src = f[array_path(name)]
        a, b = (
            (obs_start, obs_start + info.length + 1)
            if name == "observations"
            else (step_start, step_start + info.length)
        )
        view = h5py.VirtualLayout(shape=(b - a, *src.shape[1:]), dtype=src.dtype)
        view[:] = h5py.VirtualSource(".", src.name, shape=src.shape)[a:b]
        g.create_virtual_dataset(array_path(name)[len("data/") :], view)


def rebuild_without(
    path: Path, remove: set[str], rows: Mapping[int, EpisodeInfo] | None = None
) -> None:
    """Rewrite the main file without the episodes ``remove``: a new file, then ``os.replace``.

    The kept episodes are copied in order; compressed frames are copied as they are.
    ``rows`` gives new index rows by row number (repair: rows rebuilt from their episodes).
    """
    tmp = temporary_path(path, "rebuild")
    try:
        with open_h5(path) as old:
            task_id = check_root(old, path)
            layout = read_layout(old, path)
            index = read_index(old, path, layout)
            ids, offsets = index.episode_ids, index.offsets
            infos = [(rows or {}).get(k, info) for k, info in enumerate(index.infos)]
            create_empty(tmp, task_id, file_version(old))
            sources = [
                Source(infos[i], layout, _episode_rows(old, layout, offsets, i), None)
                for i, eid in enumerate(ids)
                if eid not in remove and layout is not None
            ]
            with open_h5(tmp, "a") as f:
                for key, value in old.attrs.items():
                    if key != "layout":
                        f.attrs[key] = value
                append_sources(f, sources, path)
        fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


def _episode_rows(f: Any, layout: Layout, offsets: np.ndarray, i: int) -> Iterator[dict[str, Any]]:
    """Episode ``i``'s rows of the main file, array by array, in bounded batches."""
    a, b = int(offsets[i]), int(offsets[i + 1])
    for name, spec in layout.specs.items():
        lo, hi = (a + i, b + i + 1) if name == "observations" else (a, b)
        ds = f[array_path(name)]
        framed = _framed(ds)
        step = 256 if framed else max(1024, (8 << 20) // max(1, spec.row_bytes))
        zeros = (0,) * len(spec.shape)
        for start in range(lo, hi, step):
            stop = min(hi, start + step)
            if not framed:
                yield {name: ds[start:stop]}
                continue
            chunks = [ds.id.read_direct_chunk((r, *zeros)) for r in range(start, stop)]
            if all(mask == 0 for mask, _ in chunks):
                yield {name: [data for _, data in chunks]}
            else:  # a chunk stored without its filter: decode and compress again
                yield {name: ds[start:stop]}
