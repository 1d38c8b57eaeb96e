"""Pinball preprocessing: one definition, the same frames offline and online."""

from __future__ import annotations

import numpy as np
import pytest

from demokit.errors import ConfigError
from demokit.training.preprocess import (
    FrameStacker,
    gray84,
    pool_gray84,
    preprocess_episode,
    stack_indices,
)


def _screens(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, size=(n, 210, 160, 3), dtype=np.uint8)


def test_gray84_shape_and_values() -> None:
    white = np.full((210, 160, 3), 255, np.uint8)
    assert gray84(white).shape == (84, 84)
    assert gray84(white).dtype == np.uint8
    assert np.all(gray84(white) == 255)  # luminance weights sum to 1, area weights too
    red = np.zeros((210, 160, 3), np.uint8)
    red[..., 0] = 200
    assert np.all(gray84(red) == round(0.299 * 200))


def test_gray84_is_an_area_average() -> None:
    frame = np.zeros((210, 160, 3), np.uint8)
    frame[:105] = 255  # top half white
    g = gray84(frame)
    assert np.all(g[:42] == 255) and np.all(g[42:] == 0)
    assert gray84(_screens(3)).shape == (3, 84, 84)
    with pytest.raises(ConfigError, match="RGB"):
        gray84(np.zeros((84, 84), np.uint8))


def test_pooling_takes_the_max_of_two_frames() -> None:
    a = np.zeros((210, 160, 3), np.uint8)
    b = np.zeros((210, 160, 3), np.uint8)
    a[:, :80] = 255
    b[:, 80:] = 255
    assert np.all(pool_gray84(a, b) == 255)
    assert np.array_equal(pool_gray84(None, a), gray84(a))


@pytest.mark.parametrize("frames_per_step", [1, 4])
def test_offline_equals_online(frames_per_step: int) -> None:
    obs = _screens(23)
    offline = preprocess_episode(obs, frames_per_step)
    stacker = FrameStacker(frames_per_step)
    online_steps, online_stacks = [], []
    for t in range(len(obs) - 1):  # the policy sees observation t before acting at step t
        s = stacker.push(obs[t])
        if s is not None:
            online_steps.append(t)
            online_stacks.append(s)
    assert offline.steps.tolist() == online_steps
    assert np.array_equal(offline.stacks(), np.stack(online_stacks))
    every = 4 if frames_per_step == 1 else 1
    assert offline.steps.tolist() == list(range(0, 22, every))


def test_decision_frames_are_pooled_and_stacked() -> None:
    obs = _screens(13, seed=1)
    d = preprocess_episode(obs, 1)
    assert np.array_equal(d.frames[0], gray84(obs[0]))
    assert np.array_equal(d.frames[1], gray84(np.maximum(obs[3], obs[4])))
    stacks = d.stacks()
    assert stacks.shape == (3, 4, 84, 84)
    assert all(np.array_equal(stacks[0][i], d.frames[0]) for i in range(4))  # padded at start
    assert np.array_equal(stacks[2][3], d.frames[2]) and np.array_equal(stacks[2][2], d.frames[1])
    assert stack_indices(2).tolist() == [[0, 0, 0, 0], [0, 0, 0, 1]]


def test_reset_and_bad_frameskip() -> None:
    s = FrameStacker(1)
    obs = _screens(2)
    first = s.push(obs[0])
    s.reset()
    again = s.push(obs[0])
    assert first is not None and again is not None and np.array_equal(first, again)
    with pytest.raises(ConfigError, match="frameskip"):
        FrameStacker(3)


def _reference_gray84(frame: np.ndarray) -> np.ndarray:
    """The definition written plainly: dense integer area weights, exact, rounded half to even."""

    def weights(n_in: int, n_out: int) -> np.ndarray:
        # Output i covers [i * n_in, (i + 1) * n_in), input j covers [j * n_out, (j + 1) * n_out).
        w = np.zeros((n_out, n_in), np.int64)
        for i in range(n_out):
            for j in range(n_in):
                w[i, j] = max(0, min((i + 1) * n_in, (j + 1) * n_out) - max(i * n_in, j * n_out))
        return w

    h, w = frame.shape[:2]
    luma = frame.astype(np.int64) @ np.array([299, 587, 114], np.int64)  # thousandths
    total = weights(h, 84) @ luma @ weights(w, 84).T
    denominator = h * w * 1000
    q, r = np.divmod(total, denominator)
    q += (2 * r > denominator) | ((2 * r == denominator) & (q % 2 == 1))
    return q.astype(np.uint8)


@pytest.mark.parametrize("shape", [(210, 160), (84, 84), (100, 90), (213, 160)])
def test_gray84_equals_the_plain_definition_bit_for_bit(shape: tuple[int, int]) -> None:
    rng = np.random.default_rng(sum(shape))
    frames = rng.integers(0, 256, size=(5, *shape, 3), dtype=np.uint8)
    frames[1] //= 64  # few levels: many exact halves
    frames[2] = frames[2, :1, :1]  # one flat colour
    fast = gray84(frames)
    for frame, got in zip(frames, fast, strict=True):
        assert np.array_equal(got, _reference_gray84(frame))


def test_gray84_rounds_exact_halves_to_even() -> None:
    # Flat screens whose luminance is exactly k + 1/2: the area average is exact too.
    rng = np.random.default_rng(3)
    colours = rng.integers(0, 256, size=(20000, 3))
    thousandths = colours @ np.array([299, 587, 114])
    halves = colours[thousandths % 1000 == 500][:16]
    assert len(halves) >= 8
    frames = np.broadcast_to(halves[:, None, None, :], (len(halves), 210, 160, 3)).astype(np.uint8)
    got = gray84(frames)
    k = (halves @ np.array([299, 587, 114])) // 1000
    expected = np.where(k % 2 == 0, k, k + 1)
    assert np.array_equal(got[:, 0, 0], expected) and np.all(got == got[:, :1, :1])
