"""The ``demokit`` app, its conventions and the pieces every group of commands shares."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Annotated, Any

import typer
from typer.core import TyperCommand, TyperGroup

from demokit._options import field_of
from demokit._version import __version__
from demokit.errors import ConfigError

if TYPE_CHECKING:  # for the type checker only: typer names no public home for these
    from typer._click import Context, HelpFormatter

# Conventions of every command (tests/test_cli.py checks them on every command):
# - Examples: pass ``epilog=examples("demokit CMD ...", ...)`` to ``@app.command``; they
#   are printed at the end of --help, one per line, never rewrapped.
# - Defaults appear one way, as ``[default: ...]`` after the help text: a literal default
#   shows itself; where the default is computed (None standing for "the task's", "from
#   the path"), say so with ``show_default="the task's"`` instead of "(default ...)" in
#   the help text.
# - Files and folders are typed ``Path``; a repeatable option names its element type with
#   ``metavar="<float>"`` and says "repeat it"; a flag is a ``bool`` option.
# - One source of truth: an option that fills a config field reads its help (and, where
#   the default is computed, the words shown as default) from the field's ``setting``
#   (:mod:`demokit._options`): ``Annotated[int, option(FitConfig, "seed")] = default(
#   FitConfig, "seed")``; only what the config does not know (flags, metavar) is typed here.
# - Errors: raise a DemokitError subclass; main() prints it as one line (exit status 1).
# - A sub-app (``typer.Typer`` added with ``add_typer``) passes ``cls=Group`` and
#   ``rich_markup_mode=None`` like ``app``.


def examples(*lines: str) -> str:
    """The epilog of a command's --help: its examples, one per line, as typed."""
    return "\b\nExamples:\n" + "\n".join(f"  {line}" for line in lines)


class Group(TyperGroup):
    """A command group whose list shows each command's first sentence whole, never cut."""

    def format_commands(self, ctx: Context, formatter: HelpFormatter) -> None:
        rows = []
        for name in self.list_commands(ctx):
            command = self.get_command(ctx, name)
            if command is not None and not command.hidden:
                rows.append((name, command.get_short_help_str(limit=1_000)))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


class Command(TyperCommand):
    """A command whose usage line names its arguments as click does: ``PATH``, ``[TASK]``.

    (typer's own usage line shows a required argument as ``{path}``.)
    """

    def collect_usage_pieces(self, ctx: Context) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if param.param_type_name != "argument":
                pieces.extend(param.get_usage_pieces(ctx))
                continue
            name = str(param.metavar or param.name).upper()
            name = name if param.required else f"[{name}]"
            pieces.append(name + ("..." if param.nargs != 1 else ""))
        return pieces


app = typer.Typer(
    name="demokit",
    cls=Group,
    help="Human demonstrations with a proxy and a true reward: record, import, rank, fit.",
    epilog=examples(
        "demokit record mountaincar-rr --agent scripted --episodes 20 --out mc.h5",
        "demokit fit mc.h5 --q 1 --q 0.25",
        "demokit eval policies/*.pt",
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain click help: flags without a type, one [default: ...] style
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


def key_values(pairs: list[str], option: str) -> dict[str, Any]:
    """``["a=1", "b=x"]`` to ``{"a": 1, "b": "x"}`` (values as JSON when they parse)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key.strip():
            raise ConfigError(
                f"Expected {option} key=value, got {pair!r}; e.g. {option} rollouts=8"
            )
        try:
            out[key.strip()] = json.loads(text)
        except ValueError:
            out[key.strip()] = text
    return out


def _shown(config: type, name: str) -> str | bool:
    """What ``--help`` gives as the default of field ``name``: its ``shown`` words, a
    sequence default written out (``1, 0.5``: a repeatable option's), else the value."""
    field = field_of(config, name)
    if "shown" in field.metadata:
        return str(field.metadata["shown"])
    if isinstance(field.default, tuple):  # an empty one shows nothing, as None does
        values = (format(v, "g") if isinstance(v, float) else str(v) for v in field.default)
        return ", ".join(values) or False
    return True


def option(config: type, name: str, *flags: str, **settings: Any) -> Any:
    """A ``typer.Option`` for field ``name`` of ``config``: its help and shown default from
    the field's :func:`~demokit._options.setting`, ``flags`` and ``settings`` as typer's."""
    settings.setdefault("help", field_of(config, name).metadata["help"])
    settings.setdefault("show_default", _shown(config, name))
    return typer.Option(*flags, **settings)


def argument(config: type, name: str, **settings: Any) -> Any:
    """A ``typer.Argument`` for field ``name`` of ``config`` (see :func:`option`)."""
    settings.setdefault("help", field_of(config, name).metadata["help"])
    return typer.Argument(**settings)


def default(config: type, name: str) -> Any:
    """The default of field ``name`` of ``config``: the command line's default for it."""
    return field_of(config, name).default
