"""The background syncer: finished files reach the disk, close waits for it and reports failures."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from demokit.datasets import _sync, open_dataset, open_writer
from demokit.datasets._sync import Syncer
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
