"""Every code block in README.md and docs/ runs, or says why it does not.

A fenced block's language says what it is:

- ``python``: run, in order with the file's other Python blocks, in one namespace;
- ``sh``: each command line runs (``demokit ...`` in this process, anything else in
  bash); each must exit 0;
- ``console``: ``$ command`` lines run, and the lines after each are its expected
  output (compared with whitespace collapsed);
- ``text``, ``json``, ``toml``: output, layouts, files: never run (json and toml are
  parsed).

A block without a language fails this test. Each file's blocks run in one fresh
temporary folder. An HTML comment on the line before a block adds directives,
separated by ``;``:

- ``<!-- doctest: setup=demos.h5,policies -->``: put those prepared files (small data
  built by :data:`FIXTURES`) in the folder first, where it has no such file yet;
- ``<!-- doctest: skip (reason) -->``: do not run the block, for that reason;
- ``<!-- doctest: skip 1,3 (reason) -->``: do not run those command lines of an
  ``sh`` block (counted from 1), for that reason.

A skip without a reason fails. ``docs/img/*.png`` must each be named by a script
in the repository (the scripts that make them, see ``docs/img/*.py``).
"""

from __future__ import annotations

import glob
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC_FILES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
RUN = {"python", "sh", "console"}
DATA = {"text", "json", "toml"}

FENCE = re.compile(r"^(\s*)```(\S*)\s*$")
MARKER = re.compile(r"^\s*<!--\s*doctest:(.*?)-->\s*$")
SKIP = re.compile(r"^skip(?:\s+(\d+(?:\s*,\s*\d+)*))?\s*(?:\((.*)\))?$")


class DocError(Exception):
    """A block this test cannot classify."""


@dataclass
class Block:
    """One fenced block of a markdown file."""

    path: Path
    line: int  # of the opening fence, from 1
    lang: str
    text: str
    setup: list[str] = field(default_factory=list)
    skip: str | None = None  # why the whole block does not run
    skip_lines: dict[int, str] = field(default_factory=dict)  # command line -> why

    @property
    def where(self) -> str:
        return f"{self.path.name}:{self.line}"


def parse_marker(comment: str, where: str) -> tuple[list[str], str | None, dict[int, str]]:
    """The directives of one ``<!-- doctest: ... -->`` comment."""
    setup: list[str] = []
    skip: str | None = None
    skip_lines: dict[int, str] = {}
    for part in (p.strip() for p in re.split(r";(?![^()]*\))", comment)):
        if part.startswith("setup="):
            setup += [n.strip() for n in part[len("setup=") :].split(",") if n.strip()]
            unknown = [n for n in setup if n not in FIXTURES]
            if unknown:
                raise DocError(f"{where}: unknown setup {unknown}; known: {sorted(FIXTURES)}")
            continue
        m = SKIP.match(part)
        if m is None:
            raise DocError(
                f"{where}: expected 'setup=NAME' or 'skip [N,..] (reason)', got {part!r}"
            )
        reason = (m.group(2) or "").strip()
        if not reason:
            raise DocError(f"{where}: a skip needs its reason in parentheses: {part!r}")
        if m.group(1):
            for n in m.group(1).split(","):
                skip_lines[int(n)] = reason
        else:
            skip = reason
    return setup, skip, skip_lines


def parse_blocks(path: Path, text: str | None = None) -> list[Block]:
    """The fenced blocks of a markdown file, with their directives checked."""
    lines = (path.read_text() if text is None else text).splitlines()
    blocks: list[Block] = []
    i = 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if m is None:
            i += 1
            continue
        indent, lang = m.group(1), m.group(2)
        end = i + 1
        while end < len(lines) and not re.match(r"^\s*```\s*$", lines[end]):
            end += 1
        if end == len(lines):
            raise DocError(f"{path.name}:{i + 1}: the block is never closed")
        body = "\n".join(
            ln[len(indent) :] if ln.startswith(indent) else ln for ln in lines[i + 1 : end]
        )
        block = Block(path, i + 1, lang, body + "\n")
        prev = i - 1
        while prev >= 0 and not lines[prev].strip():
            prev -= 1
        marker = MARKER.match(lines[prev]) if prev >= 0 else None
        if marker:
            block.setup, block.skip, block.skip_lines = parse_marker(marker.group(1), block.where)
        if lang not in RUN | DATA:
            raise DocError(
                f"{block.where}: expected a block language in {sorted(RUN | DATA)}, got "
                f"{lang or 'none'!r}; name it (text for output)"
            )
        if lang in DATA and (marker is not None):
            raise DocError(f"{block.where}: a {lang} block never runs: drop its doctest marker")
        if block.skip_lines and lang != "sh":
            raise DocError(f"{block.where}: 'skip N' names command lines of an sh block only")
        blocks.append(block)
        i = end + 1
    return blocks


def command_lines(text: str) -> list[str]:
    """An sh block's command lines: continuations joined, comments and blanks dropped."""
    joined = text.replace("\\\n", " ")
    return [ln for ln in joined.splitlines() if shlex.split(ln, comments=True)]


# -- prepared data ------------------------------------------------------------------------


def cli(here: Path, *argv: str) -> None:
    """``demokit ARGV`` run in ``here``, so the files it writes name relative paths."""
    from demokit.cli import main

    back = Path.cwd()
    os.chdir(here)
    try:
        if main(list(argv)) != 0:
            raise AssertionError(f"fixture command failed: demokit {' '.join(argv)}")
    finally:
        os.chdir(back)


def _agc_tree(here: Path) -> None:
    from tests.datasets.agc.conftest import (
        _pinball_frames,
        shifted_palette,
        write_screens,
        write_text,
    )

    root = here / "atari_v2_release"
    frames = _pinball_frames(30, seed=3)
    n = len(frames)
    rewards = [0] * 10 + [100] * 3 + [0] * (n - 13)
    terminal = [False] * (n - 1) + [True]
    scores = [sum(rewards[: i + 1]) for i in range(n)]
    write_text(root / "trajectories/pinball/0.txt", 1000, rewards, scores, terminal, [0] * n, "v2")
    write_screens(root / "screens/pinball/0", frames, shifted_palette())


def _old_archive(here: Path) -> None:
    import torch

    torch.save({"state_dict": {"w": torch.zeros(2)}}, here / "old.pt")


#: name (the file or folder it makes, relative to the block's folder): how to make it in
#: a folder, and the names it needs there first.
FIXTURES: dict[str, tuple[Callable[[Path], None], tuple[str, ...]]] = {
    "demos": (lambda h: cli(h, "record", "mountaincar-rr", "--agent", "scripted", "--episodes",
                            "12", "--out", "demos"), ()),
    "demos.h5": (lambda h: cli(h, "convert", "demos", "demos.h5"), ("demos",)),
    "mc-demos": (lambda h: cli(h, "record", "mountaincar-rr", "--agent", "scripted", "--episodes",
                               "12", "--out", "mc-demos"), ()),
    "policies": (lambda h: cli(h, "fit", "demos.h5", "--q", "1", "--q", "0.25", "--q",
                               "0.1", "--steps", "30", "--out", "policies"),
                 ("demos.h5",)),
    "sweep-out": (lambda h: cli(h, "sweep", "demos.h5", "--q", "1", "--q", "0.1",
                                "--seeds", "1", "--baseline", "sarsa", "--baseline-steps",
                                "2000", "--fit-steps", "30", "--episodes", "2", "--workers",
                                "1", "--out", "sweep-out"), ("demos.h5",)),
    "mc-sweep": (lambda h: cli(h, "sweep", "mc-demos", "--q", "1", "--q", "0.1",
                               "--seeds", "1", "--baseline", "sarsa", "--baseline-steps",
                               "2000", "--fit-steps", "30", "--episodes", "2", "--workers",
                               "1", "--out", "mc-sweep"), ("mc-demos",)),
    "mc-q.pt": (lambda h: cli(h, "baseline", "mountaincar-rr", "--steps", "2000", "--out",
                              "mc-q.pt"), ()),
    "pinball.h5": (lambda h: cli(h, "import-agc", "atari_v2_release", "--out",
                                 "pinball.h5"), ("atari_v2_release",)),
    "atari_v2_release": (_agc_tree, ()),
    "agc-pinball.h5": (lambda h: cli(h, "import-agc", "atari_v2_release", "--out",
                                     "agc-pinball.h5"), ("atari_v2_release",)),
    "old.pt": (_old_archive, ()),
}  # fmt: skip


class Prepared:
    """Fixtures built once a session, copied into each file's folder on demand."""

    def __init__(self, store: Path) -> None:
        self.store = store

    def build(self, name: str) -> Path:
        here = self.store / name.replace("/", "_")
        made = here / name
        if not made.exists():
            make, needs = FIXTURES[name]
            here.mkdir(parents=True, exist_ok=True)
            for dep in needs:
                self.place(dep, here)
            make(here)
            assert made.exists(), f"fixture {name} made no {name}"
        return made

    def place(self, name: str, folder: Path) -> None:
        target = folder / name
        if target.exists():
            return
        made = self.build(name)
        target.parent.mkdir(parents=True, exist_ok=True)
        if made.is_dir():
            shutil.copytree(made, target)
        else:
            shutil.copyfile(made, target)


@pytest.fixture(scope="session")
def prepared(tmp_path_factory: pytest.TempPathFactory) -> Prepared:
    return Prepared(tmp_path_factory.mktemp("doc-fixtures"))


# -- running ------------------------------------------------------------------------------


def shell_path() -> str:
    """PATH for bash: this Python's folder first, so ``python`` is this interpreter."""
    return f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"


def run_command(argv: list[str], line: str) -> tuple[int, str]:
    """One command: ``demokit`` ``argv`` in this process, else ``line`` in bash."""
    if argv and argv[0] == "demokit":
        from demokit.cli import main

        args = []
        for a in argv[1:]:
            matches = sorted(glob.glob(a)) if any(c in a for c in "*?[") else []
            args += matches or [a]
        return main(args), ""
    env = {**os.environ, "PATH": shell_path()}
    done = subprocess.run(
        ["bash", "-c", line], env=env, capture_output=True, text=True, timeout=120
    )
    return done.returncode, done.stdout + done.stderr


def run_sh(block: Block, missing: list[str]) -> None:
    """Each command line of ``block``; a program this machine lacks goes into ``missing``."""
    for n, line in enumerate(command_lines(block.text), start=1):
        if n in block.skip_lines:
            continue
        tokens = shlex.split(line, comments=True)
        parts: list[list[str]] = [[]]
        for tok in tokens:
            if tok == "&&":
                parts.append([])
            else:
                parts[-1].append(tok)
        if any(p and p[0] == "demokit" for p in parts) and any(
            p and p[0] != "demokit" for p in parts
        ):
            raise DocError(f"{block.where}: mixes demokit and other commands in {line!r}")
        if parts[0] and parts[0][0] == "demokit":
            for argv in parts:
                rc, _ = run_command(argv, line)
                assert rc == 0, f"{block.where}: line {n} exited {rc}: {' '.join(argv)}"
        else:
            programs = {seg.split()[0] for seg in re.split(r"\||&&", line) if seg.split()}
            programs = {p for p in programs if shutil.which(p, path=shell_path()) is None}
            if programs:
                missing.append(f"{block.where} line {n} needs {', '.join(sorted(programs))}")
                continue
            rc, out = run_command(tokens, line)
            assert rc == 0, f"{block.where}: line {n} exited {rc}: {line}\n{out}"


def run_console(block: Block, capsys: pytest.CaptureFixture[str]) -> None:
    steps: list[tuple[str, list[str]]] = []
    for ln in block.text.splitlines():
        if ln.startswith("$ "):
            steps.append((ln[2:], []))
        elif steps:
            steps[-1][1].append(ln)
        elif ln.strip():
            raise DocError(f"{block.where}: a console block starts with a '$ ' command line")
    for command, expected in steps:
        capsys.readouterr()
        _, out = run_command(shlex.split(command), command)
        captured = capsys.readouterr()
        got = " ".join((captured.out + captured.err + out).split())
        want = " ".join(" ".join(expected).split())
        assert got == want, f"{block.where}: $ {command}\nexpected: {want}\ngot:      {got}"


def run_file(
    path: Path, folder: Path, prepared: Prepared, capsys: pytest.CaptureFixture[str]
) -> None:
    namespace: dict[str, object] = {"__name__": "__main__"}
    missing: list[str] = []
    for block in parse_blocks(path):
        if block.lang == "json":
            json.loads(block.text)
        elif block.lang == "toml":
            tomllib.loads(block.text)
        if block.lang in DATA or block.skip is not None:
            continue
        for name in block.setup:
            prepared.place(name, folder)
        if block.lang == "python":
            exec(compile(block.text, block.where, "exec"), namespace)
        elif block.lang == "sh":
            run_sh(block, missing)
        else:
            run_console(block, capsys)
    if missing:
        message = f"every other block ran; not installed here: {'; '.join(missing)}"
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail(message)
        pytest.skip(message)


# -- the tests ----------------------------------------------------------------------------


def test_every_block_is_classified() -> None:
    for path in DOC_FILES:
        for block in parse_blocks(path):
            if block.lang == "sh":
                lines = command_lines(block.text)
                extra = sorted(set(block.skip_lines) - set(range(1, len(lines) + 1)))
                assert not extra, f"{block.where}: skips lines {extra} of {len(lines)}"


@pytest.mark.parametrize(
    "text, message",
    [
        ("```\ndemokit stats x\n```\n", "expected a block language"),
        ("<!-- doctest: skip -->\n```sh\ndemokit stats x\n```\n", "needs its reason"),
        ("<!-- doctest: skip () -->\n```sh\ndemokit stats x\n```\n", "needs its reason"),
        ("<!-- doctest: setup=nothing -->\n```sh\ndemokit stats x\n```\n", "unknown setup"),
        ("<!-- doctest: skip 1 (why) -->\n```python\nx = 1\n```\n", "sh block only"),
        ("<!-- doctest: later -->\n```sh\ndemokit stats x\n```\n", "expected 'setup=NAME'"),
        ("```text\nx\n", "never closed"),
    ],
)
def test_a_block_without_a_run_or_a_reason_fails(text: str, message: str) -> None:
    with pytest.raises(DocError, match=message):
        parse_blocks(Path("x.md"), text)


def test_a_skip_with_a_reason_is_kept() -> None:
    text = "<!-- doctest: setup=demos.h5; skip 2 (opens a window) -->\n\n```sh\na\nb\n```\n"
    [block] = parse_blocks(Path("x.md"), text)
    assert (block.lang, block.setup, block.skip, block.skip_lines) == (
        "sh", ["demos.h5"], None, {2: "opens a window"},
    )  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("path", DOC_FILES, ids=lambda p: p.name)
def test_doc_blocks_run(
    path: Path,
    tmp_path: Path,
    prepared: Prepared,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari-datasets"))
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    run_file(path, tmp_path, prepared, capsys)


def test_every_image_is_made_by_a_script() -> None:
    scripts = [
        p
        for p in ROOT.rglob("*.py")
        if not any(part.startswith(".") or part == "tests" for part in p.relative_to(ROOT).parts)
    ]
    sources = "\n".join(p.read_text(errors="replace") for p in scripts)
    images = sorted((ROOT / "docs" / "img").glob("*.png"))
    assert images
    unnamed = [p.name for p in images if p.name not in sources]
    assert not unnamed, f"no script in the repository names {unnamed}: add the one that makes them"


def test_every_image_a_doc_shows_is_there() -> None:
    shown = [
        (path.name, name)
        for path in DOC_FILES
        for name in re.findall(r"\]\((?:docs/)?img/([^)\s]+)\)", path.read_text())
    ]
    assert len(shown) >= len(list((ROOT / "docs" / "img").glob("*.png")))
    img = ROOT / "docs" / "img"
    missing = [f"{doc} shows img/{name}" for doc, name in shown if not (img / name).is_file()]
    assert not missing, f"missing images: {missing}"
