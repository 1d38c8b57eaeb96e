"""The on-disk cache of preprocessed Video Pinball decision frames.

A Pinball fit turns every episode's 210×160 RGB screens into 84×84 grayscale
decision frames (:mod:`demokit.training.preprocess`). That costs far more
than training reads, and the raw screens of one long episode take gigabytes,
so each episode is preprocessed once, a block of screens at a time
(:meth:`~demokit.datasets.api.DatasetReader.load_range`, so an episode is never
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
(plain ``.npy``, opened memory-mapped, never unpickled) and ``<key>.json`` its
manifest: shape, CRC-32 of the frames and what the key was made of. Both are
written to temporary files and ``os.replace``-d, frames first; an entry counts
only when its manifest names frames of the right shape and CRC, so a crash at
any moment leaves no half entry, and a damaged one (truncated, bit-flipped,
a stray file) is detected on use and rebuilt.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import fsync_dir, write_json_atomic
from demokit.errors import DatasetError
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


class FrameCache:
    """Decision frames of episodes, preprocessed once and memory-mapped.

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

    def frames(
        self,
        reader: Any,
        episode_id: str,
        frames_per_step: int,
        on_block: Callable[[int], None] | None = None,
    ) -> np.ndarray:
        """The ``(m, 84, 84)`` uint8 decision frames of one episode, read-only and memory-mapped.

        Built (and stored) when missing or damaged; reused otherwise.

        Args:
            reader: The open dataset holding the episode.
            episode_id: Which episode.
            frames_per_step: Its emulator frameskip (1 or 4).
            on_block: Called with the number of screens read, while building.

        Raises:
            DatasetError: The episode's screens are not 210×160 RGB.
        """
        info = _info(reader, episode_id)
        steps = int(info.length)
        key = self.key(episode_id, str(info.checksum), steps, frames_per_step)
        want = (len(decision_steps(steps, frames_per_step)), FRAME_SIZE, FRAME_SIZE)
        if want[0] == 0:
            return np.zeros(want, np.uint8)
        npy, manifest = self._paths(key)
        found = self._open(npy, manifest, key, want)
        if found is not None:
            return found
        damaged = npy.exists() or manifest.exists()
        try:
            self._build(reader, episode_id, steps, frames_per_step, key, want, on_block)
        except OSError as exc:  # a full disk, a read-only cache folder: preprocess in memory
            _warn_once(
                f"the frame cache in {self.root} cannot be written ({exc}); "
                f"preprocessing in memory instead (set {CACHE_ENV} to another folder)"
            )
            read = _checked_reader(reader, episode_id, on_block)
            blocks = decision_blocks(read, steps, frames_per_step, self.block)
            return np.concatenate(list(blocks))
        self.built += 1
        self.rebuilt += int(damaged)
        found = self._open(npy, manifest, key, want)
        if found is None:  # written a moment ago: only damage from outside gets here
            raise DatasetError(
                f"Expected the frame cache entry {npy} to read back as written, got a "
                f"different file; check the disk, or set {CACHE_ENV}=off"
            )
        return found

    def _open(
        self, npy: Path, manifest: Path, key: str, want: tuple[int, int, int]
    ) -> np.ndarray | None:
        """The entry's frames when it is complete and intact, else ``None``."""
        try:
            meta = json.loads(manifest.read_text())
            st = os.stat(npy)
            arr = np.load(npy, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError, json.JSONDecodeError):
            return None
        if (
            not isinstance(meta, dict)
            or meta.get("format") != MANIFEST_FORMAT
            or meta.get("key") != key
            or tuple(meta.get("shape", ())) != want
            or arr.dtype != np.uint8
            or arr.shape != want
        ):
            return None
        mark = (str(npy), st.st_ino, st.st_size, st.st_mtime_ns)
        if mark not in _VERIFIED:
            if _crc(arr) != meta.get("crc32"):
                return None
            _VERIFIED.add(mark)
        return arr

    def _build(
        self,
        reader: Any,
        episode_id: str,
        steps: int,
        frames_per_step: int,
        key: str,
        want: tuple[int, int, int],
        on_block: Callable[[int], None] | None,
    ) -> None:
        # Stale files are replaced, never removed first: entries are deterministic, so
        # whichever of two processes building one entry replaces last writes the same
        # bytes, and a manifest never names frames other than its own for long.
        npy, manifest = self._paths(key)
        npy.parent.mkdir(parents=True, exist_ok=True)
        read = _checked_reader(reader, episode_id, on_block)

        fd, tmp = tempfile.mkstemp(prefix=f".{key}.", suffix=".tmp", dir=npy.parent)
        crc = 0
        written = 0
        try:
            with os.fdopen(fd, "wb") as fh:
                np.lib.format.write_array_header_1_0(
                    fh, {"descr": "|u1", "fortran_order": False, "shape": want}
                )
                for block in decision_blocks(read, steps, frames_per_step, self.block):
                    data = np.ascontiguousarray(block, np.uint8).tobytes()
                    crc = zlib.crc32(data, crc)
                    fh.write(data)
                    written += len(block)
                if written != want[0]:
                    raise DatasetError(
                        f"Expected {want[0]} decision frames of episode {episode_id}, got {written}"
                    )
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
                "shape": list(want),
                "crc32": crc,
                "episode_id": episode_id,
                "num_steps": steps,
                "frames_per_step": frames_per_step,
                "preprocess": PREPROCESS_VERSION,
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


def _crc(arr: np.ndarray) -> int:
    """CRC-32 of an array's bytes, read 16 MB at a time (no copy of a memory map)."""
    crc = 0
    rows = max(1, (1 << 24) // max(1, int(np.prod(arr.shape[1:]))))
    for i in range(0, len(arr), rows):
        crc = zlib.crc32(np.ascontiguousarray(arr[i : i + rows]).data, crc)
    return crc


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
) -> np.ndarray:
    """One episode's ``(m, 84, 84)`` decision frames: from ``cache`` (memory-mapped), or,
    with no cache, preprocessed now a block of screens at a time."""
    if cache is not None:
        return cache.frames(reader, episode_id, frames_per_step, on_block)
    steps = int(_info(reader, episode_id).length)
    blocks = list(
        decision_blocks(_checked_reader(reader, episode_id, on_block), steps, frames_per_step)
    )
    if not blocks:
        return np.zeros((0, FRAME_SIZE, FRAME_SIZE), np.uint8)
    return np.concatenate(blocks)


def default_cache() -> FrameCache | None:
    """The cache at :func:`default_cache_dir`, or ``None`` when it is off."""
    root = default_cache_dir()
    return None if root is None else FrameCache(root)


__all__ = [
    "CACHE_ENV",
    "MANIFEST_FORMAT",
    "CacheUsage",
    "FrameCache",
    "default_cache",
    "default_cache_dir",
    "episode_frames",
]
