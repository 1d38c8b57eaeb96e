"""The command line's conventions, checked on every subcommand the app has.

The subcommands are read from the typer app, so a command added later is
covered without touching this file: every one gets a missing argument, a
value of the wrong type, an unknown option and an extra argument, and must
answer each with one line on stderr, no traceback and exit status 2.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, get_args, get_origin

import pytest
import typer

from demokit import cli
from demokit._signals import EXIT_TERMINATED, Terminated, exit_status, sigterm_as_interrupt
from demokit.cli import main
from demokit.datasets import open_dataset

ROOT = Path(__file__).resolve().parents[1]
GROUP: Any = typer.main.get_command(cli.app)


def _walk(group: Any, path: tuple[str, ...] = ()) -> dict[tuple[str, ...], Any]:
    """Every command and sub-group under ``group``, by its words (``("export", "minari")``)."""
    found = {}
    for name, command in group.commands.items():
        found[(*path, name)] = command
        if hasattr(command, "commands"):
            found.update(_walk(command, (*path, name)))
    return found


#: Every command and group of the app, as a user types it.
COMMANDS: dict[tuple[str, ...], Any] = _walk(GROUP)
#: The commands that do something (not groups of commands).
LEAVES = {path: c for path, c in COMMANDS.items() if not hasattr(c, "commands")}


def _arguments(command: Any) -> list[Any]:
    return [p for p in command.params if p.param_type_name == "argument"]


def _scalar_type(param: Any) -> Any:
    annotation = param.type_descriptor.annotation
    return get_args(annotation)[0] if get_origin(annotation) is list else annotation


def _numeric_option(command: Any) -> str | None:
    """The first option that takes an int or a float, e.g. ``--episodes``."""
    for p in command.params:
        if p.param_type_name == "option" and not p.is_flag and _scalar_type(p) in (int, float):
            return str(p.opts[0])
    return None


def _dummy(param: Any) -> str:
    """A value of the parameter's type, so only the mistake under test is wrong."""
    return "1" if _scalar_type(param) in (int, float) else "x"


def _required_values(command: Any) -> list[str]:
    """Values for the required arguments, then the required options with a value each."""
    values = [_dummy(p) for p in _arguments(command) if p.required]
    for p in command.params:
        if p.param_type_name == "option" and p.required:
            values += [str(p.opts[0]), _dummy(p)]
    return values


def _cases() -> list[Any]:
    """(command line, what the error must mention) for each case that applies to a command."""
    cases = []
    for path, command in COMMANDS.items():
        name = "-".join(path)
        args = _arguments(command)
        if any(p.required for p in args):
            options = _required_values(command)[sum(p.required for p in args) :]
            line = [*path, *options]  # every argument left out
            cases.append(pytest.param(line, "missing argument", id=f"{name}-missing-argument"))
        option = _numeric_option(command)
        if option is not None:
            line = [*path, *_required_values(command), option, "abc"]
            cases.append(pytest.param(line, "'abc'", id=f"{name}-bad-type"))
        line = [*path, *_required_values(command), "--no-such-option"]
        cases.append(pytest.param(line, "--no-such-option", id=f"{name}-unknown-option"))
        if not any(p.nargs == -1 for p in args):  # a variadic argument takes any extra
            options = _required_values(command)[sum(p.required for p in args) :]
            line = [*path, *(_dummy(p) for p in args), *options, "surplus"]
            cases.append(pytest.param(line, "surplus", id=f"{name}-extra-argument"))
    return cases


def _assert_one_line_error(err: str, out: str, mentions: str) -> None:
    lines = err.splitlines()
    assert len(lines) == 1, err  # not even a blank line left by a progress bar
    assert lines[0].startswith("error: "), err
    assert mentions.lower() in lines[0].lower(), err
    assert "Traceback" not in err and out == ""


@pytest.mark.parametrize(("argv", "mentions"), _cases())
def test_usage_mistakes_are_one_line_errors(
    argv: list[str], mentions: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    captured = capsys.readouterr()
    _assert_one_line_error(captured.err, captured.out, mentions)
    path = next(p for p in sorted(COMMANDS, key=len, reverse=True) if list(p) == argv[: len(p)])
    assert f"demokit {' '.join(path)} --help" in captured.err  # where to read more


def test_every_command_is_covered() -> None:
    """Each command and group gets at least the unknown-option case; most get all four."""
    covered = {tuple(case.values[0][:1]) for case in _cases()}
    assert {p[:1] for p in COMMANDS} == covered and len(LEAVES) >= 11
    assert ("export", "minari") in LEAVES  # sub-commands of groups are walked too


# --- --help: examples, flags, defaults, paths, 80 columns ---------------------------


def _help(path: tuple[str, ...], capsys: pytest.CaptureFixture[str]) -> str:
    assert main([*path, "--help"]) == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("path", [(), *COMMANDS], ids=lambda p: "-".join(p) or "demokit")
def test_help_follows_the_conventions(
    path: tuple[str, ...], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("COLUMNS", "80")
    text = _help(path, capsys)
    assert "<bool>" not in text  # a flag takes no value
    assert "Example:" not in text  # examples go in the epilog, cli._examples, not the docstring
    assert "(default" not in text.lower()  # defaults appear one way: [default: ...]
    assert max(len(line) for line in text.splitlines()) <= 80, text
    assert "..." not in text.split("Commands:")[-1] if "Commands:" in text else True
    if path in LEAVES:
        examples = text.split("Examples:\n", 1)[-1] if "Examples:\n" in text else ""
        lines = [line.strip() for line in examples.splitlines() if line.strip()]
        assert lines, f"demokit {' '.join(path)} --help has no Examples: (see cli._examples)"
        assert all(line.startswith(f"demokit {' '.join(path)}") for line in lines), lines


#: Parameter names that always hold a file or folder.
PATH_NAMES = {"path", "src", "dst", "dataset", "out", "root", "results", "keymap", "plot", "video"}


@pytest.mark.parametrize("path", list(LEAVES), ids="-".join)
def test_paths_are_typed_as_paths(path: tuple[str, ...]) -> None:
    for p in LEAVES[path].params:
        if p.name in PATH_NAMES:
            assert _scalar_type(p) is Path, f"demokit {' '.join(path)}: {p.name} is not a Path"


def test_every_example_parses(capsys: pytest.CaptureFixture[str]) -> None:
    """Each example names real options: parsing it (with --help at the end) succeeds."""
    import shlex

    for command in LEAVES.values():
        for line in (command.epilog or "").splitlines():
            words = shlex.split(line.split("#")[0])
            if words[:1] != ["demokit"]:
                continue
            assert main([*words[1:], "--help"]) == 0, line
    capsys.readouterr()


@pytest.mark.parametrize(
    ("argv", "mentions"),
    [
        (["statz", "x"], "did you mean 'stats'"),
        (["--bogus"], "--bogus"),
        (["record", "mountaincar-rr", "--episod", "3"], "--episodes"),
        (["record", "mountaincar-rr", "--agent"], "requires an argument"),
        (["fit", "demos.h5", "--q", "abc"], "'abc'"),
        (["import-agc", "a", "b", "--out", "x.h5"], "(b)"),
        (["eval", "--episodes", "abc"], "'abc'"),
    ],
)
def test_typos_a_user_makes(
    argv: list[str], mentions: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    captured = capsys.readouterr()
    _assert_one_line_error(captured.err, captured.out, mentions)


def test_no_command_prints_the_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "Usage: demokit" in capsys.readouterr().err


def test_a_demokit_error_is_one_line_with_status_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["stats", str(tmp_path / "missing.h5")]) == 1
    captured = capsys.readouterr()
    _assert_one_line_error(captured.err, captured.out, "missing.h5")


def test_the_console_script_reports_usage_mistakes_without_a_traceback() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "demokit", "stats"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    _assert_one_line_error(proc.stderr, proc.stdout, "missing argument 'path'")


def test_a_closed_pipe_is_not_an_error() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "demokit", "tasks"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader goes away before the table is written
    err = proc.stderr.read().decode()
    proc.wait(timeout=60)
    assert "Traceback" not in err and "Exception ignored" not in err


# --- SIGTERM ----------------------------------------------------------------------


def test_sigterm_raises_terminated_inside_and_is_restored_after() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(Terminated) as info, sigterm_as_interrupt():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)  # the handler interrupts this
    assert isinstance(info.value, KeyboardInterrupt)
    assert exit_status(info.value) == EXIT_TERMINATED == 143
    assert exit_status(KeyboardInterrupt()) == 130
    assert signal.getsignal(signal.SIGTERM) is before


def test_main_restores_the_sigterm_handler(capsys: pytest.CaptureFixture[str]) -> None:
    before = signal.getsignal(signal.SIGTERM)
    assert main(["tasks", "--json"]) == 0
    assert signal.getsignal(signal.SIGTERM) is before


def test_sigterm_stops_a_long_command_like_ctrl_c(tmp_path: Path) -> None:
    """A real ``demokit record`` sent SIGTERM: clean-up runs, one line, status 143."""
    out = tmp_path / "mc.h5"
    proc = subprocess.Popen(
        [sys.executable, "-m", "demokit", "record", "mountaincar-rr", "--agent", "scripted",
         "--episodes", "100000", "--fps", "500", "--out", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 120  # starting takes a while on a busy machine
    stored = 0
    while stored == 0 and time.monotonic() < deadline:  # one episode in, the next running
        assert proc.poll() is None
        time.sleep(0.1)
        try:
            with open_dataset(out) as ds:
                stored = len(ds)
        except Exception:  # not created yet, or being created
            pass
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].endswith("terminated (SIGTERM)")
    with open_dataset(out) as ds:  # closed properly: no interrupted episode left behind
        assert len(ds) >= 1
        assert ds.verify().ok


# --- tables at 80 columns -----------------------------------------------------------


def test_tasks_and_stats_fit_80_columns(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("COLUMNS", "80")
    monkeypatch.chdir(tmp_path)  # a short path in the stats header
    out = Path("mc.h5")
    record = ["record", "mountaincar-rr", "--agent", "scripted", "--episodes", "2"]
    assert main([*record, "--out", str(out)]) == 0
    capsys.readouterr()
    for argv in (["tasks"], ["stats", str(out), "--by", "operator", "--q", "1", "--q", "0.5"]):
        assert main(argv) == 0
        text = capsys.readouterr().out
        too_wide = [line for line in text.splitlines() if len(line) > 80]
        assert not too_wide, too_wide
        assert "…" not in text  # nothing cut off
