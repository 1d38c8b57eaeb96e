"""``demokit record`` end to end: scripted datasets that ``stats`` and ``verify`` accept; kills."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from demokit.cli import main
from demokit.datasets import Episode, open_dataset
from demokit.envs import resolve_task
from demokit.recorder.record import RecordConfig, record

ROOT = Path(__file__).resolve().parents[2]
TASKS = ("mountaincar-rr", "hopper-rr", "pinball-rr")


@pytest.mark.parametrize("fmt", ["mcap", "hdf5"])
@pytest.mark.parametrize("task", TASKS)
def test_scripted_record_then_stats_and_verify(
    tmp_path: Path, task: str, fmt: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / (f"{task}.h5" if fmt == "hdf5" else task)
    cap = ["--max-steps", "150"] if task == "pinball-rr" else []
    args = ["record", task, "--agent", "scripted", "--episodes", "2", "--out", str(out)]
    assert main([*args, "--format", fmt, *cap]) == 0
    assert "session: 2 episodes kept (2 complete" in capsys.readouterr().out
    assert main(["stats", str(out)]) == 0
    stats = capsys.readouterr().out
    assert "episodes   2" in stats and "scripted:" in stats
    assert main(["verify", str(out)]) == 0
    with open_dataset(out) as ds:
        assert ds.backend == fmt and len(ds) == 2
        assert [e.metadata.seed for e in ds.episodes] == [0, 1]
        spec = resolve_task(task)
        for ep in ds.iter_episodes():
            proxy, true = spec.recompute_rewards(
                ep.channels, ep.terminated, ep.truncated, ep.metadata.task_kwargs
            )
            np.testing.assert_allclose(proxy, ep.proxy_rewards)
            np.testing.assert_allclose(true, ep.true_rewards)
            assert ep.metadata.operator.startswith("scripted:")
            assert ep.metadata.reward_version == spec.reward_version
    # appending to the same dataset continues the ids
    assert main([*args, "--format", fmt, "--episodes", "1", *cap]) == 0
    with open_dataset(out) as ds:
        assert len(ds) == 3


def test_record_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["record", "no-such-task", "--agent", "scripted"]) == 1
    assert "valid names" in capsys.readouterr().err
    bad = tmp_path / "keys.toml"
    bad.write_text('[actions]\nleft = "nokey"\n')
    args = ["record", "mountaincar-rr", "--keymap", str(bad), "--out", str(tmp_path / "x")]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "'nokey'" in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()  # nothing half-written
    assert main(["record", "hopper-rr", "--agent", "scripted", "--skill", "2"]) == 1
    assert main(["record", "hopper-rr", "--agent", "robot"]) == 1
    out = tmp_path / "mc"
    assert main(["record", "mountaincar-rr", "--agent", "scripted", "--out", str(out)]) == 0
    assert main(["record", "hopper-rr", "--agent", "scripted", "--out", str(out)]) == 1
    assert "task" in capsys.readouterr().err.lower()


def test_record_appends_to_a_suffixless_hdf5_dataset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A dataset's backend comes from the dataset itself, as open_writer finds it."""
    src, dst = tmp_path / "mc", tmp_path / "converted"
    args = ["record", "mountaincar-rr", "--agent", "scripted", "--episodes", "1"]
    assert main([*args, "--out", str(src)]) == 0
    assert main(["convert", str(src), str(dst), "--format", "hdf5"]) == 0
    assert dst.is_file()  # no suffix, yet an hdf5 file
    for extra in ([], ["--format", "hdf5"]):
        assert main([*args, "--out", str(dst), *extra]) == 0
    assert "(hdf5)" in capsys.readouterr().out
    with open_dataset(dst) as ds:
        assert ds.backend == "hdf5" and len(ds) == 3
    assert main([*args, "--out", str(dst), "--format", "mcap"]) == 1
    err = capsys.readouterr().err
    assert "got a hdf5 dataset" in err and "drop --format" in err
    with open_dataset(dst) as ds:
        assert len(ds) == 3


def test_default_out_path_and_fps(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    cfg = RecordConfig(task="HopperRR", agent="scripted", format="hdf5")
    assert cfg.out_path() == tmp_path / "hopper-rr-demos.h5"
    assert RecordConfig(task="pinball-rr").resolved_fps() == 60.0
    assert RecordConfig(task="pinball-rr", fps=0).resolved_fps() is None
    pinball = RecordConfig(task="pinball-rr", agent="scripted").resolved_task_kwargs()
    assert pinball["max_num_frames_per_episode"] == 3000
    assert RecordConfig(task="mountaincar-rr", max_steps=500).resolved_task_kwargs() == {
        "time_limit": 200
    }


#: Per task: the options of the killed recording, the channel compared with a clean run.
KILLED = {
    "mountaincar-rr": (["--fps", "500"], {}, "position"),
    # frames; short episodes so several finish
    "pinball-rr": (["--fps", "0", "--max-steps", "150"], {"max_steps": 150}, "ball_x"),
}


def _spawn(out: Path, fmt: str, task: str) -> subprocess.Popen[str]:
    args = ["record", task, "--agent", "scripted", "--episodes", "500", *KILLED[task][0]]
    return subprocess.Popen(
        [sys.executable, "-m", "demokit", *args, "--out", str(out), "--format", fmt,
         "--seed", "5"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def _wait_for_episodes(out: Path, n: int, proc: subprocess.Popen[str]) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        if out.exists():
            try:
                with open_dataset(out) as ds:
                    if len([e for e in ds.episodes if e.metadata.status == "complete"]) >= n:
                        return
            except Exception:  # the dataset is being created
                pass
        time.sleep(0.05)
    raise AssertionError(f"no {n} episodes within 60 s")


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["mcap", "hdf5"])
@pytest.mark.parametrize("task", sorted(KILLED))
def test_sigkill_keeps_every_completed_episode(tmp_path: Path, fmt: str, task: str) -> None:
    rng = random.Random(f"{task}-{fmt}")
    out = tmp_path / ("data.h5" if fmt == "hdf5" else "data")
    for _ in range(2):  # kill, then kill again while appending
        proc = _spawn(out, fmt, task)
        with open_dataset(out) if out.exists() else _nullctx() as ds:
            before = len(ds) if ds is not None else 0
        _wait_for_episodes(out, before + 1, proc)
        time.sleep(rng.uniform(0.0, 0.6))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
        assert proc.returncode == -signal.SIGKILL
    with open_dataset(out) as ds:
        complete = [e for e in ds.episodes if e.metadata.status == "complete"]
        assert len(complete) >= 2
        assert all(e.metadata.status in ("complete", "salvaged") for e in ds.episodes)
        assert all(p.kind in ("interrupted", "unreadable") for p in ds.verify().problems)
        episodes = {e.episode_id: ds.load_episode(e.episode_id) for e in complete}

    # each completed episode is exactly what the same run records without a kill
    def position(ep: Episode) -> int:
        return int(ep.metadata.extra["episode_in_session"])

    n = max(position(ep) for ep in episodes.values()) + 1
    ref_out = tmp_path / ("ref.h5" if fmt == "hdf5" else "ref")
    _, options, channel = KILLED[task]
    record(RecordConfig(task=task, agent="scripted", episodes=n, seed=5, out=ref_out, **options))
    with open_dataset(ref_out) as ref:
        want = [ref.load_episode(eid) for eid in ref.episode_ids]
    for ep in episodes.values():
        w = want[position(ep)]
        assert ep.metadata.seed == w.metadata.seed
        np.testing.assert_array_equal(ep.actions, w.actions)
        np.testing.assert_array_equal(ep.observations, w.observations)
        np.testing.assert_array_equal(ep.proxy_rewards, w.proxy_rewards)
        np.testing.assert_array_equal(ep.channels[channel], w.channels[channel])
    for ep in episodes.values():  # every kept step is whole and consistent
        spec = resolve_task(task)
        proxy, _ = spec.recompute_rewards(ep.channels, ep.terminated, ep.truncated, {})
        np.testing.assert_allclose(proxy, ep.proxy_rewards)
        assert ep.terminated[-1] or ep.truncated[-1]
    # recording again recovers the interrupted episode; then verify passes
    again = ["record", task, "--agent", "scripted", "--out", str(out), *KILLED[task][0]]
    assert main(again) == 0
    assert main(["verify", str(out)]) == 0


class _nullctx:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def test_no_display_is_a_one_line_error_and_writes_nothing(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["SDL_VIDEODRIVER"] = "x11"
    out = tmp_path / "mc"
    proc = subprocess.run(
        [sys.executable, "-m", "demokit", "record", "mountaincar-rr", "--out", str(out)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 1
    assert "--agent scripted" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


def test_sdl_falling_back_to_an_invisible_window_is_refused(tmp_path: Path) -> None:
    # No display and no driver asked for: SDL would open an "offscreen" window nobody sees.
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env.pop("SDL_VIDEODRIVER", None)
    out = tmp_path / "mc"
    proc = subprocess.run(
        [sys.executable, "-m", "demokit", "record", "mountaincar-rr", "--out", str(out)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 1
    assert "--agent scripted" in proc.stderr and "Traceback" not in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize("fmt", ["mcap", "hdf5"])
def test_human_and_scripted_episodes_share_a_dataset(tmp_path: Path, fmt: str) -> None:
    out = tmp_path / ("mix.h5" if fmt == "hdf5" else "mix")
    cfg = RecordConfig(
        task="mountaincar-rr", out=out, fps=0, max_steps=5, operator="me", countdown=1e-3
    )
    record(cfg)
    record(RecordConfig(task="mountaincar-rr", out=out, agent="scripted", max_steps=5))
    with open_dataset(out) as ds:
        keys = ds.load_arrays(["channel:keys_held"])["channel:keys_held"].reshape(-1)
        assert [e.metadata.operator for e in ds.episodes] == ["me", "scripted:mc-pump"]
    assert keys[:5].tolist() == [0] * 5  # nothing pressed at the keyboard
    assert keys[5:].tolist() == [-1] * 5  # not played at the keyboard


def _interrupt_after(monkeypatch: pytest.MonkeyPatch, ticks: int) -> None:
    """Each frame a key bound to nothing is pressed; frame ``ticks`` gets a Ctrl-C."""
    import pygame

    from demokit.recorder import session

    monkeypatch.setattr(session, "CARD_LOCK_S", 0.0)
    tick = session.HumanSession.tick
    count = {"n": 0}

    def tick_then_interrupt(self: session.HumanSession) -> bool:
        count["n"] += 1
        if count["n"] == ticks:
            raise KeyboardInterrupt
        pygame.event.post(pygame.event.Event(pygame.KEYDOWN, key=pygame.K_RETURN))
        return tick(self)

    monkeypatch.setattr(session.HumanSession, "tick", tick_then_interrupt)


def test_ctrl_c_fills_the_session_summary(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from demokit.recorder.record import SessionSummary

    # start, 3 steps (stored), start, 2 steps, Ctrl-C: one kept, one discarded
    _interrupt_after(monkeypatch, 8)
    out = tmp_path / "mc"
    cfg = RecordConfig(task="mountaincar-rr", out=out, fps=0, episodes=3, max_steps=3, countdown=0)
    summary = SessionSummary()
    with pytest.raises(KeyboardInterrupt):
        record(cfg, summary)
    assert summary.interrupted and summary.discarded == 1 and summary.in_dataset == 1
    assert [i.length for i in summary.kept] == [3]
    assert summary.describe() == (
        f"session interrupted: 1 episode kept (1 complete, 3 steps), 1 discarded; "
        f"1 episode in {out} (mcap)"
    )
    with open_dataset(out) as ds:
        assert [e.length for e in ds.episodes] == [3]


def test_cli_prints_the_summary_on_ctrl_c(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    _interrupt_after(monkeypatch, 6)
    out = tmp_path / "mc.h5"
    args = ["record", "mountaincar-rr", "--out", str(out), "--fps", "0", "--countdown", "0"]
    assert main([*args, "--max-steps", "3", "--episodes", "2"]) == 130
    captured = capsys.readouterr()
    assert captured.out.strip() == (
        f"session interrupted: 1 episode kept (1 complete, 3 steps), 0 discarded; "
        f"1 episode in {out} (hdf5)"
    )


def test_scripted_recording_never_waits() -> None:
    from demokit.errors import ConfigError

    assert RecordConfig(task="mountaincar-rr", agent="scripted").countdown is None
    with pytest.raises(ConfigError, match="--countdown applies to --agent human only"):
        RecordConfig(task="mountaincar-rr", agent="scripted", countdown=3)
    with pytest.raises(ConfigError, match="Expected --countdown >= 0"):
        RecordConfig(task="mountaincar-rr", countdown=-1)


@pytest.mark.parametrize("agent", ["human", "scripted"])
def test_sigterm_prints_the_session_summary(tmp_path: Path, agent: str) -> None:
    out = tmp_path / "mc"
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "PYTHONPATH": str(ROOT)}
    extra = ["--countdown", "0.05"] if agent == "human" else ["--fps", "300"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "demokit", "record", "mountaincar-rr", "--out", str(out),
         "--agent", agent, "--episodes", "1000", "--max-steps", "40", *extra],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    _wait_for_episodes(out, 1, proc)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, stderr
    assert "Traceback" not in stderr
    line = stdout.strip().splitlines()[-1]
    with open_dataset(out) as ds:
        n = len(ds)
        complete = sum(e.metadata.status == "complete" for e in ds.episodes)
    assert n >= 1 and complete == n
    episodes = f"{n} episode" + ("" if n == 1 else "s")
    assert line.startswith(f"session interrupted: {episodes} kept ({n} complete, {40 * n} steps)")
    assert line.endswith(f"; {episodes} in {out} (mcap)")
    if agent == "human":  # on the dummy driver the player sees nothing: one line says so
        assert "warning: SDL_VIDEODRIVER=dummy: the recording window is invisible" in stderr


@pytest.mark.parametrize("fmt", ["mcap", "hdf5"])
def test_appending_continues_from_the_datasets_unused_seeds(
    tmp_path: Path, fmt: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / ("dup.h5" if fmt == "hdf5" else "dup")
    args = ["record", "mountaincar-rr", "--agent", "scripted", "--episodes", "3"]
    args += ["--max-steps", "20", "--out", str(out)]
    assert main(args) == 0
    assert main(args) == 0  # the same command again appends new start states
    assert main([*args, "--seed", "40"]) == 0  # an explicit seed is used as given
    capsys.readouterr()
    with open_dataset(out) as ds:
        episodes = [ds.load_episode(eid) for eid in ds.episode_ids]
    assert [ep.metadata.seed for ep in episodes] == [0, 1, 2, 3, 4, 5, 40, 41, 42]
    starts = {ep.observations[0].tobytes() for ep in episodes[:6]}
    assert len(starts) == 6  # no episode of the second session repeats one of the first


def test_a_perturbed_recording_stores_what_the_demonstrator_meant_and_replays(
    tmp_path: Path,
) -> None:
    from demokit.envs import make_task
    from demokit.recorder.scripted import EXPERT_CHANNEL, make_demonstrator

    out = tmp_path / "pb"
    args = ["record", "pinball-rr", "--agent", "scripted", "--episodes", "1", "--skill", "1"]
    assert main([*args, "--dart-noise", "0.1", "--max-steps", "300", "--out", str(out)]) == 0
    with open_dataset(out) as ds:
        info = ds.episodes[0]
        played = np.asarray(ds.load_range(info.episode_id, "actions"))
        meant = np.asarray(ds.load_range(info.episode_id, f"channel:{EXPERT_CHANNEL}"))
    assert info.metadata.extra["dart_noise"] == 0.1
    assert 0.5 < (played == meant).mean() < 1.0
    assert main(["verify", str(out), "--replay"]) == 0  # the played actions replay
    # The labels are the demonstrator's own actions on the states the played ones reached.
    env = make_task("pinball-rr", **dict(info.metadata.task_kwargs))
    demo = make_demonstrator("pinball-rr", skill=1.0, seed=0)
    obs, step_info = env.reset(seed=info.metadata.seed)
    demo.reset(obs, step_info)
    asked = []
    for a in played:
        asked.append(demo.act(obs, step_info))
        obs, _r, _term, _trunc, step_info = env.step(int(a))
    env.close()
    assert asked == meant.tolist()
    # Without noise no label channel: the played actions are the demonstrator's.
    plain = tmp_path / "plain"
    assert main([*args, "--max-steps", "50", "--out", str(plain)]) == 0
    with open_dataset(plain) as ds:
        assert f"channel:{EXPERT_CHANNEL}" not in ds.array_names(ds.episodes[0].episode_id)


def test_dart_noise_is_refused_where_no_clone_reads_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = str(tmp_path / "x")
    assert main(["record", "mountaincar-rr", "--agent", "scripted", "--dart-noise", "0.1"]) == 1
    err = capsys.readouterr().err
    assert "got mountaincar-rr, whose clones copy the played actions" in err
    assert main(["record", "pinball-rr", "--dart-noise", "0.1", "--out", out]) == 1  # human
    assert "got --agent human; add --agent scripted" in capsys.readouterr().err
    assert main(["record", "pinball-rr", "--agent", "scripted", "--dart-noise", "1"]) == 1
    assert not Path(out).exists()
