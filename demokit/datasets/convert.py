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
        force: Replace ``dst`` if it is a demokit dataset made only of demokit's files
            (or an empty folder); anything else is refused, never deleted.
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
        DatasetError: ``src`` is not a dataset; ``dst`` exists without ``force``, or is not
            a dataset, or holds files demokit did not write; ``dst`` is ``src``, holds it or
            lies inside it.
        IntegrityError: ``src`` has damaged or unreadable episodes (run ``verify``).
    """
    from demokit.datasets import open_dataset, open_writer
    from demokit.datasets.backends import backend_for_new_path, get_backend

    src, dst = config.src, check_output(config.dst, "DST")
    reader = open_dataset(src)
    with reader:
        _check_destination(src, dst, config.force)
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
            _move_into_place(tmp, src, dst, backend.name, config.force)
        except BaseException:
            _remove(tmp, backend.name)
            raise
        return ConvertResult(src, dst, backend.name, len(reader), steps, fingerprint)


def _inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` is ``folder`` or lies under it (both resolved)."""
    return path == folder or folder in path.parents


def _check_destination(src: Path, dst: Path, force: bool) -> None:
    """Refuse a DST that is SRC, holds SRC, lies in SRC, or exists without ``force``.

    With ``force``, DST must be a demokit dataset made only of demokit's own files
    (or an empty folder): nothing else is ever replaced.
    """
    s, d = src.resolve(), dst.resolve()
    if d == s:
        raise DatasetError(f"Expected DST other than SRC, got {dst} for both")
    if _inside(s, d):
        raise DatasetError(
            f"Expected DST outside SRC, got {dst}, which holds {src}; choose a new path for "
            "the copy, e.g. a file or folder next to SRC"
        )
    if _inside(d, s):
        raise DatasetError(
            f"Expected DST outside SRC, got {dst}, inside the dataset {src}; choose a path "
            "outside it"
        )
    if not (dst.exists() or dst.is_symlink()):
        return
    if not force:
        raise DatasetError(f"Expected DST not to exist, got {dst}; pass --force to replace it")
    _own_files(dst)


def _own_files(dst: Path) -> tuple[str, list[Path]]:
    """The backend of the dataset at ``dst`` and every path of it (for ``--force``).

    Raises:
        DatasetError: ``dst`` is not a demokit dataset (an empty folder is allowed), or
            it holds files demokit did not write: they are named and nothing is removed.
    """
    from demokit.datasets import hdf5_backend, mcap_backend

    if dst.is_symlink():
        raise DatasetError(
            f"Expected DST to be a demokit dataset to replace, got a symbolic link {dst}; "
            "remove the link or choose another path"
        )
    if dst.is_dir():
        entries = sorted(dst.iterdir())
        if not entries:
            return "mcap", []
        if not mcap_backend.is_dataset(dst):
            raise DatasetError(
                f"Expected DST to be a demokit dataset to replace, got a folder of other files "
                f"({_names(entries, dst)}); --force replaces only a dataset: choose a new path"
            )
        foreign = mcap_backend.foreign_files(dst)
        backend = "mcap"
    elif hdf5_backend.is_dataset(dst):
        foreign = hdf5_backend.foreign_files(dst)
        backend = "hdf5"
    else:
        raise DatasetError(
            f"Expected DST to be a demokit dataset to replace, got the file {dst}, which is "
            "not one; --force replaces only a dataset: choose a new path"
        )
    if foreign:
        raise DatasetError(
            f"Expected DST to hold only demokit's files, got {len(foreign)} other files in "
            f"{dst} ({_names(foreign, dst)}); move them away or choose another path"
        )
    # The lock file stays: the replacing process holds it and removes it when done.
    return backend, [dst, _sidecars(dst)[0]] if backend == "hdf5" else [dst]


def _names(paths: list[Path], root: Path, most: int = 3) -> str:
    shown = [p.relative_to(root).as_posix() if p != root else p.name for p in paths[:most]]
    more = f" and {len(paths) - most} more" if len(paths) > most else ""
    return ", ".join(shown) + more


def _sidecars(path: Path) -> list[Path]:
    return [path.with_name(path.name + ".journal"), path.with_name(path.name + ".lock")]


def _remove(path: Path, backend: str) -> None:
    """Remove a copy this conversion wrote (``path`` and, for hdf5, its sidecars)."""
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


def _lock_path(dst: Path, backend: str) -> Path:
    from demokit.datasets import hdf5_backend, mcap_backend

    return hdf5_backend.lock_path(dst) if backend == "hdf5" else dst / mcap_backend.LOCK


def _move_into_place(tmp: Path, src: Path, dst: Path, backend: str, force: bool) -> None:
    """Swap ``tmp`` in for ``dst``: the old dataset is moved aside first, removed last.

    An existing ``dst`` is checked again (``force``, only demokit's files) while its
    writer lock is held, so no recording or import is writing to it as it goes.
    """
    from demokit.datasets._files import WriterLock

    if not (dst.exists() or dst.is_symlink()):
        os.replace(tmp, dst)
        return
    _check_destination(src, dst, force)
    old_backend, members = _own_files(dst)
    if not members:  # an empty folder
        dst.rmdir()
        os.replace(tmp, dst)
        return
    lock = WriterLock(_lock_path(dst, old_backend), dst)
    moved: list[tuple[Path, Path]] = []
    try:
        _own_files(dst)  # nothing new appeared while we waited for the lock
        for k, member in enumerate(members):
            if member.exists():
                aside = member.with_name(f".{member.name}.replaced-{os.getpid()}-{k}")
                os.replace(member, aside)
                moved.append((member, aside))
        os.replace(tmp, dst)
    except BaseException:
        for member, aside in reversed(moved):
            with contextlib.suppress(OSError):
                os.replace(aside, member)
        raise
    finally:
        lock.release()
    for _, aside in moved:
        with contextlib.suppress(OSError):
            if aside.is_dir() and not aside.is_symlink():
                shutil.rmtree(aside)
            else:
                aside.unlink()
