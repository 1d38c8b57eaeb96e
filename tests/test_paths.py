"""Output paths are checked before any work: under a file, the wrong kind, not writable."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

from demokit._paths import check_output
from demokit.cli import main
from demokit.errors import ConfigError


@pytest.fixture
def unwritable(tmp_path: Path) -> Iterator[Path]:
    """A folder in which this process cannot create files."""
    if os.geteuid() != 0:
        folder = tmp_path / "read-only"
        folder.mkdir()
        folder.chmod(stat.S_IRUSR | stat.S_IXUSR)
        yield folder
        folder.chmod(stat.S_IRWXU)
        return
    # root may write anywhere permission bits allow nothing; sysfs refuses new files even to root
    sysfs = Path("/sys")
    probe = sysfs / "demokit-write-check"
    try:
        probe.touch()
    except OSError:
        yield sysfs
        return
    probe.unlink()
    pytest.skip("no folder here refuses new files to root")


def test_a_new_path_in_a_writable_folder_is_accepted(tmp_path: Path) -> None:
    assert check_output(tmp_path / "a" / "b" / "demos.h5", "--out", folder=False) == (
        tmp_path / "a" / "b" / "demos.h5"
    )
    assert check_output(tmp_path, "--out", folder=True) == tmp_path
    assert not list(tmp_path.iterdir())  # nothing created, the probe removed


def test_a_path_under_a_file_is_refused(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("notes")
    with pytest.raises(ConfigError, match=r"'.*f' is a file, not a folder"):
        check_output(tmp_path / "f" / "sub" / "x.h5", "--out")


def test_the_wrong_kind_of_path_is_refused(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("notes")
    with pytest.raises(ConfigError, match=r"to be a folder, got .* which is a file"):
        check_output(tmp_path / "f", "--out", folder=True)
    with pytest.raises(ConfigError, match=r"to be a file, got .* which is a folder"):
        check_output(tmp_path, "--out", folder=False)
    assert check_output(tmp_path / "f", "DST") == tmp_path / "f"  # either kind: the writer decides


def test_an_unwritable_place_is_refused(unwritable: Path) -> None:
    with pytest.raises(ConfigError, match=r"cannot be created in .* \(Permission denied\)"):
        check_output(unwritable / "new" / "demos.h5", "--out")


#: Each command that writes, with its output under the regular file ``f``.
UNDER_A_FILE = {
    "record": ["record", "mountaincar-rr", "--agent", "scripted", "--out", "f/x.h5"],
    "import-agc": ["import-agc", ".", "--out", "f/out.h5"],
    "convert": ["convert", "missing.h5", "f/sub.h5"],
    "fit": ["fit", "missing.h5", "--q", "0.5", "--out", "f"],
    "baseline": ["baseline", "mountaincar-rr", "--out", "f/x.pt"],
    "sweep": ["sweep", "missing.h5", "--out", "f/sweep"],
    "report": ["report", "missing", "--out", "f/report"],
    "relabel": ["relabel", "missing.h5", "--out", "f/relabelled.h5"],
    "optimum": ["optimum", "mountaincar-rr", "--out", "f/optimum.pt"],
    "import-minari": ["import", "minari", "missing/dataset-v0", "--out", "f/back.h5"],
}


@pytest.mark.parametrize("argv", UNDER_A_FILE.values(), ids=UNDER_A_FILE.keys())
def test_commands_refuse_an_output_under_a_file_before_any_work(
    argv: list[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "f").write_text("notes")
    assert main(argv) == 1
    err = capsys.readouterr().err
    # the output is named, not the missing input: it was checked first
    assert err.startswith("error: ") and len(err.splitlines()) == 1, err
    assert ("--out" in err or "DST" in err) and "'f'" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]  # nothing written


@pytest.mark.parametrize("command", ["record", "convert", "fit", "baseline"])
def test_commands_refuse_an_unwritable_output(
    command: str, unwritable: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = str(unwritable / "out")
    argv = {
        "record": ["record", "mountaincar-rr", "--agent", "scripted", "--out", target + ".h5"],
        "convert": ["convert", str(tmp_path / "missing.h5"), target + ".h5"],
        "fit": ["fit", str(tmp_path / "missing.h5"), "--out", target],
        "baseline": ["baseline", "mountaincar-rr", "--out", target + ".pt"],
    }[command]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert "Permission denied" in err and "Traceback" not in err, err


def test_eval_of_a_folder_says_it_is_a_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["eval", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "which is a folder; it holds no .pt file" in err and "does not exist" not in err
    (tmp_path / "a.pt").write_bytes(b"")
    (tmp_path / "b.pt").write_bytes(b"")
    assert main(["eval", str(tmp_path)]) == 1
    assert f"give its 2 policy files: {tmp_path / '*.pt'}" in capsys.readouterr().err


def test_a_dangling_link_on_the_way_is_not_a_folder(tmp_path: Path) -> None:
    (tmp_path / "gone").symlink_to(tmp_path / "nowhere")
    with pytest.raises(ConfigError, match=r"'.*gone' is not a folder"):
        check_output(tmp_path / "gone" / "x.h5", "--out")
