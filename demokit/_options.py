"""A config field that carries its own help: one place for an option's default and words.

A config dataclass declares each setting once, with :func:`setting`; the command
line reads the default and the help from there (:func:`demokit.cli._app.option`),
so changing a default or its description is one edit.
"""

from __future__ import annotations

import dataclasses
from typing import Any


def setting(
    default: Any = dataclasses.MISSING,
    *,
    help: str,
    shown: str | None = None,
    factory: Any = dataclasses.MISSING,
) -> Any:
    """A dataclass field with ``default`` (none: a required field), its ``help`` and, where
    the default is computed (``None`` standing for "the task's"), ``shown``: the words
    ``--help`` gives as the default; ``factory`` makes a mutable default, as
    ``dataclasses.field(default_factory=...)`` does.

    >>> import dataclasses
    >>> @dataclasses.dataclass(frozen=True)
    ... class C:
    ...     seed: int = setting(0, help="The seed.")
    >>> C().seed, dataclasses.fields(C)[0].metadata["help"]
    (0, 'The seed.')
    """
    metadata = {"help": help} if shown is None else {"help": help, "shown": shown}
    return dataclasses.field(default=default, default_factory=factory, metadata=metadata)


def field_of(config: type, name: str) -> dataclasses.Field[Any]:
    """The field ``name`` of the dataclass ``config`` (a ``KeyError`` names what exists)."""
    fields = {f.name: f for f in dataclasses.fields(config)}
    if name not in fields:
        raise KeyError(f"{config.__name__} has no field {name!r}; it has {sorted(fields)}")
    return fields[name]
