"""Figures of the package's structure, from its source alone (nothing is imported).

Prints one JSON object:

- ``file_circles``: groups of modules that import each other round in a circle
  (strongly connected groups of more than one module), each as its sorted module names;
- ``folder_circles``: the same between the package's folders (``datasets``,
  ``training/baselines``...), a folder importing another when one of its modules
  imports one of the other's; a folder and the folders inside it count as one
  place only when they are the same folder;
- ``imports``: internal import statements in all, and how many sit inside functions,
  with how many of those carry no comment on their line or the line above saying why;
- ``task_name_modules``: the modules outside ``demokit/envs`` and ``demokit/paper.py``
  (the paper's tables, keyed by task) that compare a value with a task's name, id or
  key scheme, or with one of the task constants (``PINBALL``...), or key a table by
  one, with how many places each.

Imports under ``if TYPE_CHECKING:`` are counted but draw no arrow (they never run).

    python .ci/structure.py [CHECKOUT]      (default: this script's checkout)
"""

from __future__ import annotations

import ast
import json
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parents[1]).resolve()
PACKAGE = "demokit"
#: Every spelling of a task a module could branch on.
TASK_NAMES = frozenset(
    {
        "mountaincar-rr",
        "hopper-rr",
        "pinball-rr",
        "MountainCarRR",
        "HopperRR",
        "VideoPinballRR",
        "demokit/MountainCarRR-v0",
        "demokit/HopperRR-v0",
        "demokit/VideoPinballRR-v0",
    }
)
#: The key schemes' names, a task's name in another spelling: a branch when compared
#: with a ``scheme`` or used as a table's key beside another of them.
SCHEME_NAMES = frozenset({"mountaincar", "hopper", "pinball"})
#: The task constants of ``demokit.envs``: comparing with one (or keying a table by
#: one's ``.id``) is a branch on a task too.
TASK_CONSTANTS = frozenset({"MOUNTAINCAR", "HOPPER", "PINBALL"})
#: Where tables keyed by task may live (besides ``demokit/envs``).
TASK_ROOMS = (f"{PACKAGE}/envs/", f"{PACKAGE}/paper.py")


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def folder_of(module: str, packages: set[str]) -> str:
    """``demokit.training.baselines.common`` -> ``training/baselines``; root modules -> ``""``."""
    parts = module.split(".")
    if module not in packages:
        parts = parts[:-1]
    return "/".join(parts[1:])


class Imports(ast.NodeVisitor):
    """The internal imports of one module: (target module, inside a function, line, typing)."""

    def __init__(self, module: str, is_package: bool, modules: set[str], lines: list[str]):
        self.module, self.is_package, self.modules, self.lines = module, is_package, modules, lines
        self.found: list[tuple[str, bool, bool, bool, ast.stmt]] = []  # target, late, ..., typing
        self.statements: list[tuple[bool, bool]] = []  # per import statement: late, commented
        self._depth = 0
        self._typing = 0

    def visit_FunctionDef(self, node: ast.AST) -> None:
        self._depth += 1
        self.generic_visit(node)
        self._depth -= 1

    visit_AsyncFunctionDef = visit_FunctionDef

    def visit_If(self, node: ast.If) -> None:
        test = node.test
        typing = (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
            isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
        )
        self._typing += typing
        for child in node.body:
            self.visit(child)
        self._typing -= typing
        for child in node.orelse:
            self.visit(child)

    def _add(self, target: str, node: ast.stmt) -> None:
        line = node.lineno - 1
        near = self.lines[line] + (self.lines[line - 1] if line else "")
        late, commented = self._depth > 0, "#" in near
        if not self.found or self.found[-1][4] is not node:
            self.statements.append((late, commented))
        self.found.append((target, late, commented, self._typing > 0, node))

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            if alias.name == PACKAGE or alias.name.startswith(PACKAGE + "."):
                self._add(self._resolve(alias.name), node)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        base = node.module or ""
        if node.level:
            here = self.module.split(".")
            if not self.is_package:
                here = here[:-1]
            here = here[: len(here) - (node.level - 1)]
            base = ".".join([*here, *([base] if base else [])])
        if not (base == PACKAGE or base.startswith(PACKAGE + ".")):
            return
        for alias in node.names:
            full = f"{base}.{alias.name}"
            self._add(full if full in self.modules else self._resolve(base), node)

    def _resolve(self, name: str) -> str:
        while name not in self.modules and "." in name:
            name = name.rsplit(".", 1)[0]
        return name


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected groups of more than one node (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    sys.setrecursionlimit(10_000)

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                out.append(sorted(group))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(out)


def task_name_places(tree: ast.AST) -> int:
    """Comparisons with a task name, scheme or constant, and tables keyed by one."""

    def constant(node: ast.AST | None) -> bool:
        while isinstance(node, ast.Attribute):
            node = node.value
        return isinstance(node, ast.Name) and node.id in TASK_CONSTANTS

    def named(node: ast.AST | None) -> bool:
        if isinstance(node, ast.Constant) and node.value in TASK_NAMES:
            return True
        if constant(node):
            return True
        if isinstance(node, (ast.Tuple, ast.List, ast.Set)):
            return any(named(e) for e in node.elts)
        return False

    def scheme(node: ast.AST | None) -> bool:
        return isinstance(node, ast.Constant) and node.value in SCHEME_NAMES

    def schemes(nodes: list[ast.expr]) -> bool:
        named_scheme = any(
            (isinstance(n, ast.Attribute) and n.attr == "scheme")
            or (isinstance(n, ast.Name) and n.id == "scheme")
            for n in nodes
        )
        return named_scheme and any(scheme(n) for n in nodes)

    count = 0
    for node in ast.walk(tree):
        if isinstance(node, ast.Compare):
            operands = [node.left, *node.comparators]
            count += any(named(n) for n in operands) or schemes(operands)
        elif isinstance(node, ast.Dict):
            keys = [k for k in node.keys if k is not None]
            count += any(named(k) for k in keys) or sum(scheme(k) for k in keys) > 1
        elif isinstance(node, ast.match_case) and named(getattr(node.pattern, "value", None)):
            count += 1
    return count


def main() -> None:
    files = sorted((ROOT / PACKAGE).rglob("*.py"))
    modules = {module_name(f) for f in files}
    packages = {module_name(f) for f in files if f.name == "__init__.py"}
    edges: dict[str, set[str]] = defaultdict(set)
    folder_edges: dict[str, set[str]] = defaultdict(set)
    total = late = late_silent = 0
    tasks: dict[str, int] = {}
    for f in files:
        name = module_name(f)
        text = f.read_text(encoding="utf-8")
        tree = ast.parse(text, str(f))
        visitor = Imports(name, f.name == "__init__.py", modules, text.splitlines())
        visitor.visit(tree)
        for inside, commented in visitor.statements:
            total += 1
            late += inside
            late_silent += inside and not commented
        for target, _, _, typing, _ in visitor.found:
            if typing or target == name:
                continue
            edges[name].add(target)
            here, there = folder_of(name, packages), folder_of(target, packages)
            if here and there and here != there:
                folder_edges[here].add(there)
        rel = f.relative_to(ROOT).as_posix()
        if not rel.startswith(TASK_ROOMS):
            places = task_name_places(tree)
            if places:
                tasks[rel] = places
    report = {
        "file_circles": circles(edges),
        "folder_circles": circles(folder_edges),
        "imports": {
            "internal": total,
            "inside_functions": late,
            "inside_functions_without_a_comment": late_silent,
        },
        "task_name_modules": {"count": len(tasks), "places": dict(sorted(tasks.items()))},
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
