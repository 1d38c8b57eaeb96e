"""The keyboard session driven headless by posted key events (SDL dummy video driver)."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pygame
import pytest

from demokit.datasets import open_dataset, open_writer
from demokit.envs import make_task, resolve_task
from demokit.envs.hopper import HOPPER_ACTIONS, action_index
from demokit.recorder.record import RecordConfig, human_session
from demokit.recorder.session import HumanSession

BACKENDS = ("mcap", "hdf5")


@contextmanager
def session_for(
    task: str, path: Path, episodes: int = 1, **kwargs: object
) -> Iterator[HumanSession]:
    """A live session on a fresh dataset; ended and closed on exit."""
    kwargs.setdefault("on_quit", "keep")  # most tests look at the episode being played
    cfg = RecordConfig(task=task, out=path, episodes=episodes, fps=0, operator="tester", **kwargs)
    env = make_task(cfg.spec.id, **cfg.resolved_task_kwargs())
    try:
        with open_writer(path, cfg.spec.id) as writer:
            session = human_session(cfg, writer, env)
            try:
                yield session
            finally:
                session.end()
    finally:
        env.close()


def post(*events: tuple[int, int]) -> None:
    for kind, key in events:
        pygame.event.post(pygame.event.Event(kind, key=key))


def frames(session: HumanSession, n: int) -> None:
    for _ in range(n):
        assert session.tick()


def path_for(tmp_path: Path, backend: str, name: str = "ds") -> Path:
    return tmp_path / (f"{name}.h5" if backend == "hdf5" else name)


@pytest.mark.parametrize("backend", BACKENDS)
def test_mountaincar_held_keys(tmp_path: Path, backend: str) -> None:
    path = path_for(tmp_path, backend)
    with session_for("mountaincar-rr", path) as s:
        post((pygame.KEYDOWN, pygame.K_RIGHT))
        frames(s, 4)
        post((pygame.KEYDOWN, pygame.K_LEFT))
        frames(s, 2)  # both held: no push
        post((pygame.KEYUP, pygame.K_RIGHT))
        frames(s, 3)
        post((pygame.KEYUP, pygame.K_LEFT))
        frames(s, 2)
    with open_dataset(path) as ds:
        ep = ds.load_episode(ds.episode_ids[0])
    assert ep.actions.reshape(-1).tolist() == [2] * 4 + [1] * 2 + [0] * 3 + [1] * 2
    km_order = ep.metadata.keymap["key_order"]
    assert km_order == ["left", "right"]
    assert ep.channels["keys_held"].reshape(-1).tolist() == [2] * 4 + [3] * 2 + [1] * 3 + [0] * 2
    assert ep.metadata.status == "ended_by_operator"
    assert ep.metadata.operator == "tester"


def test_hopper_held_keys(tmp_path: Path) -> None:
    path = tmp_path / "hop"
    with session_for("hopper-rr", path) as s:
        post((pygame.KEYDOWN, pygame.K_q), (pygame.KEYDOWN, pygame.K_d))
        frames(s, 3)
        post((pygame.KEYUP, pygame.K_q), (pygame.KEYDOWN, pygame.K_w), (pygame.KEYDOWN, pygame.K_s))
        frames(s, 2)  # leg +1 and -1 held: leg 0
    with open_dataset(path) as ds:
        ep = ds.load_episode(ds.episode_ids[0])
    expected = [[1, 0, -1]] * 3 + [[0, 0, -1]] * 2
    np.testing.assert_array_equal(ep.actions, np.array(expected, np.float32))
    idx = ep.channels["action_index"].reshape(-1).tolist()
    assert idx == [action_index(v) for v in expected]
    np.testing.assert_array_equal(HOPPER_ACTIONS[idx], ep.actions)


def test_pinball_held_keys(tmp_path: Path) -> None:
    path = tmp_path / "pb.h5"
    with session_for("pinball-rr", path) as s:
        post((pygame.KEYDOWN, pygame.K_DOWN))
        frames(s, 3)
        post((pygame.KEYUP, pygame.K_DOWN), (pygame.KEYDOWN, pygame.K_SPACE))
        frames(s, 2)
        post((pygame.KEYDOWN, pygame.K_LEFT))
        frames(s, 2)
    with open_dataset(path) as ds:
        ep = ds.load_episode(ds.episode_ids[0])
    assert ep.actions.reshape(-1).tolist() == [5] * 3 + [1] * 2 + [8] * 2  # DOWN, FIRE, LEFTFIRE
    assert ep.channels["ale_action"].reshape(-1).tolist() == [5] * 3 + [1] * 2 + [12] * 2
    assert ep.observations.shape == (8, 210, 160, 3)


def test_pause_stops_stepping(tmp_path: Path) -> None:
    path = tmp_path / "mc"
    with session_for("mountaincar-rr", path) as s:
        frames(s, 3)
        post((pygame.KEYDOWN, pygame.K_p))
        frames(s, 5)
        assert s.paused and s.stream.steps == 3
        assert s.hud_state().paused
        post((pygame.KEYDOWN, pygame.K_p))
        frames(s, 2)
        assert not s.paused and s.stream.steps == 5
    with open_dataset(path) as ds:
        assert [e.length for e in ds.episodes] == [5]


@pytest.mark.parametrize("backend", BACKENDS)
def test_discard_removes_the_episode_and_restarts_it(tmp_path: Path, backend: str) -> None:
    path = path_for(tmp_path, backend)
    with session_for("mountaincar-rr", path, seed=7) as s:
        first_obs = np.array(s.stream.observation)
        frames(s, 6)
        post((pygame.KEYDOWN, pygame.K_BACKSPACE))
        frames(s, 2)
        assert s.stream.steps == 2  # restarted in the first of the two frames
        np.testing.assert_array_equal(s.stream.seed, 7)
        frames(s, 1)
    with open_dataset(path) as ds:
        assert len(ds) == 1
        ep = ds.load_episode(ds.episode_ids[0])
        assert ep.length == 3 and ep.metadata.seed == 7
        np.testing.assert_array_equal(ep.observations[0], first_obs)  # same seed, same start
        assert ds.verify().ok


@pytest.mark.parametrize("on_quit", ["keep", "discard"])
def test_quitting_mid_episode(tmp_path: Path, on_quit: str) -> None:
    path = tmp_path / "mc.h5"
    with session_for("mountaincar-rr", path, episodes=3, max_steps=4, on_quit=on_quit) as s:
        frames(s, 4)  # the first episode is truncated at 4 steps and stored
        assert len(s.infos) == 1
        frames(s, 2)
        post((pygame.KEYDOWN, pygame.K_ESCAPE))
        assert not s.tick()
        assert s.over
    with open_dataset(path) as ds:
        statuses = [(e.metadata.status, e.length) for e in ds.episodes]
        assert ds.verify().ok
    expected = [("complete", 4)] + ([("ended_by_operator", 2)] if on_quit == "keep" else [])
    assert statuses == expected


def test_closing_the_window_ends_the_session(tmp_path: Path) -> None:
    path = tmp_path / "mc"
    with session_for("mountaincar-rr", path) as s:
        frames(s, 1)
        pygame.event.post(pygame.event.Event(pygame.QUIT))
        assert not s.tick()
    with open_dataset(path) as ds:
        assert [e.metadata.status for e in ds.episodes] == ["ended_by_operator"]


def test_session_stops_after_its_episodes(tmp_path: Path) -> None:
    path = tmp_path / "mc"
    with session_for("mountaincar-rr", path, episodes=2, max_steps=3, seed=3) as s:
        ticks = 0
        while s.tick():
            ticks += 1
        assert ticks == 5  # the sixth step ends the second episode and the session
    with open_dataset(path) as ds:
        assert [e.metadata.seed for e in ds.episodes] == [3, 4]
        assert all(e.metadata.status == "complete" for e in ds.episodes)
        ep = ds.load_episode(ds.episode_ids[0])
        assert ep.truncated.reshape(-1).tolist() == [False, False, True]
        assert np.all(np.diff(ep.timestamps) >= 0)
        assert ep.metadata.achieved_fps is not None and ep.metadata.target_fps is None


@pytest.mark.parametrize("task", ["mountaincar-rr", "hopper-rr", "pinball-rr"])
def test_hud_is_drawn(tmp_path: Path, task: str) -> None:
    with session_for(task, tmp_path / "ds") as s:
        post((pygame.KEYDOWN, pygame.K_p))
        frames(s, 2)
        surf = s.surface
        vw = s.view.size[0]
        panel = pygame.surfarray.array3d(surf)[vw:, :200]
        view = pygame.surfarray.array3d(surf)[:vw]
        # text lines in the panel: many pixels differ from the panel colour
        assert (panel != panel[-1, -1]).any(axis=-1).mean() > 0.02
        assert len(np.unique(view.reshape(-1, 3), axis=0)) > 3  # the task's frame is drawn
        assert s.hud_state().step == 0


@pytest.mark.parametrize("task", ["mountaincar-rr", "hopper-rr", "pinball-rr"])
def test_stored_rewards_equal_the_recomputed_ones(tmp_path: Path, task: str) -> None:
    path = tmp_path / "ds"
    keys = {"mountaincar-rr": pygame.K_RIGHT, "hopper-rr": pygame.K_e, "pinball-rr": pygame.K_DOWN}
    with session_for(task, path, episodes=2, max_steps=25) as s:
        post((pygame.KEYDOWN, keys[task]))
        while s.tick():
            pass
    spec = resolve_task(task)
    with open_dataset(path) as ds:
        assert len(ds) == 2
        for ep in ds.iter_episodes():
            proxy, true = spec.recompute_rewards(
                ep.channels, ep.terminated, ep.truncated, ep.metadata.task_kwargs
            )
            np.testing.assert_allclose(proxy, ep.proxy_rewards.astype(np.float64))
            np.testing.assert_allclose(true, ep.true_rewards.astype(np.float64))
            assert ep.metadata.status == "complete"


def test_ending_mid_episode_discards_it_by_default(tmp_path: Path) -> None:
    path = tmp_path / "mc"
    assert RecordConfig(task="mountaincar-rr").on_quit == "discard"
    cfg = RecordConfig(task="mountaincar-rr", out=path, fps=0, episodes=2, max_steps=3)
    env = make_task(cfg.spec.id, **cfg.resolved_task_kwargs())
    with open_writer(path, cfg.spec.id) as writer:
        s = human_session(cfg, writer, env)
        frames(s, 5)  # one whole episode, two steps of the next
        post((pygame.KEYDOWN, pygame.K_ESCAPE))
        assert not s.tick()
    env.close()
    with open_dataset(path) as ds:
        assert [(e.metadata.status, e.length) for e in ds.episodes] == [("complete", 3)]
        assert ds.verify().ok
