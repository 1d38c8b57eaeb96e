"""Policy files as numpy archives: arrays in ``.npy`` members, everything else as JSON.

A payload (the dict :mod:`demokit.training.policy` describes) is written by
:func:`save_npz_policy` as one ``.npz`` archive:

- ``payload.npy``: a 0-d unicode array holding the payload as JSON, with
  each numpy array replaced by ``{"__array__": "<member name>"}``;
- one ``.npy`` member per array (numbers, booleans or strings; never objects).

:func:`read_npz_payload` reads it back with ``numpy.load(allow_pickle=False)``,
so nothing in the file can run code: object arrays are refused on writing and
cannot be read. :func:`demokit.training.policy.load_payload` recognises these
archives by their ``payload.npy`` member, so they play in ``demokit eval``
like any policy file.

>>> import tempfile, pathlib
>>> p = pathlib.Path(tempfile.mkdtemp()) / "p.npz"
>>> _ = save_npz_policy(p, {"kind": "k", "task_id": "t", "task_kwargs": {}, "config": {},
...                         "state": {"w": np.arange(3.0)}})
>>> read_npz_payload(p)["state"]["w"].tolist()
[0.0, 1.0, 2.0]
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import write_atomic
from demokit.training.policy import PolicyError

#: The archive member that holds the payload's JSON.
PAYLOAD_MEMBER = "payload"

_ARRAY_KEY = "__array__"


class NpzPolicyError(PolicyError):
    """A payload cannot be stored as, or read from, a numpy policy archive."""


def is_npz_policy(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a numpy archive with a payload member (not a torch file)."""
    try:
        if not zipfile.is_zipfile(path):
            return False
        with zipfile.ZipFile(path) as zf:
            return f"{PAYLOAD_MEMBER}.npy" in zf.namelist()
    except OSError:
        return False


def save_npz_policy(path: str | os.PathLike[str], payload: Mapping[str, Any]) -> Path:
    """Write ``payload`` as a numpy policy archive, atomically.

    Args:
        path: The file to write (conventionally ``.npz``).
        payload: A JSON-like dict whose leaves may be numpy arrays of numbers,
            booleans or strings.

    Returns:
        The path written.

    Raises:
        NpzPolicyError: When a value is neither JSON nor a plain numpy array.
    """
    arrays: dict[str, np.ndarray] = {}
    tree = _split(dict(payload), arrays, "")
    text = json.dumps(tree, allow_nan=False)
    members = {PAYLOAD_MEMBER: np.array(text), **arrays}

    def write(fh: Any) -> None:
        np.savez_compressed(fh, **members)  # type: ignore[arg-type]

    return write_atomic(path, write)


def read_npz_payload(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a numpy policy archive's payload, arrays back in place (never unpickles).

    Raises:
        NpzPolicyError: When the archive is damaged or not a numpy policy archive.
    """
    p = Path(path)
    try:
        with np.load(p, allow_pickle=False) as npz:
            text = str(npz[PAYLOAD_MEMBER][()])
            arrays = {name: npz[name] for name in npz.files if name != PAYLOAD_MEMBER}
        tree = json.loads(text)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile, EOFError) as exc:
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:120]
        raise NpzPolicyError(
            f"Expected a numpy policy archive with a {PAYLOAD_MEMBER!r} member, got "
            f"{str(p)!r}, which could not be read ({reason}); write it again"
        ) from exc
    if not isinstance(tree, dict):
        raise NpzPolicyError(
            f"Expected a JSON object as the payload of {str(p)!r}, got {type(tree).__name__}"
        )
    return _join(tree, arrays, p)


def _split(value: Any, arrays: dict[str, np.ndarray], where: str) -> Any:
    if isinstance(value, np.ndarray):
        if value.dtype.hasobject:
            raise NpzPolicyError(
                f"Expected arrays of numbers, booleans or strings in a policy payload, got an "
                f"object array at {where or '/'}; convert it to a plain dtype"
            )
        name = f"a{len(arrays)}"
        arrays[name] = value
        return {_ARRAY_KEY: name}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _split(v, arrays, f"{where}/{k}") for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_split(v, arrays, f"{where}/{i}") for i, v in enumerate(value)]
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if value is None or isinstance(value, bool | int | float | str):
        return value
    raise NpzPolicyError(
        f"Expected JSON values or numpy arrays in a policy payload, got "
        f"{type(value).__name__} at {where or '/'}"
    )


def _join(value: Any, arrays: Mapping[str, np.ndarray], path: Path) -> Any:
    if isinstance(value, dict):
        if set(value) == {_ARRAY_KEY}:
            name = value[_ARRAY_KEY]
            if name not in arrays:
                raise NpzPolicyError(
                    f"Expected member {name!r} in {str(path)!r}, which lacks it; write it again"
                )
            return arrays[name]
        return {k: _join(v, arrays, path) for k, v in value.items()}
    if isinstance(value, list):
        return [_join(v, arrays, path) for v in value]
    return value


__all__ = [
    "PAYLOAD_MEMBER",
    "NpzPolicyError",
    "is_npz_policy",
    "read_npz_payload",
    "save_npz_policy",
]
