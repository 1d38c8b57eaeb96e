"""Output paths checked before any work starts, and the one overwrite rule.

A command that trains for minutes and then finds it cannot write its result
has wasted those minutes. :func:`check_output` is called first by every command
that writes (record, import-agc, convert, fit, baseline, sweep, report): it
refuses a path under a regular file, a folder where a file is wanted (and the
reverse), and a place where this process cannot create files, by really trying
(permission bits do not tell the whole story: read-only mounts, root, ACLs).

What a command writes for a person to look at (a report, a site, videos, plots)
follows one rule, so nothing of the user's is ever lost:

- an output folder must be new, empty, or one that command wrote before: it
  holds the command's marker file (:func:`mark_output_folder`), or only files
  of the names that command writes (:func:`check_output_folder`; videos and
  plots must carry the mark below too);
- an existing output file is replaced only if demokit wrote it: it carries
  :data:`FILE_MARK` in its metadata (:func:`written_by_demokit`), or with
  ``--force`` (:func:`check_output_file`).
"""

from __future__ import annotations

import fnmatch
import json
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

from demokit._atomic import write_atomic
from demokit._safe import parse_json_object
from demokit.errors import ConfigError, DemokitError


def _can_create_in(folder: Path) -> OSError | None:
    """None if a file can be created (and removed) in ``folder``, else the error."""
    try:
        fd, name = tempfile.mkstemp(prefix=".demokit-write-check-", dir=folder)
    except OSError as exc:
        return exc
    os.close(fd)
    os.unlink(name)
    return None


def check_output(path: str | os.PathLike[str], what: str, folder: bool | None = None) -> Path:
    """Refuse an output path that cannot be written, before any work is done.

    Nothing is created: the folders on the way are made later by the writer.

    Args:
        path: The file or folder the command will write (it may exist already).
        what: How the user gave it, for the message (``"--out"``, ``"DST"``).
        folder: True if ``path`` is a folder (an mcap dataset, a folder of policy
            files), False if it is a file (an hdf5 dataset, a policy file), None if
            either is fine.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        ConfigError: ``path`` (or a folder above it) is a file, ``path`` is a folder
            where a file is wanted, or no file can be created where it goes.

    >>> check_output("some/new/folder", "--out", folder=True)
    PosixPath('some/new/folder')
    """
    target = Path(path)
    if target.exists():
        if folder is True and not target.is_dir():
            raise ConfigError(
                f"Expected {what} to be a folder, got {str(target)!r}, which is a file; "
                f"choose another {what}"
            )
        if folder is False and target.is_dir():
            raise ConfigError(
                f"Expected {what} to be a file, got {str(target)!r}, which is a folder; "
                f"choose another {what}, e.g. a file inside it"
            )
    # the deepest folder that exists: where the first new entry will be created
    place = target if target.is_dir() else target.parent
    while not place.exists() and not place.is_symlink() and place != place.parent:
        place = place.parent
    if not place.is_dir():
        kind = "a file, not a folder" if place.is_file() else "not a folder"
        raise ConfigError(
            f"Expected {what} in a folder, got {str(target)!r}, but {str(place)!r} is {kind}; "
            f"choose another {what}"
        )
    error = _can_create_in(place)
    if error is not None:
        reason = error.strerror or type(error).__name__
        raise ConfigError(
            f"Expected {what} where files can be written, got {str(target)!r}, but files "
            f"cannot be created in {str(place)!r} ({reason}); choose another {what} or "
            "change the folder's permissions"
        )
    return target


#: The text every video and plot file demokit writes carries in its metadata (an MP4
#: comment, a GIF comment, a PNG text chunk), so that a rerun may replace it.
FILE_MARK = "written by demokit"
#: The file in an output folder that names the command that wrote the folder.
OUTPUT_MARKER = "demokit-output.json"
#: How much of each end of a file :func:`written_by_demokit` reads.
_MARK_WINDOW = 4 * 2**20


def written_by_demokit(path: str | os.PathLike[str]) -> bool:
    """True if the file ``path`` carries :data:`FILE_MARK` near its start or its end.

    Only the first and last few MiB are read: the metadata of the formats demokit
    writes sits there.
    """
    mark = FILE_MARK.encode()
    try:
        with open(path, "rb") as fh:
            head = fh.read(_MARK_WINDOW)
            if mark in head:
                return True
            size = fh.seek(0, os.SEEK_END)
            if size <= _MARK_WINDOW:
                return False
            fh.seek(max(_MARK_WINDOW - len(mark), size - _MARK_WINDOW))
            return mark in fh.read()
    except OSError:
        return False


def check_output_file(path: str | os.PathLike[str], what: str, force: bool = False) -> Path:
    """:func:`check_output` for a file, which must be new, demokit's, or ``force``-d.

    >>> check_output_file("some/new/file.png", "--plot")
    PosixPath('some/new/file.png')

    Raises:
        ConfigError: As :func:`check_output`, or ``path`` is a file demokit did not
            write and ``force`` is off.
    """
    target = check_output(path, what, folder=False)
    if target.is_file() and not force and not written_by_demokit(target):
        raise ConfigError(
            f"Expected {what} to be a new file or one demokit wrote, got {str(target)!r}, "
            f"which is another file; choose another {what}, or pass --force to replace it"
        )
    return target


def check_output_folder(
    path: str | os.PathLike[str],
    what: str,
    command: str,
    own: Sequence[str] = (),
    marker: str = OUTPUT_MARKER,
    marked: bool = False,
) -> Path:
    """:func:`check_output` for a folder, which must be new, empty, or ``command``'s.

    Args:
        path: The folder.
        what: How the user gave it (``"--out"``).
        command: The command that writes it (``"report"``), as its marker names it.
        own: Name patterns of the files ``command`` writes there (``"*.png"``): a
            folder holding only such files was written by it (before markers).
        marker: The marker file's name (a command with a marker of its own passes it).
        marked: The files of ``own`` must also carry :data:`FILE_MARK` (videos, plots).

    Raises:
        ConfigError: As :func:`check_output`, or ``path`` holds files and is not a
            folder ``command`` wrote.
    """
    target = check_output(path, what, folder=True)
    if not target.is_dir():
        return target
    names = [p.name for p in target.iterdir()]
    if not names or _marked_by(target / marker, command):
        return target
    if own and all(_own(target / n, own, marked) for n in names):
        return target
    raise ConfigError(
        f"Expected {what} to be a new or empty folder, or one demokit {command} wrote, got "
        f"{str(target)!r}, which holds other files ({_few(sorted(names))}); choose another "
        f"{what}"
    )


def mark_output_folder(folder: str | os.PathLike[str], command: str) -> None:
    """Write the marker that lets ``command`` write into ``folder`` again."""
    write_atomic(Path(folder) / OUTPUT_MARKER, json.dumps({"written_by": command}) + "\n")


def _marked_by(marker: Path, command: str) -> bool:
    """True if ``marker`` is a marker file ``command`` wrote."""
    if not marker.is_file():
        return False
    if marker.name != OUTPUT_MARKER:  # a command's own marker: its name says whose it is
        return True
    try:
        with open(marker, "rb") as fh:
            fields = parse_json_object(fh.read(2**16), str(marker))
    except (OSError, DemokitError):
        return False
    return fields.get("written_by") == command


def _own(path: Path, own: Sequence[str], marked: bool) -> bool:
    if not any(fnmatch.fnmatchcase(path.name, pattern) for pattern in own):
        return False
    return not marked or (path.is_file() and written_by_demokit(path))


def _few(names: Sequence[str]) -> str:
    return ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
