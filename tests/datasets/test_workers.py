"""The store's episode writer: one background thread of the recording process.

It must store exactly the episode streamed into it, report write errors to
the recorder, leave a salvageable file when closing fails, and never start a
process (forking a process that runs threads can deadlock the child).
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import Any

import pytest

from demokit.datasets import Episode, open_dataset, open_writer
from demokit.datasets.core._streaming import BufferedEpisodeWriter
from demokit.datasets.core.api import DatasetWriter
from demokit.datasets.hdf5._journal import JournalSink
from demokit.datasets.mcap._filewriter import McapEpisodeSink
from demokit.errors import DatasetError
from tests.datasets.conftest import TASK, assert_episodes_equal, make_episode, stream_episode

#: Frames, the largest steps the store writes.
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


def _episode_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("demokit-episode")]


def test_frames_are_written_without_starting_a_process(
    tmp_path: Path, backend: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_process(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("the episode writer started a process")

    monkeypatch.setattr(os, "fork", no_process)
    monkeypatch.setattr("multiprocessing.process.BaseProcess.start", no_process)
    monkeypatch.setattr("demokit.datasets.core._streaming.FLUSH_INTERVAL_S", 0.0)  # many batches
    ep = make_episode("e", length=120, seed=3, **FRAME)  # type: ignore[arg-type]
    path = _path(tmp_path, backend)
    with open_writer(path, TASK, backend=backend) as w:
        info = stream_episode(w, ep)
    assert info.checksum == ep.checksum()
    assert not _episode_threads()  # the writer's threads end with the episode
    with open_dataset(path) as ds:
        assert ds.verify().ok
        assert_episodes_equal(ds.load_episode("e"), ep)


def test_discard_removes_the_episode_and_stops_its_thread(
    tmp_path: Path, backend: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("demokit.datasets.core._streaming.FLUSH_INTERVAL_S", 0.0)  # a batch a step
    path = _path(tmp_path, backend)
    with open_writer(path, TASK, backend=backend) as writer:
        _, w = _open_frames_episode(writer)
        assert _episode_threads()
        w.discard()
        assert not _episode_threads()
        assert len(writer.episode_ids()) == 0
    with open_dataset(path) as ds:
        assert len(ds) == 0 and ds.verify().ok


def test_a_write_error_reaches_the_recorder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def full(self: McapEpisodeSink, layout: object, arrays: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(McapEpisodeSink, "write_steps", full)
    with open_writer(tmp_path / "data", TASK) as writer:
        _, w = _open_frames_episode(writer)
        with pytest.raises(DatasetError, match=r"No space left on device.*free disk space"):
            w.flush()
        w.discard()
        assert len(writer.episode_ids()) == 0


def test_a_write_error_while_closing_keeps_the_file_for_salvage(
    tmp_path: Path, backend: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    sink = JournalSink if backend == "hdf5" else McapEpisodeSink

    def full(self: Any, info: object) -> None:
        raise OSError(28, "No space left on device", str(self.path))

    monkeypatch.setattr(sink, "finish", full)
    path = _path(tmp_path, backend)
    with open_writer(path, TASK, backend=backend) as writer:
        _, w = _open_frames_episode(writer, steps=40)
        with pytest.raises(DatasetError, match=r"No space left on device.*salvaged"):
            w.finish()
    monkeypatch.undo()
    with open_writer(path, TASK) as writer:  # the next writer salvages what was written
        assert [r.outcome for r in writer.recovered] == ["salvaged"]
    with open_dataset(path) as ds:
        assert [i.length for i in ds.episodes] == [40] and ds.verify().ok
