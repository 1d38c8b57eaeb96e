"""--episode takes a bare number for the one demokit id of that number."""

from __future__ import annotations

from pathlib import Path

import pytest

from demokit.cli import main
from demokit.datasets.core.episode_ids import check_episode_ids
from demokit.errors import DatasetError


class _Reader:
    path = Path("demos")

    def __init__(self, ids: list[str]) -> None:
        self.episode_ids = ids


def test_a_bare_number_is_the_one_id_of_that_number() -> None:
    reader = _Reader(["ep-000002", "ep-000003", "ep-000010"])
    assert check_episode_ids(reader, ["3", "ep-000010", "10"]) == [  # type: ignore[arg-type]
        "ep-000003",
        "ep-000010",
        "ep-000010",
    ]


def test_an_ambiguous_number_or_a_typo_is_answered_with_did_you_mean() -> None:
    with pytest.raises(DatasetError, match="did you mean ep-3 or ep-000003"):
        check_episode_ids(_Reader(["ep-3", "ep-000003"]), ["3"])  # type: ignore[arg-type]
    with pytest.raises(DatasetError, match="did you mean ep-000003"):
        check_episode_ids(_Reader(["ep-000003", "x-9"]), ["ep-00003"])  # type: ignore[arg-type]
    with pytest.raises(DatasetError, match="got '7'; it has"):
        check_episode_ids(_Reader(["ep-000003"]), ["7"])  # type: ignore[arg-type]


def test_video_takes_the_episode_number(
    mc_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "ep.gif"
    assert (
        main(["video", str(mc_dataset), "--episode", "2", "--every", "25", "--out", str(out)]) == 0
    )
    assert out.is_file()
    assert main(["video", str(mc_dataset), "--episode", "9", "--out", str(out)]) == 1
    assert "ep-000000" in capsys.readouterr().err


def test_replay_takes_the_episode_number(mc_dataset: Path) -> None:
    pytest.importorskip("pygame")
    from demokit.datasets import open_dataset
    from demokit.viewer.replay import ReplaySession

    with open_dataset(mc_dataset) as reader:
        session = ReplaySession(reader, ["1", "ep-000003"])
        assert session.ids == ["ep-000001", "ep-000003"]
