"""``demokit replay``: key handling from posted events, navigation, the window, the command."""

from __future__ import annotations

import warnings
from pathlib import Path

import pygame
import pytest

from demokit.cli import main
from demokit.datasets import open_dataset
from demokit.errors import ConfigError
from demokit.viewer.replay import ReplayKeys, ReplaySession, ReplayState


def _key(kind: int, name: str) -> pygame.event.Event:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # key_code works before pygame.init()
        return pygame.event.Event(kind, key=pygame.key.key_code(name))


def test_keys_track_held_steps_from_keydown_and_keyup() -> None:
    keys = ReplayKeys()
    down = [_key(pygame.KEYDOWN, k) for k in ("space", "right", "n", "page up", "x")]
    assert keys.handle_all(down) == ["pause", "forward", "next", "seek_back"]
    assert keys.held == {"forward"}
    assert keys.handle_all([_key(pygame.KEYUP, "right")]) == [] and keys.held == set()
    keys.handle(_key(pygame.KEYDOWN, "left"))
    keys.handle(pygame.event.Event(pygame.WINDOWFOCUSLOST))
    assert keys.held == set()
    assert keys.handle(pygame.event.Event(pygame.QUIT)) == "quit"


def test_state_plays_steps_seeks_and_switches_episodes() -> None:
    s = ReplayState([10, 4], fps=10.0)
    s.advance(0.55)  # 5.5 frames: 5 now, the half carried over
    assert s.frame == 5
    s.advance(0.05)
    assert s.frame == 6
    s.apply("pause")
    s.advance(1.0)
    assert s.frame == 6 and s.paused
    s.advance(0.0, held=["forward", "forward"])
    assert s.frame == 8
    s.apply("back")
    s.apply("seek_forward")
    assert s.frame == 8
    s.apply("last")
    s.apply("forward")
    assert s.frame == 10
    s.apply("first")
    s.apply("seek_back")
    assert s.frame == 0
    s.apply("pause")
    s.apply("faster")
    s.advance(0.6)  # 12 frames at x2: the first episode ends, the second begins
    assert (s.episode, s.frame) == (1, 1)
    s.advance(10.0)
    assert (s.episode, s.frame, s.paused) == (1, 4, True) and "last episode" in s.message
    s.apply("next")
    assert s.episode == 1 and "no next" in s.message
    s.apply("previous")
    assert (s.episode, s.frame) == (0, 0)
    for _ in range(20):
        s.apply("slower")
    assert s.speed == 1 / 16
    s.apply("quit")
    assert s.over
    with pytest.raises(ConfigError):
        ReplayState([], fps=30.0)
    with pytest.raises(ConfigError, match="--speed"):
        ReplayState([3], fps=30.0, speed=1000)


def test_session_driven_by_posted_events(hopper_dataset: Path, tmp_path: Path) -> None:
    with open_dataset(hopper_dataset) as reader:
        ids = reader.episode_ids
        session = ReplaySession(reader, ids[::-1], paused=True)
        first = session.frames.episode
        assert first.episode_id == ids[1] and session.state.frame == 0
        for name in ("right", "right", "right"):
            pygame.event.post(_key(pygame.KEYDOWN, name))
            pygame.event.post(_key(pygame.KEYUP, name))
        assert session.tick(0.0)
        hud = session.hud_state()
        assert hud.step == 3 and hud.paused
        proxy, true = first.proxy_rewards[:3].sum(), first.true_rewards[:3].sum()
        assert hud.proxy_return == pytest.approx(proxy) and hud.true_return == pytest.approx(true)
        assert any("implicit" in line for line in hud.details)
        session.screenshot(tmp_path / "shot.png")
        assert (tmp_path / "shot.png").stat().st_size > 1000
        pygame.event.post(_key(pygame.KEYDOWN, "n"))
        assert session.tick(0.0)
        assert session.frames.episode.episode_id == ids[0] and session.state.frame == 0
        pygame.event.post(_key(pygame.KEYDOWN, "escape"))
        assert not session.tick(0.0)
    assert not pygame.display.get_init()


def test_replay_command_errors(mc_dataset: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for argv, words in (
        (["--episode", "ep-42"], "ep-42"),
        (["--speed", "0"], "--speed"),
    ):
        assert main(["replay", str(mc_dataset), *argv]) == 1
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and "\n" not in err and words in err
