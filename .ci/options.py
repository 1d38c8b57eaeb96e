"""How many of the command line's options are declared twice, from the source alone.

Prints one JSON object about the command line (``demokit/cli.py`` or the package
``demokit/cli/``):

- ``lines``: lines of the command line's source;
- ``parameters``: the options and arguments its commands declare;
- ``fill_a_config``: those whose value a command passes to a config dataclass
  (``XConfig(field=param, ...)``, directly or through an expression of it);
- ``declared_twice``: those of ``fill_a_config`` whose help words or default value
  are typed in the command line (a ``help=`` or ``show_default=`` string, or a default
  other than ``None`` that is not read from the config with ``default(...)``), while the
  config declares the same setting: changing either means editing both places;
- ``help_typed``, ``shown_typed``, ``defaults_typed``: how often each of those happens
  in all (over every parameter, those that fill no config included).

    python .ci/options.py [CHECKOUT]      (default: this script's checkout)
"""

from __future__ import annotations

import ast
import json
import sys
from pathlib import Path

ROOT = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parents[1]).resolve()


def sources() -> list[Path]:
    package = ROOT / "demokit" / "cli"
    return sorted(package.glob("*.py")) if package.is_dir() else [ROOT / "demokit" / "cli.py"]


def declaration(annotation: ast.expr | None) -> ast.Call | None:
    """The ``typer.Option(...)``/``option(...)`` call inside ``Annotated[T, ...]``, if any."""
    if isinstance(annotation, ast.Subscript) and isinstance(annotation.slice, ast.Tuple):
        for element in annotation.slice.elts[1:]:
            if isinstance(element, ast.Call):
                return element
    return None


def fed_names(function: ast.FunctionDef) -> set[str]:
    """Parameters that reach a ``...Config(...)`` call's arguments in the command's body."""
    names: set[str] = set()
    for node in ast.walk(function):
        if not isinstance(node, ast.Call):
            continue
        called = node.func.attr if isinstance(node.func, ast.Attribute) else None
        called = node.func.id if isinstance(node.func, ast.Name) else called
        if called is None or not called.endswith("Config"):
            continue
        for value in [*node.args, *(k.value for k in node.keywords)]:
            names |= {n.id for n in ast.walk(value) if isinstance(n, ast.Name)}
    return names


def main() -> None:
    counts = dict.fromkeys(
        (
            "lines",
            "parameters",
            "fill_a_config",
            "declared_twice",
            "help_typed",
            "shown_typed",
            "defaults_typed",
        ),
        0,
    )
    for path in sources():
        text = path.read_text()
        counts["lines"] += len(text.splitlines())
        for function in ast.walk(ast.parse(text)):
            if not isinstance(function, ast.FunctionDef) or not function.decorator_list:
                continue
            fed = fed_names(function)
            args = function.args.args
            defaults = [None] * (len(args) - len(function.args.defaults))
            for arg, value in zip(args, [*defaults, *function.args.defaults], strict=True):
                call = declaration(arg.annotation)
                alias = isinstance(arg.annotation, ast.Name)  # a shared Annotated alias
                if call is None and not alias:
                    continue
                counts["parameters"] += 1
                words = {k.arg for k in call.keywords} if call is not None else set()
                typed_help = "help" in words
                typed_shown = "show_default" in words
                typed_default = not (
                    value is None
                    or (isinstance(value, ast.Constant) and value.value is None)
                    or (isinstance(value, ast.Call) and getattr(value.func, "id", "") == "default")
                )
                counts["help_typed"] += typed_help
                counts["shown_typed"] += typed_shown
                counts["defaults_typed"] += typed_default
                if arg.arg in fed:
                    counts["fill_a_config"] += 1
                    counts["declared_twice"] += typed_help or typed_shown or typed_default
    print(json.dumps(counts))


if __name__ == "__main__":
    main()
