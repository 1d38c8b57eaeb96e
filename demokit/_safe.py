"""Reading untrusted bytes: JSON text and paths named by data files.

Every data file demokit reads (manifests, index rows, hdf5 attributes, journal
frames, policy payloads, Minari metadata) may have been damaged or crafted.
These two helpers are the one place where such input becomes Python values:

- :func:`parse_json` turns bytes or text into JSON values, refusing invalid
  UTF-8, invalid JSON, nesting deeper than :data:`MAX_JSON_DEPTH` and text
  longer than a limit, each with one :class:`~demokit.errors.DatasetError` line;
- :func:`inside` resolves a path read from a file against the folder it must
  stay in (after following symlinks) and refuses one that leads out.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from demokit.errors import DatasetError

#: Deeper JSON than this is refused before parsing; demokit writes at most a few levels.
MAX_JSON_DEPTH = 64
#: The longest JSON text read from a data file (a manifest or one index row is far smaller).
MAX_JSON_BYTES = 64 * 1024 * 1024


def _depth(value: Any) -> int:
    """The deepest nesting of lists and dicts in a parsed JSON value (without recursion)."""
    deepest = 0
    stack = [(value, 1)]
    while stack:
        item, level = stack.pop()
        if isinstance(item, dict):
            item = list(item.values())
        elif not isinstance(item, list):
            continue
        deepest = max(deepest, level)
        stack.extend((child, level + 1) for child in item if isinstance(child, list | dict))
    return deepest


def short(value: Any, most: int = 60) -> str:
    """``repr(value)`` cut to ``most`` characters, for error messages.

    >>> short("x" * 100, 12)
    "'xxxxxxxx..."
    """
    text = repr(value)
    return text if len(text) <= most else text[: most - 3] + "..."


def parse_json(
    data: str | bytes,
    what: str,
    *,
    max_depth: int = MAX_JSON_DEPTH,
    max_bytes: int = MAX_JSON_BYTES,
) -> Any:
    """Parse JSON read from a data file, or raise one line that says where.

    Args:
        data: The text, or its UTF-8 bytes.
        what: Where it was read, for the message (``"index.jsonl line 3 of data/"``).
        max_depth: Deeper nesting is refused.
        max_bytes: Longer text is refused.

    Raises:
        DatasetError: The bytes are not UTF-8, the text is not JSON, or it is too deep or long.

    >>> parse_json(b'{"a": [1, 2]}', "example")
    {'a': [1, 2]}
    >>> parse_json("[" * 100 + "]" * 100, "example")
    Traceback (most recent call last):
    ...
    demokit.errors.DatasetError: Expected JSON nested at most 64 deep in example, got deeper; ...
    """
    if len(data) > max_bytes:
        raise DatasetError(
            f"Expected at most {max_bytes} bytes of JSON in {what}, got {len(data)}; "
            "the file is damaged or was not written by demokit"
        )
    if isinstance(data, bytes | bytearray | memoryview):
        try:
            text = bytes(data).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise DatasetError(
                f"Expected UTF-8 text in {what}, got byte {bytes(data)[exc.start]:#04x} "
                f"at offset {exc.start}; the file is damaged or was not written by demokit"
            ) from None
    else:
        text = data
    try:
        value = json.loads(text)
    except RecursionError:
        raise DatasetError(
            f"Expected JSON nested at most {max_depth} deep in {what}, got deeper; "
            "the file is damaged or was not written by demokit"
        ) from None
    except ValueError as exc:
        reason = exc.msg if isinstance(exc, json.JSONDecodeError) else str(exc)
        raise DatasetError(
            f"Expected JSON in {what}, got text that is not ({reason}); "
            "the file is damaged or was not written by demokit"
        ) from None
    # Each level opens a bracket: text with fewer brackets than the limit is shallow enough
    # (brackets inside strings only make the count an overestimate), and counting is cheap.
    if (
        isinstance(value, list | dict)
        and text.count("[") + text.count("{") > max_depth
        and _depth(value) > max_depth
    ):
        raise DatasetError(
            f"Expected JSON nested at most {max_depth} deep in {what}, got deeper; "
            "the file is damaged or was not written by demokit"
        )
    return value


def parse_json_object(data: str | bytes, what: str) -> dict[str, Any]:
    """:func:`parse_json`, requiring a JSON object (a ``dict``)."""
    value = parse_json(data, what)
    if not isinstance(value, dict):
        raise DatasetError(
            f"Expected a JSON object in {what}, got {type(value).__name__}; "
            "the file is damaged or was not written by demokit"
        )
    return value


def inside(root: str | os.PathLike[str], name: str, what: str) -> Path:
    """``root / name``, refused unless it stays inside ``root`` after resolving symlinks.

    Args:
        root: The folder a data file's paths must stay in (a dataset's folder).
        name: The relative path read from the file.
        what: Where the path was read, for the message.

    Raises:
        DatasetError: ``name`` is not a string, is absolute, holds a NUL byte, or leads
            outside ``root`` (through ``..`` or a symlink).

    >>> inside("/data/set", "episodes/ep-000001.mcap", "index.jsonl").as_posix()
    '/data/set/episodes/ep-000001.mcap'
    >>> inside("/data/set", "../../victim.txt", "index.jsonl")
    Traceback (most recent call last):
    ...
    demokit.errors.DatasetError: Expected a path inside the dataset in index.jsonl, got ...
    """
    if not isinstance(name, str) or not name or "\x00" in name or os.path.isabs(name):
        raise DatasetError(
            f"Expected a relative path inside the dataset in {what}, got {name!r}; "
            "the file is damaged or crafted: delete the row, or run `demokit verify --repair`"
        )
    base = Path(os.path.realpath(root))
    target = Path(os.path.realpath(base / name))
    if target != base and base not in target.parents:
        raise DatasetError(
            f"Expected a path inside the dataset in {what}, got {name!r}, which leads outside "
            "it; the file is damaged or crafted: delete the row, or run `demokit verify --repair`"
        )
    return Path(root) / name
