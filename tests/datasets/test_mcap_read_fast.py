"""The columns cache of mcap datasets: reads served from it, and every use of it checked."""

from __future__ import annotations

import json
import os
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest

from demokit.datasets import open_dataset, open_writer
from demokit.datasets.mcap import _columns
from demokit.datasets.mcap.backend import McapDatasetReader, foreign_files
from demokit.errors import IntegrityError
from tests.datasets.conftest import make_episode

ALL = [
    "observations", "actions", "proxy_rewards", "true_rewards", "terminated", "truncated",
    "timestamps", "channel:position", "channel:bumper", "channel:vec",
]  # fmt: skip


@pytest.fixture
def mc(tmp_path: Path) -> Path:
    path = tmp_path / "mc"
    with open_writer(path, "demokit/MountainCarRR-v0", backend="mcap") as w:
        for k in range(4):
            w.add_episode(make_episode(f"ep-{k}", length=20 + 5 * k, seed=k))
    return path


def _expected(path: Path, name: str, ids: list[str]) -> np.ndarray:
    with open_dataset(path) as ds:
        return np.concatenate([ds.load_episode(i).get_array(name) for i in ids])


def _no_files(monkeypatch: pytest.MonkeyPatch) -> None:
    """Make reading any episode file fail: what is read then came from the cache."""

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("an episode file was read")

    monkeypatch.setattr(McapDatasetReader, "_scan", refuse)


def _files_read(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Record the episodes whose files are read."""
    seen: list[str] = []
    scan = McapDatasetReader._scan

    def counted(self: McapDatasetReader, info: object, *args: object, **kw: object) -> object:
        seen.append(info.episode_id)  # type: ignore[attr-defined]
        return scan(self, info, *args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(McapDatasetReader, "_scan", counted)
    return seen


def _craft(path: Path, change: object) -> None:
    """Rewrite the cache with ``change(arrays)`` applied: valid CRCs, same identities."""
    columns = _columns.read_columns(path)
    assert columns is not None
    episodes = [(e, columns.episode_arrays(i)) for i, e in enumerate(columns.entries)]
    episodes = [(e, {n: a.copy() for n, a in arrays.items()}) for e, arrays in episodes]
    change(episodes)  # type: ignore[operator]
    assert _columns.write_columns(path, columns.layout, episodes)


def test_a_read_writes_the_cache_and_the_next_reads_from_it(
    mc: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with open_dataset(mc) as ds:
        first = ds.load_arrays(ALL)
    assert (mc / _columns.NAME).is_file()
    ids = ["ep-0", "ep-1", "ep-2", "ep-3"]
    expected = {n: _expected(mc, n, ids) for n in ALL}
    expected_some = {n: _expected(mc, n, ["ep-3", "ep-1"]) for n in ALL}
    _no_files(monkeypatch)
    with open_dataset(mc) as ds:
        again = ds.load_arrays(ALL)
        some = ds.load_arrays(ALL, ["ep-3", "ep-1"])
        verified = ds.load_arrays(ALL, verify=True)
    assert np.array_equal(again.step_offsets, first.step_offsets)
    for name in ALL:
        assert np.array_equal(first[name], expected[name]), name
        assert np.array_equal(again[name], expected[name]), name
        assert np.array_equal(verified[name], expected[name]), name
        assert again[name].dtype == expected[name].dtype
        assert np.array_equal(some[name], expected_some[name]), name
    assert list(some.step_offsets) == [0, 35, 60]


def test_a_changed_episode_file_is_read_from_the_file(
    mc: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with open_dataset(mc) as ds:
        ds.load_arrays(["actions"])
    os.utime(mc / "episodes" / "ep-2.mcap", ns=(1, 1))  # another identity: stale
    seen = _files_read(monkeypatch)
    with open_dataset(mc) as ds:
        flat = ds.load_arrays(["actions"])
    assert seen == ["ep-2"]
    assert np.array_equal(flat["actions"], _expected(mc, "actions", ds.episode_ids))
    seen.clear()
    with open_dataset(mc) as ds:  # the cache was written anew with it
        ds.load_arrays(["actions"])
    assert seen == []


def test_a_new_episode_is_added_to_the_cache(mc: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    with open_dataset(mc) as ds:
        ds.load_arrays(["actions"])
    with open_writer(mc, "demokit/MountainCarRR-v0") as w:
        w.add_episode(make_episode("ep-9", length=7, seed=9))
    seen = _files_read(monkeypatch)
    with open_dataset(mc) as ds:
        flat = ds.load_arrays(["observations"])
    assert seen == ["ep-9"]
    assert np.array_equal(flat["observations"], _expected(mc, "observations", ds.episode_ids))
    columns = _columns.read_columns(mc)
    assert columns is not None and [e.episode_id for e in columns.entries][-1] == "ep-9"


@pytest.mark.parametrize("verify", [False, True])
def test_crafted_arrays_are_never_served(
    mc: Path, verify: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A cache rewritten with other arrays (valid CRCs, the files' identities) is not used."""
    with open_dataset(mc) as ds:
        ds.load_arrays(["actions"])
        expected = _expected(mc, "actions", list(ds.episode_ids))

    def change(episodes: list) -> None:
        episodes[1][1]["actions"][:] = 7

    _craft(mc, change)
    with open_dataset(mc) as ds:
        report = ds.verify()
    assert report.ok and any("ep-1" in note and _columns.NAME in note for note in report.notes)
    seen = _files_read(monkeypatch)
    with open_dataset(mc) as ds:
        flat = ds.load_arrays(["actions"], verify=verify)
    assert np.array_equal(flat["actions"], expected)
    assert seen == ["ep-1"]
    with open_dataset(mc) as ds:  # the read wrote the cache anew, sound
        assert not any(_columns.NAME in note for note in ds.verify().notes)
        assert np.array_equal(ds.load_arrays(["actions"])["actions"], expected)


def test_a_damaged_file_fails_a_verified_read_even_with_the_cache(mc: Path) -> None:
    with open_dataset(mc) as ds:
        ds.load_arrays(["actions"])
    file = mc / "episodes" / "ep-1.mcap"
    data = bytearray(file.read_bytes())
    data[len(data) // 3] ^= 0xFF
    file.write_bytes(bytes(data))
    # a cache that claims the damaged file as it is now (identity), with the old digest

    def same(episodes: list) -> None:
        e = episodes[1][0]
        new = _columns.identity(str(file))
        assert new is not None
        episodes[1] = (
            _columns.Entry(e.episode_id, e.location, e.checksum, e.length, new, e.digest),
            episodes[1][1],
        )

    _craft(mc, same)
    with open_dataset(mc) as ds, pytest.raises(IntegrityError, match="ep-1"):
        ds.load_arrays(["actions"], verify=True)


def _header(path: Path) -> tuple[dict, bytes]:
    raw = (path / _columns.NAME).read_bytes()
    (hlen,) = struct.unpack_from("<Q", raw, 8)
    return json.loads(raw[20 : 20 + hlen]), raw


def _rewrite_header(path: Path, header: dict) -> None:
    """Write ``header`` in place of the cache's own, with a valid CRC and the same data."""
    _, raw = _header(path)
    (hlen,) = struct.unpack_from("<Q", raw, 8)
    start = 20 + hlen
    start += -start % 64
    data = raw[start:]
    text = json.dumps(header).encode()
    head = _columns.MAGIC + struct.pack("<QI", len(text), zlib.crc32(text)) + text
    head += bytes(-len(head) % 64)
    (path / _columns.NAME).write_bytes(head + data)


CRAFTED = {
    "location outside": lambda h: h["episodes"][0].__setitem__(1, "../../victim.txt"),
    "negative length": lambda h: h["episodes"][0].__setitem__(3, -5),
    "huge length": lambda h: h["episodes"][0].__setitem__(3, 1 << 40),
    "length as text": lambda h: h["episodes"][0].__setitem__(3, "20"),
    "row too short": lambda h: h["episodes"][0].pop(),
    "episode twice": lambda h: h["episodes"].append(h["episodes"][0]),
    "other version": lambda h: h.__setitem__("version", 2),
    "layout not a layout": lambda h: h.__setitem__("layout", '{"observations": ["|O", []]}'),
    "layout deep": lambda h: h.__setitem__("layout", "[" * 200 + "]" * 200),
    "episodes not a list": lambda h: h.__setitem__("episodes", {"a": 1}),
    "data CRC wrong": lambda h: h.__setitem__("data_crc", h["data_crc"] ^ 1),
    "frames": lambda h: h.__setitem__(
        "layout",
        h["layout"].replace('"observations": ["<f4", [2]]', '"observations": ["|u1", [84, 84]]'),
    ),
}


@pytest.mark.parametrize("how", sorted(CRAFTED))
def test_a_crafted_header_is_ignored(mc: Path, how: str, monkeypatch: pytest.MonkeyPatch) -> None:
    with open_dataset(mc) as ds:
        ds.load_arrays(["actions"])
    header, _ = _header(mc)
    CRAFTED[how](header)
    _rewrite_header(mc, header)
    assert _columns.read_columns(mc) is None
    seen = _files_read(monkeypatch)
    with open_dataset(mc) as ds:
        flat = ds.load_arrays(ALL)
        assert ds.verify().ok
    assert sorted(seen) == ["ep-0", "ep-1", "ep-2", "ep-3"]
    for name in ALL:
        assert np.array_equal(flat[name], _expected(mc, name, ds.episode_ids))
    assert _columns.read_columns(mc) is not None  # written anew


BYTES = {
    "empty": lambda raw: b"",
    "torn in the header": lambda raw: raw[:30],
    "torn in the data": lambda raw: raw[: len(raw) // 2],
    "one more byte": lambda raw: raw + b"\x00",
    "a flipped data byte": lambda raw: raw[:-100] + bytes([raw[-100] ^ 1]) + raw[-99:],
    "a flipped header byte": lambda raw: raw[:40] + bytes([raw[40] ^ 1]) + raw[41:],
    "bad magic": lambda raw: b"XXXXXXXX" + raw[8:],
    "header longer than the file": lambda raw: raw[:8] + struct.pack("<Q", 1 << 60) + raw[16:],
}


@pytest.mark.parametrize("how", sorted(BYTES))
def test_a_damaged_or_torn_cache_is_ignored(mc: Path, how: str) -> None:
    """A kill while the cache is written leaves the old one (atomic replace); a torn one
    (written by other means) is ignored."""
    with open_dataset(mc) as ds:
        ds.load_arrays(["actions"])
    file = mc / _columns.NAME
    file.write_bytes(BYTES[how](file.read_bytes()))
    assert _columns.read_columns(mc) is None
    with open_dataset(mc) as ds:
        flat = ds.load_arrays(ALL, verify=True)
    for name in ALL:
        assert np.array_equal(flat[name], _expected(mc, name, ds.episode_ids))


def test_a_link_in_place_of_the_cache_is_not_followed(mc: Path, tmp_path: Path) -> None:
    with open_dataset(mc) as ds:
        ds.load_arrays(["actions"])
    outside = tmp_path / "outside.cache"
    (mc / _columns.NAME).rename(outside)
    (mc / _columns.NAME).symlink_to(outside)
    assert _columns.read_columns(mc) is None
    assert mc / _columns.NAME in foreign_files(mc)


def test_the_cache_and_its_temporary_file_are_demokits(mc: Path) -> None:
    with open_dataset(mc) as ds:
        ds.load_arrays(["actions"])
    (mc / ".columns.cache.abcd1234.tmp").write_bytes(b"cut off")  # left by a killed write
    assert foreign_files(mc) == []


def test_frames_are_never_cached(tmp_path: Path) -> None:
    path = tmp_path / "frames"
    with open_writer(path, "demokit/MountainCarRR-v0", backend="mcap") as w:
        for k in range(2):
            w.add_episode(make_episode(f"ep-{k}", 5, k, obs_shape=(16, 16), obs_dtype="uint8"))
    with open_dataset(path) as ds:
        flat = ds.load_arrays(["observations", "actions"])
    assert not (path / _columns.NAME).exists()
    assert flat["observations"].shape == (12, 16, 16)


def test_a_damaged_episode_is_never_cached(mc: Path) -> None:
    """An episode whose arrays miss their checksum stays out (a plain read still returns it)."""
    rows = (mc / "index.jsonl").read_text().splitlines()
    row = json.loads(rows[2])
    row["checksum"] = "0" * 64
    rows[2] = json.dumps(row)
    (mc / "index.jsonl").write_text("\n".join(rows) + "\n")
    with open_dataset(mc) as ds:
        ds.load_arrays(["actions"])
        with pytest.raises(IntegrityError, match="ep-2"):
            ds.load_arrays(["actions"], verify=True)
    columns = _columns.read_columns(mc)
    assert columns is not None
    assert [e.episode_id for e in columns.entries] == ["ep-0", "ep-1", "ep-3"]


@pytest.mark.parametrize("field", [1, 2])
def test_an_entry_that_disagrees_with_its_index_row_is_not_used(
    mc: Path, field: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Another file name or checksum than the row's: read from the file."""
    with open_dataset(mc) as ds:
        ds.load_arrays(["actions"])
    header, _ = _header(mc)
    header["episodes"][0][field] = header["episodes"][1][field]
    _rewrite_header(mc, header)
    seen = _files_read(monkeypatch)
    with open_dataset(mc) as ds:
        ds.load_arrays(["actions"])
    assert "ep-0" in seen and "ep-2" not in seen
