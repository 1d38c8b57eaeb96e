"""Atari Grand Challenge screens: listing, checking and decoding in parallel.

Screen ``i`` of trajectory ``<id>`` is ``screens/<game>/<id>/<i>.png``, a
160 x 210 8-bit RGB PNG. :func:`list_screens` checks that a trajectory's
screens are present and numbered ``0..N-1``; :func:`decode_screens` reads a
batch, checks every image's size and colour type, and optionally maps its
colours to ALE's and computes the Video Pinball bumper flag.
:class:`ScreenPipeline` runs batches in worker processes, a bounded number at
a time, and returns them in order, so memory stays flat however long a
trajectory is. The workers are spawned (``multiprocessing``'s ``spawn`` start
method), write frames into one buffer shared through an anonymous memory
descriptor (nothing in ``/dev/shm`` to leave behind), ignore Ctrl-C, and end
with the process that started them, even when it is killed.
"""

from __future__ import annotations

import hashlib
import os
import struct
import zlib
from collections import deque
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demokit._optional import require_package
from demokit._processes import available_cpus as available_cores
from demokit._processes import die_with_parent
from demokit.datasets.agc.palette import PaletteMap
from demokit.datasets.agc.parse import AGCProblemError
from demokit.datasets.core._images import (
    PNG_SIGNATURE,
    ImageError,
    check_header,
    max_encoded_bytes,
    open_image,
)
from demokit.envs.bumper import bumper_from_frames
from demokit.errors import DatasetError

#: Screen size as (height, width), and the array shape of one screen.
SCREEN_HW: tuple[int, int] = (210, 160)
SCREEN_SHAPE: tuple[int, int, int] = (210, 160, 3)
#: Screens per batch handed to a worker.
DEFAULT_BATCH = 128
#: A longer screen file is refused unread (a real one is a few kB).
_MAX_SCREEN_BYTES = max_encoded_bytes(SCREEN_HW[1], SCREEN_HW[0])


def list_screens(folder: Path, num_rows: int) -> list[Path]:
    """The screens ``0.png .. (num_rows-1).png`` of one trajectory, checked for presence.

    Args:
        folder: The trajectory's screen folder.
        num_rows: Rows of the trajectory file; one screen is expected per row.

    Returns:
        The paths in frame order.

    Raises:
        AGCProblemError: The folder is missing, the count differs from the row
            count, or the numbering is not ``0..N-1``.
    """
    try:
        names = [e.name for e in os.scandir(folder) if e.name.endswith(".png")]
    except FileNotFoundError:
        raise AGCProblemError(
            "screens", folder, None, "screens missing: expected a folder of N.png screens"
        ) from None
    except OSError as exc:
        raise AGCProblemError("screens", folder, None, f"cannot list the screens: {exc}") from None
    numbers: set[int] = set()
    for name in names:
        stem = name[:-4]
        if not stem.isdigit():
            raise AGCProblemError(
                "screens", folder / name, None, "expected screens named <frame>.png, got this name"
            )
        numbers.add(int(stem))
    if len(numbers) != num_rows:
        more = "more rows than screens" if num_rows > len(numbers) else "more screens than rows"
        raise AGCProblemError(
            "count",
            folder,
            None,
            f"expected {num_rows} screens (one per row), got {len(numbers)} ({more})",
        )
    missing = [i for i in range(num_rows) if i not in numbers]
    if missing:
        first_from_one = min(numbers) == 1 and max(numbers) == num_rows
        detail = (
            f"expected screens numbered 0..{num_rows - 1}, got 1..{num_rows} "
            "(early numbering from 1)"
            if first_from_one
            else f"expected screens numbered 0..{num_rows - 1}, screen {missing[0]}.png is missing"
        )
        raise AGCProblemError("screens", folder, None, detail)
    return [folder / f"{i}.png" for i in range(num_rows)]


@dataclass(frozen=True)
class DecodeSpec:
    """How a worker treats a batch: palette mapping and bumper detection."""

    palette_game: str | None = None
    bumper: bool = False
    max_distance: float = 30.0


@dataclass
class Batch:
    """One decoded batch: frames, optional bumper flags, each screen file's digest, and the
    colours of its screens that matched nothing or whose mapping is uncertain.

    ``digests`` is the SHA-256 of each screen file, 32 bytes each, in frame order: an
    episode's ``screens_sha256`` is the SHA-256 of all of them, whatever the batching.
    """

    frames: np.ndarray
    bumper: np.ndarray | None
    digests: bytes
    unmapped: frozenset[int] = frozenset()
    ambiguous: frozenset[int] = frozenset()


_PALETTES: dict[tuple[str, float], PaletteMap] = {}


def _palette(game: str, max_distance: float) -> PaletteMap:
    # One map per process, so what it learnt is reused across batches.
    key = (game, max_distance)
    if key not in _PALETTES:
        _PALETTES[key] = PaletteMap.for_game(game, max_distance)
    return _PALETTES[key]


def decode_screens(
    paths: Sequence[str | Path], spec: DecodeSpec = DecodeSpec(), out: np.ndarray | None = None
) -> Batch:
    """Decode and check a batch of screens.

    Args:
        paths: PNG files, in frame order.
        spec: Palette mapping and bumper detection to apply.
        out: Where to write the frames, shape (len(paths), 210, 160, 3) uint8
            (default: a new array).

    Returns:
        The :class:`Batch`; ``frames`` has shape (len(paths), 210, 160, 3).

    Raises:
        AGCProblemError: A file is unreadable, not a PNG, not 160 x 210, or not RGB.
    """
    pil = require_package("PIL.Image", "atari")
    if out is None:
        out = np.empty((len(paths), *SCREEN_SHAPE), np.uint8)
    digests = bytearray()
    pm = _palette(spec.palette_game, spec.max_distance) if spec.palette_game else None
    if pm is not None:
        pm.take_flagged()  # forget what an earlier (perhaps failed) batch left
    for i, path in enumerate(paths):
        try:
            with open(path, "rb") as fh:
                data = fh.read(_MAX_SCREEN_BYTES + 1)
        except OSError as exc:
            raise AGCProblemError("png", path, None, f"cannot read the screen: {exc}") from None
        if len(data) > _MAX_SCREEN_BYTES:
            raise AGCProblemError(
                "png",
                path,
                None,
                f"expected a screen of at most {_MAX_SCREEN_BYTES} bytes, got a larger file",
            )
        digests += hashlib.sha256(data).digest()
        out[i] = _decode_png(pil, data, path, pm)
    unmapped, ambiguous = pm.take_flagged() if pm is not None else (frozenset(), frozenset())
    flags = None
    if spec.bumper:
        flags = bumper_from_frames(out)
    return Batch(
        frames=out,
        bumper=flags,
        digests=bytes(digests),
        unmapped=unmapped,
        ambiguous=ambiguous,
    )


def _decode_png(pil: Any, data: bytes, path: str | Path, pm: PaletteMap | None) -> np.ndarray:
    # The header is checked by demokit's own parse (PNG only, 160 x 210) before any decoder.
    try:
        check_header(data, ["PNG"], (SCREEN_HW[1], SCREEN_HW[0]))
    except ImageError as exc:
        if exc.size is None:
            damaged = data.startswith(PNG_SIGNATURE)
            detail = f"cannot decode the PNG: {exc}" if damaged else str(exc)
            raise AGCProblemError("png", path, None, detail) from None
        w, h = exc.size
        hint = " (an uncropped 160x213 capture)" if exc.size == (160, 213) else ""
        raise AGCProblemError(
            "png", path, None, f"expected a 160x210 screen, got {w}x{h}{hint}"
        ) from None
    fast = _fast_rgb_png(pil, data)
    if fast is not None:
        return pm.apply_image(fast) if pm is not None else np.asarray(fast)
    try:
        with open_image(data, ["PNG"], (SCREEN_HW[1], SCREEN_HW[0])) as im:
            mode = im.mode
            if mode == "RGBA":
                if im.getextrema()[3][0] != 255:
                    raise AGCProblemError(
                        "png", path, None, "expected an opaque RGB screen, got transparent pixels"
                    )
                im = im.convert("RGB")
            elif mode == "P":
                im = im.convert("RGB")
            if im.mode == "RGB":
                return pm.apply_image(im) if pm is not None else np.asarray(im)
            raise AGCProblemError(
                "png", path, None, f"expected an 8-bit RGB screen, got mode {mode}"
            )
    except AGCProblemError:
        raise
    except Exception as exc:  # PIL raises many types on damaged files
        raise AGCProblemError("png", path, None, f"cannot decode the PNG: {exc}") from None


#: The frame buffer a worker shares with its pipeline (set by :func:`_worker_init`).
_SLAB: np.ndarray | None = None


class _SharedFd:
    """A file descriptor that travels to a spawned worker inside its start-up arguments.

    Pickled while the worker is being spawned, it is duplicated into the child
    (``multiprocessing.reduction.DupFd``); the child gets the descriptor's number.
    The buffer therefore needs no name a worker could open, and none is left behind
    whatever happens to the processes.
    """

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def __reduce__(self) -> tuple[Any, tuple[Any]]:
        from multiprocessing import reduction

        return (_detach_fd, (reduction.DupFd(self.fd),))


def _detach_fd(dup: Any) -> int:
    return int(dup.detach())


def _anonymous_file(size: int) -> int:
    """A descriptor of ``size`` bytes of shared memory with no name in any folder."""
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create("demokit-agc", os.MFD_CLOEXEC)
    else:  # not Linux: a temporary file, unlinked at once
        import tempfile

        shm = "/dev/shm"
        where = shm if os.path.isdir(shm) and os.access(shm, os.W_OK) else None
        fd, name = tempfile.mkstemp(prefix="demokit-agc-", dir=where)
        os.unlink(name)
    try:
        os.ftruncate(fd, size)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _map_slab(fd: int, slots: int, batch: int) -> np.ndarray:
    """The frame buffer of a pipeline: (slots, batch, 210, 160, 3) uint8, shared."""
    import mmap

    size = slots * batch * int(np.prod(SCREEN_SHAPE))
    mm = mmap.mmap(fd, size)
    return np.frombuffer(mm, np.uint8).reshape(slots, batch, *SCREEN_SHAPE)


def _worker_init(fd: Any, slots: int, batch: int) -> None:
    """Start-up of a decoding worker: die with the parent, leave Ctrl-C to it, map the buffer.

    The parent's Ctrl-C (or SIGTERM) ends the import; a worker that took the
    terminal's SIGINT itself would break the pool mid-batch.
    """
    import signal

    global _SLAB
    die_with_parent()
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    _SLAB = _map_slab(fd, slots, batch)
    os.close(fd)


def _ping() -> int:
    return os.getpid()


#: IHDR of the screens the fast path decodes: 160 x 210, 8-bit RGB, no interlace.
_SCREEN_IHDR = (160, 210, 8, 2, 0, 0, 0)


def _fast_rgb_png(pil: Any, data: bytes) -> Any:
    """Decode a plain 160 x 210 8-bit RGB PNG with PIL's zip decoder, skipping its
    generic file handling; ``None`` when the file is anything else or anything
    goes wrong, so that the caller takes the general (and checking) path."""
    try:
        pos, n = 8, len(data)
        ihdr = None
        idat: list[bytes] = []
        ended = False
        while pos + 12 <= n:
            length, ctype = struct.unpack_from(">I4s", data, pos)
            body = data[pos + 8 : pos + 8 + length]
            if len(body) != length:
                return None
            (crc,) = struct.unpack_from(">I", data, pos + 8 + length)
            if ctype in (b"IHDR", b"IDAT") and zlib.crc32(body, zlib.crc32(ctype)) != crc:
                return None
            if ctype == b"IHDR":
                ihdr = struct.unpack(">IIBBBBB", body)
            elif ctype == b"IDAT":
                idat.append(body)
            elif ctype == b"IEND":
                ended = True
                break
            elif ctype[0] & 0x20 == 0:  # an unknown critical chunk (a palette...)
                return None
            pos += 12 + length
        if not ended or ihdr != _SCREEN_IHDR or not idat:
            return None
        image = pil.new("RGB", (160, 210))
        decoder = pil._getdecoder("RGB", "zip", ("RGB", 0))
        try:
            decoder.setimage(image.im, (0, 0, 160, 210))
            consumed, err = decoder.decode(b"".join(idat))
        finally:
            decoder.cleanup()
        if consumed >= 0 or err < 0:
            return None
        return image
    except Exception:  # internal API changed, or odd bytes: the general path decides
        return None


def _decode_job(
    paths: list[str], spec: DecodeSpec, slot: int | None = None
) -> Batch | AGCProblemError:
    # Workers return the problem rather than raise it, so its fields survive pickling.
    # With a slot, frames go to the shared buffer and only the rest is sent back.
    try:
        if slot is None or _SLAB is None:
            return decode_screens(paths, spec)
        buf = _SLAB[slot, : len(paths)]
        result = decode_screens(paths, spec, out=buf)
        result.frames = np.empty((0, *SCREEN_SHAPE), np.uint8)
        return result
    except AGCProblemError as exc:
        return exc


@dataclass(frozen=True)
class Job:
    """The screens of one trajectory to decode, under a caller's key."""

    key: Any
    paths: Sequence[Path]
    spec: DecodeSpec


@dataclass
class JobBatch:
    """A decoded batch of a job: ``start`` is the first frame's index in the job."""

    key: Any
    start: int
    last: bool
    result: Batch | AGCProblemError


class ScreenPipeline:
    """Decodes the screens of many trajectories in worker processes, in order.

    At most ``window`` batches are in flight at once, so memory is bounded by
    ``window * batch_size`` frames whatever the trajectory lengths. With
    ``workers == 1`` batches are decoded in the calling process.

    Args:
        workers: Worker processes (>= 1).
        batch_size: Screens per batch (>= 1).
        window: Batches in flight (default ``2 * workers + 1``).
    """

    def __init__(self, workers: int, batch_size: int = DEFAULT_BATCH, window: int | None = None):
        self.workers = max(1, int(workers))
        self.batch_size = max(1, int(batch_size))
        self.window = max(1, int(window) if window else 2 * self.workers + 1)
        self._pool: ProcessPoolExecutor | None = None
        self._slab: np.ndarray | None = None
        self._fd: int | None = None  # kept open: a worker started later gets it too
        self._pings: list[Future[Any]] = []  # the workers' start-up, waited for by run()

    @property
    def slots(self) -> int:
        """Frame buffers shared with the workers: those in flight plus the one being consumed."""
        return self.window + 1

    def __enter__(self) -> ScreenPipeline:
        if self.workers > 1:
            import multiprocessing as mp
            import signal

            size = self.slots * self.batch_size * int(np.prod(SCREEN_SHAPE))
            self._fd = fd = _anonymous_file(size)
            try:
                self._slab = _map_slab(fd, self.slots, self.batch_size)
                self._pool = ProcessPoolExecutor(
                    self.workers,
                    mp_context=mp.get_context("spawn"),
                    initializer=_worker_init,
                    initargs=(_SharedFd(fd), self.slots, self.batch_size),
                )
                # Start every worker now, with Ctrl-C blocked until each ignores it. They
                # start up (imports, tables) while the caller goes on (a scan): the
                # first run() waits for them.
                old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
                try:
                    self._pings = [self._pool.submit(_ping) for _ in range(self.workers)]
                finally:
                    signal.pthread_sigmask(signal.SIG_SETMASK, old)
            except BaseException:
                self.__exit__(None, None, None)
                raise
        return self

    def _wait_started(self) -> None:
        """Wait until every worker has started (a worker that died: DatasetError)."""
        pings, self._pings = self._pings, []
        for ping in pings:
            self._result(ping)

    def __exit__(self, *exc: object) -> None:
        self._pings = []
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
        self._slab = None
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def _submit(self, chunk: list[str], spec: DecodeSpec, slot: int) -> Future[Any]:
        assert self._pool is not None
        future: Future[Any] = Future()
        try:
            return self._pool.submit(_decode_job, chunk, spec, slot)
        except RuntimeError as exc:  # BrokenProcessPool: a worker died
            future.set_exception(exc)
            return future

    def _result(self, future: Future[Any]) -> Any:
        """A worker's result; a worker that died is a one-line DatasetError."""
        from concurrent.futures.process import BrokenProcessPool

        try:
            return future.result()
        except BrokenProcessPool as exc:
            raise DatasetError(
                f"Expected the screen-decoding workers to keep running, got one that died "
                f"({exc}; killed, or out of memory?); the episode being imported was not kept: "
                "run the import again (with fewer --workers if memory is short)"
            ) from None

    def run(self, jobs: Iterable[Job]) -> Iterator[JobBatch]:
        """Decode every job's screens; yields batches in job and frame order.

        A yielded batch's frames are valid until the next batch is asked for
        (they may live in a buffer shared with the workers): copy what must
        outlive that.
        """
        self._wait_started()
        pending: deque[_Pending] = deque()
        free: deque[int] = deque(range(self.slots))
        held: int | None = None

        def batches() -> Iterator[tuple[Any, int, bool, list[str], DecodeSpec]]:
            for job in jobs:
                n = len(job.paths)
                for start in range(0, n, self.batch_size):
                    chunk = [str(p) for p in job.paths[start : start + self.batch_size]]
                    yield job.key, start, start + self.batch_size >= n, chunk, job.spec

        def collect() -> JobBatch:
            nonlocal held
            item = pending.popleft()
            if item.future is None:
                result = _decode_job(item.chunk, item.spec)
            else:
                result = self._result(item.future)
                if isinstance(result, Batch) and self._slab is not None:
                    result.frames = self._slab[item.slot, : len(item.chunk)]
            if held is not None:
                free.append(held)
            held = item.slot
            return JobBatch(item.key, item.start, item.last, result)

        for key, start, last, chunk, spec in batches():
            if len(pending) >= self.window:
                yield collect()
            fut = None
            slot = -1
            if self._pool is not None:
                if held is not None:
                    free.append(held)
                    held = None
                slot = free.popleft()
                fut = self._submit(chunk, spec, slot)
            pending.append(_Pending(key, start, last, fut, chunk, spec, slot))
        while pending:
            yield collect()


@dataclass
class _Pending:
    key: Any
    start: int
    last: bool
    future: Future[Any] | None
    chunk: list[str]
    spec: DecodeSpec
    slot: int


__all__ = [
    "DEFAULT_BATCH",
    "SCREEN_SHAPE",
    "Batch",
    "DecodeSpec",
    "Job",
    "JobBatch",
    "ScreenPipeline",
    "available_cores",
    "decode_screens",
    "list_screens",
]
