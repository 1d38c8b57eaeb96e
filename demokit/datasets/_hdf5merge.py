"""Merging finished journal episodes into the hdf5 main file, and rebuilding it without some.

The main file is never written in place: a merge copies it, appends the
episodes' rows to the flat arrays, their index rows and their episode groups,
fsyncs the copy and ``os.replace``-s it over the main file.
"""

from __future__ import annotations

import json
import os
import shutil
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import fsync_dir
from demokit.datasets._hdf5file import (
    array_path,
    check_root,
    create_empty,
    fsync_file,
    h5py_module,
    open_h5,
)
from demokit.datasets._index import info_from_dict, info_to_dict
from demokit.datasets._specs import Layout, check_episode_layout
from demokit.datasets.api import EpisodeInfo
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
    """Append episodes to the main file through a temporary copy and ``os.replace``."""
    tmp = path.with_name(f".{path.name}.merge-{os.getpid()}.tmp")
    shutil.copyfile(path, tmp)
    try:
        with open_h5(tmp, "a") as f:
            layout_json = str(f.attrs.get("layout", ""))
            layout = Layout.from_json(layout_json) if layout_json else None
            ids = f["index/episode_id"]
            offsets = f["index/step_offset"]
            infos = f["index/info"]
            n_ep = ids.shape[0]
            step_total = int(offsets[-1])
            new_ids: list[str] = []
            new_offsets: list[int] = []
            new_infos: list[str] = []
            for src in sources:
                if layout is None:
                    layout = src.layout
                    _create_arrays(f, layout)
                    f.attrs["layout"] = layout.to_json()
                check_episode_layout(src.layout, layout, src.info.episode_id)
                obs_start = step_total + n_ep + len(new_ids)
                written = _append_rows(f, layout, src.batches)
                if (
                    written["actions"] != src.info.length
                    or written["observations"] != src.info.length + 1
                ):
                    raise IntegrityError(
                        f"Expected {src.info.length} steps in episode {src.info.episode_id}, "
                        f"got {written['actions']} steps and {written['observations']} observations"
                    )
                _episode_group(f, layout, src.info, step_total, obs_start)
                step_total += src.info.length
                new_ids.append(src.info.episode_id)
                new_offsets.append(step_total)
                new_infos.append(json.dumps(info_to_dict(src.info)))
            k = len(new_ids)
            ids.resize((n_ep + k,))
            ids[n_ep:] = new_ids
            infos.resize((n_ep + k,))
            infos[n_ep:] = new_infos
            offsets.resize((n_ep + k + 1,))
            offsets[n_ep + 1 :] = new_offsets
        fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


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
    try:
        from demokit.envs import resolve_task

        task = resolve_task(task_id).array_attributes()
    except DemokitError:
        pass  # not a demokit task: the schema's descriptions only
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


def _append_rows(f: Any, layout: Layout, batches: Iterable[Mapping[str, Any]]) -> dict[str, int]:
    counts = dict.fromkeys(layout.specs, 0)
    for batch in batches:
        for name, rows in batch.items():
            if not len(rows):
                continue
            ds = f[array_path(name)]
            n = ds.shape[0]
            ds.resize((n + len(rows), *ds.shape[1:]))
            if isinstance(rows, list) and _framed(ds):  # deflated rows: chunks as they are
                zeros = (0,) * (ds.ndim - 1)
                for k, chunk in enumerate(rows):
                    ds.id.write_direct_chunk((n + k, *zeros), chunk)
            elif isinstance(rows, list):  # a file whose arrays were made under another rule
                shape = ds.shape[1:]
                ds[n:] = np.stack(
                    [np.frombuffer(zlib.decompress(c), ds.dtype) for c in rows]
                ).reshape(len(rows), *shape)
            else:
                ds[n:] = np.asarray(rows, dtype=ds.dtype)
            counts[name] += len(rows)
    return counts


def _framed(ds: Any) -> bool:
    """Whether an array is stored one gzip-compressed row a chunk (as frames are)."""
    return ds.chunks == (1, *ds.shape[1:]) and ds.compression == "gzip"


def _episode_group(
    f: Any, layout: Layout, info: EpisodeInfo, step_start: int, obs_start: int
) -> None:
    g = f["episodes"].create_group(info.episode_id)
    g.attrs["info"] = json.dumps(info_to_dict(info))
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


def rebuild_without(path: Path, remove: set[str]) -> None:
    """Rewrite the main file without the episodes ``remove``: a new file, then ``os.replace``.

    The kept episodes are copied in order; compressed frames are copied as they are.
    """
    tmp = path.with_name(f".{path.name}.rebuild-{os.getpid()}.tmp")
    try:
        with open_h5(path) as old:
            task_id = check_root(old, path)
            layout_json = str(old.attrs.get("layout", ""))
            layout = Layout.from_json(layout_json) if layout_json else None
            ids = old["index/episode_id"].asstr()[()].tolist()
            offsets = np.asarray(old["index/step_offset"][()], np.int64)
            infos = [info_from_dict(json.loads(r)) for r in old["index/info"].asstr()[()]]
            create_empty(tmp, task_id)
            with open_h5(tmp, "a") as f:
                for key, value in old.attrs.items():
                    if key != "layout":
                        f.attrs[key] = value
            sources = [
                Source(infos[i], layout, _episode_rows(old, layout, offsets, i), None)
                for i, eid in enumerate(ids)
                if eid not in remove and layout is not None
            ]
            merge_into(tmp, sources)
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
