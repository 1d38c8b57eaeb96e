"""Policies and policy files: one protocol, one file format, a registry of kinds.

A *policy* is anything that plays a task: a cloned imitator or quantilizer, or
an optimizer baseline (SARSA, PPO, DQN...). Every policy satisfies the
:class:`Policy` protocol, so evaluation and reports treat them alike.

A *policy file* is one ``.pt`` file written by :func:`save_policy`: a
``torch.save`` of a plain dict (the *payload*) with at least

- ``kind``: which loader rebuilds the policy (``"bc"`` for cloned policies),
- ``task_id``: the gymnasium id of the task it plays,
- ``task_kwargs``: the keyword arguments to make that task with,
- ``config``: the settings it was trained with (a JSON-like dict),
- ``state``: its parameters (tensors, numbers, lists).

Payloads hold only tensors and plain Python values (numpy arrays are turned
into tensors on save), so files are read back with ``torch.load(...,
weights_only=True)`` and never run code. :func:`load_policy` reads the payload
and hands it to the loader registered for its ``kind`` with
:func:`register_policy_kind`. A payload may name, under ``loader_module``, the
module whose import registers its kind; :func:`load_policy` imports it when
the kind is not registered yet.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from demokit._atomic import write_atomic
from demokit.errors import ConfigError, DemokitError

#: Version of the policy-file layout, stored in every payload as ``format``.
POLICY_FORMAT = 1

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

#: Modules that register the kinds demokit itself ships, imported on demand.
_BUILTIN_KIND_MODULES: dict[str, str] = {"bc": "demokit.training.models"}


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
        payload: The dict to store; must have :data:`REQUIRED_KEYS`. Numpy
            arrays and scalars in it are stored as tensors and Python numbers.

    Returns:
        The path written.

    Raises:
        PolicyError: When the payload lacks a required key or cannot be written.
    """
    import torch

    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise PolicyError(
            f"Expected a policy payload with keys {list(REQUIRED_KEYS)}, missing {missing}; "
            "add them before saving"
        )
    data = _to_storable(dict(payload))
    data.setdefault("format", POLICY_FORMAT)
    return write_atomic(path, lambda fh: torch.save(data, fh))


def load_payload(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a policy file's payload without building the policy.

    Raises:
        PolicyError: When the file is missing or is not a demokit policy file.
    """

    import torch

    p = Path(path)
    if not p.is_file():
        raise PolicyError(f"Expected a policy file, got {str(p)!r}, which does not exist")
    from demokit.training.npzpolicy import is_npz_policy, read_npz_payload

    try:
        if is_npz_policy(p):
            data = read_npz_payload(p)
        else:
            data = torch.load(p, map_location="cpu", weights_only=True)
    except PolicyError:
        raise
    except Exception as exc:  # torch.load raises many kinds on foreign or damaged files
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:120]
        raise PolicyError(
            f"Expected a demokit policy file (.pt written by save_policy), got {str(p)!r}, "
            f"which could not be read ({reason}); check the path or write it again"
        ) from exc
    if not isinstance(data, dict) or any(k not in data for k in REQUIRED_KEYS):
        keys = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise PolicyError(
            f"Expected a policy payload with keys {list(REQUIRED_KEYS)} in {str(p)!r}, "
            f"got {keys}; write policy files with save_policy"
        )
    return data


def load_policy(path: str | os.PathLike[str]) -> Policy:
    """Read a policy file and rebuild its policy through the loader of its kind.

    Raises:
        PolicyError: When the file cannot be read or its kind has no loader.
    """
    payload = load_payload(path)
    kind = str(payload["kind"])
    loader = _find_loader(kind, payload)
    if loader is None:
        raise PolicyError(
            f"Expected a registered policy kind for {str(path)!r}, got {kind!r}; "
            f"known kinds: {registered_kinds()}; import the module that registers it"
        )
    return loader(payload)


def _find_loader(kind: str, payload: Mapping[str, Any]) -> PolicyLoader | None:
    if kind in _LOADERS:
        return _LOADERS[kind]
    modules = [payload.get("loader_module"), _BUILTIN_KIND_MODULES.get(kind)]
    for module in modules:
        if isinstance(module, str) and module.startswith("demokit."):
            try:
                importlib.import_module(module)
            except ImportError as exc:
                raise PolicyError(
                    f"Expected module {module!r} to register policy kind {kind!r}, "
                    f"but it could not be imported: {exc}"
                ) from exc
            if kind in _LOADERS:
                return _LOADERS[kind]
    return None


def _to_storable(value: Any) -> Any:
    """Numpy arrays to tensors, numpy scalars to numbers, tuples to lists, recursively."""
    import torch

    if isinstance(value, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(value).copy())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Mapping):
        return {str(k): _to_storable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_to_storable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def _qualname(fn: Callable[..., Any]) -> str:
    return f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', repr(fn))}"


__all__ = [
    "POLICY_FORMAT",
    "REQUIRED_KEYS",
    "Policy",
    "PolicyError",
    "PolicyLoader",
    "load_payload",
    "load_policy",
    "register_policy_kind",
    "registered_kinds",
    "save_policy",
]
