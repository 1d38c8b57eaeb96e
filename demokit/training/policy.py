"""Policies and policy files: one protocol, one file format, a registry of kinds.

A *policy* is anything that plays a task: a cloned imitator or quantilizer, or
an optimizer baseline (SARSA, PPO, DQN...). Every policy satisfies the
:class:`Policy` protocol, so evaluation and reports treat them alike.

A *policy file* (conventionally ``.pt``) is written by :func:`save_policy` from a
plain dict (the *payload*) with at least

- ``kind``: which loader rebuilds the policy (``"bc"`` for cloned policies),
- ``task_id``: the gymnasium id of the task it plays,
- ``task_kwargs``: the keyword arguments to make that task with,
- ``config``: the settings it was trained with (a JSON-like dict),
- ``state``: its parameters (arrays, numbers, lists).

Policy files hold data only and never run code when read. A file is a zip
archive with two kinds of members:

- ``payload.json``: the payload as JSON, where every array is replaced by
  ``{"$array": "arrays/<n>.npy"}``;
- ``arrays/<n>.npy``: one array each, in numpy's ``.npy`` format, read with
  ``allow_pickle=False`` (numeric and boolean dtypes only).

Nothing in it is pickled, and :func:`load_payload` refuses any file that holds
serialized objects (a pickle stream, a ``torch.save`` archive, a
stable-baselines3 archive with ``:serialized:`` entries, an object array)
before reading anything from it. Arrays come back as CPU torch tensors.

Every field is checked when the file is read, before anything is built from it:
the types of the payload's fields (:data:`REQUIRED_KEYS` and the optional
``model``, ``info``, ``loader_module``), the JSON's depth and size, and each
array's header against its member's real size before the array is allocated.
:func:`load_policy` then checks the task (a demokit task, keyword arguments it
takes, of the types it takes) and hands the payload to the loader registered for
its ``kind`` with :func:`register_policy_kind`. The kinds demokit ships are a
fixed registry (:data:`BUILTIN_KINDS`, each the module whose import registers
it); a payload's ``loader_module`` is checked against it and never imported.
A loader that fails on a payload it cannot use gives one :class:`PolicyError`
line.
"""

from __future__ import annotations

import importlib
import io
import json
import math
import os
import re
import stat
import sys
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any, Protocol, runtime_checkable

import numpy as np

from demokit._atomic import write_atomic
from demokit._safe import parse_json
from demokit.envs.registry import check_task_kwargs, resolve_task, task_parameters
from demokit.errors import ConfigError, DatasetError, DemokitError

#: Version of the policy-file layout, stored in every payload as ``format``. Format 1
#: (``torch.save`` of the payload) was pickle-based and is refused.
POLICY_FORMAT = 2

#: The archive member holding the payload as JSON.
PAYLOAD_MEMBER = "payload.json"

#: The key that marks an array reference in ``payload.json``.
ARRAY_KEY = "$array"

#: Array dtype kinds a policy file may hold: booleans, integers, floats, complex.
_ARRAY_KINDS = "biufc"

_ARRAY_MEMBER = re.compile(r"arrays/[0-9]+\.npy")

#: The largest ``payload.json`` read (a guard against damaged or hostile files).
_MAX_JSON = 256 << 20

#: The most bytes all array members of one policy file may hold together.
_MAX_ARRAY_BYTES = 1 << 30

#: The longest ``kind`` or ``task_id`` string read.
_MAX_NAME = 200

#: Keys every payload must have.
REQUIRED_KEYS: tuple[str, ...] = ("kind", "task_id", "task_kwargs", "config", "state")


class PolicyError(DemokitError):
    """A policy file cannot be written, read or turned into a policy."""


@runtime_checkable
class Policy(Protocol):
    """Something that plays a task, one env step at a time.

    Attributes:
        task_id: The gymnasium id of the task the policy plays.
        kind: The registered kind that loads it (``"bc"``, ``"sarsa"``, ...).
    """

    task_id: str
    kind: str

    def reset(self) -> None:
        """Forget any per-episode state (frame stacks, held actions); call after env.reset."""

    def act(self, observation: Any) -> Any:
        """The env action to take for ``observation`` (the env's own observation)."""


#: A loader turns a payload (as read from a policy file) into a policy.
PolicyLoader = Callable[[Mapping[str, Any]], Policy]

_LOADERS: dict[str, PolicyLoader] = {}

#: The kinds demokit ships, each with the module whose import registers its loader
#: (imported on demand). The only modules a policy file can cause to be imported.
BUILTIN_KINDS: Mapping[str, str] = {
    "bc": "demokit.training.models",
    "optimum": "demokit.training.baselines.optimum",
    "sarsa": "demokit.training.baselines.sarsa",
    "tileq": "demokit.training.baselines.tileq",
    "rollout": "demokit.training.baselines.rollout",
    "mujoco_rollout": "demokit.training.baselines.mujoco_rollout",
    "trap": "demokit.training.baselines.trap",
    "ppo": "demokit.training.baselines.sb3",
    "dqn": "demokit.training.baselines.sb3",
}

#: Modules that built-in kinds were loaded from before they moved: a file that names one
#: was written by demokit, and is read with the kind's module of today.
MOVED_KINDS: Mapping[str, tuple[str, ...]] = {"optimum": ("demokit.training.optimum",)}

#: What a loader may raise on a payload it cannot use (reported as one line).
_LOADER_ERRORS = (
    KeyError,
    IndexError,
    TypeError,
    ValueError,
    AttributeError,
    RuntimeError,
    OverflowError,
)


def register_policy_kind(kind: str, loader: PolicyLoader) -> None:
    """Register ``loader`` for payloads whose ``kind`` is ``kind``.

    Registering the same loader again is allowed (modules may be re-imported);
    registering a different loader for a taken kind raises.

    Args:
        kind: A short name, e.g. ``"bc"`` or ``"sarsa"``.
        loader: Called with the payload; returns a :class:`Policy`.

    Raises:
        ConfigError: When ``kind`` is empty or already taken by another loader.
    """
    if not kind or not isinstance(kind, str):
        raise ConfigError(f"Expected a non-empty policy kind, got {kind!r}")
    old = _LOADERS.get(kind)
    if old is not None and old is not loader and _qualname(old) != _qualname(loader):
        raise ConfigError(
            f"Policy kind {kind!r} is already registered to {_qualname(old)}; "
            "pick another kind name"
        )
    _LOADERS[kind] = loader


def registered_kinds() -> list[str]:
    """The kinds with a loader now, sorted."""
    return sorted(_LOADERS)


def save_policy(path: str | os.PathLike[str], payload: Mapping[str, Any]) -> Path:
    """Write a policy file atomically (temporary file, then ``os.replace``).

    Args:
        path: Where to write, conventionally ending in ``.pt``.
        payload: The dict to store; must have :data:`REQUIRED_KEYS`. Values may
            be ``None``, booleans, numbers, strings, paths, lists, tuples and
            mappings with string keys, numpy arrays and scalars, and torch
            tensors (numeric or boolean). Tuples come back as lists, paths as
            strings, arrays and tensors as CPU tensors.

    Returns:
        The path written.

    Raises:
        PolicyError: When the payload lacks a required key, holds a value that
            is not plain data, or cannot be written.
    """
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise PolicyError(
            f"Expected a policy payload with keys {list(REQUIRED_KEYS)}, missing {missing}; "
            "add them before saving"
        )
    data = dict(payload)
    data.setdefault("format", POLICY_FORMAT)
    arrays: list[np.ndarray] = []
    tree = _encode(data, arrays, "payload")
    text = json.dumps(tree, allow_nan=True, separators=(",", ":")).encode()

    def write(fh: IO[bytes]) -> None:
        with zipfile.ZipFile(fh, "w") as zf:
            zf.writestr(_member(PAYLOAD_MEMBER), text, compress_type=zipfile.ZIP_DEFLATED)
            for i, arr in enumerate(arrays):
                buf = io.BytesIO()
                np.lib.format.write_array(buf, arr, allow_pickle=False)
                zf.writestr(_member(_array_name(i)), buf.getvalue())

    try:
        return write_atomic(path, write)
    except OSError as exc:
        raise PolicyError(
            f"Expected to write the policy file {str(path)!r}, got {type(exc).__name__}: "
            f"{exc.strerror or exc}; check that its folder is writable"
        ) from exc


def load_payload(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a policy file's payload without building the policy.

    Nothing in the file is unpickled or run: a file that holds serialized
    objects is refused before any of it is decoded.

    Raises:
        PolicyError: When the file is missing, is not a demokit policy file,
            holds serialized objects, or comes from an older, pickle-based
            version of demokit.
    """
    p = Path(path)
    try:
        with _open_regular(p) as fh:
            head = fh.read(4)
            if head[:2] != b"PK":
                raise PolicyError(_not_a_policy(p, head))
            fh.seek(0)
            with zipfile.ZipFile(fh) as zf:
                data = _read_archive(p, zf)
    except PolicyError:
        raise
    except (OSError, zipfile.BadZipFile, ValueError, EOFError) as exc:
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise PolicyError(
            f"Expected a demokit policy file, got {str(p)!r}, which could not be read "
            f"({reason}); check the path or write it again"
        ) from exc
    _check_fields(p, data)
    return data


def load_policy(path: str | os.PathLike[str]) -> Policy:
    """Read a policy file and rebuild its policy through the loader of its kind.

    Raises:
        PolicyError: When the file cannot be read or its kind has no loader.
    """
    p = Path(path)
    payload = load_payload(p)
    kind = payload["kind"]
    loader = _find_loader(p, kind, payload.get("loader_module"))
    _check_task(p, payload["task_id"], payload["task_kwargs"])
    try:
        return loader(payload)
    except DemokitError as exc:
        message = " ".join(str(exc).split())
        if str(p) in message and message == str(exc):
            raise
        raise PolicyError(f"{message} (in {str(p)!r})") from exc
    except _LOADER_ERRORS as exc:
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise PolicyError(
            f"Expected a {kind!r} policy payload its loader can rebuild in {str(p)!r}, got "
            f"{type(exc).__name__}: {reason[:300]}; write the policy again with demokit"
        ) from exc


def _find_loader(p: Path, kind: str, named: Any) -> PolicyLoader:
    """The loader of ``kind``: registered, or registered by importing its built-in module.

    ``named`` is the file's ``loader_module``: a built-in kind's must be its module;
    it is never imported.
    """
    module = BUILTIN_KINDS.get(kind)
    if (
        named is not None
        and module is not None
        and named not in (module, *MOVED_KINDS.get(kind, ()))
    ):
        raise PolicyError(
            f"Refusing {str(p)!r}: it names loader module {named!r} for policy kind "
            f"{kind!r}, which demokit loads with {module}, and demokit imports no module "
            "a file names; write the policy again with demokit"
        )
    if kind not in _LOADERS and module is not None:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise PolicyError(
                f"Expected module {module!r} to register policy kind {kind!r} for "
                f"{str(p)!r}, but it could not be imported: {exc}"
            ) from exc
    loader = _LOADERS.get(kind)
    if loader is None:
        known = sorted(set(_LOADERS) | set(BUILTIN_KINDS))
        raise PolicyError(
            f"Expected a registered policy kind for {str(p)!r}, got {kind!r}; "
            f"known kinds: {known}; import the module that registers it"
        )
    return loader


def check_task_sizes(
    kind: str, task_id: str, inputs: int | None, actions: int | tuple[int, ...]
) -> None:
    """Refuse a policy whose input size or actions are not those of its task's spaces.

    Args:
        kind: The policy's kind, for the message.
        task_id: The task the payload names.
        inputs: How many numbers the policy reads from an observation (``None``: it
            reads frames, whatever their size).
        actions: How many discrete actions it chooses among, or the shape of its
            continuous action.

    Raises:
        PolicyError: When they differ from the task's (a policy trained on another task).
    """
    import gymnasium as gym

    from demokit.envs import task_spaces  # importing the tasks registers them: only when needed

    observations, action_space = task_spaces(task_id)
    want_inputs = math.prod(observations.shape or ()) if inputs is not None else None
    want_actions: int | tuple[int, ...] = (
        int(action_space.n)
        if isinstance(action_space, gym.spaces.Discrete)
        else tuple(action_space.shape or ())
    )
    if (inputs, actions) != (want_inputs, want_actions):

        def sizes(n: int | None, a: int | tuple[int, ...]) -> str:
            reads = "frames" if n is None else f"{n} observation numbers"
            return f"{reads} and " + (f"{a} actions" if isinstance(a, int) else f"actions {a}")

        raise PolicyError(
            f"Expected a {kind!r} policy for the spaces of {task_id} "
            f"({sizes(want_inputs, want_actions)}), got one for {sizes(inputs, actions)}; "
            "it was trained on another task: evaluate it there, or train it again"
        )


def _open_regular(p: Path) -> IO[bytes]:
    """``p`` opened for reading, refused unless it is a regular file (not a device or pipe)."""
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError:
        link = f", a symlink to {os.readlink(p)!r}," if p.is_symlink() else ""
        raise PolicyError(
            f"Expected a policy file, got {str(p)!r}{link} which does not exist"
        ) from None
    mode = os.fstat(fd).st_mode
    if stat.S_ISREG(mode):
        return os.fdopen(fd, "rb")
    os.close(fd)
    if stat.S_ISDIR(mode):
        n = len(list(p.glob("*.pt")))
        hint = f"give its {n} policy files: {p / '*.pt'}" if n else "it holds no .pt file"
        raise PolicyError(f"Expected a policy file, got {str(p)!r}, which is a folder; {hint}")
    what = (
        "a character device"
        if stat.S_ISCHR(mode)
        else "a block device"
        if stat.S_ISBLK(mode)
        else "a named pipe"
        if stat.S_ISFIFO(mode)
        else "a socket"
        if stat.S_ISSOCK(mode)
        else "not a regular file"
    )
    target = f" (it leads to {os.path.realpath(p)!r})" if p.is_symlink() else ""
    raise PolicyError(
        f"Expected a policy file (a regular file), got {str(p)!r}, which is {what}{target}; "
        "give the path of a .pt file"
    )


def _field_error(p: Path, field: str, expected: str, value: Any) -> PolicyError:
    seen = repr(value) if isinstance(value, int | float | str) else type(value).__name__
    return PolicyError(
        f"Expected {field} to be {expected} in {str(p)!r}, got {seen[:120]}; "
        "the file is damaged or was not written by demokit: write the policy again"
    )


def _check_fields(p: Path, data: dict[str, Any]) -> None:
    """Check the types of a payload's fields (what every kind relies on)."""
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise PolicyError(
            f"Expected a policy payload with keys {list(REQUIRED_KEYS)} in {str(p)!r}, "
            f"got {sorted(data)}; write policy files with save_policy"
        )
    for field in ("kind", "task_id"):
        value = data[field]
        if (
            not isinstance(value, str)
            or not value
            or len(value) > _MAX_NAME
            or not value.isprintable()
        ):
            raise _field_error(
                p, field, f"a printable string of 1 to {_MAX_NAME} characters", value
            )
    for field in ("task_kwargs", "config", "state", "model", "info"):
        if field in data and not isinstance(data[field], dict):
            if field in ("model", "info") and data[field] is None:
                continue
            raise _field_error(p, field, "an object (a JSON dict)", data[field])
    named = data.get("loader_module")
    if named is not None and not isinstance(named, str):
        raise _field_error(p, "loader_module", "a module name", named)


def _check_task(p: Path, task_id: str, kwargs: Mapping[str, Any]) -> None:
    """The payload's task is a demokit task, with keyword arguments it takes."""
    try:
        spec = resolve_task(task_id)
        check_task_kwargs(spec, kwargs)
    except DemokitError as exc:
        raise PolicyError(f"{exc} (in {str(p)!r}); write the policy again") from None
    defaults = task_parameters(spec)
    for name, value in kwargs.items():
        default = defaults.get(name)
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 2**31
        elif isinstance(default, float):
            ok = (
                isinstance(value, int | float)
                and not isinstance(value, bool)
                and math.isfinite(value)
            )
        else:
            ok = value is None or isinstance(value, bool | int | float | str)
        if not ok:
            kind = "a JSON value" if default is None else type(default).__name__
            raise _field_error(p, f"task_kwargs.{name}", f"{kind} (like {default!r})", value)


def _member(name: str) -> zipfile.ZipInfo:
    """A zip entry with a fixed date, so equal payloads give equal bytes."""
    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
    info.external_attr = 0o644 << 16
    return info


def _array_name(i: int) -> str:
    return f"arrays/{i}.npy"


def _encode(value: Any, arrays: list[np.ndarray], where: str) -> Any:
    """The JSON tree of ``value``, with its arrays appended to ``arrays``."""
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, int | float):
        return value
    if isinstance(value, np.generic):
        return _encode(value.item(), arrays, where)
    if isinstance(value, Path):
        return str(value)
    torch = sys.modules.get("torch")
    if torch is not None and isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in _ARRAY_KINDS:
            raise PolicyError(
                f"Expected numeric or boolean arrays in a policy payload, got dtype "
                f"{value.dtype} at {where}; store plain numbers, lists or strings instead"
            )
        arrays.append(np.ascontiguousarray(value))
        return {ARRAY_KEY: _array_name(len(arrays) - 1)}
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for k, v in value.items():
            if not isinstance(k, str | int):
                raise PolicyError(
                    f"Expected string keys in a policy payload, got {k!r} at {where}; "
                    "use string keys"
                )
            if k == ARRAY_KEY:
                raise PolicyError(
                    f"Expected no key {ARRAY_KEY!r} in a policy payload (it marks arrays), "
                    f"got one at {where}; rename it"
                )
            out[str(k)] = _encode(v, arrays, f"{where}.{k}")
        return out
    if isinstance(value, list | tuple):
        return [_encode(v, arrays, f"{where}[{i}]") for i, v in enumerate(value)]
    raise PolicyError(
        f"Expected plain data in a policy payload (numbers, strings, lists, dicts, arrays), "
        f"got {type(value).__module__}.{type(value).__qualname__} at {where}; "
        "store its parameters and settings instead of the object"
    )


def _not_a_policy(p: Path, head: bytes) -> str:
    """The message for a file that is not a zip archive."""
    if head[:1] == b"\x80":  # the PROTO opcode that starts every pickle since protocol 2
        return (
            f"Refusing {str(p)!r}: it holds a pickle stream (serialized Python objects, "
            "which can run code when read), and demokit never unpickles; "
            "retrain the policy with demokit fit or demokit baseline"
        )
    return (
        f"Expected a demokit policy file (a zip archive written by save_policy), got "
        f"{str(p)!r}, which is not a zip archive (it starts with {head!r}); check the path "
        "or write it again"
    )


def _refusal(p: Path, zf: zipfile.ZipFile, names: list[str]) -> str | None:
    """Why an archive that is not a demokit policy file is refused, or ``None``."""
    if any(n == "data.pkl" or n.endswith("/data.pkl") for n in names):
        return (
            f"Refusing {str(p)!r}: it is a torch.save archive (pickled objects: the policy "
            "format of earlier demokit versions, or another tool's file), and demokit never "
            "unpickles; retrain the policy with demokit fit or demokit baseline"
        )
    if "data" in names and b":serialized:" in _head_of(zf, "data"):
        return (
            f"Refusing {str(p)!r}: it is a stable-baselines3 archive with serialized "
            "(cloudpickled) objects, and demokit never unpickles; train the policy with "
            "demokit baseline, which stores parameters and settings only"
        )
    pickled = [n for n in names if n.endswith((".pkl", ".pickle", ".pth", ".pt", ".bin"))]
    if pickled:
        return (
            f"Refusing {str(p)!r}: it holds serialized objects ({pickled[0]!r}), and "
            "demokit never unpickles; retrain the policy with demokit fit or demokit baseline"
        )
    if PAYLOAD_MEMBER not in names:
        return (
            f"Expected a demokit policy file (a zip archive with {PAYLOAD_MEMBER}), got "
            f"{str(p)!r}, a zip archive of {names[:3]}; check the path or write it again"
        )
    strange = [n for n in names if n != PAYLOAD_MEMBER and not _ARRAY_MEMBER.fullmatch(n)]
    if strange:
        return (
            f"Refusing {str(p)!r}: it holds a member demokit does not write ({strange[0]!r}); "
            "write policy files with save_policy"
        )
    return None


def _head_of(zf: zipfile.ZipFile, name: str, limit: int = 64 << 20) -> bytes:
    with zf.open(name) as fh:
        return fh.read(limit)


def _read_archive(p: Path, zf: zipfile.ZipFile) -> dict[str, Any]:
    names = zf.namelist()
    reason = _refusal(p, zf, names)
    if reason is not None:
        raise PolicyError(reason)
    info = zf.getinfo(PAYLOAD_MEMBER)
    if info.file_size > _MAX_JSON:
        raise PolicyError(
            f"Expected a {PAYLOAD_MEMBER} of at most {_MAX_JSON >> 20} MB in {str(p)!r}, got "
            f"{info.file_size >> 20} MB; write policy files with save_policy"
        )
    arrays = [zf.getinfo(n) for n in names if n != PAYLOAD_MEMBER]
    total = sum(i.file_size for i in arrays)
    if total > _MAX_ARRAY_BYTES:
        raise PolicyError(
            f"Expected arrays of at most {_MAX_ARRAY_BYTES >> 20} MB in all in {str(p)!r}, "
            f"got {total >> 20} MB; the file is damaged or was not written by demokit"
        )
    try:
        tree = parse_json(
            zf.read(PAYLOAD_MEMBER), f"{PAYLOAD_MEMBER} of {str(p)!r}", max_bytes=_MAX_JSON
        )
    except DatasetError as exc:
        raise PolicyError(str(exc)) from None
    if not isinstance(tree, dict):
        raise PolicyError(
            f"Expected a JSON object in {PAYLOAD_MEMBER} of {str(p)!r}, got "
            f"{type(tree).__name__}; write policy files with save_policy"
        )
    fmt = tree.get("format")
    if not isinstance(fmt, int) or fmt > POLICY_FORMAT:
        raise PolicyError(
            f"Expected policy format {POLICY_FORMAT} in {str(p)!r}, got {fmt!r}; "
            "it was written by a newer demokit: upgrade demokit to read it"
        )
    import torch  # late: torch is optional

    def decode(value: Any) -> Any:
        if isinstance(value, list):
            return [decode(v) for v in value]
        if not isinstance(value, dict):
            return value
        if ARRAY_KEY in value:
            name = value[ARRAY_KEY]
            if len(value) != 1 or not isinstance(name, str) or name not in names:
                raise PolicyError(
                    f"Expected {ARRAY_KEY!r} to name an array member of {str(p)!r}, got "
                    f"{value!r}; write the file again"
                )
            return torch.from_numpy(_read_npy(p, zf, name))
        return {k: decode(v) for k, v in value.items()}

    return decode(tree)


def _read_npy(p: Path, zf: zipfile.ZipFile, name: str) -> np.ndarray:
    """One array member, its header checked against the member's size before allocation."""
    size = zf.getinfo(name).file_size
    with zf.open(name) as fh:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
        else:
            shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
        if dtype.hasobject:
            raise PolicyError(
                f"Refusing {str(p)!r}: its member {name!r} holds serialized (pickled) "
                "objects, and demokit never unpickles; retrain the policy with demokit fit "
                "or demokit baseline"
            )
        if dtype.kind not in _ARRAY_KINDS or dtype.fields is not None or dtype.subdtype:
            raise PolicyError(
                f"Expected numeric or boolean arrays in {str(p)!r}, got dtype {dtype} "
                f"in {name!r}; write the file again"
            )
        nbytes = math.prod(shape) * dtype.itemsize
        if size - fh.tell() != nbytes:
            raise PolicyError(
                f"Expected {name!r} in {str(p)!r} to hold the {nbytes} bytes its header "
                f"gives (shape {shape}, dtype {dtype}), got {size - fh.tell()}; the file is "
                "damaged or was not written by demokit"
            )
        data = bytearray(fh.read(nbytes))
    arr = np.frombuffer(data, dtype=dtype).reshape(shape, order="F" if fortran else "C")
    return np.ascontiguousarray(arr.astype(dtype.newbyteorder("="), copy=False))


def _qualname(fn: Callable[..., Any]) -> str:
    return f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', repr(fn))}"


__all__ = [
    "ARRAY_KEY",
    "BUILTIN_KINDS",
    "PAYLOAD_MEMBER",
    "POLICY_FORMAT",
    "REQUIRED_KEYS",
    "Policy",
    "PolicyError",
    "PolicyLoader",
    "check_task_sizes",
    "load_payload",
    "load_policy",
    "register_policy_kind",
    "registered_kinds",
    "save_policy",
]
