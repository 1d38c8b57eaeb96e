"""Progress on a non-terminal: plain lines, throttled, the last state once, nothing else."""

from __future__ import annotations

import pytest

from demokit._progress import LineProgress, make_progress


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
