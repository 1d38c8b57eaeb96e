"""The ``demokit`` command line: parse, build a config, call the library.

Nothing else happens here. Every :class:`~demokit.errors.DemokitError` is
printed as one line on stderr with exit status 1, every command-line mistake
as one line with status 2, never as a traceback; SIGTERM takes Ctrl-C's path
(see :func:`main`). A command imports late (inside it, with a comment saying
why) only what is heavy or optional, such as torch for ``fit``, so ``demokit
--help`` stays fast and the dataset commands run without the train extra.

The package: :mod:`~demokit.cli._app` holds the app, its conventions and the
option helpers that read each option's default and help from the config
dataclass it fills; one module per group of commands registers them
(:mod:`~demokit.cli.datasets`, :mod:`~demokit.cli.view`, :mod:`~demokit.cli.train`,
:mod:`~demokit.cli.demo`); this module runs them (:func:`main`).
"""

from __future__ import annotations

import contextlib
import errno
import os
import sys
from typing import Any

import typer
from typer.core import TyperCommand

from demokit._optional import missing_extra
from demokit._signals import EXIT_INTERRUPTED, Terminated, exit_status, sigterm_as_interrupt
from demokit.cli import datasets, demo, train, view  # noqa: F401  (each registers its commands)
from demokit.cli._app import Command, app
from demokit.errors import DemokitError

__all__ = ["app", "main"]

for _app in (
    app,
    *(group.typer_instance for group in app.registered_groups if group.typer_instance),
):
    for _info in _app.registered_commands:  # every command's usage line, the one way
        if _info.cls in (None, TyperCommand):
            _info.cls = Command


def _usage_error_line(exc: Exception) -> str:
    """A click usage error as one line: what is wrong, the value seen, where help is."""
    message = exc.format_message() if hasattr(exc, "format_message") else str(exc)
    message = " ".join(message.split()).rstrip(".")  # click's messages may span lines
    cause = exc.__cause__
    errors = getattr(cause, "errors", None)  # typer's pydantic coercion keeps the value there
    if callable(errors):
        with contextlib.suppress(Exception):
            message += f"; got {errors()[0]['input']!r}"
    ctx = getattr(exc, "ctx", None)
    if ctx is not None and ctx.command.get_help_option(ctx) is not None:
        message += f" (see '{ctx.command_path} {ctx.help_option_names[0]}')"
    return message


def _invoke(args: list[str]) -> object:
    """Run the app on ``args``, letting every exception reach :func:`main`.

    ``app(...)`` would turn Ctrl-C into a silent exit status 130 before
    :func:`main` could report it, so the click command is driven directly.
    """
    command = typer.main.get_command(app)
    with command.make_context("demokit", args) as ctx:
        return command.invoke(ctx)


def _print_error(message: str) -> None:
    """One line on stderr, never wrapped or cut (plain text, not rich)."""
    typer.secho(f"error: {message}", err=True, fg=typer.colors.RED)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status.

    Exit statuses: 0 success; 1 a :class:`~demokit.errors.DemokitError` (bad
    data, a bad value, a path that cannot be written) or a check that failed
    (``verify``); 2 a command-line usage mistake (unknown command or option,
    missing or extra argument, a value of the wrong type); 130 Ctrl-C; 143
    SIGTERM, which runs the same clean-up as Ctrl-C. Every error is one line on
    stderr, without a traceback.
    """
    try:
        with sigterm_as_interrupt():
            rc = _invoke(sys.argv[1:] if argv is None else list(argv))
    except DemokitError as exc:
        _print_error(str(exc))
        return 1
    except ImportError as exc:  # an optional package that a command imports is missing
        missing = missing_extra(exc)
        if missing is None:
            raise
        _print_error(str(missing))
        return 1
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except typer.Abort:
        typer.echo("aborted", err=True)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt as exc:
        terminated = isinstance(exc, Terminated)
        typer.echo("terminated (SIGTERM)" if terminated else "interrupted", err=True)
        return exit_status(exc)
    except _click_exception() as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":  # `demokit` alone: help, a usage mistake
            exc.show()
        else:
            _print_error(_usage_error_line(exc))
        return int(exc.exit_code)
    except BrokenPipeError:  # `demokit tasks | head -1`: the reader left, nothing to say
        _silence_stdout()
        return 1
    except OSError as exc:  # the system refused something demokit did not check first
        where = f": {exc.filename!r}" if exc.filename else ""
        full = exc.errno in (errno.ENOSPC, errno.EDQUOT)
        hint = "; free space on that disk, then run demokit verify --repair on the dataset"
        _print_error(f"{exc.strerror or exc}{where}{hint if full else ''}")
        return 1
    return rc if isinstance(rc, int) else 0


def _click_exception() -> Any:
    """The base of the usage errors of the click that typer runs on.

    typer vendors its own copy of click from 0.26 and depended on the click package
    before; its public ``typer.BadParameter`` is one of that click's usage errors in both.
    """
    return next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")


def _silence_stdout() -> None:
    """Point stdout at /dev/null so Python's exit flush does not fail on a closed pipe."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
