"""Frames of stored episodes, video files, and eval --video."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import imageio.v2 as iio
import numpy as np
import pytest

from demokit.cli import main
from demokit.datasets import open_dataset
from demokit.errors import ConfigError, DatasetError
from demokit.views.frames import EpisodeFrames, frame_indices
from demokit.views.video import VideoConfig, VideoSink, video, write_video


def _mp4_frames(path: Path) -> list[np.ndarray]:
    with iio.get_reader(path, format="FFMPEG") as reader:  # type: ignore[arg-type]
        return [np.asarray(f) for f in reader]


def test_mp4_has_a_frame_per_observation_and_the_view_size(
    mc_dataset: Path, tmp_path: Path
) -> None:
    with open_dataset(mc_dataset) as ds:
        info = ds.episodes[1]
    res = video(VideoConfig(mc_dataset, info.episode_id, tmp_path / "a.mp4"))
    frames = _mp4_frames(res.path)
    assert res.frames == info.length + 1 == len(frames)
    assert frames[0].shape == (428, 600, 3) and res.size == (600, 428)
    assert res.fps == 30.0 and res.method == "stored state"


def test_gif_keeps_every_nth_frame_and_scales(mc_dataset: Path, tmp_path: Path) -> None:
    with open_dataset(mc_dataset) as ds:
        info = ds.episodes[0]
    cfg = VideoConfig(mc_dataset, info.episode_id, tmp_path / "a.gif", every=10, scale=0.5)
    res = video(cfg)
    gif = iio.mimread(res.path)
    assert len(gif) == res.frames == len(frame_indices(info.length, 10))
    assert gif[0].shape[:2] == (214, 300)
    assert res.fps == pytest.approx(3.0)


def test_pinball_frames_are_the_stored_frames(pinball_dataset: Path) -> None:
    with open_dataset(pinball_dataset) as ds:
        ep = ds.load_episode("ep-000000")
    with EpisodeFrames(ep) as frames:
        assert frames.count == 13 and frames.method == "stored frames"
        for t in (0, 5, 12):
            assert np.array_equal(frames.rgb(t)[::3, ::3], ep.observations[t])
        with pytest.raises(IndexError):
            frames.rgb(13)


def test_hopper_stored_state_matches_re_simulation(hopper_dataset: Path) -> None:
    with open_dataset(hopper_dataset) as ds:
        ep = ds.load_episode(ds.episode_ids[0])
    with EpisodeFrames(ep) as stored:
        assert stored.method == "stored state"
        qpos = stored.state.qpos.copy()  # type: ignore[attr-defined]
        image = stored.rgb(ep.length)
    channels = {k: v for k, v in ep.channels.items() if k != "x_position"}
    old = dataclasses.replace(ep, channels=channels)
    with EpisodeFrames(old) as resim:
        assert resim.method == "re-simulated"
        np.testing.assert_allclose(resim.state.qpos, qpos, atol=1e-12)  # type: ignore[attr-defined]
        assert np.array_equal(resim.rgb(ep.length), image)
    actions = np.array(ep.actions, copy=True)
    actions[3] = -actions[3] if np.any(actions[3]) else 1.0
    with pytest.raises(DatasetError, match="step 4"):
        EpisodeFrames(dataclasses.replace(old, actions=actions))
    with pytest.raises(DatasetError, match="x_position channel or a seed"):
        EpisodeFrames(old.with_metadata(seed=None))


def test_sink_leaves_nothing_on_failure(tmp_path: Path) -> None:
    target = tmp_path / "v.mp4"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError), VideoSink(target, 10) as sink:
        sink.append(np.zeros((8, 8, 3), np.uint8))
        raise RuntimeError("interrupted")
    assert target.read_bytes() == b"old" and sorted(tmp_path.iterdir()) == [target]
    with pytest.raises(ConfigError, match="at least one frame"):
        write_video([], tmp_path / "e.gif", 10)
    with pytest.raises(ConfigError, match=r"\.mp4 or \.gif"):
        VideoSink(tmp_path / "v.avi", 10)
    with pytest.raises(ConfigError, match="frame rate"):
        VideoSink(tmp_path / "v.mp4", 0)
    assert sorted(tmp_path.iterdir()) == [target]


def test_video_command_and_its_errors(
    mc_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "ep.mp4"
    assert main(["video", str(mc_dataset), "--episode", "ep-000002", "--out", str(out)]) == 0
    assert "frames of 600x428" in capsys.readouterr().out and out.is_file()
    for argv, words in (
        (["--episode", "ep-9", "--out", str(out)], "ep-9"),
        (["--episode", "ep-000002", "--out", str(tmp_path / "a.avi")], ".mp4 or .gif"),
        (["--episode", "ep-000002", "--out", str(out), "--every", "0"], "--every"),
    ):
        assert main(["video", str(mc_dataset), *argv]) == 1
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and "\n" not in err and words in err


def test_eval_writes_one_video_per_episode(
    mc_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from demokit.training.fit import FitConfig, fit

    [fitted] = fit(FitConfig(mc_dataset, qs=[1.0], out=tmp_path, steps=20, progress=False))
    policy = fitted.path
    videos = tmp_path / "videos"
    argv = ["eval", str(policy), "--episodes", "2", "--max-steps", "15", "--video", str(videos)]
    assert main(argv) == 0
    files = sorted(p.name for p in videos.iterdir())
    assert files == [f"{policy.stem}-seed100000.mp4", f"{policy.stem}-seed100001.mp4"]
    for f in files:
        frames = _mp4_frames(videos / f)
        assert len(frames) == 16 and frames[0].shape == (428, 600, 3)


def test_hopper_frames_drawn_with_a_shared_simulator_are_the_same(hopper_dataset: Path) -> None:
    from demokit.views.frames import Simulators

    with open_dataset(hopper_dataset) as ds:
        episodes = [ds.load_episode(e) for e in ds.episode_ids]
    alone = []
    for ep in episodes:
        with EpisodeFrames(ep) as frames:
            alone.append(frames.rgb(ep.length // 2))
    with Simulators() as sims:
        for ep, expected in zip(episodes[::-1], alone[::-1], strict=True):
            with EpisodeFrames(ep, simulators=sims) as frames:
                assert np.array_equal(frames.rgb(ep.length // 2), expected)
        assert len(sims._envs) == 1
