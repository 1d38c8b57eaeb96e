"""The on-disk formats (docs/datasets.md): readable by the plain libraries, as specified."""

from __future__ import annotations

import dataclasses
import io
import json
import zlib
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import CRCValidationError, StreamReader, get_chunk_data_stream

from demokit.datasets import open_dataset, open_writer
from demokit.datasets.hdf5 import _undo as _hdf5undo
from demokit.datasets.hdf5 import backend as hdf5_backend
from demokit.datasets.hdf5._file import create_empty
from demokit.errors import DatasetError
from tests.datasets.conftest import TASK, assert_episodes_equal, make_episode, stream_episode


def _decoders(summary: Any) -> dict[int, Any]:
    out = {}
    for schema in summary.schemas.values():
        pool = descriptor_pool.DescriptorPool()
        for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
            pool.Add(fd)
        out[schema.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    return out


@pytest.mark.parametrize("images", [False, True])
def test_mcap_files_are_standard_and_decode_with_their_schemas(
    tmp_path: Path, images: bool
) -> None:
    kwargs = {"obs_shape": (24, 16, 3), "obs_dtype": "uint8"} if images else {}
    ep = make_episode("ep-0", length=12, **kwargs)  # type: ignore[arg-type]
    with open_writer(tmp_path / "d", TASK) as w:
        stream_episode(w, ep)
    with open(tmp_path / "d" / "episodes" / "ep-0.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        decode = _decoders(summary)
        names = {s.name for s in summary.schemas.values()}
        assert names == ({"demokit.Step", "foxglove.RawImage"} if images else {"demokit.Step"})
        steps: list[Any] = []
        frames: list[Any] = []
        for schema, channel, message in reader.iter_messages():
            assert schema is not None
            msg = decode[schema.id].FromString(message.data)
            (frames if channel.topic == "/observation" else steps).append(msg)
        markers = [m.name for m in reader.iter_metadata()]
    assert markers == ["demokit.episode_start", "demokit.episode_end"]
    assert [s.step for s in steps] == list(range(12))
    np.testing.assert_array_equal([s.true_reward for s in steps], ep.true_rewards)
    np.testing.assert_allclose(
        [s.implicit_reward for s in steps], ep.true_rewards - ep.proxy_rewards
    )
    np.testing.assert_array_equal([s.action for s in steps], ep.actions)
    np.testing.assert_array_equal([s.bumper for s in steps], ep.channels["bumper"])
    np.testing.assert_array_equal([list(s.vec) for s in steps], ep.channels["vec"])
    assert [s.terminated for s in steps] == ep.terminated.tolist()
    if images:
        assert len(frames) == 13
        assert (frames[0].width, frames[0].height, frames[0].encoding) == (16, 24, "rgb8")
        assert frames[0].step == 16 * 3
        np.testing.assert_array_equal(
            np.frombuffer(frames[5].data, np.uint8).reshape(24, 16, 3), ep.observations[5]
        )
    else:
        np.testing.assert_array_equal([list(s.observation) for s in steps], ep.observations[1:])


def _frames_episode_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """One 12-step frames episode, a chunk a step."""
    monkeypatch.setattr("demokit.datasets.core._streaming.FLUSH_INTERVAL_S", 0.0)
    ep = make_episode("ep-0", length=12, obs_shape=(24, 16, 3), obs_dtype="uint8")
    with open_writer(tmp_path / "d", TASK) as w:
        stream_episode(w, ep)
    return tmp_path / "d" / "episodes" / "ep-0.mcap"


def _chunks(data: bytes) -> list[tuple[int, Chunk]]:
    """Each chunk of an MCAP file with where its compressed records start."""
    out = []
    for record in StreamReader(io.BytesIO(data), emit_chunks=True).records:
        if isinstance(record, Chunk):
            out.append((data.index(record.data), record))
    return out


def test_mcap_chunks_carry_the_crc_mcap_readers_check(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = _frames_episode_file(tmp_path, monkeypatch).read_bytes()
    chunks = _chunks(data)
    assert len(chunks) >= 3
    for _, chunk in chunks:
        assert chunk.compression == "zstd"
        stream, size = get_chunk_data_stream(chunk, validate_crc=True)
        assert size == chunk.uncompressed_size
        assert chunk.uncompressed_crc == zlib.crc32(stream.read(size)) != 0
    # Records that decompress cleanly but differ from what was written fail the CRC.
    _, chunk = chunks[1]
    stream, size = get_chunk_data_stream(chunk)
    records = bytearray(stream.read(size))
    records[size // 2] ^= 0x04
    changed = dataclasses.replace(chunk, data=zstandard.compress(bytes(records)))
    with pytest.raises(CRCValidationError):
        get_chunk_data_stream(changed, validate_crc=True)
    # The whole file validates with the mcap library's own checks.
    assert sum(1 for _ in StreamReader(io.BytesIO(data), validate_crcs=True).records) > 0


def test_a_bit_flip_in_a_compressed_chunk_fails_the_mcap_readers_checks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    clean = _frames_episode_file(tmp_path, monkeypatch).read_bytes()
    rng = np.random.default_rng(2)
    for start, chunk in _chunks(clean)[:6]:
        for pos in start + rng.choice(len(chunk.data), 10, replace=False):
            data = bytearray(clean)
            data[pos] ^= 1 << int(rng.integers(8))
            with pytest.raises((CRCValidationError, zstandard.ZstdError)):
                for _ in StreamReader(io.BytesIO(bytes(data)), validate_crcs=True).records:
                    pass


def test_hdf5_file_reads_with_plain_h5py(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    eps = [make_episode(f"e{i}", length=10 + i, seed=i) for i in range(3)]
    frames = [
        make_episode(f"f{i}", length=5, obs_shape=(48, 32, 3), obs_dtype="uint8") for i in range(2)
    ]
    create_empty(path, TASK, version="1")  # a file of schema 1: a group of views per episode
    with open_writer(path, TASK) as w:
        for e in eps:
            w.add_episode(e)
    with open_writer(tmp_path / "img.h5", TASK) as w:
        stream_episode(w, frames[0])
        w.add_episode(frames[1])
    assert not path.with_name("d.h5.journal").exists() and not path.with_name("d.h5.lock").exists()
    with h5py.File(path, "r") as f:
        assert f.attrs["task_id"] == TASK and f.attrs["backend"] == "hdf5"
        off = f["index/step_offset"][()]
        assert off.tolist() == [0, 10, 21, 33]
        assert f["index/episode_id"].asstr()[()].tolist() == ["e0", "e1", "e2"]
        np.testing.assert_array_equal(f["data/true_rewards"][off[1] : off[2]], eps[1].true_rewards)
        np.testing.assert_array_equal(f["data/observations"][off[2] + 2 :], eps[2].observations)
        np.testing.assert_array_equal(f["data/channels/vec"][: off[1]], eps[0].channels["vec"])
        g = f["episodes/e1"]
        assert (g.attrs["step_start"], g.attrs["obs_start"]) == (10, 11)
        assert g["actions"].is_virtual
        np.testing.assert_array_equal(g["observations"][()], eps[1].observations)
        np.testing.assert_array_equal(g["true_rewards"][()], eps[1].true_rewards)
        np.testing.assert_array_equal(g["channels/bumper"][()], eps[1].channels["bumper"])
        assert json.loads(g.attrs["info"])["checksum"] == eps[1].checksum()
    moved = tmp_path / "elsewhere" / "renamed.h5"
    moved.parent.mkdir()
    path.rename(moved)  # the per-episode views refer to the file they are in, by any name
    with h5py.File(moved, "r") as f:
        np.testing.assert_array_equal(f["episodes/e2/actions"][()], eps[2].actions)
    with h5py.File(tmp_path / "img.h5", "r") as f:
        assert f.attrs["schema_version"] == "2" and "episodes" not in f  # the index locates rows
        off = f["index/step_offset"][()]
        np.testing.assert_array_equal(f["data/actions"][off[1] : off[2]], frames[1].actions)
        obs = f["data/observations"]
        assert obs.compression == "gzip" and obs.chunks == (1, 48, 32, 3)
        np.testing.assert_array_equal(obs[:6], frames[0].observations)
        np.testing.assert_array_equal(obs[6:], frames[1].observations)


def test_hdf5_merges_in_growing_batches(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    merges = []
    real = hdf5_backend.merge_into

    def counting(path: Path, sources: Any) -> None:
        merges.append(len(sources))
        real(path, sources)

    monkeypatch.setattr(hdf5_backend, "merge_into", counting)
    path = tmp_path / "d.h5"
    eps = [make_episode(f"e{i:02d}", length=200, seed=i) for i in range(40)]
    w = hdf5_backend.Hdf5DatasetWriter(path, TASK, merge_bytes=1)
    for i, e in enumerate(eps):
        w.add_episode(e)
        if i == 20:
            with open_dataset(path) as ds:  # merged and journaled episodes together
                assert ds.episode_ids == [x.episode_id for x in eps[:21]]
                assert ds.load_arrays(["actions"])["actions"].shape == (21 * 200,)
    w.close()
    assert sum(merges) == 40 and len(merges) < 12, merges
    with open_dataset(path) as ds:
        assert ds.episode_ids == [e.episode_id for e in eps]
        assert ds.verify().ok


def test_hdf5_files_of_schema_1_are_read_and_appended_to(tmp_path: Path) -> None:
    path = tmp_path / "old.h5"
    create_empty(path, TASK, version="1")
    first = [make_episode(f"a{i}", length=12, seed=i) for i in range(2)]
    later = [make_episode(f"b{i}", length=7, seed=10 + i) for i in range(3)]
    with open_writer(path, TASK) as w:
        for e in first:
            w.add_episode(e)
    with open_writer(path, TASK) as w:
        stream_episode(w, later[0])
        for e in later[1:]:
            w.add_episode(e)
    with h5py.File(path, "r") as f:
        assert f.attrs["schema_version"] == "1"  # it keeps its version and its groups
        assert sorted(f["episodes"]) == ["a0", "a1", "b0", "b1", "b2"]
        np.testing.assert_array_equal(f["episodes/b2/actions"][()], later[2].actions)
    with open_dataset(path) as ds:
        assert ds.verify().ok
        for e in first + later:
            assert_episodes_equal(ds.load_episode(e.episode_id), e)
    with h5py.File(path, "r+") as f:
        f.attrs["schema_version"] = "3"
    with pytest.raises(DatasetError, match=r"schema_version in \['1', '2'\].*got '3'"):
        open_dataset(path)


def test_hdf5_episodes_say_where_they_are(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    with open_writer(path, TASK) as w:
        for i in range(3):
            w.add_episode(make_episode(f"e{i}", length=5, seed=i))
    with open_writer(path, TASK) as w:
        stream_episode(w, make_episode("late", length=5, seed=7))
        with open_dataset(path) as ds:  # in a journal segment until merged
            assert ds.episodes[-1].location.endswith(".jrnl")
    with open_dataset(path) as ds:
        assert [i.location for i in ds.episodes] == [f"index row {k}" for k in range(4)]


def test_hdf5_journal_keeps_many_episodes_a_segment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "d.h5"
    monkeypatch.setattr(hdf5_backend, "SEGMENT_BYTES", 4000)
    eps = [make_episode(f"e{i:02d}", length=30, seed=i) for i in range(12)]
    with open_writer(path, TASK) as w:
        for e in eps[:10]:
            stream_episode(w, e)
        cut = eps[10]
        ep = w.begin_episode(cut.metadata, cut.observations[0])  # discarded: cut off
        for t in range(5):
            ep.step(int(cut.actions[t]), cut.observations[t + 1], 0.0, 0.0, False, False,
                    {k: v[t] for k, v in cut.channels.items()})  # fmt: skip
        ep.flush()
        ep.discard()
        w.add_episode(eps[11])
        segments = sorted(hdf5_backend.journal_dir(path).glob("*.jrnl"))
        assert 1 < len(segments) < 10  # rotated by size, not one per episode
        with open_dataset(path) as ds:
            assert ds.episode_ids == [e.episode_id for e in eps[:10]] + ["e11"]
    assert not hdf5_backend.journal_dir(path).exists()
    with open_dataset(path) as ds:
        assert ds.episode_ids == [e.episode_id for e in eps[:10]] + ["e11"]
        for e in eps[:10]:
            assert ds.load_episode(e.episode_id).checksum() == e.checksum()
        assert ds.verify().ok


def test_hdf5_merge_changes_a_bounded_part_of_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The merge appends in place: what it must be able to undo does not grow with the file."""
    undone: list[int] = []
    real = _hdf5undo.PagedFile.commit

    def counting(self: _hdf5undo.PagedFile, undo: Any, folder: Path) -> None:
        undone.append(len(self.original))
        real(self, undo, folder)

    monkeypatch.setattr(_hdf5undo.PagedFile, "commit", counting)
    path = tmp_path / "d.h5"
    sizes = []
    for batch in range(6):
        with open_writer(path, TASK) as w:
            for i in range(40):
                w.add_episode(make_episode(f"b{batch}-{i}", length=300, seed=i))
        sizes.append(path.stat().st_size)
    assert sizes[-1] > 3 * sizes[0], sizes
    assert max(undone[1:]) <= undone[1] + 4, undone  # pages of original bytes changed
    with open_dataset(path) as ds:
        assert len(ds) == 240 and ds.verify().ok


@pytest.mark.parametrize(
    "location", ["ep-1.mcap", 'odd "name"\\ é ✓', ""], ids=["plain", "escaped", "empty"]
)
def test_index_row_json_is_what_json_writes_of_it(location: str) -> None:
    from demokit.datasets.core._index import info_from_dict, info_to_dict, info_to_json
    from demokit.datasets.core.api import EpisodeInfo
    from demokit.datasets.core.schema import EpisodeMetadata

    meta = EpisodeMetadata("ep-1", TASK, extra={"note": 'a "quoted" ✓'})
    info = EpisodeInfo(meta, 20, 1.5, float("nan"), "ab" * 32, location)
    text = info_to_json(info)
    assert text == json.dumps(info_to_dict(info), separators=(",", ":"))
    back = info_from_dict(json.loads(text))
    assert (back.metadata, back.location, back.checksum) == (meta, location, info.checksum)
    # A merge renames the row without copying it.
    moved = json.loads(info_to_json(info, location="index row 7"))
    assert moved["location"] == "index row 7" and moved["checksum"] == info.checksum


def test_journal_start_frame_reads_back_for_every_episode(tmp_path: Path) -> None:
    path = tmp_path / "d.h5"
    episodes = [make_episode(f"ep-{i}", length=3 + i, seed=i) for i in range(3)]
    w = open_writer(path, TASK, backend="hdf5")
    for ep in episodes:
        stream_episode(w, ep)
    from demokit.datasets.hdf5._journal import scan_journal

    (segment,) = sorted((hdf5_backend.journal_dir(path)).glob("*.jrnl"))
    starts = [scan.start for scan in scan_journal(segment)]
    w.close()
    assert [s["metadata"]["episode_id"] for s in starts] == ["ep-0", "ep-1", "ep-2"]
    assert all(s["observation_spec"] == starts[0]["observation_spec"] for s in starts)
    with open_dataset(path) as ds:
        for ep in episodes:
            assert_episodes_equal(ds.load_episode(ep.episode_id), ep)
