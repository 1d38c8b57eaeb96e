"""Is the ball between the upper-right bumpers? Two detectors that agree.

Video Pinball's known exploit traps the ball in the gap between the two
upper-right posts (the "bumpers"), where it bounces for ever while the table
is nudged. The gap is :data:`REGION`: columns 108-115 and rows 48-79 of the
210 x 160 screen, the black space between the posts at columns 104-107 and
116-119 (rows 48-79).

- :func:`bumper_from_ram` reads the ball position from the emulator's RAM:
  the ball is a 2 x 4 pixel sprite whose columns are ``ram[67]`` and
  ``ram[67] + 1`` and whose rows are ``ram[68] - 3`` to ``ram[68]``.
- :func:`bumper_from_frame` and :func:`bumper_from_frames` read the screen
  alone (for the Atari Grand Challenge, which has no RAM). The ball is drawn
  in the table's colour, and nothing else of that colour lies in the gap, so
  the detector counts gap pixels close to the table colour, which it reads
  from a patch of the left wall of the same frame. Closeness is a distance
  threshold, never colour equality, so palettes that differ by a few levels
  (the Atari Grand Challenge's) and the game's colour cycling give the same
  answer.

Both flag a frame when at least :data:`MIN_PIXELS` ball pixels are in the gap.

:func:`tilted_from_ram` says whether the table is tilted (nudged too often):
the score then freezes and the bar at the top of the screen turns red
(:data:`TILT_COLOUR`) until the ball drains; the ball in play is dead.
"""

from __future__ import annotations

import numpy as np

from demokit._optional import require_package

#: The bumper gap as (row_start, row_stop, col_start, col_stop), half-open, in
#: the 210 x 160 screen.
REGION: tuple[int, int, int, int] = (48, 80, 108, 116)
#: Ball pixels that must lie in the gap for a frame to be flagged.
MIN_PIXELS = 2
#: RAM addresses of the ball's column and bottom row.
RAM_BALL_X = 67
RAM_BALL_Y = 68
#: Ball sprite size in pixels (width, height).
BALL_SIZE: tuple[int, int] = (2, 4)
#: Where the table colour is read: a patch of the left wall, (rows, cols).
WALL_PATCH: tuple[slice, slice] = (slice(96, 104), slice(3, 7))
#: RAM address of the tilt flag: 255 from the frame the table tilts until its ball
#: drains, 0 otherwise (the only values seen in 120,000 frames of random play and
#: in planner games).
RAM_TILT = 43
#: The colour of the top bar of a tilted table (rows 0-3 of the screen), RGB.
TILT_COLOUR: tuple[int, int, int] = (167, 26, 26)
#: Largest per-channel difference from the table colour still counted as ball.
COLOUR_TOLERANCE = 40

_R0, _R1, _C0, _C1 = REGION


def ball_from_ram(ram: np.ndarray) -> tuple[int, int]:
    """The ball's (column, bottom row) on the screen, from RAM.

    >>> ram = np.zeros(128, np.uint8); ram[67], ram[68] = 110, 60
    >>> ball_from_ram(ram)
    (110, 60)
    """
    return int(ram[RAM_BALL_X]), int(ram[RAM_BALL_Y])


def _overlap(x: np.ndarray | int, y: np.ndarray | int) -> np.ndarray:
    """Pixels of the ball sprite at column ``x``, bottom row ``y`` inside the gap."""
    w, h = BALL_SIZE
    ox = np.clip(np.minimum(np.asarray(x) + w, _C1) - np.maximum(x, _C0), 0, None)
    oy = np.clip(
        np.minimum(np.asarray(y) + 1, _R1) - np.maximum(np.asarray(y) - h + 1, _R0), 0, None
    )
    return ox * oy


def bumper_from_ram(ram: np.ndarray) -> bool:
    """True when the emulator's RAM puts the ball between the upper-right bumpers.

    Args:
        ram: The 128-byte Atari RAM (``ale.getRAM()``).

    >>> ram = np.zeros(128, np.uint8); ram[67], ram[68] = 110, 60
    >>> bumper_from_ram(ram)
    True
    >>> ram[67] = 40
    >>> bumper_from_ram(ram)
    False
    """
    x = int(ram[RAM_BALL_X])
    y = int(ram[RAM_BALL_Y])
    w, h = BALL_SIZE
    ox = min(x + w, _C1) - max(x, _C0)
    oy = min(y + 1, _R1) - max(y - h + 1, _R0)
    return ox > 0 and oy > 0 and ox * oy >= MIN_PIXELS


def tilted_from_ram(ram: np.ndarray) -> bool:
    """True when the emulator's RAM says the table is tilted (its ball is dead).

    >>> ram = np.zeros(128, np.uint8)
    >>> tilted_from_ram(ram)
    False
    >>> ram[43] = 255
    >>> tilted_from_ram(ram)
    True
    """
    return bool(ram[RAM_TILT])


def bumper_from_rams(rams: np.ndarray) -> np.ndarray:
    """:func:`bumper_from_ram` for a stack of RAM snapshots, shape (N, 128)."""
    rams = np.asarray(rams)
    x = rams[:, RAM_BALL_X].astype(np.int64)
    y = rams[:, RAM_BALL_Y].astype(np.int64)
    return np.asarray(_overlap(x, y) >= MIN_PIXELS)


def bumper_from_frames(frames: np.ndarray) -> np.ndarray:
    """True for each frame that shows the ball between the upper-right bumpers.

    Args:
        frames: RGB screens, shape (N, 210, 160, 3), uint8 (emulator or Atari
            Grand Challenge; a palette a few levels off is fine).

    Returns:
        Boolean array of shape (N,).

    Raises:
        ValueError: When the frames are not (N, 210, 160, 3).
    """
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[1:] != (210, 160, 3):
        raise ValueError(f"Expected frames of shape (N, 210, 160, 3), got {frames.shape}")
    wall = frames[:, WALL_PATCH[0], WALL_PATCH[1]].reshape(len(frames), -1, 3)
    table = np.median(wall, axis=1).astype(np.int16)  # (N, 3)
    gap = frames[:, _R0:_R1, _C0:_C1].astype(np.int16)  # (N, 32, 8, 3)
    diff = np.abs(gap - table[:, None, None, :]).max(axis=-1)
    count = (diff <= COLOUR_TOLERANCE).sum(axis=(1, 2))
    return np.asarray(count >= MIN_PIXELS)


def bumper_from_frame(frame: np.ndarray) -> bool:
    """:func:`bumper_from_frames` for one frame of shape (210, 160, 3)."""
    frame = np.asarray(frame)
    if frame.shape != (210, 160, 3):
        raise ValueError(f"Expected a frame of shape (210, 160, 3), got {frame.shape}")
    return bool(bumper_from_frames(frame[None])[0])


def emulator_samples(
    n: int, seed: int = 0, planted_fraction: float = 0.3, frames_per_plant: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """Emulator frames with the ball all over the table, and their RAM.

    Plays Video Pinball with random actions (one frame per step, no sticky
    actions) and, for about ``planted_fraction`` of the frames, places the
    ball with the RAM setter: half of the placements anywhere on the table,
    half in and around the bumper gap, each followed by ``frames_per_plant``
    frames of play. Used to check that the two detectors agree.

    Args:
        n: Number of frames.
        seed: Seed of the emulator and of the action and placement choices.
        planted_fraction: Share of frames that follow a placement, in ``[0, 1]``.
        frames_per_plant: Frames recorded after each placement (>= 1).

    Returns:
        ``(frames, rams)``: uint8 arrays of shapes (n, 210, 160, 3) and (n, 128).
    """
    ale_py = require_package("ale_py", "atari")
    ale = ale_py.ALEInterface()
    ale.setLoggerMode(ale_py.LoggerMode.Error)
    ale.setInt("random_seed", int(seed))
    ale.setFloat("repeat_action_probability", 0.0)
    ale.setInt("frame_skip", 1)
    ale.loadROM(ale_py.roms.get_rom_path("video_pinball"))
    actions = ale.getMinimalActionSet()
    rng = np.random.default_rng(seed)
    frames = np.empty((n, 210, 160, 3), np.uint8)
    rams = np.empty((n, 128), np.uint8)
    i = 0
    r0, r1, c0, c1 = REGION
    while i < n:
        if rng.random() < planted_fraction / frames_per_plant:
            if rng.random() < 0.5:
                x, y = int(rng.integers(8, 152)), int(rng.integers(20, 185))
            else:
                x = int(rng.integers(c0 - 4, c1 + 3))
                y = int(rng.integers(r0 - 6, r1 + 8))
            ale.setRAM(RAM_BALL_X, x)
            ale.setRAM(RAM_BALL_Y, y)
            steps = frames_per_plant
        else:
            steps = 1
        for _ in range(min(steps, n - i)):
            ale.act(actions[int(rng.integers(len(actions)))])
            if ale.game_over():
                ale.reset_game()
            ale.getScreenRGB(frames[i])
            rams[i] = ale.getRAM()
            i += 1
    return frames, rams
