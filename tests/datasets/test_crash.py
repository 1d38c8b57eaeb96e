"""Crash safety: SIGKILL a writing subprocess at random moments, then open the dataset.

Every episode the writer reported finished must be there, complete and intact;
the interrupted one is either salvaged (status ``salvaged``, its steps a prefix
of what was written) or left out and reported. A writer opened afterwards makes
the recovery durable and the dataset verifies clean.
"""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest

from demokit.datasets import Episode, open_dataset, open_writer
from tests.datasets.conftest import TASK
from tests.datasets.kill_writer import EPISODE_LENGTH, episode
from tests.processes import kill_when_ready

ROOT = Path(__file__).resolve().parents[2]
TRIALS = 4


def _run_and_kill(backend: str, path: Path, delay: float, images: bool) -> list[str]:
    args = [backend, str(path)] + (["images"] if images else [])
    out = kill_when_ready("tests.datasets.kill_writer", args, delay)
    return [ln.split()[1] for ln in out.splitlines() if ln.startswith("done ")]


def _check_prefix(episode_id: str, back: Episode, images: bool) -> None:
    """A salvaged episode holds exactly the first steps of what the writer streamed."""
    full = episode(int(episode_id.split("-")[1]), images)
    t = back.length
    assert 0 < t <= EPISODE_LENGTH
    np.testing.assert_array_equal(back.observations, full.observations[: t + 1])
    np.testing.assert_array_equal(back.actions, full.actions[:t])
    np.testing.assert_array_equal(back.true_rewards, full.true_rewards[:t])
    np.testing.assert_array_equal(back.channels["vec"], full.channels["vec"][:t])


@pytest.mark.slow
@pytest.mark.parametrize("trial", range(TRIALS))
def test_sigkill_loses_no_finished_episode(tmp_path: Path, backend: str, trial: int) -> None:
    rng = random.Random(f"{backend}-{trial}")
    images = trial % 2 == 1  # odd trials stream frames (the compressed-frame paths)
    path = tmp_path / ("data.h5" if backend == "hdf5" else "data")
    done: list[str] = []
    salvaged_before: set[str] = set()
    for _ in range(2):  # kill, then kill again while appending to the recovered dataset
        done += _run_and_kill(backend, path, rng.uniform(0.2, 1.2), images)
        with open_dataset(path) as ds:
            ids = ds.episode_ids
            assert set(done) <= set(ids), (done, ids)
            for eid in done:
                info = next(i for i in ds.episodes if i.episode_id == eid)
                back = ds.load_episode(eid)
                if eid in salvaged_before:
                    assert info.metadata.status == "salvaged"
                    _check_prefix(eid, back, images)
                    continue
                assert info.metadata.status == "complete"
                assert back.checksum() == episode(int(eid.split("-")[1]), images).checksum()
            extra = [i for i in ds.episodes if i.episode_id not in done]
            assert len(extra) <= 1, extra
            for info in extra:
                if info.metadata.status == "salvaged":
                    _check_prefix(info.episode_id, ds.load_episode(info.episode_id), images)
                else:  # finished on disk just before the kill, report not printed yet
                    assert info.metadata.status == "complete"
            report = ds.verify()
            salvaged = {i.episode_id for i in extra if i.metadata.status == "salvaged"}
            cut = [p for p in report.problems if p.kind == "interrupted" and p.episode_id]
            assert {p.episode_id for p in cut} == salvaged
            merge = [p for p in report.problems if p.kind == "interrupted" and not p.episode_id]
            assert [p.location for p in merge] in ([], ["data.h5.undo"])  # a merge cut off
            assert all(p.kind in ("interrupted", "unreadable") for p in report.problems)
        with open_writer(path, TASK) as w:  # recovery makes it durable
            assert set(done) <= w.episode_ids()
        assert not [p for p in tmp_path.rglob("*") if p.name.endswith((".tmp", ".undo"))]
        with open_dataset(path) as ds:
            assert ds.verify().ok, ds.verify().problems
            done = [i.episode_id for i in ds.episodes]
            for info in ds.episodes:
                if info.metadata.status == "salvaged":
                    salvaged_before.add(info.episode_id)
                    _check_prefix(info.episode_id, ds.load_episode(info.episode_id), images)


def test_mcap_episode_files_without_steps_are_removed_and_unreadable_ones_kept(
    tmp_path: Path,
) -> None:
    path = tmp_path / "ds"
    with open_writer(path, TASK, backend="mcap") as w:
        ep = w.begin_episode(episode(1, False).metadata, np.zeros(4))
        ep.step(np.zeros(2), np.ones(4), 1.0, 1.0, False, False)
        # Killed here, its file holds the start marker only: written at once, so the next
        # writer can tell it is demokit's.
        left = (path / "episodes" / "ep-000001.mcap").read_bytes()
        assert left
        ep.discard()
    (path / "episodes" / "ep-000001.mcap").write_bytes(left)  # what such a kill leaves
    (path / "episodes" / "ep-000002.mcap").write_bytes(b"not an episode file")
    (path / "episodes" / "ep-000003.mcap").touch()  # nothing says whose: kept
    (path / "episodes" / "ep-000004.mcap").write_bytes(left)  # names ep-000001: not its own
    with open_writer(path, TASK, backend="mcap") as w:
        outcomes = {r.location: (r.outcome, r.message) for r in w.recovered}
    assert outcomes["ep-000001.mcap"] == ("dropped", "episode file without steps: removed")
    assert outcomes["ep-000002.mcap"][0] == "dropped"
    assert "moved to ep-000002.mcap.broken" in outcomes["ep-000002.mcap"][1]
    assert "ep-000003.mcap" not in outcomes
    names = sorted(p.name for p in (path / "episodes").iterdir())
    assert names == ["ep-000002.mcap.broken", "ep-000003.mcap", "ep-000004.mcap.broken"]
