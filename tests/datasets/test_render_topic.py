"""The ``/render`` topic of mcap episode files: ``record --render`` and ``convert --render``.

The files are read back with the ``mcap`` package's reader and the messages
decoded with protobuf from the schema stored in the file (not with demokit's
own parse); the images are decoded by ``demokit.datasets.core._images`` only.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from demokit.cli import main
from demokit.datasets import open_dataset, open_writer
from demokit.datasets.core._images import decode_image
from demokit.datasets.core.schema import Episode
from demokit.datasets.mcap._records import RENDER_TOPIC
from demokit.datasets.mcap._scanner import rendered_frames

from .conftest import make_episode, stream_episode

pytest.importorskip("pygame")
pytest.importorskip("PIL.Image")

from demokit.views.frames import EpisodeFrames
from demokit.views.topic import TopicRenderers, encode_png

#: A steady clock, so a recording made twice stores the same times (and checksums).
NOW = 1_700_000_000.0
ARRAYS = ("observations", "actions", "proxy_rewards", "true_rewards", "terminated", "timestamps")


def _task_ready(task: str) -> None:
    if task == "hopper-rr":
        pytest.importorskip("mujoco")


def _record(out: Path, task: str, *extra: str) -> None:
    args = ["record", task, "--agent", "scripted", "--episodes", "2", "--seed", "5"]
    assert main([*args, "--max-steps", "60", "--out", str(out), *extra]) == 0


def _read_topic(path: Path) -> list[dict[str, Any]]:
    """Every message of every topic of an mcap file, read with the mcap package."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.reader import make_reader

    out: list[dict[str, Any]] = []
    classes: dict[int, Any] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            row: dict[str, Any] = {
                "topic": channel.topic,
                "schema": schema.name if schema else None,
                "encoding": channel.message_encoding,
                "log_time": message.log_time,
            }
            if channel.topic == RENDER_TOPIC and schema is not None:
                if schema.id not in classes:
                    pool = descriptor_pool.DescriptorPool()
                    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                    for fd in fds.file:
                        pool.Add(fd)
                    desc = pool.FindMessageTypeByName(schema.name)
                    classes[schema.id] = message_factory.GetMessageClass(desc)
                row["message"] = classes[schema.id].FromString(message.data)
            out.append(row)
    return out


def _check_file(path: Path, episode: Episode) -> list[np.ndarray]:
    """Assert the file's /render topic has one frame per observation, each at its step's time;
    returns the frames decoded."""
    rows = _read_topic(path)
    render = [r for r in rows if r["topic"] == RENDER_TOPIC]
    steps = [r for r in rows if r["topic"] == "/step"]
    assert len(render) == episode.length + 1 and len(steps) == episode.length
    assert {r["schema"] for r in render} == {"foxglove.CompressedImage"}
    assert {r["encoding"] for r in render} == {"protobuf"}
    # frame t >= 1 shows the state after step t: it carries that step's log time
    assert [r["log_time"] for r in render[1:]] == [r["log_time"] for r in steps]
    with EpisodeFrames(episode) as drawn:
        height, width = drawn.size[1], drawn.size[0]
        frames = []
        for r in render:
            msg = r["message"]
            assert msg.format == "png" and msg.frame_id == "render"
            frames.append(decode_image(msg.data, ["PNG"], (height, width, 3)))
        # the frames are what `demokit video` draws (PNG keeps them exactly)
        for t in sorted({0, 1, episode.length // 2, episode.length}):
            np.testing.assert_array_equal(frames[t], drawn.rgb(t))
    return frames


def _same_dataset(a: Path, b: Path) -> None:
    with open_dataset(a) as da, open_dataset(b) as db:
        assert [e.checksum for e in da.episodes] == [e.checksum for e in db.episodes]
        assert da.fingerprint() == db.fingerprint()
        fa, fb = da.load_arrays(ARRAYS, verify=True), db.load_arrays(ARRAYS, verify=True)
        for name in ARRAYS:
            np.testing.assert_array_equal(fa.arrays[name], fb.arrays[name])


@pytest.mark.parametrize("task", ["mountaincar-rr", "hopper-rr"])
def test_record_render_adds_a_topic_and_changes_no_array(
    tmp_path: Path, task: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    _task_ready(task)
    monkeypatch.setattr(time, "time", lambda: NOW)
    plain, rendered = tmp_path / "plain", tmp_path / "rendered"
    _record(plain, task)
    _record(rendered, task, "--render")
    _same_dataset(plain, rendered)
    assert main(["verify", str(rendered)]) == 0
    with open_dataset(rendered) as ds:
        for info in ds.episodes:
            episode = ds.load_episode(info.episode_id)
            file = rendered / "episodes" / info.location
            frames = _check_file(file, episode)
            # demokit's own reader of the topic gives the same frames
            back = rendered_frames(file)
            assert len(back) == len(frames)
            np.testing.assert_array_equal(back[-1][1], frames[-1])
    with open_dataset(plain) as ds:
        file = plain / "episodes" / ds.episodes[0].location
        assert RENDER_TOPIC not in {r["topic"] for r in _read_topic(file)}


def test_convert_render_from_hdf5(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(time, "time", lambda: NOW)
    src = tmp_path / "demos.h5"
    _record(src, "mountaincar-rr")
    rendered, plain = tmp_path / "rendered", tmp_path / "plain"
    assert main(["convert", str(src), str(rendered), "--render"]) == 0
    assert main(["convert", str(src), str(plain)]) == 0
    _same_dataset(src, rendered)
    _same_dataset(plain, rendered)
    assert main(["verify", str(rendered)]) == 0
    with open_dataset(rendered) as ds:
        for info in ds.episodes:
            _check_file(rendered / "episodes" / info.location, ds.load_episode(info.episode_id))


def test_frames_drawn_batch_by_batch_match_the_whole_episode(tmp_path: Path) -> None:
    """A streamed episode is drawn a batch at a time: every frame is still the right one."""
    episode = make_episode("ep-000000", length=40, seed=3)
    task = episode.metadata.task_id
    with TopicRenderers(task) as render, open_writer(tmp_path / "d", task, render=render) as w:
        stream_episode(w, episode, flush_every=7)
    with open_dataset(tmp_path / "d") as ds:
        stored = ds.load_episode("ep-000000")
        frames = _check_file(tmp_path / "d" / "episodes" / ds.episodes[0].location, stored)
    with EpisodeFrames(stored) as drawn:
        for t, frame in enumerate(frames):
            np.testing.assert_array_equal(frame, drawn.rgb(t))


def test_hopper_frames_drawn_batch_by_batch(tmp_path: Path) -> None:
    pytest.importorskip("mujoco")
    src = tmp_path / "src"
    _record(src, "hopper-rr")
    with open_dataset(src) as ds:
        episode = ds.load_episode(ds.episode_ids[0])
    out = tmp_path / "d"
    task = episode.metadata.task_id
    with TopicRenderers(task) as render, open_writer(out, task, render=render) as writer:
        stream_episode(writer, episode, flush_every=9)
    with open_dataset(out) as ds:
        frames = _check_file(out / "episodes" / ds.episodes[0].location, episode)
    with EpisodeFrames(episode) as drawn:
        for t in range(0, len(frames), 4):
            np.testing.assert_array_equal(frames[t], drawn.rgb(t))


class _Crafted:
    """A renderer whose frames are what a test says (to craft damaged topics)."""

    image_format = "png"

    def __init__(self, make: Any) -> None:
        self._make = make
        self._k = 0

    def frames(self, arrays: Any) -> list[bytes]:
        n = (0 if arrays is None else len(arrays["actions"])) + (0 if self._k else 1)
        out = [self._make(self._k + i) for i in range(n)]
        self._k += n
        return out

    def close(self) -> None:
        pass


def _png(width: int, height: int) -> bytes:
    rng = np.random.default_rng(width)
    return encode_png(rng.integers(0, 256, (height, width, 3), dtype=np.uint8))


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (lambda k: b"%!PS-Adobe-3.0 EPSF-3.0\n" + bytes(64), "PostScript (EPS) bytes"),
        (lambda k: _png(16, 12) if k < 5 else _png(12, 16), "a 16x12 image"),
        (lambda k: _png(16, 12)[: 300 if k == 0 else None], "decodable PNG"),
        (lambda k: b"", "Expected image bytes"),
    ],
    ids=["eps", "other-size", "cut-png", "no-image"],
)
def test_verify_reports_a_damaged_render_topic_and_reads_the_arrays(
    tmp_path: Path, make: Any, expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    episode = make_episode("ep-000000", length=12, seed=1)
    out = tmp_path / "d"
    with open_writer(out, episode.metadata.task_id, render=lambda m, o: _Crafted(make)) as w:
        w.add_episode(episode)
    with open_dataset(out) as ds:
        report = ds.verify()
        problems = [p for p in report.problems if p.kind == "render"]
        assert len(problems) == 1 and expected in problems[0].message
        assert "\n" not in problems[0].message
        # the arrays are read as ever: the topic is not theirs
        np.testing.assert_array_equal(
            ds.load_arrays(["actions"]).arrays["actions"], episode.actions
        )
        assert ds.load_episode("ep-000000").checksum() == episode.checksum()
    assert main(["verify", str(out)]) == 1
    captured = capsys.readouterr()
    assert expected in captured.out + captured.err and "Traceback" not in captured.err


def test_render_refused_where_it_cannot_apply(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = ["record", "mountaincar-rr", "--agent", "scripted", "--render"]
    assert main([*args, "--out", str(tmp_path / "x.h5")]) == 1
    assert "--render" in capsys.readouterr().err
    assert not (tmp_path / "x.h5").exists()
    pytest.importorskip("ale_py")
    assert main(["record", "pinball-rr", "--agent", "scripted", "--render",
                 "--out", str(tmp_path / "p")]) == 1  # fmt: skip
    err = capsys.readouterr().err
    assert "foxglove.RawImage" in err and "Traceback" not in err


def test_convert_render_to_hdf5_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "src"
    with open_writer(src, make_episode("e").metadata.task_id) as writer:
        writer.add_episode(make_episode("ep-000000", length=5))
    assert main(["convert", str(src), str(tmp_path / "out.h5"), "--render"]) == 1
    err = capsys.readouterr().err
    assert "mcap destination" in err and "Traceback" not in err
    assert not (tmp_path / "out.h5").exists()


def test_human_session_with_render(tmp_path: Path) -> None:
    """The recorder's window and the topic's drawing share the process: both work."""
    from demokit.recorder.record import RecordConfig, record

    out = tmp_path / "human"
    cfg = RecordConfig(
        task="mountaincar-rr", out=out, fps=0, max_steps=5, countdown=1e-3, render=True
    )
    record(cfg)
    assert main(["verify", str(out)]) == 0
    with open_dataset(out) as ds:
        info = ds.episodes[0]
        _check_file(out / "episodes" / info.location, ds.load_episode(info.episode_id))


def test_compressed_image_messages_match_protobuf() -> None:
    """demokit's encoding parses with protobuf, and protobuf's own encoding parses back."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    from demokit.datasets.mcap._protobuf import (
        compressed_image_schema,
        compressed_images,
        parse_compressed_image,
    )
    from demokit.errors import DatasetError

    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(compressed_image_schema()).file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.CompressedImage"))
    image = _png(16, 12)
    (ours,) = compressed_images([image], "png", np.array([1_700_000_000.25]), "render")
    msg = cls.FromString(ours)
    assert (msg.data, msg.format, msg.frame_id) == (image, "png", "render")
    assert (msg.timestamp.seconds, msg.timestamp.nanos) == (1_700_000_000, 250_000_000)
    theirs = cls(data=image, format="png", frame_id="x")
    theirs.timestamp.seconds, theirs.timestamp.nanos = 12, 500
    assert parse_compressed_image(theirs.SerializeToString()) == ("png", image, 12 + 500e-9)
    with pytest.raises(DatasetError, match="cut off"):
        parse_compressed_image(ours[:-10])
    with pytest.raises(DatasetError, match="format png or jpeg"):
        parse_compressed_image(cls(data=image, format="gif").SerializeToString())
