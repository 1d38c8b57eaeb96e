"""Writing files that replace others: atomically, durably, readable by everyone.

One helper for every file demokit writes whole (manifests, policy files,
results, reports): the content goes to a temporary file in the same folder,
is fsynced, and ``os.replace``-s the target, so a reader sees the old file or
the new one and never half of either. A failure removes the temporary file.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any


def fsync_dir(path: Path) -> None:
    """Make a directory's entries (new, renamed, removed files) durable."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_atomic(
    path: str | os.PathLike[str], content: str | bytes | Callable[[IO[bytes]], Any]
) -> Path:
    """Replace ``path`` with ``content`` atomically.

    Args:
        path: The file to write; its folder is created when missing.
        content: Text (written as UTF-8), bytes, or a function that writes to a binary file
            object (e.g. ``lambda f: torch.save(obj, f)``).

    Returns:
        The path written.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            if isinstance(content, str):
                fh.write(content.encode())
            elif isinstance(content, bytes):
                fh.write(content)
            else:
                content(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes it private; these files are for sharing
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    fsync_dir(target.parent)
    return target


def write_json_atomic(
    path: str | os.PathLike[str], data: Any, indent: int = 1, sort_keys: bool = True
) -> Path:
    """Replace ``path`` with ``data`` as JSON (through :func:`to_jsonable`)."""
    text = json.dumps(to_jsonable(data), indent=indent, sort_keys=sort_keys)
    return write_atomic(path, text + "\n")


def to_jsonable(value: Any) -> Any:
    """Plain JSON types from numpy scalars and arrays, tensors, paths, tuples and mappings.

    Non-finite floats become ``None`` (JSON has no NaN).

    >>> import numpy as np
    >>> to_jsonable({"a": np.float32(1.5), "b": (1, float("nan")), "c": np.arange(2)})
    {'a': 1.5, 'b': [1, None], 'c': [0, 1]}
    """
    kind = type(value)
    if kind is str or kind is int or kind is bool or value is None:  # the common cases first
        return value
    if kind is float:
        return value if math.isfinite(value) else None
    if kind is dict or isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, str | bool | int) or value is None:
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if hasattr(value, "tolist"):  # numpy scalars and arrays, tensors
        return to_jsonable(value.tolist())
    return value
