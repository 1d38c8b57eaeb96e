"""Progress on a non-terminal: plain lines, throttled, the last state once, nothing else."""

from __future__ import annotations

import pytest

from demokit._progress import Bar, LineProgress, make_progress


def test_lines_when_stderr_is_not_a_terminal(capsys: pytest.CaptureFixture[str]) -> None:
    with make_progress(transient=True, lines_every=3600.0) as bar:
        assert isinstance(bar, LineProgress)
        task = bar.add_task("importing", total=4, status="")
        for done in range(1, 5):
            bar.update(task, completed=done)
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].startswith("importing: 1/4 (25%), 0:00:00 elapsed")
    assert lines[1:] == ["importing: 4/4 (100%), 0:00:00 elapsed"]  # throttled, then the end


def test_no_lines_unless_asked(capsys: pytest.CaptureFixture[str]) -> None:
    with make_progress(transient=True) as bar:
        assert not isinstance(bar, LineProgress)
        task = bar.add_task("converting", total=2, status="")
        bar.update(task, completed=2)
    assert capsys.readouterr().err.strip() == ""


def test_bar_counts_and_finishes_early(capsys: pytest.CaptureFixture[str]) -> None:
    with Bar("fit", 10, lines_every=3600.0) as bar:
        bar.advance(2)
        bar.update(4, status="loss 0.5")
        bar.finish(4)  # stopped early: the total becomes what was done
    lines = capsys.readouterr().err.splitlines()
    assert lines[-1] == "fit: 4/4 (100%), 0:00:00 elapsed loss 0.5"


def test_disabled_bar_shows_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    with Bar("fit", 10, enabled=False, lines_every=3600.0) as bar:
        bar.advance()
        bar.finish(1)
    assert capsys.readouterr().err == ""
