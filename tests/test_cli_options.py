"""One source of truth for options: the commands read default and help from the configs.

And ``demokit demo``, what ``make demo`` runs, goes through the command line's error
handling like every other command.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest
import typer

from demokit import cli
from demokit._options import field_of, setting
from demokit.cli import main
from demokit.datasets.tools.verify import VerifyConfig
from demokit.demo import DemoConfig
from demokit.recorder.record import RecordConfig
from demokit.training.baselines.registry import BaselineConfig
from demokit.training.fit_config import FitConfig

ROOT = Path(__file__).resolve().parents[1]
GROUP: Any = typer.main.get_command(cli.app)

#: (command, config, {parameter: field}): options whose words live in the config.
READ_FROM_CONFIG = [
    ("fit", FitConfig, {"seed": "seed", "q": "qs", "batch_size": "batch_size", "device": "device"}),
    ("record", RecordConfig, {"task": "task", "episodes": "episodes", "fmt": "format"}),
    ("verify", VerifyConfig, {"path": "path", "rewards": "rewards", "workers": "workers"}),
    ("baseline", BaselineConfig, {"settings": "options", "seed": "seed"}),
    ("demo", DemoConfig, {"task": "task", "out": "out", "workers": "workers"}),
]


@pytest.mark.parametrize(("command", "config", "names"), READ_FROM_CONFIG)
def test_an_option_has_its_config_fields_help_and_default(
    command: str, config: type, names: dict[str, str]
) -> None:
    params = {p.name: p for p in GROUP.commands[command].params}
    for param, name in names.items():
        field = field_of(config, name)
        assert params[param].help == field.metadata["help"], (command, param)
        if field.default not in (None, dataclasses.MISSING) and not isinstance(
            field.default, tuple
        ):
            assert params[param].default == field.default, (command, param)
        if "shown" in field.metadata:
            assert params[param].show_default == field.metadata["shown"], (command, param)


def test_a_repeatable_option_shows_its_configs_sequence_default() -> None:
    params = {p.name: p for p in GROUP.commands["fit"].params}
    assert params["q"].show_default == ", ".join(
        f"{q:g}" for q in field_of(FitConfig, "qs").default
    )


def test_a_changed_help_or_default_in_the_config_reaches_the_help(capsys) -> None:
    from demokit.cli._app import default, option

    @dataclasses.dataclass(frozen=True)
    class Toy:
        steps: int = setting(7, help="Updates to run.")
        rate: float | None = setting(None, help="The rate.", shown="the task's")

    info = option(Toy, "steps")
    assert (info.help, info.show_default, default(Toy, "steps")) == ("Updates to run.", True, 7)
    assert option(Toy, "rate").show_default == "the task's"
    with pytest.raises(KeyError, match="no field 'step'"):
        option(Toy, "step")


def test_demo_goes_through_the_command_lines_error_handling(tmp_path: Path, capsys) -> None:
    assert main(["demo", "--task", "pinbal-rr", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "pinbal-rr" in err and err.count("\n") == 1
    assert "Traceback" not in err


def test_demo_refuses_a_wrong_type_as_a_usage_mistake(capsys) -> None:
    assert main(["demo", "--workers", "two"]) == 2
    assert "'demokit demo --help'" in capsys.readouterr().err


def test_make_demo_calls_demokit_demo() -> None:
    makefile = (ROOT / "Makefile").read_text()
    assert "$(BIN)/demokit demo --task $(TASK) --out $(DEMO_OUT)" in makefile
