"""One overwrite rule for every command that writes files for a person to look at.

An output folder must be new, empty, or one the command wrote before; an existing
output file is replaced only if demokit wrote it, or with --force.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from demokit._paths import (
    FILE_MARK,
    check_output_file,
    check_output_folder,
    mark_output_folder,
    written_by_demokit,
)
from demokit.cli import main
from demokit.errors import ConfigError


def _error(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    assert main(list(args)) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err
    return err


def _foreign_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "thesis.tex").write_text("precious\n")
    return folder


def test_a_folder_is_new_empty_or_the_commands_own(tmp_path: Path) -> None:
    assert check_output_folder(tmp_path / "new", "--out", "report") == tmp_path / "new"
    (tmp_path / "empty").mkdir()
    check_output_folder(tmp_path / "empty", "--out", "report")
    folder = _foreign_folder(tmp_path)
    with pytest.raises(ConfigError, match=r"holds other files \(thesis.tex\)"):
        check_output_folder(folder, "--out", "report")
    mark_output_folder(folder, "browse")  # another command's folder is not report's
    with pytest.raises(ConfigError, match="one demokit report wrote"):
        check_output_folder(folder, "--out", "report")
    mark_output_folder(folder, "report")
    check_output_folder(folder, "--out", "report")


def test_a_folder_of_only_the_commands_own_files_is_its(tmp_path: Path) -> None:
    folder = tmp_path / "videos"
    folder.mkdir()
    (folder / "p-seed1.mp4").write_bytes(b"\0" * 100 + FILE_MARK.encode())
    check_output_folder(folder, "--video", "eval --video", ("*-seed*.mp4",), marked=True)
    (folder / "p-seed2.mp4").write_bytes(b"someone else's video")
    with pytest.raises(ConfigError, match=r"p-seed2\.mp4"):
        check_output_folder(folder, "--video", "eval --video", ("*-seed*.mp4",), marked=True)


def test_a_file_is_replaced_only_if_demokit_wrote_it(tmp_path: Path) -> None:
    other = tmp_path / "other.png"
    other.write_bytes(b"\x89PNG not ours")
    with pytest.raises(ConfigError, match="pass --force"):
        check_output_file(other, "--plot")
    assert check_output_file(other, "--plot", force=True) == other
    ours = tmp_path / "ours.mp4"  # the mark at the end, where an MP4 keeps its metadata
    ours.write_bytes(b"\0" * (5 * 2**20) + FILE_MARK.encode() + b"\0" * 100)
    assert written_by_demokit(ours)
    check_output_file(ours, "--out")


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_video_replaces_its_own_file_and_no_other(
    suffix: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], mc_dataset: Path
) -> None:
    out = tmp_path / f"ep{suffix}"
    args = ["video", str(mc_dataset), "--episode", "ep-000001", "--every", "25", "--out", str(out)]
    assert main(args) == 0
    assert written_by_demokit(out)
    assert main(args) == 0  # a rerun replaces what it wrote
    foreign = tmp_path / f"holiday{suffix}"
    foreign.write_bytes(b"a video of someone's holiday")
    args[-1] = str(foreign)
    assert "pass --force" in _error(capsys, *args)
    assert foreign.read_bytes() == b"a video of someone's holiday"
    assert main([*args, "--force"]) == 0
    assert written_by_demokit(foreign)


def test_stats_plot_replaces_only_its_own_png(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], mc_dataset: Path
) -> None:
    pytest.importorskip("matplotlib")
    plot = tmp_path / "mc.png"
    assert main(["stats", str(mc_dataset), "--plot", str(plot)]) == 0
    assert written_by_demokit(plot)
    assert main(["stats", str(mc_dataset), "--plot", str(plot)]) == 0
    capsys.readouterr()
    foreign = tmp_path / "figure1.png"
    foreign.write_bytes(b"\x89PNG a figure of a paper")
    assert "--plot" in _error(capsys, "stats", str(mc_dataset), "--plot", str(foreign))
    assert foreign.read_bytes() == b"\x89PNG a figure of a paper"


def test_report_refuses_a_folder_of_other_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("matplotlib")
    folder = _foreign_folder(tmp_path)
    err = _error(capsys, "report", str(tmp_path / "results.json"), "--out", str(folder))
    assert "one demokit report wrote" in err and "thesis.tex" in err


def test_browse_refuses_a_folder_of_other_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], mc_dataset: Path
) -> None:
    folder = _foreign_folder(tmp_path)
    err = _error(capsys, "browse", str(mc_dataset), "--out", str(folder))
    assert "one demokit browse wrote" in err


def test_eval_video_refuses_a_folder_of_other_files(tmp_path: Path) -> None:
    from demokit.training.evaluate import EvalConfig

    folder = _foreign_folder(tmp_path)
    with pytest.raises(ConfigError, match="one demokit eval --video wrote"):
        EvalConfig(policies=[tmp_path / "p.pt"], video_dir=folder)
