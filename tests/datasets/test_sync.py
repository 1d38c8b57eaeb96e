"""The background syncer: finished files reach the disk, close waits for it and reports failures."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from demokit.datasets import open_dataset, open_writer
from demokit.datasets.core import _sync
from demokit.datasets.core._sync import Syncer
from demokit.errors import DatasetError
from tests.datasets.conftest import TASK, make_episode, stream_episode


def test_syncer_syncs_removes_and_forgets(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    synced: list[list[int]] = []
    real = _sync._sync_files

    def recording(fds: list[int]) -> None:
        synced.append([os.fstat(fd).st_ino for fd in fds])
        real(fds)

    monkeypatch.setattr(_sync, "_sync_files", recording)
    syncer = Syncer()
    kept, doomed = tmp_path / "kept", tmp_path / "doomed"
    for path in (kept, doomed):
        with open(path, "wb") as f:
            f.write(b"data")
            syncer.add_file(f.fileno(), path)
    syncer.remove(doomed)
    syncer.add_dir(tmp_path)
    syncer.wait()
    assert kept.read_bytes() == b"data" and not doomed.exists()
    assert kept.stat().st_ino in {i for batch in synced for i in batch}
    synced.clear()
    # Forgotten while still queued (the thread is held off by the lock): never synced.
    with open(kept, "ab") as f, syncer._cv:
        syncer._fds.append((os.dup(f.fileno()), kept))
        syncer.forget({kept})
    syncer.wait()
    assert synced == []
    syncer.close()


def test_a_failed_fsync_fails_the_close(
    dataset_path: Path, backend: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    def failing(fds: list[int]) -> None:
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(_sync, "_sync_files", failing)
    w = open_writer(dataset_path, TASK, backend=backend)
    stream_episode(w, make_episode("a", length=5))
    with pytest.raises(DatasetError, match=r"reach the disk.*Input/output error") as err:
        w.close()
    assert "\n" not in str(err.value)
    monkeypatch.undo()
    with open_dataset(dataset_path) as ds:  # what the OS has is readable all the same
        assert ds.episode_ids == ["a"]
    with open_writer(dataset_path, TASK) as w2:  # and the lock was released
        assert w2.episode_ids() == {"a"}


def test_a_taken_descriptor_is_synced_and_closed_by_the_syncer(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    synced: list[int] = []
    closed: list[int] = []
    real_sync, real_close = _sync._sync_files, os.close

    def recording(fds: list[int]) -> None:
        synced.extend(fds)
        real_sync(fds)

    def closing(fd: int) -> None:
        closed.append(fd)
        real_close(fd)

    monkeypatch.setattr(_sync, "_sync_files", recording)
    monkeypatch.setattr(_sync.os, "close", closing)
    syncer = Syncer()
    first, second = tmp_path / "first", tmp_path / "second"
    fd = os.open(first, os.O_WRONLY | os.O_CREAT)
    os.write(fd, b"data")
    with syncer._cv:  # queued twice under one path while the thread waits for the lock
        syncer.add_file(fd, first, take=True)
        again = os.open(first, os.O_WRONLY)
        syncer.add_file(again, first, take=True)  # one fsync covers both: closed at once
        assert closed == [again]
    other = os.open(second, os.O_WRONLY | os.O_CREAT)
    syncer.add_file(other, second)  # not taken: the syncer syncs and closes a duplicate
    syncer.wait()
    assert fd in synced and fd in closed  # the taken descriptor itself
    assert os.fstat(other).st_size == 0  # still open: only its duplicate was closed
    real_close(other)
    syncer.close()


def test_write_all_completes_writes_that_fall_short(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from demokit.datasets.core import _files

    real = os.write
    calls: list[int] = []

    def short(fd: int, data: memoryview) -> int:
        calls.append(len(data))
        return real(fd, data[:6])  # at most 6 bytes a call

    monkeypatch.setattr(_files.os, "write", short)
    parts = [b"header", b"-body-" * 5, b"tail", b""]
    path = tmp_path / "file"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT)
    try:
        _files.write_all(fd, parts)
        _files.write_all(fd, [b"one part"])
    finally:
        os.close(fd)
    assert path.read_bytes() == b"".join(parts) + b"one part"
    assert calls[:3] == [40, 34, 28]  # each call goes on from where the last one stopped

    monkeypatch.setattr(_files.os, "write", lambda fd, data: 0)
    fd = os.open(path, os.O_WRONLY)
    try:
        with pytest.raises(OSError, match="no progress"):
            _files.write_all(fd, [b"x"])
    finally:
        os.close(fd)
