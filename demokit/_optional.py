"""Lazy imports of optional dependencies, through one helper."""

from __future__ import annotations

import importlib
from types import ModuleType

from demokit.errors import MissingDependencyError

#: The demokit extra that installs each optional package, by its top-level module.
EXTRAS: dict[str, str] = {
    "torch": "train",
    "stable_baselines3": "baselines",
    "pygame": "record",
    "mujoco": "mujoco",
    "ale_py": "atari",
    "PIL": "atari",
    "matplotlib": "report",
    "imageio": "video",
    "imageio_ffmpeg": "video",
    "minari": "minari",
    "ray": "ray",
}


def require_package(module: str, extra: str) -> ModuleType:
    """Import ``module`` or say which demokit extra provides it.

    Args:
        module: Dotted module name, e.g. ``"pygame"`` or ``"ale_py"``.
        extra: The name of the demokit extra that installs it, e.g. ``"record"``.

    Returns:
        The imported module.

    Raises:
        MissingDependencyError: When the module cannot be imported.

    >>> require_package("json", "none").__name__
    'json'
    """
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingDependencyError(
            f"Expected the optional package {module!r} to be importable, got {exc}; "
            f"install it with: pip install 'demokit[{extra}]'"
        ) from exc


def missing_extra(exc: ImportError) -> MissingDependencyError | None:
    """The one-line error for an optional package found missing, ``None`` for any other.

    >>> str(missing_extra(ModuleNotFoundError("No module named 'torch'", name="torch")))[-28:]
    "pip install 'demokit[train]'"
    >>> missing_extra(ModuleNotFoundError("No module named 'nope'", name="nope")) is None
    True
    """
    top = (getattr(exc, "name", None) or "").partition(".")[0]
    if top not in EXTRAS:
        return None
    return MissingDependencyError(
        f"Expected the optional package {top!r} to be importable, got it missing; "
        f"install it with: pip install 'demokit[{EXTRAS[top]}]'"
    )
