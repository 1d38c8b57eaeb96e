"""A sweep shows its running cells and their stages, on a terminal and in a log."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from demokit._progress import (
    HEARTBEAT_VARIABLE,
    Bar,
    LineProgress,
    RowsProgress,
    heartbeat_seconds,
    make_progress,
    report_stages,
    stages_reported,
)
from demokit.errors import ConfigError
from demokit.training.sweep.status import (
    Stage,
    StatusWatcher,
    StatusWriter,
    read_status,
    reporting,
    status_path,
)
from tests.training.test_sweep import make_mc_dataset


@pytest.fixture(scope="module")
def mc_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_mc_dataset(tmp_path_factory.mktemp("progress") / "mc", 16)


# --- the status files ------------------------------------------------------------------


def test_a_status_file_is_written_then_read_back(tmp_path: Path) -> None:
    path = status_path(tmp_path, "q0.25-s1")
    assert path == tmp_path / "cells" / "q0.25-s1.status"
    writer = StatusWriter(path)
    writer("fit", 340, 1000)
    assert read_status(path) == Stage("fit", 340, 1000)
    assert str(read_status(path)) == "fit 340/1000"
    writer.remove()
    assert not path.exists() and read_status(path) is None


def test_writes_are_throttled_but_a_new_stage_is_written_at_once(tmp_path: Path) -> None:
    path = tmp_path / "c.status"
    writer = StatusWriter(path, every=3600)
    writer("fit", 1, 10)
    writer("fit", 5, 10)  # within the interval: not written
    assert read_status(path) == Stage("fit", 1, 10)
    writer("eval", 0, 20)
    assert read_status(path) == Stage("eval", 0, 20)
    eager = StatusWriter(path, every=0)
    eager("eval", 1, 20)
    eager("eval", 2, 20)
    assert read_status(path) == Stage("eval", 2, 20)


def test_a_status_that_cannot_be_written_does_not_fail_the_cell(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    StatusWriter(blocker / "cells" / "x.status")("fit", 1, 2)  # its folder cannot be made


@pytest.mark.parametrize(
    "content",
    [
        b"not json",
        b"[1, 2]",
        b'{"stage": "fit\\n[red]x", "done": 1, "total": 2}',
        b'{"stage": "fit", "done": -1, "total": 2}',
        b'{"stage": "fit", "done": true, "total": 2}',
        b'{"stage": "fit", "done": 1, "total": "2"}',
        b'{"stage": "fit", "done": 1e999, "total": 2}',
        b'{"stage": 3, "done": 1, "total": 2}',
        b'{"stage": "fit", "done": 1, "total": 2, "pad": "' + b"x" * 5000 + b'"}',
        b"\xff\xfe",
    ],
)
def test_a_damaged_or_crafted_status_file_is_skipped(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "c.status"
    path.write_bytes(content)
    assert read_status(path) is None


def test_stages_read_as_counts_or_a_percentage() -> None:
    assert str(Stage("eval", 3, 20)) == "eval 3/20"
    assert str(Stage("train", 40_000, 100_000)) == "train 40%"
    assert str(Stage("start")) == "start"
    assert str(Stage("load", 7)) == "load 7"


def test_a_cell_reports_the_stages_of_its_bars_and_its_file_goes_at_the_end(
    tmp_path: Path,
) -> None:
    path = status_path(tmp_path, "q1-s0")
    seen: list[Stage | None] = []
    with pytest.raises(RuntimeError), reporting(tmp_path, "q1-s0"):
        seen.append(read_status(path))
        with Bar("fit q=1", 1000, enabled=False, stage="fit") as bar:
            seen.append(read_status(path))
            bar.update(340, status="train 0.5")
        with Bar("quiet", 5, enabled=False) as bar:  # no stage: reports nothing
            bar.advance()
        seen.append(read_status(path))
        raise RuntimeError("the cell failed")
    assert seen == [Stage("start"), Stage("fit", 0, 1000), Stage("fit", 0, 1000)]
    assert not path.exists()  # removed when the cell ends, failed or not
    assert not stages_reported()


def test_a_bar_reports_to_the_sink_shown_or_not() -> None:
    calls: list[tuple[str, float, float | None]] = []
    with report_stages(lambda *a: calls.append(a)):
        assert stages_reported()
        with Bar("eval x", 3, enabled=False, stage="eval") as bar:
            bar.advance()
            bar.advance()
            bar.finish(2)
    assert calls == [("eval", 0, 3), ("eval", 1, 3), ("eval", 2, 3), ("eval", 2, 2)]
    with Bar("eval x", 3, enabled=False, stage="eval") as bar:  # no sink: nothing
        bar.advance()
    assert len(calls) == 4


def test_the_watcher_shows_running_cells_in_order_and_clears_leftovers(tmp_path: Path) -> None:
    stale = status_path(tmp_path, "q0.5-s0")
    StatusWriter(stale)("fit", 9, 10)  # left by a killed run
    shown: list[list[str]] = []
    with StatusWatcher(tmp_path, ["q1-s0", "q0.5-s0", "sarsa-s0"], shown.append, 3600) as w:
        assert not stale.exists()
        StatusWriter(status_path(tmp_path, "sarsa-s0"))("train", 40, 200)
        StatusWriter(status_path(tmp_path, "q1-s0"))("eval", 3, 20)
        w.poll()
        w.poll()  # unchanged: not shown again
        w.finished("q1-s0")  # its file lingers a moment; its row goes at once
    assert shown == [["q1-s0: eval 3/20", "sarsa-s0: train 40/200"], ["sarsa-s0: train 40/200"], []]
    assert not list((tmp_path / "cells").iterdir())  # a killed worker's file is removed


# --- the display -------------------------------------------------------------------------


def test_log_lines_carry_the_rows(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("demokit._progress.HEARTBEAT_SECONDS", 0.0)  # a line at every update
    with Bar("sweep mc", 3) as bar:
        bar.rows(["q1-s0: fit 340/1000", "sarsa-s0: train 40/200"])
        bar.advance(status="q0.5-s0: true -120")
        bar.rows([])
    lines = capsys.readouterr().err.splitlines()
    assert (
        "sweep mc: 0/3 (0%), 0:00:00 elapsed q1-s0: fit 340/1000, sarsa-s0: train 40/200" in lines
    )
    assert any(
        line.endswith("q0.5-s0: true -120; q1-s0: fit 340/1000, sarsa-s0: train 40/200")
        for line in lines
    )
    assert lines[-1].startswith("sweep mc: 1/3 (33%)") and lines[-1].endswith(" true -120")


def test_terminal_rows_are_drawn_under_the_bar() -> None:
    from rich.console import Console

    progress = make_progress(lines=False)
    assert isinstance(progress, RowsProgress) and not isinstance(progress, LineProgress)
    task = progress.add_task("sweep mc", total=3, status="")
    progress.set_rows(task, ["q1-s0: fit 340/1000", "q0.1-s0: eval 3/20"])
    console = Console(width=100, record=True, file=io.StringIO())
    console.print(progress.get_renderable())  # what the live display draws
    text = console.export_text().splitlines()
    assert text[0].startswith("sweep mc")
    assert [t.strip() for t in text[1:3]] == ["q1-s0: fit 340/1000", "q0.1-s0: eval 3/20"]


def test_heartbeat_interval_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(HEARTBEAT_VARIABLE, raising=False)
    assert heartbeat_seconds() == 10.0
    monkeypatch.setenv(HEARTBEAT_VARIABLE, "0.25")
    assert heartbeat_seconds() == 0.25
    for bad in ("soon", "0", "-1", "nan", "inf"):
        monkeypatch.setenv(HEARTBEAT_VARIABLE, bad)
        with pytest.raises(ConfigError, match=f"{HEARTBEAT_VARIABLE}.*got '{bad}'"):
            heartbeat_seconds()


def test_a_sweep_in_this_process_shows_its_running_cell(
    mc_dataset: Path,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from demokit.training.sweep import sweep
    from tests.training.test_sweep import tiny

    monkeypatch.setattr("demokit._progress.HEARTBEAT_SECONDS", 0.0)  # a line at every change
    monkeypatch.setattr("demokit.training.sweep.status.STATUS_SECONDS", 0.02)
    cfg = tiny(mc_dataset, tmp_path / "s", qs=(1.0,), baseline=None, progress=True)
    sweep(dataclasses.replace(cfg, fit_options={"steps": 600, "val_fraction": 0.0}))
    lines = capsys.readouterr().err.splitlines()
    assert any(re.search(r"^sweep mountaincar-rr: 0/1 .* q1-s0: fit \d+/600$", x) for x in lines)
    assert re.search(r"^sweep mountaincar-rr: 1/1 .* q1-s0: true -?\d+(\.\d+)?$", lines[-1])
    assert [p.name for p in (tmp_path / "s" / "cells").iterdir()] == ["q1-s0.json"]


# --- a real sweep, its stderr to a file ----------------------------------------------------


#: A sweep with two workers whose cloning fits run all their 2000 updates (no early
#: stop): long enough to be seen running on any machine, the sweep reading the cells'
#: status files every 0.05 s.
SWEEP_SCRIPT = """
import sys
from pathlib import Path

import demokit.training.sweep.status as status
from demokit.training.sweep import SweepConfig, sweep

status.STATUS_SECONDS = 0.05

if __name__ == "__main__":
    sweep(
        SweepConfig(
            dataset=Path(sys.argv[1]),
            qs=(1.0, 0.5),
            seeds=1,
            baseline="sarsa",
            baseline_steps=300,
            episodes=2,
            fit_options={"steps": 2000, "val_fraction": 0.0},
            workers=2,
            out=Path(sys.argv[2]),
        )
    )
"""


def test_a_sweep_logs_its_running_cells_and_stages_to_a_file(
    mc_dataset: Path, tmp_path: Path
) -> None:
    out = tmp_path / "s"
    log = tmp_path / "sweep.log"
    script = tmp_path / "run_sweep.py"
    script.write_text(SWEEP_SCRIPT)
    args = [sys.executable, str(script), str(mc_dataset), str(out)]
    env = {**os.environ, HEARTBEAT_VARIABLE: "0.2", "OPENBLAS_NUM_THREADS": "1"}
    with log.open("w") as err:
        proc = subprocess.run(args, stdout=subprocess.DEVNULL, stderr=err, env=env, timeout=600)
    text = log.read_text()
    assert proc.returncode == 0, text
    running = re.compile(
        r"^sweep mountaincar-rr: [0-2]/3 \(\d+%\), .*"  # the sweep not done yet
        r"\b(q1-s0|q0\.5-s0|sarsa-s0): (start|load \d+/\d+|fit \d+/2000|train \d+/\d+|eval \d/2)"
    )
    lines = [line for line in text.splitlines() if running.search(line)]
    assert lines, text
    assert any(re.search(r"q(1|0\.5)-s0: fit \d+/2000", line) for line in lines), text
    assert any(line.startswith("sweep mountaincar-rr: 3/3 (100%)") for line in text.splitlines())
    cells = out / "cells"
    assert sorted(p.name for p in cells.iterdir()) == [
        "q0.5-s0.json",
        "q1-s0.json",
        "sarsa-s0.json",
    ]  # no status file left
    assert all(json.loads(p.read_text())["row"]["cell"] == p.stem for p in cells.glob("*.json"))


@pytest.mark.parametrize(("task", "algo"), [("mountaincar-rr", "sarsa"), ("hopper-rr", "ppo")])
def test_reporting_stages_does_not_change_what_an_optimizer_learns(
    tmp_path: Path, task: str, algo: str
) -> None:
    import numpy as np

    from demokit.training.baselines import BaselineConfig, train_baseline
    from demokit.training.policy import load_policy

    if algo == "ppo":
        pytest.importorskip("mujoco")
    steps = {"sarsa": 400, "ppo": 512}[algo]  # PPO: past two of its callback's reports

    def config(name: str) -> BaselineConfig:
        return BaselineConfig(task=task, algo=algo, steps=steps, seed=0, out=tmp_path / name)

    plain = train_baseline(config("a.pt"))
    calls: list[tuple[str, float, float | None]] = []
    with report_stages(lambda *a: calls.append(a)):
        reported = train_baseline(config("b.pt"))
    assert calls and {c[0] for c in calls} == {"train"} and calls[-1][1] > 0
    a, b = load_policy(plain), load_policy(reported)
    dim = {"sarsa": 2, "ppo": 11}[algo]
    for obs in np.random.default_rng(0).uniform(-0.05, 0.05, size=(20, dim)):
        np.testing.assert_array_equal(np.asarray(a.act(obs)), np.asarray(b.act(obs)))
