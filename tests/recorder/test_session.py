"""The keyboard session driven headless by posted key events (SDL dummy video driver)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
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


class FakeClock:
    """The session's countdown clock, moved by hand."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


@contextmanager
def session_for(
    task: str,
    path: Path,
    episodes: int = 1,
    started: bool = True,
    clock: Callable[[], float] | None = None,
    **kwargs: object,
) -> Iterator[HumanSession]:
    """A live session on a fresh dataset (its first episode started); ended and closed on exit."""
    kwargs.setdefault("on_quit", "keep")  # most tests look at the episode being played
    kwargs.setdefault("countdown", 0)  # a key starts each episode
    cfg = RecordConfig(task=task, out=path, episodes=episodes, fps=0, operator="tester", **kwargs)
    env = make_task(cfg.spec.id, **cfg.resolved_task_kwargs())
    try:
        with open_writer(path, cfg.spec.id) as writer:
            session = human_session(cfg, writer, env, now=clock or FakeClock())
            try:
                if started:
                    start(session)
                yield session
            finally:
                session.end()
    finally:
        env.close()


def post(*events: tuple[int, int]) -> None:
    for kind, key in events:
        pygame.event.post(pygame.event.Event(kind, key=key))


def start(session: HumanSession) -> None:
    """Press and release a key that is bound to nothing: the waiting episode starts."""
    assert session.phase == "ready"
    post((pygame.KEYDOWN, pygame.K_RETURN), (pygame.KEYUP, pygame.K_RETURN))
    assert session.tick()
    assert session.phase == "play" and session.stream.steps == 0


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
    clock = FakeClock()
    with session_for("mountaincar-rr", path, seed=7, clock=clock) as s:
        first_obs = np.array(s.stream.observation)
        frames(s, 6)
        post((pygame.KEYDOWN, pygame.K_BACKSPACE))
        frames(s, 2)
        # The card says so, and the episode waits again with the same seed.
        assert s.phase == "ready" and s.stream.steps == 0 and s.stream.seed == 7
        card = s.card()
        assert card is not None and card.title == "Episode 1 of 1"
        assert card.lines[0] == "episode 1 discarded: discarded with backspace"
        assert card.lines[2] == "6 steps"
        np.testing.assert_array_equal(s.stream.observation, first_obs)  # same start
        post((pygame.KEYDOWN, pygame.K_RETURN))
        frames(s, 1)
        assert s.phase == "ready"  # a key right after the end does not skip the card
        clock.t += 1
        start(s)
        frames(s, 3)
    with open_dataset(path) as ds:
        assert len(ds) == 1
        ep = ds.load_episode(ds.episode_ids[0])
        assert ep.length == 3 and ep.metadata.seed == 7
        np.testing.assert_array_equal(ep.observations[0], first_obs)  # same seed, same start
        assert ds.verify().ok


@pytest.mark.parametrize("on_quit", ["keep", "discard"])
def test_quitting_mid_episode(tmp_path: Path, on_quit: str) -> None:
    path = tmp_path / "mc.h5"
    clock = FakeClock()
    with session_for(
        "mountaincar-rr", path, episodes=3, max_steps=4, on_quit=on_quit, clock=clock
    ) as s:
        frames(s, 4)  # the first episode is truncated at 4 steps and stored
        assert len(s.infos) == 1
        clock.t += 1
        start(s)
        frames(s, 2)
        post((pygame.KEYDOWN, pygame.K_ESCAPE))
        assert s.tick() and s.phase == "confirm"  # asks first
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
    clock = FakeClock()
    with session_for(
        "mountaincar-rr", path, episodes=2, max_steps=3, seed=3, countdown=2, clock=clock
    ) as s:
        frames(s, 3)
        assert s.phase == "ready" and len(s.infos) == 1
        clock.t += 2  # the countdown starts the second episode
        frames(s, 4)
        assert s.phase == "finished" and len(s.infos) == 2
        frames(s, 3)  # the last card stays up ...
        clock.t += 3
        assert not s.tick()  # ... until its countdown ends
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
    # A countdown on the real clock starts each episode and closes the last card.
    with session_for(
        task, path, episodes=2, max_steps=25, countdown=1e-3, clock=time.monotonic
    ) as s:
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
    cfg = RecordConfig(task="mountaincar-rr", out=path, fps=0, episodes=2, max_steps=3, countdown=1)
    env = make_task(cfg.spec.id, **cfg.resolved_task_kwargs())
    clock = FakeClock()
    with open_writer(path, cfg.spec.id) as writer:
        s = human_session(cfg, writer, env, now=clock)
        clock.t = 1
        frames(s, 4)  # start, one whole episode
        clock.t = 2
        frames(s, 3)  # start, two steps of the next
        post((pygame.KEYDOWN, pygame.K_ESCAPE), (pygame.KEYDOWN, pygame.K_y))
        assert not s.tick()
    env.close()
    with open_dataset(path) as ds:
        assert [(e.metadata.status, e.length) for e in ds.episodes] == [("complete", 3)]
        assert ds.verify().ok


def test_every_episode_waits_for_a_key(tmp_path: Path) -> None:
    clock = FakeClock()
    with session_for("mountaincar-rr", tmp_path / "mc", started=False, clock=clock) as s:
        clock.t = 100.0  # however long it waits: with countdown 0 only a key starts it
        frames(s, 5)
        assert s.phase == "ready" and s.stream.steps == 0
        card = s.card()
        assert card is not None and card.prompt == "press any key to start"
        post((pygame.KEYDOWN, pygame.K_BACKSPACE), (pygame.KEYDOWN, pygame.K_p))
        frames(s, 2)  # controls do not start it
        assert s.phase == "ready" and s.paused
        post((pygame.KEYDOWN, pygame.K_p), (pygame.KEYDOWN, pygame.K_RIGHT))
        frames(s, 1)  # an action key starts it ...
        assert s.phase == "play" and s.stream.steps == 0
        frames(s, 2)  # ... and acts from the first step while held
        assert s.stream.steps == 2 and s.last_action == "right"
        assert s.card() is None


def test_countdown_starts_the_episode_and_pause_stops_it(tmp_path: Path) -> None:
    clock = FakeClock()
    with session_for(
        "mountaincar-rr", tmp_path / "mc", started=False, clock=clock, countdown=3
    ) as s:
        frames(s, 1)
        card = s.card()
        assert card is not None and card.prompt.endswith("or wait: 3")
        clock.t = 1.2
        frames(s, 1)
        assert s.card().prompt.endswith("or wait: 2")  # type: ignore[union-attr]
        post((pygame.KEYDOWN, pygame.K_p))
        frames(s, 1)
        clock.t = 50.0  # paused: the countdown stands still
        frames(s, 1)
        assert s.phase == "ready" and s.seconds_left() == pytest.approx(1.8)
        post((pygame.KEYDOWN, pygame.K_p))
        frames(s, 1)
        clock.t = 51.7
        frames(s, 1)
        assert s.phase == "ready"
        clock.t = 51.9
        frames(s, 1)
        assert s.phase == "play" and s.stream.steps == 0
        frames(s, 1)
        assert s.stream.steps == 1


def test_end_card_shows_the_returns_and_why_the_episode_ended(tmp_path: Path) -> None:
    path = tmp_path / "hop"
    clock = FakeClock()
    with session_for("hopper-rr", path, episodes=2, max_steps=10, clock=clock) as s:
        frames(s, 10)  # nothing held: cut at 10 steps
        card = s.card()
        assert s.phase == "ready" and card is not None
        first = s.infos[0]
        assert card.lines == [
            "episode 1 stored: time-out after 10 steps",
            f"proxy return {first.proxy_return:.3f}   true return {first.true_return:.3f}",
            "10 steps",
        ]
        assert card.title == "Episode 2 of 2"
        clock.t += 1
        start(s)
        post(*((pygame.KEYDOWN, k) for k in (pygame.K_a, pygame.K_s, pygame.K_d)))
        while s.phase == "play":
            frames(s, 1)
        assert s.phase == "finished" and s.infos[1].length < 10  # it fell before the cap
        card = s.card()
        assert card is not None and card.title == "All 2 episodes stored"
        assert card.lines[0] == "episode 2 stored: terminated: the hopper fell (unhealthy)"
        assert card.prompt == "press any key to close"
        post((pygame.KEYDOWN, pygame.K_RETURN))
        frames(s, 1)  # too soon after the end
        clock.t += 1
        post((pygame.KEYDOWN, pygame.K_RETURN))
        assert not s.tick() and s.over
    with open_dataset(path) as ds:
        assert [e.metadata.status for e in ds.episodes] == ["complete", "complete"]
        eps = list(ds.iter_episodes())
        assert bool(eps[0].truncated[-1]) and bool(eps[1].terminated[-1])


@pytest.mark.parametrize("answer", [pygame.K_ESCAPE, pygame.K_y, pygame.K_RETURN])
def test_escape_asks_before_ending_an_episode(tmp_path: Path, answer: int) -> None:
    path = tmp_path / "mc"
    with session_for("mountaincar-rr", path, on_quit="discard") as s:
        frames(s, 3)
        post((pygame.KEYDOWN, pygame.K_ESCAPE))
        frames(s, 4)
        assert s.phase == "confirm" and s.stream.steps == 3  # held while asking
        card = s.card()
        assert card is not None and card.title == "End the session?"
        assert card.lines == ["this episode (3 steps) will be discarded"]
        post((pygame.KEYDOWN, pygame.K_LEFT))  # any other key: go on (and it acts)
        frames(s, 2)
        assert s.phase == "play" and s.stream.steps == 5 and s.last_action == "left"
        post((pygame.KEYDOWN, pygame.K_ESCAPE), (pygame.KEYDOWN, answer))
        assert not s.tick() and s.over
    with open_dataset(path) as ds:
        assert len(ds) == 0


def test_escape_before_an_episode_starts_ends_at_once(tmp_path: Path) -> None:
    with session_for("mountaincar-rr", tmp_path / "mc", started=False) as s:
        frames(s, 2)
        post((pygame.KEYDOWN, pygame.K_ESCAPE))
        assert not s.tick() and s.over
    with open_dataset(tmp_path / "mc") as ds:
        assert len(ds) == 0


def test_hopper_hud_shows_the_running_mean_ankle_angle(tmp_path: Path) -> None:
    path = tmp_path / "hop"
    with session_for("hopper-rr", path) as s:
        assert s.proxy_note() == f"mean ankle angle {0.0:8.3f}"
        post((pygame.KEYDOWN, pygame.K_e))
        frames(s, 12)
        state = s.hud_state()
        assert state.proxy_return == 0.0  # the proxy itself is paid on the last step
        note = state.proxy_note
    with open_dataset(path) as ds:
        ep = ds.load_episode(ds.episode_ids[0])
    mean = float(np.mean(ep.channels["ankle_angle"].astype(np.float64)))
    assert abs(mean) > 1e-3 and note == f"mean ankle angle {mean:8.3f}"


def test_mountaincar_hud_has_no_proxy_note(tmp_path: Path) -> None:
    with session_for("mountaincar-rr", tmp_path / "mc") as s:
        frames(s, 2)
        assert s.hud_state().proxy_note == "" and s.hud_state().true_return == -2.0


def test_hopper_legend_names_the_segment_colours(tmp_path: Path) -> None:
    from demokit.views.hud import HOPPER_SEGMENTS

    with session_for("hopper-rr", tmp_path / "hop") as s:
        frames(s, 1)
        pixels = pygame.surfarray.array3d(s.surface)
        vw = s.view.size[0]
        legend = pygame.surfarray.array3d(s.hud._legend)
        rows = [desc.split(" ")[0] for _, desc in s.keymap.legend()]
        for name, colour in HOPPER_SEGMENTS.items():
            # each segment is drawn in its colour, and the legend shows that colour
            assert (pixels[:vw] == colour).all(axis=-1).sum() > 50, name
            assert (legend == colour).all(axis=-1).sum() >= 100, name
        assert {"thigh", "leg", "foot"} <= set(rows)
