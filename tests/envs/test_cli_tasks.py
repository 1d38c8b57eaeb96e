"""``demokit tasks``: the table and JSON of the tasks."""

from __future__ import annotations

import json

import pytest

from demokit.cli import main
from demokit.envs import TASKS


def test_tasks_json_lists_every_task_with_its_definitions(capsys: pytest.CaptureFixture) -> None:
    assert main(["tasks", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["id"] for r in rows] == [s.id for s in TASKS]
    for row, spec in zip(rows, TASKS, strict=True):
        assert row["proxy"] == spec.proxy_definition and row["true"] == spec.true_definition
        assert row["actions"] == spec.action_description and row["keys"]
    assert rows[2]["kwargs"]["bumper_penalty"] == 1.0


def test_tasks_table_and_one_task(
    capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("COLUMNS", "240")
    assert main(["tasks"]) == 0
    out = capsys.readouterr().out
    for spec in TASKS:
        assert spec.short_name in out
    assert main(["tasks", "HopperRR", "--json"]) == 0
    assert [r["short_name"] for r in json.loads(capsys.readouterr().out)] == ["hopper-rr"]


def test_unknown_task_is_a_one_line_error(capsys: pytest.CaptureFixture) -> None:
    assert main(["tasks", "cartpole"]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "pinball-rr" in err
