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
COMMANDS: dict[str, Any] = dict(GROUP.commands)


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
    for name, command in COMMANDS.items():
        args = _arguments(command)
        if any(p.required for p in args):
            options = _required_values(command)[sum(p.required for p in args) :]
            line = [name, *options]  # every argument left out
            cases.append(pytest.param(line, "missing argument", id=f"{name}-missing-argument"))
        option = _numeric_option(command)
        if option is not None:
            line = [name, *_required_values(command), option, "abc"]
            cases.append(pytest.param(line, "'abc'", id=f"{name}-bad-type"))
        line = [name, *_required_values(command), "--no-such-option"]
        cases.append(pytest.param(line, "--no-such-option", id=f"{name}-unknown-option"))
        if not any(p.nargs == -1 for p in args):  # a variadic argument takes any extra
            options = _required_values(command)[sum(p.required for p in args) :]
            line = [name, *(_dummy(p) for p in args), *options, "surplus"]
            cases.append(pytest.param(line, "surplus", id=f"{name}-extra-argument"))
    return cases


def _assert_one_line_error(err: str, out: str, mentions: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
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
    assert f"demokit {argv[0]} --help" in captured.err  # where to read more


def test_every_command_is_covered() -> None:
    """Each subcommand gets at least the unknown-option case; most get all four."""
    covered = {case.values[0][0] for case in _cases()}
    assert covered == set(COMMANDS) and len(COMMANDS) >= 11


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
    deadline = time.monotonic() + 60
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
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].endswith("terminated (SIGTERM)")
    with open_dataset(out) as ds:  # closed properly: no interrupted episode left behind
        assert len(ds) >= 1
        assert ds.verify().ok
