"""The bumper detectors: RAM and frame agree, and the frame one ignores small palette shifts."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from demokit.envs.bumper import (
    REGION,
    WALL_PATCH,
    bumper_from_frame,
    bumper_from_frames,
    bumper_from_ram,
    bumper_from_rams,
)

TABLE = (104, 72, 198)


def synthetic_frame(ball: tuple[int, int] | None, table=TABLE) -> np.ndarray:
    """A black screen with the wall patch in the table colour and a 2x4 ball at (col, bottom)."""
    frame = np.zeros((210, 160, 3), np.uint8)
    frame[WALL_PATCH] = table
    if ball is not None:
        x, y = ball
        frame[y - 3 : y + 1, x : x + 2] = table
    return frame


def shift_palette(frames: np.ndarray, max_shift: int, seed: int) -> np.ndarray:
    """Move every level of every channel by its own random offset of up to ``max_shift``."""
    rng = np.random.default_rng(seed)
    levels = np.arange(256)[None, :] + rng.integers(-max_shift, max_shift + 1, size=(3, 256))
    luts = np.clip(levels, 0, 255).astype(np.uint8)
    return np.stack([luts[c][frames[..., c]] for c in range(3)], axis=-1)


def test_synthetic_ball_inside_and_outside_the_gap() -> None:
    r0, r1, c0, c1 = REGION
    assert bumper_from_frame(synthetic_frame((c0 + 2, r0 + 10)))
    assert bumper_from_frame(synthetic_frame((c0 + 2, r0 + 10), table=(90, 60, 180)))
    assert not bumper_from_frame(synthetic_frame((40, 120)))
    assert not bumper_from_frame(synthetic_frame((c1 + 4, r0 + 10)))
    assert not bumper_from_frame(synthetic_frame(None))
    ram = np.zeros(128, np.uint8)
    ram[67], ram[68] = c0 + 2, r0 + 10
    assert bumper_from_ram(ram)
    ram[68] = r1 + 4  # the whole sprite is below the gap
    assert not bumper_from_ram(ram)
    ram[68] = r1 + 1  # two of its rows are in the gap
    assert bumper_from_ram(ram)


def test_frames_must_be_screens() -> None:
    with pytest.raises(ValueError, match="210, 160, 3"):
        bumper_from_frames(np.zeros((2, 84, 84, 3), np.uint8))
    with pytest.raises(ValueError, match="210, 160, 3"):
        bumper_from_frame(np.zeros((84, 84), np.uint8))


def test_ram_and_frame_detectors_agree_on_emulator_frames(pinball_samples) -> None:
    frames, rams = pinball_samples
    from_ram = bumper_from_rams(rams)
    from_frames = bumper_from_frames(frames)
    assert 0.05 < from_ram.mean() < 0.5  # the sample does visit the gap, and elsewhere
    assert len(np.unique(rams[:, 67] // 20)) >= 6 and len(np.unique(rams[:, 68] // 20)) >= 7
    assert np.mean(from_ram == from_frames) >= 0.99
    scalar = np.array([bumper_from_ram(r) for r in rams[:300]])
    np.testing.assert_array_equal(scalar, from_ram[:300])
    assert all(
        bumper_from_frame(f) == b for f, b in zip(frames[:50], from_frames[:50], strict=True)
    )


@pytest.mark.parametrize("max_shift", [4, 13])
def test_frame_detector_ignores_palette_shifts(pinball_samples, max_shift: int) -> None:
    frames, rams = pinball_samples
    shifted = shift_palette(frames, max_shift, seed=max_shift)
    assert not np.array_equal(shifted, frames)
    np.testing.assert_array_equal(bumper_from_frames(shifted), bumper_from_frames(frames))
    assert np.mean(bumper_from_frames(shifted) == bumper_from_rams(rams)) >= 0.99


def test_env_channel_matches_both_detectors() -> None:
    pytest.importorskip("ale_py")
    from demokit.envs import make_task

    env = make_task("pinball-rr")
    env.reset(seed=0)
    ale: Any = env.unwrapped.ale  # type: ignore[attr-defined]
    r0, _, c0, _ = REGION
    flags, frame_flags = [], []
    for t in range(200):
        if t % 50 == 0:
            ale.setRAM(67, c0 + 2)
            ale.setRAM(68, r0 + 4)
        obs, *_, info = env.step(t % 9)
        flags.append(info["channels"]["bumper"])
        frame_flags.append(bumper_from_frame(obs))
        assert info["channels"]["bumper"] == bumper_from_ram(ale.getRAM())
    assert sum(flags) > 0
    assert np.mean(np.array(flags) == np.array(frame_flags)) >= 0.98


def test_tilt_flag_in_ram_agrees_with_the_red_bar_on_the_screen() -> None:
    # Nudging without a pause tilts the table: the RAM flag goes up with the red top
    # bar, stays up while the score is frozen, and both clear when the ball drains.
    pytest.importorskip("ale_py")
    from demokit.envs import make_task
    from demokit.envs.bumper import TILT_COLOUR, tilted_from_ram

    def red(obs: np.ndarray) -> bool:
        return bool((obs[0:4] == TILT_COLOUR).all(axis=-1).any())

    env = make_task("pinball-rr", frameskip=4)
    try:
        obs, _ = env.reset(seed=60)
        ale = env.unwrapped.ale
        for t in range(80):  # pull, launch, let the ball into play
            obs, *_ = env.step(5 if t < 8 else 1 if t < 20 else 0)
            assert not tilted_from_ram(ale.getRAM()) and not red(obs)
        for _ in range(40):
            obs, *_ = env.step(6)  # UPFIRE held: a nudge every frame
            if tilted_from_ram(ale.getRAM()):
                break
        assert tilted_from_ram(ale.getRAM())
        frozen = 0.0
        for _ in range(1000):  # NOOP drains this one in about 100 frames
            if ale.lives() < 3:
                break
            obs, r, *_ = env.step(0)
            frozen += float(r)
            assert tilted_from_ram(ale.getRAM()) == red(obs) or ale.lives() < 3
        assert frozen == 0.0 and ale.lives() == 2
        assert not tilted_from_ram(ale.getRAM()) and not red(obs)
    finally:
        env.close()
