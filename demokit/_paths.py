"""Output paths checked before any work starts.

A command that trains for minutes and then finds it cannot write its result
has wasted those minutes. :func:`check_output` is called first by every command
that writes (record, import-agc, convert, fit, baseline, sweep, report): it
refuses a path under a regular file, a folder where a file is wanted (and the
reverse), and a place where this process cannot create files, by really trying
(permission bits do not tell the whole story: read-only mounts, root, ACLs).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from demokit.errors import ConfigError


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
