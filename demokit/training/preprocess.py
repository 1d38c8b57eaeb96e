"""Video Pinball preprocessing: the one definition used in training and in play.

The DeepMind Atari preprocessing, written out with numpy:

1. **Frame skip 4 with max-pooling.** The policy decides every 4 emulator
   frames and holds its action in between. The frame it sees at a decision is
   the pixel-wise maximum of the last two emulator frames (Atari sprites
   flicker between frames).
2. **84×84 grayscale.** Luminance ``0.299 R + 0.587 G + 0.114 B``, then an
   area-average resize of the 210×160 screen to 84×84, rounded half to even to
   ``uint8``; computed exactly (integer weights), so the same on every machine.
3. **4 stacked frames.** The network input is the last 4 decision frames,
   oldest first; at the start of an episode the first frame is repeated.

Episodes stored with the emulator's frameskip 1 (people at 60 Hz, the
Atari Grand Challenge) have one observation per emulator frame, so a
decision falls on every 4th step and pooling uses the previous step's
frame. With ``frames_per_step = 4`` (the emulator already skipping) every
step is a decision and no pooling is possible: ALE returns only the last
frame.

:func:`preprocess_episode` turns a whole stored episode into decision frames
for training, and :func:`decision_blocks` does the same a block of decisions at
a time, reading only the screens it needs (the on-disk cache of
:mod:`demokit.training.frame_cache` is built with it); :class:`FrameStacker`
does the same online, one observation at a time, for a playing policy. All go
through :func:`pool_gray84`, and a test checks that they agree frame for frame.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from demokit.errors import ConfigError

#: Side of the square network input.
FRAME_SIZE = 84
#: Emulator frames per decision.
SKIP = 4
#: Decision frames stacked into one network input.
STACK = 4
#: Version of the preprocessing below; part of the key of every cached decision frame
#: (:mod:`demokit.training.frame_cache`), so a change here must bump it.
PREPROCESS_VERSION = "pinball-gray84-skip4-max2/2"
#: ITU-R 601 luminance weights, in thousandths (R, G, B), and their sum.
_LUMA_INT = np.array([299, 587, 114], np.int64)
_LUMA_TOTAL = 1000


@lru_cache(maxsize=8)
def _area_weights(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Integer weights of an area-average resize along one axis, as taps.

    Measured in units of ``1 / n_out`` of an input pixel, output ``i`` covers
    ``[i * n_in, (i + 1) * n_in)`` and input ``j`` covers ``[j * n_out, (j + 1) * n_out)``;
    their overlaps are integers that sum to ``n_in`` for every output. Divided by
    their greatest common divisor, they are returned as ``(index, weight, total)``:
    ``(n_out, k)`` input indices and weights (``k`` taps, a padding tap has weight 0),
    and the sum of every output's weights.
    """
    w = np.zeros((n_out, n_in), np.int64)
    for i in range(n_out):
        lo, hi = i * n_in, (i + 1) * n_in
        for j in range(lo // n_out, min(n_in, -(-hi // n_out))):
            w[i, j] = max(0, min(hi, (j + 1) * n_out) - max(lo, j * n_out))
    g = int(np.gcd.reduce(w[w > 0]))
    w //= g
    k = int((w > 0).sum(axis=1).max())
    index = np.zeros((n_out, k), np.intp)
    weight = np.zeros((n_out, k), np.int64)
    for i in range(n_out):
        (cols,) = np.nonzero(w[i])
        index[i, : len(cols)] = cols
        weight[i, : len(cols)] = w[i, cols]
    return index, weight, n_in // g


#: Screens converted at once inside :func:`gray84`: small enough that the copies stay in
#: the CPU's caches.
_GRAY_BATCH = 16


def gray84(frames: np.ndarray) -> np.ndarray:
    """RGB screens ``(..., H, W, 3)`` to ``(..., 84, 84)`` uint8 grayscale.

    Luminance ``(299 R + 587 G + 114 B) / 1000`` averaged over each output pixel's
    area, rounded half to even. Every step is exact integer arithmetic (the
    weights are integers over a common denominator), so the result is the same on
    every machine and library build; only the rounding at the end is a choice.
    """
    f = np.asarray(frames)
    if f.ndim < 3 or f.shape[-1] != 3:
        raise ConfigError(f"Expected RGB frames of shape (..., H, W, 3), got {f.shape}")
    lead = f.shape[:-3]
    height, width = f.shape[-3], f.shape[-2]
    flat = f.reshape(-1, height, width, 3)
    if flat.dtype != np.uint8:
        flat = flat.astype(np.uint8)
    yi, yw, ysum = _area_weights(height, FRAME_SIZE)
    xi, xw, xsum = _area_weights(width, FRAME_SIZE)
    denominator = float(ysum * xsum * _LUMA_TOTAL)
    # Exact integers throughout: rows in int16 (255 * ysum fits), luminance in float32
    # while below 2**24, then float64 (exact below 2**53). The sum over a pixel's area
    # is an integer V, and V / denominator is rounded correctly: a quotient is never
    # within float64's error of a tie unless it is one.
    row_type = np.int16 if 255 * ysum <= np.iinfo(np.int16).max else np.int64
    luma_type = np.float32 if 255 * ysum * _LUMA_TOTAL < 2**24 else np.float64
    ytaps = [(yi[:, t], yw[:, t, None, None].astype(row_type)) for t in range(yi.shape[1])]
    xtaps = [(xi[:, t], xw[:, t].astype(np.float64)) for t in range(xi.shape[1])]
    luma_weights = _LUMA_INT.astype(luma_type)
    out = np.empty((len(flat), FRAME_SIZE, FRAME_SIZE), np.uint8)
    for i in range(0, len(flat), _GRAY_BATCH):
        rgb = flat[i : i + _GRAY_BATCH]
        rows = rgb[:, ytaps[0][0]] * ytaps[0][1]  # (n, 84, W, 3): weighted input rows
        for index, weight in ytaps[1:]:
            rows += rgb[:, index] * weight
        luma = rows.astype(luma_type) @ luma_weights  # (n, 84, W)
        total = luma[:, :, xtaps[0][0]] * xtaps[0][1]  # (n, 84, 84), float64
        for index, weight in xtaps[1:]:
            total += luma[:, :, index] * weight
        total /= denominator
        out[i : i + len(total)] = np.rint(total, out=total)
    return out.reshape(*lead, FRAME_SIZE, FRAME_SIZE)


def pool_gray84(previous: np.ndarray | None, current: np.ndarray) -> np.ndarray:
    """Max-pool two consecutive screens (``previous`` may be ``None``) and apply :func:`gray84`."""
    cur = np.asarray(current)
    pooled = cur if previous is None else np.maximum(np.asarray(previous), cur)
    return gray84(pooled)


def decision_interval(frames_per_step: int) -> int:
    """Env steps between decisions: 4 for frameskip-1 episodes, 1 when the env skips 4."""
    if frames_per_step not in (1, SKIP):
        raise ConfigError(
            f"Expected Video Pinball episodes with frameskip 1 or {SKIP}, got {frames_per_step}; "
            "record with the play settings (frameskip 1) or the train settings (frameskip 4)"
        )
    return SKIP // frames_per_step


@dataclass(frozen=True)
class DecisionFrames:
    """The decisions of one episode, preprocessed.

    Attributes:
        frames: ``(m, 84, 84)`` uint8, one pooled grayscale frame per decision.
        steps: ``(m,)`` the step index ``t`` of each decision (its label is ``actions[t]``).
        stack_index: ``(m, 4)`` indices into ``frames`` of each decision's stack, oldest first.
    """

    frames: np.ndarray
    steps: np.ndarray
    stack_index: np.ndarray

    def stacks(self) -> np.ndarray:
        """``(m, 4, 84, 84)`` network inputs (a copy; mind the memory)."""
        return self.frames[self.stack_index]


def stack_indices(m: int) -> np.ndarray:
    """``(m, 4)``: decision ``j`` stacks frames ``j-3..j``, clipped at the first frame."""
    j = np.arange(m)[:, None] + np.arange(-(STACK - 1), 1)[None, :]
    return np.maximum(j, 0)


def decision_steps(num_steps: int, frames_per_step: int = 1) -> np.ndarray:
    """The step index of every decision of an episode of ``num_steps`` steps: ``0, k, 2k, ...``."""
    every = decision_interval(frames_per_step)
    return np.arange(0, max(int(num_steps), 0), every, dtype=np.int64)


#: Decisions preprocessed per read of screens (at most 256 frames of 100 KB at frameskip 1).
DECISION_BLOCK = 64


def decision_blocks(
    read: Callable[[int, int], np.ndarray],
    num_steps: int,
    frames_per_step: int = 1,
    block: int = DECISION_BLOCK,
) -> Iterator[np.ndarray]:
    """Preprocess an episode's decisions a block at a time, reading only the screens needed.

    Args:
        read: ``read(start, stop)`` returns the screens ``[start, stop)`` of the
            episode (``T + 1`` of them: the reset screen, then one per step).
        num_steps: ``T``.
        frames_per_step: The emulator frameskip the episode was recorded with (1 or 4).
        block: Decisions per read.

    Yields:
        ``(n, 84, 84)`` uint8 decision frames, in order; together they are
        :func:`preprocess_episode`'s ``frames``.
    """
    steps = decision_steps(num_steps, frames_per_step)
    pool = decision_interval(frames_per_step) > 1
    for i in range(0, len(steps), max(1, int(block))):
        s = steps[i : i + block]
        lo = max(int(s[0]) - 1, 0) if pool else int(s[0])
        screens = np.asarray(read(lo, int(s[-1]) + 1))
        cur = screens[s - lo]
        # At t = 0 the previous frame is the reset frame itself: max(o_0, o_0) = o_0.
        prev = screens[np.maximum(s - 1, lo) - lo] if pool else None
        yield pool_gray84(prev, cur)


def preprocess_episode(
    observations: np.ndarray, frames_per_step: int = 1, num_steps: int | None = None
) -> DecisionFrames:
    """Preprocess a stored episode's screens for cloning.

    Args:
        observations: ``(T + 1, 210, 160, 3)`` uint8 screens (reset, then one per step).
        frames_per_step: The emulator frameskip the episode was recorded with (1 or 4).
        num_steps: ``T``; defaults to ``len(observations) - 1``.

    Returns:
        The :class:`DecisionFrames`; decisions fall on steps ``0, k, 2k, ... < T``
        with ``k = decision_interval(frames_per_step)``.
    """
    obs = np.asarray(observations)
    t_total = len(obs) - 1 if num_steps is None else int(num_steps)
    steps = decision_steps(t_total, frames_per_step)
    blocks = list(decision_blocks(lambda a, b: obs[a:b], t_total, frames_per_step))
    frames = np.concatenate(blocks) if blocks else np.zeros((0, FRAME_SIZE, FRAME_SIZE), np.uint8)
    return DecisionFrames(frames, steps, stack_indices(len(steps)))


class FrameStacker:
    """Online preprocessing for a playing policy: call :meth:`push` with every env observation.

    >>> s = FrameStacker(frames_per_step=1)
    >>> screen = np.zeros((210, 160, 3), np.uint8)
    >>> [s.push(screen) is not None for _ in range(5)]
    [True, False, False, False, True]
    """

    def __init__(self, frames_per_step: int = 1) -> None:
        self.every = decision_interval(frames_per_step)
        self.reset()

    def reset(self) -> None:
        """Start a new episode."""
        self._t = 0
        self._previous: np.ndarray | None = None
        self._stack: list[np.ndarray] = []

    def push(self, observation: np.ndarray) -> np.ndarray | None:
        """Feed the observation of step ``t``; at a decision step return the ``(4, 84, 84)`` stack.

        Returns ``None`` between decisions (the policy holds its action).
        """
        obs = np.asarray(observation)
        out: np.ndarray | None = None
        if self._t % self.every == 0:
            prev = self._previous if self.every > 1 else None
            frame = pool_gray84(prev, obs)
            if not self._stack:
                self._stack = [frame] * STACK
            else:
                self._stack = [*self._stack[1:], frame]
            out = np.stack(self._stack)
        self._previous = obs
        self._t += 1
        return out


__all__ = [
    "DECISION_BLOCK",
    "FRAME_SIZE",
    "PREPROCESS_VERSION",
    "SKIP",
    "STACK",
    "DecisionFrames",
    "FrameStacker",
    "decision_blocks",
    "decision_interval",
    "decision_steps",
    "gray84",
    "pool_gray84",
    "preprocess_episode",
    "stack_indices",
]
