"""The command line on the lowest versions the project allows of what it is built on.

``pyproject.toml`` gives lower bounds (``typer>=X``); nothing else would ever run
them, since a fresh install takes the newest. This check installs the lower bound
of each dependency the command line is built on (typer, and the click it runs on
before typer bundled its own; rich, for tables and progress bars) into a folder of
its own, puts that folder ahead of the environment's packages, and runs a few
commands: ``--help`` of every command (plain, as the project draws it), a scripted
recording, ``stats``, and the one-line errors of a missing file and of a bad option.

The folder is kept (under the virtual environment, named after the versions), so a
second run needs no network. ``make test`` runs it; run it alone with
``python .ci/lowest_versions.py``.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The direct dependencies the command line imports, installed at their lower bounds.
CHECKED = ("typer", "rich")


def lower_bounds() -> dict[str, str]:
    """``{"typer": "0.12.4", ...}``: the ``>=`` bound of each checked dependency."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    bounds = {}
    for requirement in project["dependencies"]:
        match = re.fullmatch(r"([A-Za-z0-9_.-]+)\s*>=\s*([0-9][^,\s]*)(,.*)?", requirement)
        if match and match[1].lower() in CHECKED:
            bounds[match[1].lower()] = match[2]
    missing = sorted(set(CHECKED) - set(bounds))
    if missing:
        sys.exit(f"error: pyproject.toml gives no lower bound (>=) for {missing}")
    return bounds


def pip(target: Path, *args: str) -> None:
    command = [sys.executable, "-m", "pip", "install", "--quiet", "--disable-pip-version-check"]
    subprocess.run([*command, "--target", str(target), *args], check=True)


def click_lower_bound(target: Path) -> str | None:
    """The lowest click that the installed typer allows, or ``None`` if it needs none."""
    for dist in metadata.distributions(path=[str(target)]):
        for requirement in dist.requires or []:
            match = re.match(r"click\s*>=\s*([0-9][^,;\s]*)", requirement)
            if match and dist.metadata["Name"].lower() in ("typer", "typer-slim"):
                return match[1]
    return None


def install(bounds: dict[str, str]) -> Path:
    """The folder holding the lower bounds (installed now unless it is there already)."""
    pins = [f"{name}=={version}" for name, version in sorted(bounds.items())]
    home = Path(os.environ.get("VIRTUAL_ENV") or Path(sys.executable).parents[1])
    target = home / "lowest-versions" / "-".join(p.replace("==", "-") for p in pins)
    if (target / "INSTALLED").is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".partial-", dir=target.parent) as tmp:
        first = Path(tmp) / "first"
        pip(first, *pins)
        click = click_lower_bound(first)
        if click is not None:  # typer before 0.26: the click it depends on, at its bound
            pins.append(f"click=={click}")
            work = Path(tmp) / "second"
            pip(work, *pins)
        else:
            work = first
        (work / "INSTALLED").write_text("\n".join(pins) + "\n")
        shutil.rmtree(target, ignore_errors=True)
        work.rename(target)
    return target


def run(target: Path, *args: str, status: int = 0, cwd: Path | None = None) -> str:
    """Run ``demokit ARGS`` on the lowest versions; check its exit status and stderr."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(target), str(ROOT)]))
    done = subprocess.run(
        [sys.executable, "-m", "demokit", *args], env=env, cwd=cwd, capture_output=True, text=True
    )
    err = done.stderr.strip()
    one_line = status == 0 or (err.startswith("error: ") and "\n" not in err)
    if done.returncode != status or not one_line or "Traceback" in err:
        sys.exit(
            f"error: `demokit {' '.join(args)}` on the lowest versions exited "
            f"{done.returncode} (expected {status}):\n{done.stdout[-2000:]}{done.stderr[-4000:]}"
        )
    return done.stdout


def short(pin: str) -> str:
    """``rich==13.0.0`` as ``rich==13``, so that a bound and the version it installs compare."""
    return re.sub(r"(\.0)+$", "", pin)


def main() -> None:
    target = install(lower_bounds())
    pins = (target / "INSTALLED").read_text().split()
    probe = "import click, rich, typer, importlib.metadata as m; " + "; ".join(
        f"print('{p.split('==')[0]}=='+m.version('{p.split('==')[0]}'))" for p in pins
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(target), str(ROOT)]))
    seen = subprocess.run(
        [sys.executable, "-c", probe], env=env, capture_output=True, text=True, check=True
    ).stdout.split()
    if sorted(map(short, seen)) != sorted(map(short, pins)):
        sys.exit(f"error: expected {pins} to be imported, got {seen}")
    help_text = run(target, "--help")
    if "╭" in help_text:  # typer before 0.12.5 draws it with rich despite rich_markup_mode=None
        sys.exit("error: expected plain help from `demokit --help`, got rich panels")
    commands = re.findall(r"^  ([a-z][a-z-]*)  ", help_text, flags=re.M)
    if len(commands) < 5:
        sys.exit(f"error: expected the commands in `demokit --help`, got {commands}")
    for command in commands:
        run(target, command, "--help")
    run(target, "--version")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "mc.h5"
        run(target, "record", "mountaincar-rr", "--agent", "scripted", "--episodes", "1",
            "--out", str(out))  # fmt: skip
        run(target, "stats", str(out))
        run(target, "eval", str(Path(tmp) / "missing.pt"), status=1)
        run(target, "stats", "--q", "abc", str(out), status=2)
    print(f"lowest versions ok: {' '.join(pins)}; {len(commands)} commands")


if __name__ == "__main__":
    main()
