"""The ``demokit`` command line: parse, build a config, call the library.

Nothing else happens here. Every :class:`~demokit.errors.DemokitError` is
printed as one line on stderr with exit status 1, never as a traceback.
Imports of heavy modules happen inside the commands, so ``demokit --help``
stays fast.
"""

from __future__ import annotations

import sys
from typing import Annotated

import typer

from demokit import __version__
from demokit.errors import DemokitError

app = typer.Typer(
    name="demokit",
    help="Human demonstrations with a proxy and a true reward: record, import, rank, fit.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"demokit {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version."),
    ] = False,
) -> None:
    """demokit: demonstrations with more than one reward."""


# --- datasets: stats, convert, verify ------------------------------------------

# --- envs: tasks ----------------------------------------------------------------

# --- recorder: record -----------------------------------------------------------

# --- datasets.agc: import-agc ---------------------------------------------------

# --- training: fit, eval --------------------------------------------------------

# --- training: baseline, sweep, report -------------------------------------------


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    try:
        app(args=argv, standalone_mode=False)
    except DemokitError as exc:
        typer.secho(f"error: {exc}", err=True, fg=typer.colors.RED)
        return 1
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except typer.Abort:
        typer.echo("aborted", err=True)
        return 130
    except KeyboardInterrupt:
        typer.echo("interrupted", err=True)
        return 130
    except Exception as exc:  # click usage errors
        import click

        if isinstance(exc, click.exceptions.ClickException):
            exc.show()
            return exc.exit_code
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main())
