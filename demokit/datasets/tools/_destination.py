"""Writing a new dataset beside its destination and moving it into place when it is sound.

``convert``, ``relabel`` and the Minari import all build a new dataset from a
source: :func:`staged_dataset` checks the destination (never the source, never
inside it, replaced only with ``force`` and only when it holds nothing but
demokit's own files), hands out a temporary path beside it, moves the finished
copy into place, and removes the copy if anything fails, so a failed or
interrupted run never leaves a half-written destination.

A run that is killed cannot remove its copy. So before it writes anything it
leaves a marker beside the destination (``.<dst>.<what>-<pid>-<token>.staging``,
naming its process and a random token that is also in the copy's name); the
next run onto the same destination removes the copies whose marker names a
process that is gone, and puts back a dataset a killed swap had moved aside.
A copy without such a marker is never removed.
"""

from __future__ import annotations

import contextlib
import glob
import os
import re
import secrets
import shutil
from collections.abc import Iterator
from pathlib import Path

from demokit._atomic import fsync_dir, write_json_atomic
from demokit._processes import process_alive, process_started
from demokit._safe import parse_json_object
from demokit.datasets.backends import (
    backend_for_new_path,
    backend_names,
    existing_backend,
    get_backend,
)
from demokit.datasets.core._files import WriterLock
from demokit.errors import DatasetError

#: The ``format`` of a staging marker.
STAGING = "demokit-staging"
_MARKER = re.compile(
    r"\.(?P<dst>.+)\.(?P<what>[a-z]+)-(?P<pid>[0-9]+)-(?P<token>[0-9a-f]{16})\.staging"
)


@contextlib.contextmanager
def staged_dataset(
    src: Path, dst: Path, force: bool, what: str, backend: str | None = None
) -> Iterator[tuple[Path, str]]:
    """A temporary path to write the new dataset at, and its backend; moved to ``dst`` at the end.

    Args:
        src: The source (a dataset or a foreign folder), never replaced.
        dst: The destination.
        force: Replace an existing ``dst`` (a demokit dataset of demokit's files only).
        what: A word for the temporary name (``converting``, ``importing``...).
        backend: The new dataset's backend; ``None``: from ``dst``'s suffix.

    Raises:
        DatasetError: ``dst`` is ``src``, holds it or lies in it, exists without
            ``force``, or is not a dataset of demokit's own files.
    """

    check_destination(src, dst, force)
    name = (get_backend(backend) if backend else backend_for_new_path(dst)).name
    dst.parent.mkdir(parents=True, exist_ok=True)
    pid, token = os.getpid(), secrets.token_hex(8)
    tmp = dst.with_name(f".{dst.name}.{what}-{pid}-{token}")
    marker = tmp.with_name(tmp.name + ".staging")
    write_json_atomic(
        marker,
        {
            "format": STAGING,
            "pid": pid,
            "started": process_started(pid),
            "token": token,
            "backend": name,
        },
    )
    try:
        yield tmp, name
        move_into_place(tmp, src, dst, name, force, token)
    except BaseException:
        remove_dataset(tmp, name)
        raise
    finally:
        marker.unlink(missing_ok=True)


def remove_leftovers(dst: Path) -> list[str]:
    """Remove what killed runs onto ``dst`` left beside it; returns one line per marker.

    Only a copy whose marker (see the module doc) names a process that is gone is
    removed; a dataset a killed swap had moved aside is put back where ``dst`` is
    missing, else removed. Anything else (a marker of a live run, a file that only
    looks like a marker) is left alone.
    """
    out: list[str] = []
    parent = dst.parent if str(dst.parent) else Path(".")
    if not parent.is_dir():
        return out
    for marker in sorted(parent.glob(f".{glob.escape(dst.name)}.*.staging")):
        found = _MARKER.fullmatch(marker.name)
        if found is None or found["dst"] != dst.name or marker.is_symlink():
            continue
        try:
            data = parse_json_object(marker.read_bytes()[: 1 << 16], str(marker))
        except (OSError, DatasetError):
            continue
        pid, token, backend = int(found["pid"]), found["token"], data.get("backend")
        if (
            data.get("format") != STAGING
            or data.get("pid") != pid
            or data.get("token") != token
            or backend not in backend_names()
            or process_alive(pid, data.get("started"))
        ):
            continue
        tag = f".replaced-{pid}-{token}-"
        for aside in sorted(parent.glob(f".*{tag}*")):
            member = parent / aside.name[1 : aside.name.rindex(tag)]
            if not (member.exists() or member.is_symlink()):
                os.replace(aside, member)  # the swap was cut off: the old dataset goes back
            else:
                _remove(aside)
        remove_dataset(marker.with_name(marker.name.removesuffix(".staging")), str(backend))
        marker.unlink()
        fsync_dir(parent)
        out.append(f"removed the copy left by killed process {pid} beside {dst}")
    return out


def _inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` is ``folder`` or lies under it (both resolved)."""
    return path == folder or folder in path.parents


def check_destination(src: Path, dst: Path, force: bool) -> None:
    """Refuse a DST that is SRC, holds SRC, lies in SRC, or exists without ``force``.

    With ``force``, DST must be a demokit dataset made only of demokit's own files
    (or an empty folder): nothing else is ever replaced. What killed runs onto DST
    left beside it is taken back first (:func:`remove_leftovers`).
    """
    remove_leftovers(dst)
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
    if dst.is_symlink():
        raise DatasetError(
            f"Expected DST to be a demokit dataset to replace, got a symbolic link {dst}; "
            "remove the link or choose another path"
        )
    if dst.is_dir() and not any(dst.iterdir()):
        return "mcap", []
    backend = existing_backend(dst)
    if backend is None:
        what = (
            f"a folder of other files ({_names(sorted(dst.iterdir()), dst)})"
            if dst.is_dir()
            else f"the file {dst}, which is not one"
        )
        raise DatasetError(
            f"Expected DST to be a demokit dataset to replace, got {what}; --force replaces "
            "only a dataset: choose a new path"
        )
    foreign = backend.foreign_files(dst)
    if foreign:
        raise DatasetError(
            f"Expected DST to hold only demokit's files, got {len(foreign)} other files in "
            f"{dst} ({_names(foreign, dst)}); move them away or choose another path"
        )
    # The lock file stays: the replacing process holds it and removes it when done.
    return backend.name, backend.members(dst)


def _names(paths: list[Path], root: Path, most: int = 3) -> str:
    shown = [
        p.relative_to(root).as_posix()
        if root in p.parents
        else p.relative_to(root.parent).as_posix()
        for p in paths[:most]
    ]  # an hdf5 dataset's journal lies beside it
    more = f" and {len(paths) - most} more" if len(paths) > most else ""
    return ", ".join(shown) + more


def _remove(path: Path) -> None:
    """Remove a file, link or folder (a link is removed, never followed)."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def remove_dataset(path: Path, backend: str) -> None:
    """Remove a copy this module wrote: every member of it and its lock file."""
    b = get_backend(backend)
    for member in [*b.members(path), b.lock_path(path)]:
        _remove(member)


def move_into_place(
    tmp: Path, src: Path, dst: Path, backend: str, force: bool, token: str = ""
) -> None:
    """Swap ``tmp`` in for ``dst``: the old dataset is moved aside first, removed last.

    An existing ``dst`` is checked again (``force``, only demokit's files) while its
    writer lock is held, so no recording or import is writing to it as it goes.
    """

    if not (dst.exists() or dst.is_symlink()):
        os.replace(tmp, dst)
        return
    check_destination(src, dst, force)
    old_backend, members = _own_files(dst)
    if not members:  # an empty folder
        dst.rmdir()
        os.replace(tmp, dst)
        return
    lock = WriterLock(get_backend(old_backend).lock_path(dst), dst)
    moved: list[tuple[Path, Path]] = []
    try:
        _own_files(dst)  # nothing new appeared while we waited for the lock
        for k, member in enumerate(members):
            if member.exists():
                aside = member.with_name(f".{member.name}.replaced-{os.getpid()}-{token}-{k}")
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
            _remove(aside)
