"""stats --by repeats: one row per combination of the keys that occurs."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from demokit.cli import main
from demokit.datasets import open_writer
from tests.datasets.conftest import TASK, make_episode, stream_episode


@pytest.fixture
def mixed(tmp_path: Path) -> Path:
    """Four episodes: alice complete twice and salvaged once, bob complete once."""
    path = tmp_path / "mixed.h5"
    with open_writer(path, TASK) as w:
        for i, (operator, status) in enumerate(
            [
                ("alice", "complete"),
                ("bob", "complete"),
                ("alice", "salvaged"),
                ("alice", "complete"),
            ]
        ):
            ep = make_episode(f"ep-{i:06d}", length=20, seed=i, status=status)
            meta = dataclasses.replace(ep.metadata, operator=operator)
            stream_episode(w, dataclasses.replace(ep, metadata=meta))
    return path


def test_by_twice_gives_a_row_per_combination(
    mixed: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["stats", str(mixed), "--by", "operator", "--by", "status", "--json"]) == 0
    groups = json.loads(capsys.readouterr().out)["groups"]
    assert groups["by"] == ["operator", "status"]
    assert [(r["operator"], r["status"], r["episodes"]) for r in groups["rows"]] == [
        ("alice", "complete", 2),
        ("alice", "salvaged", 1),
        ("bob", "complete", 1),
    ]
    assert main(["stats", str(mixed), "--by", "operator", "--by", "status"]) == 0
    out = capsys.readouterr().out
    assert "by operator and status:" in out
    header = next(line for line in out.splitlines() if line.split()[:1] == ["operator"])
    assert header.split()[:3] == ["operator", "status", "episodes"]


def test_by_the_same_key_twice_is_refused(mixed: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["stats", str(mixed), "--by", "status", "--by", "status"]) == 1
    assert "each --by once" in capsys.readouterr().err
