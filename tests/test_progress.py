"""Progress on a non-terminal: plain lines, throttled, the last state once, nothing else."""

from __future__ import annotations

import time

import pytest

from demokit._progress import Bar, LineProgress, make_progress


def test_quick_work_writes_no_line_to_a_log(capsys: pytest.CaptureFixture[str]) -> None:
    with make_progress(transient=True) as bar:  # the default heartbeat: 10 s
        assert isinstance(bar, LineProgress)
        task = bar.add_task("importing", total=4, status="")
        for done in range(1, 5):
            bar.update(task, completed=done)
    assert capsys.readouterr().err == ""


def test_long_work_writes_heartbeat_lines_then_its_end(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("demokit._progress.HEARTBEAT_SECONDS", 0.05)
    with make_progress(transient=True) as bar:
        task = bar.add_task("sweep", total=4, status="")
        bar.update(task, completed=1, status="q1-s0: fitting")
        time.sleep(0.3)  # no update comes: the heartbeat thread writes the line
        bar.update(task, completed=4, status="done")
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].startswith("sweep: 1/4 (25%), 0:00:00 elapsed") and "q1-s0: fitting" in lines[0]
    assert lines[-1] == "sweep: 4/4 (100%), 0:00:00 elapsed done"


def test_no_lines_unless_asked(capsys: pytest.CaptureFixture[str]) -> None:
    with make_progress(transient=True, lines=False) as bar:
        assert not isinstance(bar, LineProgress)
        task = bar.add_task("converting", total=2, status="")
        bar.update(task, completed=2)
    assert capsys.readouterr().err.strip() == ""


def test_bar_counts_and_finishes_early(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("demokit._progress.HEARTBEAT_SECONDS", 0.05)
    with Bar("fit", 10) as bar:
        time.sleep(0.1)
        bar.advance(2)
        bar.update(4, status="loss 0.5")
        bar.finish(4)  # stopped early: the total becomes what was done
    lines = capsys.readouterr().err.splitlines()
    assert lines[-1] == "fit: 4/4 (100%), 0:00:00 elapsed loss 0.5"


def test_disabled_bar_shows_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    with Bar("fit", 10, enabled=False, lines=True) as bar:
        bar.advance()
        bar.finish(1)
    assert capsys.readouterr().err == ""
