"""Error messages that say what to do next, checked through the command line."""

from __future__ import annotations

from pathlib import Path

import pytest

from demokit.cli import main


def _error(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    """Run ``demokit ARGS``, expect exit status 1, return its one error line."""
    assert main(list(args)) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err
    return err


@pytest.mark.parametrize("algo", ["tileq", "sarsa", "dqn"])
def test_baseline_suggests_only_what_hopper_accepts(
    algo: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    pytest.importorskip("mujoco")
    pytest.importorskip("stable_baselines3")
    err = _error(capsys, "baseline", "hopper-rr", "--algo", algo, "--out", str(tmp_path / "p.pt"))
    assert err.endswith("use --algo ppo or rollout")


def test_rollout_on_mountaincar_suggests_its_algorithms(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    err = _error(capsys, "baseline", "mountaincar-rr", "--algo", "rollout")
    assert "use --algo tileq, sarsa, ppo or dqn there" in err


def test_accepted_algos_follow_the_spaces() -> None:
    import gymnasium as gym

    from demokit.training.baselines.common import accepted_algos

    box = gym.spaces.Box(-1, 1, (3,))
    assert accepted_algos(box, box, "Hopper-v5") == ("ppo", "rollout")  # MuJoCo's saved states
    assert accepted_algos(gym.spaces.Discrete(3), box, "MountainCar-v0") == (
        "tileq",
        "sarsa",
        "ppo",
        "dqn",
    )
    assert "rollout" in accepted_algos(gym.spaces.Discrete(9), box, "ALE/VideoPinball-v5")


def test_import_agc_says_the_folder_does_not_exist(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    missing = tmp_path / "nothere"
    err = _error(capsys, "import-agc", str(missing), "--out", str(tmp_path / "o.h5"))
    assert "does not exist" in err and str(missing) in err


def test_import_agc_says_a_file_is_not_a_folder(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    file = tmp_path / "release.tar"
    file.write_bytes(b"x")
    err = _error(capsys, "import-agc", str(file), "--out", str(tmp_path / "o.h5"))
    assert "is a file, not a folder" in err


def test_import_minari_names_download_and_the_data_folder(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("h5py")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    err = _error(capsys, "import", "minari", "demokit/absent-v0", "--out", str(tmp_path / "o.h5"))
    assert "minari download demokit/absent-v0" in err
    assert str(tmp_path / "minari") in err


def test_a_human_session_on_the_dummy_driver_warns_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    from demokit.recorder import session

    monkeypatch.setattr(session.HumanSession, "run", lambda self: None)  # no play: the start
    out = tmp_path / "mc"
    main(["record", "mountaincar-rr", "--out", str(out), "--countdown", "0", "--max-steps", "2"])
    err = capsys.readouterr().err
    warnings = [line for line in err.splitlines() if line.startswith("warning: SDL_VIDEODRIVER")]
    assert len(warnings) == 1 and "--agent scripted" in warnings[0]


@pytest.mark.parametrize(
    ("words", "usage"),
    [
        (["stats"], "Usage: demokit stats [OPTIONS] PATH"),
        (["convert"], "Usage: demokit convert [OPTIONS] SRC DST"),
        (["tasks"], "Usage: demokit tasks [OPTIONS] [TASK]"),
        (["eval"], "Usage: demokit eval [OPTIONS] POLICIES..."),
        (["import", "minari"], "Usage: demokit import minari [OPTIONS] DATASET_ID"),
    ],
)
def test_usage_lines_name_arguments_without_braces(
    words: list[str], usage: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([*words, "--help"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == usage and "{" not in out.splitlines()[0]


def test_no_usage_line_has_braces(capsys: pytest.CaptureFixture[str]) -> None:
    from tests.test_cli import LEAVES

    for path in LEAVES:
        assert main([*path, "--help"]) == 0
        first = capsys.readouterr().out.splitlines()[0]
        assert first.startswith(f"Usage: demokit {' '.join(path)} ") and "{" not in first, first


def test_no_display_error_comes_without_wayland_noise(tmp_path: Path) -> None:
    """No display and no XDG_RUNTIME_DIR: demokit's one error line, and nothing of SDL's."""
    pytest.importorskip("pygame")
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    env = {k: v for k, v in os.environ.items() if k not in ("XDG_RUNTIME_DIR", "DISPLAY")}
    env.pop("SDL_VIDEODRIVER", None)
    env.pop("WAYLAND_DISPLAY", None)
    env.update(PYTHONPATH=str(root), SDL_AUDIODRIVER="dummy", PYGAME_HIDE_SUPPORT_PROMPT="1")
    done = subprocess.run(
        [sys.executable, "-m", "demokit", "record", "mountaincar-rr", "--out", str(tmp_path / "d")],
        cwd=root, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 1
    assert "XDG_RUNTIME_DIR" not in done.stderr
    [line] = done.stderr.strip().splitlines()
    assert line.startswith("error: Expected a display")
