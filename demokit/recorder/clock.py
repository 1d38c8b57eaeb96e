"""A fixed-rate frame clock that measures its own jitter.

``pygame.time.Clock.tick`` sleeps in whole milliseconds and drifts; this clock
keeps absolute deadlines (``start + n * period``), sleeps until shortly before
each one and spins the last stretch, and records every frame time so the
achieved rate and the jitter (p50/p99 frame time) can be reported.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from demokit.errors import ConfigError


@dataclass(frozen=True)
class FrameStats:
    """Summary of measured frame times (seconds)."""

    frames: int
    target_fps: float | None
    achieved_fps: float | None
    p50: float | None
    p99: float | None
    max: float | None

    def to_dict(self) -> dict[str, float | int | None]:
        return {
            "frames": self.frames,
            "target_fps": self.target_fps,
            "achieved_fps": self.achieved_fps,
            "p50_ms": None if self.p50 is None else self.p50 * 1e3,
            "p99_ms": None if self.p99 is None else self.p99 * 1e3,
            "max_ms": None if self.max is None else self.max * 1e3,
        }


class FrameClock:
    """Paces a loop at ``fps`` frames per second (``None`` or 0: as fast as possible).

    Call :meth:`tick` once per frame, after the frame's work. When a frame
    overruns by more than a whole period the schedule restarts from now rather
    than bursting to catch up.

    Args:
        fps: Target frame rate, or ``None``/``0`` for no cap.
        spin_s: How long before a deadline to stop sleeping and spin.
    """

    def __init__(self, fps: float | None, spin_s: float = 0.0015) -> None:
        if fps is not None and fps < 0:
            raise ConfigError(f"Expected fps >= 0 (0 = uncapped), got {fps}")
        self.fps = float(fps) if fps else None
        self.period = 1.0 / self.fps if self.fps else 0.0
        self.spin_s = spin_s
        self._last: float | None = None
        self._deadline: float | None = None
        self.frame_times: list[float] = []

    def tick(self) -> float:
        """Wait for the next frame deadline; return the frame time just measured (0 at first)."""
        now = time.perf_counter()
        if self.period and self._deadline is not None:
            remaining = self._deadline - now
            if remaining > self.spin_s:
                time.sleep(remaining - self.spin_s)
            while time.perf_counter() < self._deadline:
                pass
            now = time.perf_counter()
        dt = 0.0 if self._last is None else now - self._last
        if self._last is not None:
            self.frame_times.append(dt)
        self._last = now
        if self.period:
            if self._deadline is None or now - self._deadline > self.period:
                self._deadline = now + self.period
            else:
                self._deadline += self.period
        return dt

    @property
    def achieved_fps(self) -> float | None:
        """Frames per second over the recent frames (up to the last 60)."""
        recent = self.frame_times[-60:]
        if not recent:
            return None
        mean = float(np.mean(recent))
        return 1.0 / mean if mean > 0 else None

    def stats(self) -> FrameStats:
        """Frame-time summary over every frame measured."""
        ft = np.asarray(self.frame_times, dtype=np.float64)
        if ft.size == 0:
            return FrameStats(0, self.fps, None, None, None, None)
        mean = float(ft.mean())
        return FrameStats(
            frames=int(ft.size),
            target_fps=self.fps,
            achieved_fps=1.0 / mean if mean > 0 else None,
            p50=float(np.percentile(ft, 50)),
            p99=float(np.percentile(ft, 99)),
            max=float(ft.max()),
        )
