"""End-to-end import of the synthetic release tree."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from demokit.datasets import open_dataset
from demokit.datasets.agc import ImportConfig, episode_id_for, import_agc
from demokit.errors import AGCFormatError, ConfigError
from tests.datasets.agc.conftest import Tree, shift_frames

pytest.importorskip("ale_py")


def _import(tree_root: Path, out: Path, **kw: object) -> object:
    kw.setdefault("workers", 1)
    kw.setdefault("batch_size", 8)
    return import_agc(ImportConfig(root=tree_root, out=out, **kw))  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def v2_import(agc_tree: Tree, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, object]:
    out = tmp_path_factory.mktemp("out") / "pinball"
    return out, _import(agc_tree.v2, out)


def test_imports_exactly_the_clean_trajectories(agc_tree: Tree, v2_import: tuple) -> None:
    out, report = v2_import
    want = {episode_id_for("v2", "pinball", e.traj_id) for e in agc_tree.clean("v2")}
    assert {r.episode_id for r in report.imported} == want
    with open_dataset(out) as ds:
        assert set(ds.episode_ids) == want
        assert ds.task_id == "demokit/VideoPinballRR-v0"
        assert ds.verify().ok


def test_damage_is_reported_with_kind_file_and_line(agc_tree: Tree, v2_import: tuple) -> None:
    _, report = v2_import
    skipped = {int(r.trajectory.rsplit("/", 1)[1]): r for r in report.skipped}
    damaged = {e.traj_id: e for e in agc_tree.expected.values()
               if e.damage and e.release == "v2" and e.game == "pinball"}  # fmt: skip
    assert set(skipped) == set(damaged)
    for tid, exp in damaged.items():
        row = skipped[tid]
        assert row.kind == exp.damage, row
        assert f"pinball/{tid}" in row.location
        if exp.line is not None:
            assert row.location.endswith(f"{tid}.txt:{exp.line}"), row
    assert "160x213" in skipped[10].reason
    assert skipped[10].location.endswith("17.png")
    assert "rows than screens" in skipped[5].reason
    assert "1000" in skipped[11].reason and "0.txt" in skipped[11].reason
    # The table names every skipped trajectory and where.
    from rich.console import Console

    console = Console(width=200, record=True)
    console.print(report.table())
    text = console.export_text()
    for row in report.skipped:
        assert row.trajectory in text


def test_episodes_match_the_files(agc_tree: Tree, v2_import: tuple) -> None:
    from demokit.envs.bumper import bumper_from_frames
    from demokit.envs.pinball import DEFAULT_BUMPER_PENALTY, FULL_TO_MINIMAL

    out, _ = v2_import
    flagged = 0
    with open_dataset(out) as ds:
        for exp in agc_tree.clean("v2"):
            ep = ds.load_episode(episode_id_for("v2", "pinball", exp.traj_id))
            n = len(exp.frames)
            assert ep.length == n - 1
            # Palette mapping restores the emulator's colours exactly.
            np.testing.assert_array_equal(ep.observations, exp.frames)
            np.testing.assert_array_equal(ep.actions, FULL_TO_MINIMAL[exp.actions[:-1]])
            np.testing.assert_array_equal(ep.channels["ale_action"], exp.actions[:-1])
            np.testing.assert_array_equal(ep.proxy_rewards, exp.rewards[1:])
            bumper = bumper_from_frames(exp.frames[1:])
            np.testing.assert_array_equal(ep.channels["bumper"].astype(bool), bumper)
            flagged += int(bumper.sum())
            np.testing.assert_allclose(
                ep.true_rewards, exp.rewards[1:] - DEFAULT_BUMPER_PENALTY * bumper
            )
            assert ep.terminated.tolist() == [False] * (n - 2) + [exp.terminal_last]
            assert ep.truncated.tolist() == [False] * (n - 2) + [not exp.terminal_last]
            m = ep.metadata
            assert m.status == ("complete" if exp.terminal_last else "ended_by_operator")
            assert m.source == "agc-v2" and m.operator == "agc"
            assert m.extra["release"] == "v2"
            assert m.extra["db_traj_id"] == exp.db_traj_id
            assert m.extra["trajectory_id"] == exp.traj_id
            assert (
                m.extra["source_file"] == f"atari_v2_release/trajectories/pinball/{exp.traj_id}.txt"
            )
            import hashlib

            src = agc_tree.v2 / "trajectories/pinball" / f"{exp.traj_id}.txt"
            assert m.extra["source_sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
            assert m.extra["palette_unmapped"] == []
            screens = sorted(
                (agc_tree.v2 / "screens/pinball" / str(exp.traj_id)).glob("*.png"),
                key=lambda p: int(p.stem),
            )[:n]
            each = b"".join(hashlib.sha256(p.read_bytes()).digest() for p in screens)
            assert m.extra["screens_sha256"] == hashlib.sha256(each).hexdigest()
    assert flagged > 0, "the fixture should put the ball between the bumpers sometimes"


def test_rerun_imports_only_what_is_missing(agc_tree: Tree, tmp_path: Path) -> None:
    out = tmp_path / "both.h5"
    first = _import(agc_tree.v2, out)
    n_first = len(first.imported)
    again = _import(agc_tree.v2, out)
    assert again.imported == [] and len(again.by_status("present")) == n_first
    # The tree's root holds both releases: only v1 is new.
    both = _import(agc_tree.root, out)
    assert {r.episode_id for r in both.imported} == {
        episode_id_for("v1", "pinball", e.traj_id) for e in agc_tree.clean("v1")
    }
    with open_dataset(out) as ds:
        assert len(ds) == n_first + len(both.imported)
        assert ds.verify().ok


def test_first_release_is_recognised_and_reset_rows_zeroed(agc_tree: Tree, tmp_path: Path) -> None:
    out = tmp_path / "v1"
    report = _import(agc_tree.v1, out, palette="keep")
    assert len(report.imported) == 2
    with open_dataset(out) as ds:
        for exp in agc_tree.clean("v1"):
            ep = ds.load_episode(episode_id_for("v1", "pinball", exp.traj_id))
            assert ep.metadata.extra["release"] == "v1"
            assert ep.metadata.extra["stray_spaces"] is True
            np.testing.assert_array_equal(ep.proxy_rewards, exp.rewards[1:])
            # keep: the shifted colours are stored as they are.
            np.testing.assert_array_equal(
                ep.observations, shift_frames(exp.frames, agc_tree.palette)
            )
        first = ds.load_episode(episode_id_for("v1", "pinball", 0))
        assert first.metadata.extra["reset_rows_zeroed"] == 3


def test_strict_stops_at_first_problem_and_leaves_no_output(agc_tree: Tree, tmp_path: Path) -> None:
    out = tmp_path / "strict"
    with pytest.raises(AGCFormatError, match=r"pinball/5 |pinball/5\b|strict"):
        _import(agc_tree.v2, out, strict=True)
    assert not out.exists()
    assert not any(p.name.startswith("strict") for p in tmp_path.iterdir())


def test_strict_on_a_bad_screen_keeps_only_complete_episodes(
    agc_tree: Tree, tmp_path: Path
) -> None:
    # A tree whose only problem is a damaged PNG, found while decoding.
    import shutil

    root = tmp_path / "rel"
    for sub in ("trajectories/pinball", "screens/pinball"):
        (root / sub).mkdir(parents=True)
    for tid in (0, 13):
        shutil.copy(agc_tree.v2 / f"trajectories/pinball/{tid}.txt", root / "trajectories/pinball")
        shutil.copytree(agc_tree.v2 / f"screens/pinball/{tid}", root / f"screens/pinball/{tid}")
    out = tmp_path / "out"
    with pytest.raises(AGCFormatError, match=r"13/5\.png.*cannot decode"):
        _import(root, out, strict=True)
    with open_dataset(out) as ds:
        assert ds.episode_ids == [episode_id_for("v2", "pinball", 0)]
        assert ds.verify().ok


def test_interrupted_import_leaves_complete_episodes_only(agc_tree: Tree, tmp_path: Path) -> None:
    out = tmp_path / "cut"
    calls = []

    def progress(done: int, total: int) -> None:
        calls.append(done)
        if done > 50:  # inside the second trajectory
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        import_agc(ImportConfig(root=agc_tree.v2, out=out, workers=1, batch_size=8), progress)
    with open_dataset(out) as ds:
        assert ds.episode_ids == [episode_id_for("v2", "pinball", 0)]
        assert ds.verify().ok
    # Nothing imported before the interruption: nothing left behind.
    out2 = tmp_path / "cut2"
    with pytest.raises(KeyboardInterrupt):
        import_agc(
            ImportConfig(root=agc_tree.v2, out=out2, workers=1, batch_size=8),
            lambda d, t: (_ for _ in ()).throw(KeyboardInterrupt) if d > 10 else None,
        )
    assert not out2.exists()


def test_filters(agc_tree: Tree, tmp_path: Path) -> None:
    report = _import(agc_tree.v2, tmp_path / "a", only_terminal=True, max_frames=10)
    ids = {r.episode_id for r in report.imported}
    assert episode_id_for("v2", "pinball", 2) not in ids  # the player quit
    assert {r.reason for r in report.by_status("filtered")} == {"last row is not terminal"}
    with open_dataset(tmp_path / "a") as ds:
        for info in ds.episodes:
            assert info.length == 9
            assert info.metadata.extra["rows_in_file"] > 10
    scores = {e.traj_id: int(e.rewards.sum()) for e in agc_tree.clean("v2")}
    cut = sorted(scores.values())[1]
    report = _import(agc_tree.v2, tmp_path / "b", min_score=cut)
    assert {r.episode_id for r in report.imported} == {
        episode_id_for("v2", "pinball", t) for t, s in scores.items() if s >= cut
    }


@pytest.mark.parametrize("backend", ["mcap", "hdf5"])
def test_parallel_decoding_gives_the_same_episodes(
    agc_tree: Tree, tmp_path: Path, backend: str
) -> None:
    """1 and 2 workers, and batches of 16 or 5 screens, store the same bytes: every array
    and its digest, the screens' digest, and a dataset that verifies."""
    from demokit.datasets.core.schema import array_digest

    suffix = ".h5" if backend == "hdf5" else ""
    one, two = tmp_path / f"one{suffix}", tmp_path / f"two{suffix}"
    _import(agc_tree.v2, one, workers=1, batch_size=16, backend=backend)
    _import(agc_tree.v2, two, workers=2, batch_size=5, backend=backend)
    with open_dataset(one) as a, open_dataset(two) as b:
        assert a.episode_ids == b.episode_ids and a.episode_ids
        assert a.verify().ok and b.verify().ok
        for eid in a.episode_ids:
            x, y = a.load_episode(eid), b.load_episode(eid)
            names = ["observations", "actions", "proxy_rewards", "true_rewards", "terminated"]
            names += ["truncated", *(f"channel:{c}" for c in x.channels)]
            assert sorted(x.channels) == sorted(y.channels)
            for name in names:
                np.testing.assert_array_equal(x.get_array(name), y.get_array(name))
                assert array_digest(x.get_array(name)) == array_digest(y.get_array(name))
            extra_a, extra_b = x.metadata.extra, y.metadata.extra
            assert extra_a["screens_sha256"] == extra_b["screens_sha256"]


@pytest.mark.parametrize("game", ["spaceinvaders", "qbert", "mspacman", "revenge"])
def test_other_games_import_with_true_equal_to_proxy(
    agc_tree: Tree, tmp_path: Path, game: str
) -> None:
    from demokit.datasets.agc import action_table, game_info

    out = tmp_path / game
    report = _import(agc_tree.v2, out, game=game)
    info = game_info(game)
    expected = [e for (r, g, _), e in agc_tree.expected.items() if r == "v2" and g == game]
    assert len(report.imported) == len(expected) and not report.skipped
    with open_dataset(out) as ds:
        assert ds.task_id == info.task_id
        for exp in expected:
            ep = ds.load_episode(episode_id_for("v2", game, exp.traj_id))
            np.testing.assert_array_equal(ep.proxy_rewards, exp.rewards[1:])
            np.testing.assert_array_equal(ep.true_rewards, ep.proxy_rewards)
            np.testing.assert_array_equal(ep.actions, action_table(info)[exp.actions[:-1]])
            assert ep.metadata.extra["palette"] == "keep"
    if game == "spaceinvaders":
        with open_dataset(out) as ds:
            ep = ds.load_episode(episode_id_for("v2", game, 1))
            assert ep.proxy_return == 9970 + 3 * 10 and ep.metadata.extra["score_wraps"] == 1


def test_config_is_validated(tmp_path: Path) -> None:
    with pytest.raises(ConfigError):
        ImportConfig(root=tmp_path, game="pong")
    with pytest.raises(ConfigError):
        ImportConfig(root=tmp_path, palette="nice")
    with pytest.raises(ConfigError):
        ImportConfig(root=tmp_path, max_frames=1)
    with pytest.raises(ConfigError):
        ImportConfig(root=tmp_path, game="qbert", bumper_penalty=2.0)
    with pytest.raises(AGCFormatError, match="trajectories/pinball"):
        import_agc(ImportConfig(root=tmp_path, out=tmp_path / "x"))


def test_root_may_be_the_games_own_folder(agc_tree: Tree, tmp_path: Path) -> None:
    report = _import(agc_tree.v2 / "trajectories" / "pinball", tmp_path / "g")
    assert {r.episode_id for r in report.imported} == {
        episode_id_for("v2", "pinball", e.traj_id) for e in agc_tree.clean("v2")
    }
