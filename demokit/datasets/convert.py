"""Lossless conversion of a dataset from one backend to the other.

The copy is written next to the destination under a temporary name, checked
(every episode's checksum, and the dataset fingerprint against the source),
and only then moved into place, so a failed or interrupted conversion never
leaves a half-written destination.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from demokit._paths import check_output
from demokit.errors import ConfigError, DatasetError, IntegrityError


@dataclass(frozen=True)
class ConvertConfig:
    """What to convert where.

    Attributes:
        src: An existing dataset (either backend).
        dst: The new dataset's path.
        backend: ``"mcap"`` or ``"hdf5"``; ``None`` picks it from ``dst``'s suffix
            (``.h5``/``.hdf5`` -> hdf5, anything else -> mcap).
        force: Replace ``dst`` if it exists.
    """

    src: Path
    dst: Path
    backend: str | None = None
    force: bool = False

    def __post_init__(self) -> None:
        from demokit.datasets.backends import backend_names

        object.__setattr__(self, "src", Path(self.src))
        object.__setattr__(self, "dst", Path(self.dst))
        if self.backend is not None and self.backend not in backend_names():
            raise ConfigError(f"Expected --format in {list(backend_names())}, got {self.backend!r}")


@dataclass(frozen=True)
class ConvertResult:
    """What :func:`convert` wrote."""

    src: Path
    dst: Path
    backend: str
    episodes: int
    steps: int
    fingerprint: str


def convert(
    config: ConvertConfig, progress: Callable[[int, int], None] | None = None
) -> ConvertResult:
    """Copy every episode of ``config.src`` into a new dataset at ``config.dst``.

    Args:
        config: Source, destination, backend and whether to overwrite.
        progress: Called with (episodes done, episodes total) after each episode.

    Raises:
        DatasetError: ``src`` is not a dataset, ``dst`` exists without ``force``, or
            ``dst`` is ``src``.
        IntegrityError: ``src`` has damaged or unreadable episodes (run ``verify``).
    """
    from demokit.datasets import open_dataset, open_writer
    from demokit.datasets.backends import backend_for_new_path, get_backend

    src, dst = config.src, check_output(config.dst, "DST")
    reader = open_dataset(src)
    with reader:
        if dst.exists() or dst.is_symlink():
            if dst.resolve() == src.resolve():
                raise DatasetError(f"Expected DST other than SRC, got {dst} for both")
            if not config.force:
                raise DatasetError(
                    f"Expected DST not to exist, got {dst}; pass --force to replace it"
                )
        unreadable = [p for p in reader.problems if p.kind != "interrupted"]
        if unreadable:
            p = unreadable[0]
            raise IntegrityError(
                f"Expected a sound source dataset, got {p.kind} {p.location}: {p.message}; "
                f"run: demokit verify {src}"
            )
        backend = get_backend(config.backend) if config.backend else backend_for_new_path(dst)
        dst.parent.mkdir(parents=True, exist_ok=True)
        tmp = dst.with_name(f".{dst.name}.converting-{os.getpid()}")
        _remove(tmp, backend.name)
        steps = 0
        try:
            with open_writer(tmp, reader.task_id, backend=backend.name) as writer:
                total = len(reader)
                for k, eid in enumerate(reader.episode_ids):
                    episode = reader.load_episode(eid)
                    writer.add_episode(episode)
                    steps += episode.length
                    if progress is not None:
                        progress(k + 1, total)
            with open_dataset(tmp) as copy:
                if copy.fingerprint() != reader.fingerprint():
                    raise IntegrityError(
                        f"Expected the copy of {src} to have the same fingerprint, got "
                        f"{copy.fingerprint()} for {reader.fingerprint()}"
                    )
                fingerprint = copy.fingerprint()
            _move_into_place(tmp, dst, backend.name)
        except BaseException:
            _remove(tmp, backend.name)
            raise
        return ConvertResult(src, dst, backend.name, len(reader), steps, fingerprint)


def _sidecars(path: Path) -> list[Path]:
    return [path.with_name(path.name + ".journal"), path.with_name(path.name + ".lock")]


def _remove(path: Path, backend: str) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()
    if backend == "hdf5":
        for side in _sidecars(path):
            if side.is_dir():
                shutil.rmtree(side)
            else:
                side.unlink(missing_ok=True)


def _move_into_place(tmp: Path, dst: Path, backend: str) -> None:
    """Swap ``tmp`` in for ``dst``: the old one is moved aside first, removed last."""
    old = None
    if dst.exists() or dst.is_symlink():
        old = dst.with_name(f".{dst.name}.replaced-{os.getpid()}")
        _remove(old, backend)
        os.replace(dst, old)
    os.replace(tmp, dst)
    if old is not None:
        with contextlib.suppress(OSError):
            if old.is_dir() and not old.is_symlink():
                shutil.rmtree(old)
            else:
                old.unlink()
