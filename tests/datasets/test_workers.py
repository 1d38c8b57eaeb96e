"""The store's writers: frames written by a child process, the rest by a thread.

Both must store exactly the same episode; the child must follow the recorder
(discard, errors, Ctrl-C) and leave a salvageable file when either side dies.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path
from typing import Any

import pytest

from demokit.datasets import Episode, _workers, open_dataset, open_writer
from demokit.datasets._journal import JournalSink
from demokit.datasets._layout import BufferedEpisodeWriter
from demokit.datasets._mcapfile import McapEpisodeSink
from demokit.datasets.api import DatasetWriter
from demokit.errors import DatasetError
from tests.datasets.conftest import TASK, assert_episodes_equal, make_episode, stream_episode

pytestmark = pytest.mark.skipif(not _workers.PROCESS_WORKERS, reason="needs os.fork (Linux)")

#: Frames just over the size the child process takes.
FRAME = {"obs_shape": (96, 64, 3), "obs_dtype": "uint8"}


def _path(tmp_path: Path, backend: str, name: str = "data") -> Path:
    return tmp_path / (f"{name}.h5" if backend == "hdf5" else name)


def _step(w: BufferedEpisodeWriter, ep: Episode, t: int) -> None:
    w.step(
        ep.actions[t], ep.observations[t + 1], float(ep.proxy_rewards[t]),
        float(ep.true_rewards[t]), bool(ep.terminated[t]), bool(ep.truncated[t]),
        channels={k: v[t] for k, v in ep.channels.items()}, timestamp=float(ep.timestamps[t]),
    )  # fmt: skip


def _open_frames_episode(
    writer: DatasetWriter, steps: int = 5
) -> tuple[Episode, BufferedEpisodeWriter]:
    """Begin a 40-step frames episode and play its first ``steps`` steps."""
    ep = make_episode("frames", length=40, **FRAME)  # type: ignore[arg-type]
    w = writer.begin_episode(ep.metadata, ep.observations[0])
    assert isinstance(w, BufferedEpisodeWriter)
    for t in range(steps):
        _step(w, ep, t)
    return ep, w


def _child_pid(w: BufferedEpisodeWriter) -> int:
    worker = w._worker
    assert isinstance(worker, _workers.ProcessWorker)
    return worker._pid


def _reaped(pid: int) -> bool:
    try:
        os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:
        return True
    return False


def test_frames_go_to_a_child_and_low_dim_steps_stay_on_a_thread() -> None:
    assert _workers.use_process(96 * 64 * 3)
    assert not _workers.use_process(11 * 4)


def test_child_and_thread_store_the_same_episode(
    tmp_path: Path, backend: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("demokit.datasets._layout.FLUSH_INTERVAL_S", 0.0)  # many batches
    ep = make_episode("e", length=120, seed=3, **FRAME)  # type: ignore[arg-type]
    infos = []
    for worker, allowed in (("process", True), ("thread", False)):
        monkeypatch.setattr(_workers, "PROCESS_WORKERS", allowed)
        path = _path(tmp_path, backend, worker)
        with open_writer(path, TASK, backend=backend) as w:
            infos.append(stream_episode(w, ep))
        with open_dataset(path) as ds:
            assert ds.verify().ok
            assert_episodes_equal(ds.load_episode("e"), ep)
    assert infos[0] == infos[1]
    assert infos[0].checksum == ep.checksum()


def test_discard_removes_the_episode_and_reaps_the_child(tmp_path: Path, backend: str) -> None:
    path = _path(tmp_path, backend)
    with open_writer(path, TASK, backend=backend) as writer:
        _, w = _open_frames_episode(writer)
        w.flush()
        pid = _child_pid(w)
        w.discard()
        assert _reaped(pid)
        assert len(writer.episode_ids()) == 0
    with open_dataset(path) as ds:
        assert len(ds) == 0 and ds.verify().ok


def test_a_write_error_in_the_child_reaches_the_recorder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def full(self: McapEpisodeSink, layout: object, arrays: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(McapEpisodeSink, "write_steps", full)  # the child inherits it
    with open_writer(tmp_path / "data", TASK) as writer:
        _, w = _open_frames_episode(writer)
        pid = _child_pid(w)
        with pytest.raises(DatasetError, match=r"No space left on device.*free disk space"):
            w.flush()
        w.discard()
        assert _reaped(pid)


@pytest.mark.parametrize("in_process", [True, False], ids=["process", "thread"])
def test_a_write_error_while_closing_keeps_the_file_for_salvage(
    tmp_path: Path, backend: str, in_process: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    sink = JournalSink if backend == "hdf5" else McapEpisodeSink

    def full(self: Any, info: object) -> None:
        raise OSError(28, "No space left on device", str(self.path))

    monkeypatch.setattr(_workers, "PROCESS_WORKERS", in_process)
    monkeypatch.setattr(sink, "finish", full)
    path = _path(tmp_path, backend)
    with open_writer(path, TASK, backend=backend) as writer:
        _, w = _open_frames_episode(writer, steps=40)
        pid = _child_pid(w) if in_process else 0
        with pytest.raises(DatasetError, match=r"No space left on device.*salvaged"):
            w.finish()
        assert not in_process or _reaped(pid)
    monkeypatch.undo()
    with open_writer(path, TASK) as writer:  # the next writer salvages what was written
        assert [r.outcome for r in writer.recovered] == ["salvaged"]
    with open_dataset(path) as ds:
        assert [i.length for i in ds.episodes] == [40] and ds.verify().ok


def test_a_killed_child_is_reported_and_the_dataset_stays_usable(tmp_path: Path) -> None:
    path = tmp_path / "data"
    with open_writer(path, TASK) as writer:
        stream_episode(writer, make_episode("kept", length=30, **FRAME))  # type: ignore[arg-type]
        ep, w = _open_frames_episode(writer)
        w.flush()
        pid = _child_pid(w)
        os.kill(pid, signal.SIGKILL)
        _step(w, ep, 5)
        with pytest.raises(DatasetError, match="died"):
            w.flush()
        assert _reaped(pid)
        w.discard()
    with open_dataset(path) as ds:
        assert ds.episode_ids == ["kept"] and ds.verify().ok


def test_the_child_ignores_ctrl_c(tmp_path: Path) -> None:
    with open_writer(tmp_path / "data", TASK) as writer:
        ep, w = _open_frames_episode(writer, steps=40)
        pid = _child_pid(w)
        os.kill(pid, signal.SIGINT)  # a terminal sends it to the whole process group
        time.sleep(0.05)
        m = ep.metadata
        info = w.finish(status=m.status, end_time=m.end_time, achieved_fps=m.achieved_fps)
    assert info.length == 40 and info.checksum == ep.checksum()
    assert _reaped(pid)


def test_no_fork_falls_back_to_a_thread(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    def no_fork() -> int:
        raise BlockingIOError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(_workers.os, "fork", no_fork)
    ep = make_episode("e", length=30, **FRAME)  # type: ignore[arg-type]
    with open_writer(tmp_path / "data", TASK) as writer:
        info = stream_episode(writer, ep)
    assert info.checksum == ep.checksum()
    assert "no writer process" in caplog.text
    assert signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, set())  # Ctrl-C works
