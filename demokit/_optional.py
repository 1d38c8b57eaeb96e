"""Lazy imports of optional dependencies, through one helper."""

from __future__ import annotations

import importlib
from types import ModuleType

from demokit.errors import MissingDependencyError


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
