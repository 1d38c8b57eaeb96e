"""The on-disk cache of preprocessed Video Pinball decision frames.

A Pinball fit turns every episode's 210×160 RGB screens into 84×84 grayscale
decision frames (:mod:`demokit.training.preprocess`). That costs far more
than training reads, and the raw screens of one long episode take gigabytes,
so each episode is preprocessed once, a block of screens at a time
(:meth:`~demokit.datasets.core.api.DatasetReader.load_range`, so an episode is never
loaded whole), and the result is kept on disk for every later fit, seed and
sweep cell.

**Where.** ``$DEMOKIT_CACHE_DIR/frames`` when that variable is set, else
``$XDG_CACHE_HOME/demokit/frames``, else ``~/.cache/demokit/frames``: a user
cache folder, since datasets may sit on read-only or shared storage.
``demokit cache`` shows its size and ``demokit cache --clear`` empties it
(it removes only the files this module writes); deleting the folder is just
as safe. Setting ``DEMOKIT_CACHE_DIR=off`` turns the cache off (frames are
then preprocessed in memory at every load).

**Keys.** An entry belongs to one episode: its id and checksum (the parts of
the dataset's fingerprint), its number of steps, its frameskip and
:data:`~demokit.training.preprocess.PREPROCESS_VERSION`. Equal episodes share
an entry whichever dataset file holds them (a copy, a converted dataset, one
with more episodes appended), and any change to an episode or to the
preprocessing misses the old entry.

**Format.** Per entry, ``<key>.npy`` holds the ``(m, 84, 84)`` uint8 frames
(plain ``.npy``, never unpickled) and ``<key>.json`` its manifest: shape,
CRC-32 of the frames, what the key was made of, the episode's actions with
their SHA-256, and whether the episode was checked against its checksum when
the entry was built. Both are written to temporary files and
``os.replace``-d, frames first; an entry counts only when its manifest names
frames of the right shape and CRC, so a crash at any moment leaves no half
entry, and a damaged one (truncated, bit-flipped, a stray file) is detected
on use and rebuilt.

**Building** (:meth:`FrameCache.build`) runs one worker process per CPU,
each building whole episodes exactly as one process does (the same bytes).
**Reading** (:class:`CachedFrames`) gathers a batch's frames with positioned
reads, so a fit's resident memory does not grow with the frames it has read.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import multiprocessing as mp
import os
import tempfile
import time
import zlib
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import fsync_dir, write_json_atomic
from demokit._processes import available_cpus, die_with_parent, worker_context
from demokit._progress import Bar
from demokit._safe import parse_json_object
from demokit.datasets import open_dataset
from demokit.datasets.core.schema import array_entry, combine_checksum
from demokit.errors import DatasetError, IntegrityError
from demokit.training.preprocess import (
    DECISION_BLOCK,
    FRAME_SIZE,
    PREPROCESS_VERSION,
    decision_blocks,
    decision_steps,
)

#: Environment variable naming the cache folder (``off`` turns the cache off).
CACHE_ENV = "DEMOKIT_CACHE_DIR"
#: Format tag of the manifests.
MANIFEST_FORMAT = "demokit-frame-cache/1"
#: Screens of a frameskip-1 Pinball episode, as stored.
SCREEN_SHAPE = (210, 160, 3)

#: Entries this process has checked (path, inode, size, mtime): not hashed again.
_VERIFIED: set[tuple[str, int, int, int]] = set()


def default_cache_dir() -> Path | None:
    """The cache folder (see the module doc), or ``None`` when the cache is off."""
    env = os.environ.get(CACHE_ENV, "").strip()
    if env.lower() in ("off", "none", "0", "false"):
        return None
    if env:
        return Path(env).expanduser() / "frames"
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "demokit" / "frames"


@dataclass(frozen=True)
class CacheUsage:
    """What a cache folder holds: complete entries, their bytes, and other files of ours."""

    root: Path
    entries: int
    size_bytes: int
    stray_files: int


@dataclass(frozen=True)
class Entry:
    """Where one complete cache entry keeps its frames: ``shape`` uint8 from byte ``offset``."""

    path: Path
    offset: int
    shape: tuple[int, int, int]
    #: The episode's actions, as read when the entry was built (``None``: not kept).
    actions: np.ndarray | None = None
    #: The episode was checked against its stored checksum when the entry was built.
    verified: bool = False

    def memmap(self) -> np.ndarray:
        """The frames, memory-mapped read-only."""
        return np.memmap(self.path, np.uint8, "r", self.offset, self.shape)


@dataclass(frozen=True)
class BuildReport:
    """What :meth:`FrameCache.build` did.

    Attributes:
        built: Entries preprocessed now (the others were found intact).
        screens: Screens read to build them.
        seconds: Wall-clock seconds of the build.
        cpu_seconds: CPU seconds of the processes that built them (this one or the workers).
        workers: Processes that built entries (1: this process).
    """

    built: int
    screens: int
    seconds: float
    cpu_seconds: float
    workers: int


class FrameCache:
    """Decision frames of episodes, preprocessed once and kept on disk.

    Args:
        root: The cache folder (created on first write).
        block: Decisions preprocessed per read of screens (about 4 screens each).

    >>> import tempfile
    >>> cache = FrameCache(Path(tempfile.mkdtemp()) / "frames")
    >>> cache.usage().entries
    0
    """

    def __init__(self, root: str | os.PathLike[str], block: int = DECISION_BLOCK) -> None:
        self.root = Path(root)
        self.block = max(1, int(block))
        #: Entries built by this object (episodes preprocessed rather than reused).
        self.built = 0
        #: Entries found damaged and rebuilt.
        self.rebuilt = 0

    @staticmethod
    def key(episode_id: str, checksum: str, num_steps: int, frames_per_step: int) -> str:
        """The entry key of one episode (see the module doc)."""
        parts = {
            "episode_id": episode_id,
            "checksum": checksum,
            "num_steps": int(num_steps),
            "frames_per_step": int(frames_per_step),
            "preprocess": PREPROCESS_VERSION,
        }
        text = json.dumps(parts, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:32]

    def _paths(self, key: str) -> tuple[Path, Path]:
        folder = self.root / key[:2]
        return folder / f"{key}.npy", folder / f"{key}.json"

    def _want(self, reader: Any, episode_id: str, frames_per_step: int) -> _Wanted:
        info = _info(reader, episode_id)
        steps = int(info.length)
        key = self.key(episode_id, str(info.checksum), steps, frames_per_step)
        shape = (len(decision_steps(steps, frames_per_step)), FRAME_SIZE, FRAME_SIZE)
        return _Wanted(episode_id, frames_per_step, steps, key, shape, str(info.checksum))

    def entry(
        self,
        reader: Any,
        episode_id: str,
        frames_per_step: int,
        on_block: Callable[[int], None] | None = None,
        verify: bool = False,
    ) -> Entry | None:
        """The complete entry of one episode, built when missing or damaged.

        Args:
            reader: The open dataset holding the episode.
            episode_id: Which episode.
            frames_per_step: Its emulator frameskip (1 or 4).
            on_block: Called with the number of screens read, while building.
            verify: While building, check the episode against its stored checksum.

        Returns:
            The entry, or ``None`` when the episode has no decision or the cache
            folder cannot be written (the caller then preprocesses in memory).

        Raises:
            DatasetError: The episode's screens are not 210×160 RGB.
            IntegrityError: ``verify`` and the episode differs from its checksum.
        """
        want = self._want(reader, episode_id, frames_per_step)
        if want.shape[0] == 0:
            return None
        found = self._open(want, verify)
        if found is not None:
            return found
        npy, manifest = self._paths(want.key)
        # Built unchecked and asked to check: built again (the same bytes), not damaged.
        damaged = (npy.exists() or manifest.exists()) and (not verify or self._open(want) is None)
        try:
            self._build(reader, want, on_block, verify)
        except OSError as exc:  # a full disk, a read-only cache folder: preprocess in memory
            _warn_once(
                f"the frame cache in {self.root} cannot be written ({exc}); "
                f"preprocessing in memory instead (set {CACHE_ENV} to another folder)"
            )
            return None
        self.built += 1
        self.rebuilt += int(damaged)
        found = self._open(want, verify)
        if found is None:  # written a moment ago: only damage from outside gets here
            raise DatasetError(
                f"Expected the frame cache entry {npy} to read back as written, got a "
                f"different file; check the disk, or set {CACHE_ENV}=off"
            )
        return found

    def frames(
        self,
        reader: Any,
        episode_id: str,
        frames_per_step: int,
        on_block: Callable[[int], None] | None = None,
        verify: bool = False,
    ) -> np.ndarray:
        """The ``(m, 84, 84)`` uint8 decision frames of one episode, read-only and memory-mapped.

        Built (and stored) when missing or damaged; reused otherwise. When the
        cache folder cannot be written they are preprocessed in memory.

        Args:
            reader: The open dataset holding the episode.
            episode_id: Which episode.
            frames_per_step: Its emulator frameskip (1 or 4).
            on_block: Called with the number of screens read, while building.
            verify: While building, check the episode against its stored checksum.

        Raises:
            DatasetError: The episode's screens are not 210×160 RGB.
            IntegrityError: ``verify`` and the episode differs from its checksum.
        """
        found = self.entry(reader, episode_id, frames_per_step, on_block, verify)
        if found is not None:
            return found.memmap()
        return _preprocess(reader, episode_id, frames_per_step, on_block, verify, self.block)

    def _open(self, want: _Wanted, verified: bool = False) -> Entry | None:
        """The entry when it is complete and intact (and, with ``verified``, was built
        from an episode checked against its checksum), else ``None``.

        The frames are checked against the manifest's CRC once per process and
        file (a changed file is checked again), read with plain reads: nothing
        stays mapped.
        """
        npy, manifest = self._paths(want.key)
        try:
            meta = parse_json_object(manifest.read_bytes(), str(manifest))
            with open(npy, "rb") as fh:
                version = np.lib.format.read_magic(fh)
                if version != (1, 0):
                    return None
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
                offset = fh.tell()
                st = os.fstat(fh.fileno())
                if (
                    not isinstance(meta, dict)
                    or meta.get("format") != MANIFEST_FORMAT
                    or meta.get("key") != want.key
                    or (verified and meta.get("verified") is not True)
                    or tuple(meta.get("shape", ())) != want.shape
                    or dtype != np.uint8
                    or fortran
                    or tuple(shape) != want.shape
                    or st.st_size != offset + int(np.prod(want.shape))
                ):
                    return None
                mark = (str(npy), st.st_ino, st.st_size, st.st_mtime_ns)
                if mark not in _VERIFIED:
                    if _crc_file(fh) != meta.get("crc32"):
                        return None
                    _VERIFIED.add(mark)
        except (OSError, ValueError, DatasetError):
            return None  # missing or damaged: the entry is built again
        actions = _manifest_actions(meta, want.steps)
        return Entry(npy, offset, want.shape, actions, meta.get("verified") is True)

    def build(
        self,
        reader: Any,
        episodes: Sequence[tuple[str, int]],
        workers: int | None = None,
        on_episode: Callable[[str], None] | None = None,
        verify: bool = False,
    ) -> BuildReport:
        """Build the missing (or damaged) entries of some episodes, one worker process per CPU.

        Each worker builds whole episodes, the longest first, exactly as
        :meth:`entry` does in this process (so the entries are the same bytes);
        workers start through a fork server or spawn, die with this process, and
        a Ctrl-C or kill leaves at most temporary files that no entry uses.

        Args:
            reader: The open dataset (workers open its path again).
            episodes: ``(episode id, frames per step)`` of each episode.
            workers: Processes (default: the CPUs available; 1, or running inside a
                worker process already, builds here).
            on_episode: Called in this process with each episode id as its entry is built.
            verify: Check every episode built against its stored checksum.

        Raises:
            DatasetError: An episode's screens are not 210×160 RGB.
            IntegrityError: ``verify`` and an episode differs from its checksum.
        """
        t0 = time.perf_counter()
        todo = []
        for eid, fps in episodes:
            want = self._want(reader, eid, fps)
            if want.shape[0] and self._open(want, verify) is None:
                todo.append(want)
        todo.sort(key=lambda w: -w.steps)
        if not todo:
            return BuildReport(0, 0, time.perf_counter() - t0, 0.0, 1)
        n = max(1, min(int(workers or available_cpus()), len(todo)))
        if mp.parent_process() is not None or not self._writable() or not _reopenable(reader):
            # A worker's work is already spread over the CPUs; no entry can be kept; or
            # the dataset is not a store that workers can open again.
            n = 1
        screens = 0
        cpu = 0.0
        if n == 1:
            c0 = time.process_time()
            for w in todo:
                if self.entry(reader, w.episode_id, w.frames_per_step, verify=verify) is None:
                    break  # unwritable: the caller preprocesses in memory
                screens += w.steps + 1
                if on_episode:
                    on_episode(w.episode_id)
            cpu = time.process_time() - c0
        else:
            jobs = [(str(self.root), self.block, str(reader.path), verify, w) for w in todo]
            ctx = worker_context(("demokit.training.frame_cache",))
            pool = ctx.Pool(n, initializer=_start_worker)
            try:
                for eid, built, rebuilt, used in pool.imap_unordered(_build_job, jobs):
                    self.built += built
                    self.rebuilt += rebuilt
                    cpu += used
                    screens += _steps_of(todo, eid) + 1
                    if on_episode:
                        on_episode(eid)
                pool.close()
            finally:
                pool.terminate()
                pool.join()
        built = sum(1 for w in todo if self._open(w, verify) is not None)
        return BuildReport(built, screens, time.perf_counter() - t0, cpu, n)

    def _writable(self) -> bool:
        """Whether entries can be written under :attr:`root` (it is created if need be)."""
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryFile(dir=self.root):
                return True
        except OSError:
            return False

    def _build(
        self,
        reader: Any,
        want: _Wanted,
        on_block: Callable[[int], None] | None,
        verify: bool,
    ) -> None:
        # Stale files are replaced, never removed first: entries are deterministic, so
        # whichever of two processes building one entry replaces last writes the same
        # bytes, and a manifest never names frames other than its own for long.
        key, steps = want.key, want.steps
        npy, manifest = self._paths(key)
        npy.parent.mkdir(parents=True, exist_ok=True)
        read = _checked_reader(reader, want.episode_id, on_block)
        hashed = _HashedScreens(read, steps + 1) if verify else None

        fd, tmp = tempfile.mkstemp(prefix=f".{key}.", suffix=".tmp", dir=npy.parent)
        crc = 0
        written = 0
        try:
            with os.fdopen(fd, "wb") as fh:
                np.lib.format.write_array_header_1_0(
                    fh, {"descr": "|u1", "fortran_order": False, "shape": want.shape}
                )
                source = hashed.read if hashed is not None else read
                for block in decision_blocks(source, steps, want.frames_per_step, self.block):
                    data = np.ascontiguousarray(block, np.uint8).tobytes()
                    crc = zlib.crc32(data, crc)
                    fh.write(data)
                    written += len(block)
                if written != want.shape[0]:
                    raise DatasetError(
                        f"Expected {want.shape[0]} decision frames of episode "
                        f"{want.episode_id}, got {written}"
                    )
                if hashed is not None:
                    actions = check_episode(reader, want.episode_id, want.checksum, hashed)[
                        "actions"
                    ]
                else:
                    actions = np.ascontiguousarray(reader.load_range(want.episode_id, "actions"))
                fh.flush()
                os.fsync(fh.fileno())
            os.chmod(tmp, 0o644)
            os.replace(tmp, npy)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        fsync_dir(npy.parent)
        write_json_atomic(
            manifest,
            {
                "format": MANIFEST_FORMAT,
                "key": key,
                "shape": list(want.shape),
                "crc32": crc,
                "episode_id": want.episode_id,
                "num_steps": steps,
                "frames_per_step": want.frames_per_step,
                "preprocess": PREPROCESS_VERSION,
                "actions": actions.tolist(),
                "actions_dtype": actions.dtype.str,
                "actions_sha256": hashlib.sha256(actions.data).hexdigest(),
                "verified": verify,
            },
        )

    def _ours(self) -> list[Path]:
        """Every file of the cache folder that this module writes (entries and temporaries)."""
        if not self.root.is_dir():
            return []
        out = []
        for sub in self.root.iterdir():
            if not (sub.is_dir() and len(sub.name) == 2):
                continue
            for p in sub.iterdir():
                stem = p.name.split(".")[1] if p.name.startswith(".") else p.stem
                ours = p.suffix in (".npy", ".json") or p.name.endswith(".tmp")
                if ours and p.is_file() and _is_key(stem) and stem.startswith(sub.name):
                    out.append(p)
        return out

    def usage(self) -> CacheUsage:
        """How many complete entries the folder holds and their size on disk."""
        files = self._ours()
        names = {p.name for p in files}
        entries = [p for p in files if p.suffix == ".npy" and f"{p.stem}.json" in names]
        counted = {p.name for p in entries} | {f"{p.stem}.json" for p in entries}
        size = sum(p.stat().st_size for p in files if p.name in counted)
        return CacheUsage(self.root, len(entries), size, len(files) - len(counted))

    def clear(self) -> CacheUsage:
        """Remove every entry (and leftover temporary file) of this cache; nothing else.

        Returns:
            What was removed.
        """
        before = self.usage()
        files = self._ours()
        for p in sorted(files, key=lambda p: p.suffix != ".json"):  # manifests first
            with contextlib.suppress(FileNotFoundError):
                p.unlink()
        for sub in {p.parent for p in files}:
            with contextlib.suppress(OSError):
                sub.rmdir()  # only when empty
        with contextlib.suppress(OSError):
            self.root.rmdir()
        return before


@dataclass(frozen=True)
class _Wanted:
    """One episode's entry as it should be: its key, shape and the episode's checksum."""

    episode_id: str
    frames_per_step: int
    steps: int
    key: str
    shape: tuple[int, int, int]
    checksum: str


def _manifest_actions(meta: dict[str, Any], steps: int) -> np.ndarray | None:
    """The actions a manifest keeps, when they are all there and match their digest."""
    try:
        dtype = np.dtype(str(meta["actions_dtype"]))
        if dtype.kind not in "iu" or not isinstance(meta["actions"], list):
            return None
        actions = np.asarray(meta["actions"], dtype)
    except (KeyError, TypeError, ValueError, OverflowError):
        return None
    if len(actions) != steps:
        return None
    data = np.ascontiguousarray(actions).data
    return actions if hashlib.sha256(data).hexdigest() == meta.get("actions_sha256") else None


def _reopenable(reader: Any) -> bool:
    """Whether worker processes can open ``reader``'s dataset again from its path."""
    return getattr(reader, "backend", None) in ("mcap", "hdf5") and Path(reader.path).exists()


def _steps_of(wanted: Sequence[_Wanted], episode_id: str) -> int:
    return next(w.steps for w in wanted if w.episode_id == episode_id)


def _start_worker() -> None:
    """Initializer of a build worker: dies with the command, ignores Ctrl-C, and on
    SIGTERM (the parent's ``terminate``, or its own watch once the command is gone:
    :func:`~demokit._processes.watch_command`) exits through Python, so that the
    entry it was writing removes its temporary file."""
    import signal
    import sys

    die_with_parent()
    signal.signal(signal.SIGTERM, lambda _sig, _frame: sys.exit(1))


#: Datasets a worker process has open, by path and verify flag (reused across its jobs).
_READERS: dict[tuple[str, bool], Any] = {}


def _build_job(job: tuple[str, int, str, bool, _Wanted]) -> tuple[str, int, int, float]:
    """Worker side of :meth:`FrameCache.build`: build one entry; return its counts and CPU time."""
    root, block, path, verify, want = job
    c0 = time.process_time()
    reader = _READERS.get((path, verify))
    if reader is None:
        reader = _READERS[(path, verify)] = open_dataset(Path(path))
    cache = FrameCache(root, block)
    cache.entry(reader, want.episode_id, want.frames_per_step, verify=verify)
    return want.episode_id, cache.built, cache.rebuilt, time.process_time() - c0


class _HashedScreens:
    """``read(start, stop)`` over an episode's screens that hashes every screen once, in order.

    The decision blocks skip the screens between decisions that no frame uses;
    a read that starts after the screens hashed so far reads from there instead
    (one read: the stored chunks holding both are decompressed once), so that
    :meth:`digest` gives the SHA-256 of all ``rows`` screens, as the episode's
    checksum has it.
    """

    def __init__(self, read: Callable[[int, int], np.ndarray], rows: int) -> None:
        self._read = read
        self.rows = rows
        self._done = 0
        self._hash = hashlib.sha256()
        self.row_shape: tuple[int, ...] = SCREEN_SHAPE

    def read(self, start: int, stop: int) -> np.ndarray:
        if stop <= self._done:
            return np.asarray(self._read(start, stop))
        lo = min(start, self._done)
        screens = np.asarray(self._read(lo, stop))
        self._hash.update(np.ascontiguousarray(screens[self._done - lo :]).data)
        self._done = stop
        return screens[start - lo :]

    def digest(self) -> str:
        """The SHA-256 of every screen (the rest is read now)."""
        for lo in range(self._done, self.rows, 256):
            self.read(lo, min(lo + 256, self.rows))
        return self._hash.hexdigest()


def check_episode(
    reader: Any, episode_id: str, checksum: str, screens: _HashedScreens
) -> dict[str, np.ndarray]:
    """Check an episode against its stored checksum, its screens hashed as they were read.

    The other arrays (actions, rewards, flags, channels: a few bytes per step)
    are read whole, in one read; the screens never are.

    Returns:
        The other arrays, by store name.

    Raises:
        IntegrityError: The episode differs from ``checksum``.
    """
    info = _info(reader, episode_id)
    names = reader.array_names(episode_id)
    others = [n for n in names if n != "observations"]
    flat = reader.load_arrays(others, [episode_id], verify=False)
    arrays = {n: np.ascontiguousarray(flat[n]) for n in others}
    entries = []
    for name in names:
        if name == "observations":
            shape = (screens.rows, *screens.row_shape)
            entries.append(array_entry(name, np.dtype(np.uint8), shape, screens.digest()))
            continue
        arr = arrays[name]
        entries.append(
            array_entry(name, arr.dtype, arr.shape, hashlib.sha256(arr.data).hexdigest())
        )
    actual = combine_checksum(entries, info.metadata)
    if actual != checksum:
        raise IntegrityError(
            f"Expected episode {episode_id} of {reader.path} to match its stored checksum "
            f"{checksum[:12]}, got {actual[:12]}: the dataset is damaged; see `demokit verify "
            f"{reader.path}`, or fit without --verify at your own risk"
        )
    return arrays


def _preprocess(
    reader: Any,
    episode_id: str,
    frames_per_step: int,
    on_block: Callable[[int], None] | None,
    verify: bool,
    block: int = DECISION_BLOCK,
) -> np.ndarray:
    """One episode's decision frames preprocessed in memory (no cache), a block at a time."""
    info = _info(reader, episode_id)
    steps = int(info.length)
    read = _checked_reader(reader, episode_id, on_block)
    hashed = _HashedScreens(read, steps + 1) if verify else None
    source = hashed.read if hashed is not None else read
    blocks = list(decision_blocks(source, steps, frames_per_step, block))
    if hashed is not None:
        check_episode(reader, episode_id, str(info.checksum), hashed)
    if not blocks:
        return np.zeros((0, FRAME_SIZE, FRAME_SIZE), np.uint8)
    return np.concatenate(blocks)


def _crc_file(fh: Any) -> int:
    """CRC-32 of the rest of an open file, read 1 MB at a time."""
    crc = 0
    buf = bytearray(1 << 20)
    view = memoryview(buf)
    while True:
        n = fh.readinto(buf)
        if not n:
            return crc
        crc = zlib.crc32(view[:n], crc)


#: Frames per positioned read when a run of consecutive frames is long.
_MAX_RUN = 4096


class CachedFrames:
    """The decision frames of several episodes, read from their cache entries on demand.

    Indexing with an integer array (for instance the ``(batch, 4)`` stack
    indices of a batch) returns the frames as a new ``uint8`` array, read with
    positioned reads (``os.preadv``): nothing is memory-mapped, so the frames a
    fit has read leave its resident memory at once (the page cache keeps them,
    shared and reclaimable). It holds file descriptors, at most
    :attr:`max_open` at a time.

    Args:
        entries: The entries, in order; frame ``i`` of the whole is frame
            ``i - offsets[k]`` of entry ``k``.
        max_open: Most files kept open at once.
    """

    def __init__(self, entries: Sequence[Entry], max_open: int = 128) -> None:
        self.entries = tuple(entries)
        self.offsets = np.cumsum([0] + [e.shape[0] for e in self.entries]).astype(np.int64)
        self.max_open = max(1, int(max_open))
        self._fds: OrderedDict[int, int] = OrderedDict()
        self._pid = os.getpid()

    shape = property(lambda self: (int(self.offsets[-1]), FRAME_SIZE, FRAME_SIZE))
    dtype = np.dtype(np.uint8)
    #: Bytes held in memory (the frames stay on disk).
    nbytes = 0

    def __len__(self) -> int:
        return int(self.offsets[-1])

    @staticmethod
    def concat(parts: Sequence[CachedFrames]) -> CachedFrames:
        """The frames of ``parts`` one after the other."""
        return CachedFrames([e for p in parts for e in p.entries], max(p.max_open for p in parts))

    def _fd(self, k: int) -> int:
        if self._pid != os.getpid():  # descriptors are not shared with another process
            self._fds.clear()
            self._pid = os.getpid()
        fd = self._fds.get(k)
        if fd is None:
            if len(self._fds) >= self.max_open:
                _, old = self._fds.popitem(last=False)
                os.close(old)
            fd = self._fds[k] = os.open(self.entries[k].path, os.O_RDONLY)
        else:
            self._fds.move_to_end(k)
        return fd

    def __getitem__(self, index: Any) -> np.ndarray:
        idx = np.asarray(index, np.int64)
        flat = idx.reshape(-1)
        total = len(self)
        if flat.size and (flat.min() < 0 or flat.max() >= total):
            raise IndexError(
                f"Expected frame indices in [0, {total}), got {flat.min()}..{flat.max()}"
            )
        uniq, inverse = np.unique(flat, return_inverse=True)
        out = np.empty((len(uniq), FRAME_SIZE, FRAME_SIZE), np.uint8)
        frame = FRAME_SIZE * FRAME_SIZE
        k_of = np.searchsorted(self.offsets, uniq, side="right") - 1
        # Runs of consecutive frames of one entry: one read each.
        cut = np.flatnonzero((np.diff(uniq) != 1) | (np.diff(k_of) != 0)) + 1
        starts = np.r_[0, cut] if len(uniq) else np.zeros(0, np.int64)
        stops = np.r_[cut, len(uniq)] if len(uniq) else np.zeros(0, np.int64)
        for a, b in zip(starts.tolist(), stops.tolist(), strict=True):
            k = int(k_of[a])
            first = int(uniq[a] - self.offsets[k])
            for lo in range(a, b, _MAX_RUN):
                hi = min(lo + _MAX_RUN, b)
                dest = out[lo:hi].reshape(-1).data
                at = self.entries[k].offset + (first + lo - a) * frame
                got = os.preadv(self._fd(k), [dest], at)
                if got != len(dest):
                    raise DatasetError(
                        f"Expected {len(dest)} bytes of frames at {at} in {self.entries[k].path}, "
                        f"got {got}: the cache entry changed while in use; run the fit again"
                    )
        return out[inverse].reshape(*idx.shape, FRAME_SIZE, FRAME_SIZE)

    def close(self) -> None:
        """Close the open files (they reopen on the next read)."""
        if self._pid == os.getpid():
            for fd in self._fds.values():
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._fds.clear()

    def __del__(self) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"CachedFrames({len(self.entries)} entries, {len(self)} frames)"


def _is_key(text: str) -> bool:
    return len(text) == 32 and all(c in "0123456789abcdef" for c in text)


def _info(reader: Any, episode_id: str) -> Any:
    info = next((e for e in reader.episodes if e.episode_id == episode_id), None)
    if info is None:
        raise DatasetError(
            f"Expected an episode of dataset {reader.path}, got {episode_id!r}; "
            "see its episode ids with `demokit info`"
        )
    return info


def _checked_reader(
    reader: Any, episode_id: str, on_block: Callable[[int], None] | None
) -> Callable[[int, int], np.ndarray]:
    """``read(start, stop)``: screens of one episode, checked to be Pinball screens."""

    def read(start: int, stop: int) -> np.ndarray:
        screens = np.asarray(reader.load_range(episode_id, "observations", start, stop))
        if screens.dtype != np.uint8 or screens.shape[1:] != SCREEN_SHAPE:
            raise DatasetError(
                f"Expected Video Pinball screens of shape {SCREEN_SHAPE} uint8 in "
                f"episode {episode_id}, got {screens.shape[1:]} {screens.dtype}"
            )
        if on_block:
            on_block(len(screens))
        return screens

    return read


_WARNED: set[str] = set()


def _warn_once(message: str) -> None:
    import warnings

    if message not in _WARNED:
        _WARNED.add(message)
        warnings.warn(message, RuntimeWarning, stacklevel=3)


def episode_frames(
    reader: Any,
    episode_id: str,
    frames_per_step: int,
    cache: FrameCache | None,
    on_block: Callable[[int], None] | None = None,
    verify: bool = False,
) -> np.ndarray:
    """One episode's ``(m, 84, 84)`` decision frames: from ``cache`` (memory-mapped), or,
    with no cache, preprocessed now a block of screens at a time.

    With ``verify``, an episode whose screens are read (to build its entry, or
    with no cache) is checked against its stored checksum
    (:class:`~demokit.errors.IntegrityError` when it differs).
    """
    if cache is not None:
        return cache.frames(reader, episode_id, frames_per_step, on_block, verify)
    return _preprocess(reader, episode_id, frames_per_step, on_block, verify)


def build_dataset_cache(
    dataset: str | os.PathLike[str],
    statuses: Sequence[str] = ("complete", "ended_by_operator"),
    workers: int | None = None,
    verify: bool = True,
    progress: bool = True,
    cache: FrameCache | None = None,
) -> BuildReport | None:
    """Preprocess every episode of a Pinball dataset into the frame cache, ahead of fits.

    What :func:`~demokit.training.fit.fit` would build on first use (a sweep's
    first cells would each build the entries they need), built once with every
    CPU: one worker process per CPU, the longest episodes first.

    Args:
        dataset: The dataset's path.
        statuses: The episodes to preprocess, by status (``fit``'s default).
        workers: Processes (default: one per available CPU).
        verify: Check every episode against its stored checksum as it is read
            (as ``fit`` does by default, so that its fits reuse the entries).
        progress: Show a progress bar over the episodes.
        cache: The cache (default: :func:`default_cache`).

    Returns:
        What was built, or ``None`` when the cache is off.
    """
    cache = cache if cache is not None else default_cache()
    if cache is None:
        return None
    with open_dataset(Path(dataset)) as reader:
        wanted = [
            (e.episode_id, int(e.metadata.task_kwargs.get("frameskip", 1) or 1))
            for e in reader.episodes
            if e.length > 0 and e.metadata.status in statuses
        ]
        with Bar("preprocess frames", len(wanted), enabled=progress) as bar:
            return cache.build(reader, wanted, workers, lambda _eid: bar.advance(), verify)


def default_cache() -> FrameCache | None:
    """The cache at :func:`default_cache_dir`, or ``None`` when it is off."""
    root = default_cache_dir()
    return None if root is None else FrameCache(root)


__all__ = [
    "CACHE_ENV",
    "MANIFEST_FORMAT",
    "BuildReport",
    "CacheUsage",
    "CachedFrames",
    "Entry",
    "FrameCache",
    "build_dataset_cache",
    "check_episode",
    "default_cache",
    "default_cache_dir",
    "episode_frames",
]
