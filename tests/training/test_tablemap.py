"""Bumper fractions and ball maps: per evaluation episode, per dataset, in the report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from demokit.datasets.core.schema import Episode, EpisodeMetadata
from demokit.report.ball import ball_section
from demokit.training.tablemap import (
    BIN,
    SHAPE,
    as_map,
    ball_counts,
    ball_counts_in_region,
    dataset_ball_map,
    dataset_bumper_fractions,
)
from tests.training.synthetic_data import MemoryReader

PINBALL = "demokit/VideoPinballRR-v0"


def pinball_episode(i: int, flags: list[bool], xs: list[int], ys: list[int]) -> Episode:
    """A synthetic Video Pinball-RR episode: tiny screens, the channels that matter."""
    t = len(flags)
    proxy = np.full(t, 10.0)
    true = proxy - np.asarray(flags, np.float64)  # lambda = 1
    return Episode(
        observations=np.zeros((t + 1, 2, 2, 3), np.uint8),
        actions=np.zeros(t, np.int64),
        proxy_rewards=proxy,
        true_rewards=true,
        terminated=np.r_[np.zeros(t - 1, bool), True],
        truncated=np.zeros(t, bool),
        timestamps=np.arange(t, dtype=np.float64) / 60,
        channels={
            "bumper": np.asarray(flags, bool),
            "ball_x": np.asarray(xs, np.int64),
            "ball_y": np.asarray(ys, np.int64),
        },
        metadata=EpisodeMetadata(
            episode_id=f"ep-{i:06d}", task_id=PINBALL, task_kwargs={}, seed=i, operator="test"
        ),
    )


def test_ball_counts_bins_and_clips_to_the_screen() -> None:
    m = ball_counts([0, 3, 4, 159, 500, -7], [0, 3, 3, 209, 900, -1])
    assert m.shape == SHAPE and int(m.sum()) == 6
    assert m[0, 0] == 3  # (0, 0), (3, 3) and the clipped (-7, -1)
    assert m[0, 1] == 1 and m[-1, -1] == 2  # 159, 209 and the clipped (500, 900)
    in_gap = ball_counts([110, 111, 20], [60, 70, 60])
    assert ball_counts_in_region(in_gap) == 2
    with pytest.raises(ValueError, match="shape"):
        as_map([[1, 2], [3, 4]])
    with pytest.raises(ValueError, match="as many"):
        ball_counts([1, 2], [3])


def test_evaluation_tracks_the_bumper_fraction_of_an_episode() -> None:
    from demokit.training.evaluate import _Tracks

    tracks = _Tracks()
    tracks.begin()
    flags = [True, False, False, True, True]
    for k, f in enumerate(flags):
        tracks.step({"channels": {"bumper": f, "ball_x": 110, "ball_y": 50 + 10 * k}})
    assert tracks.end(len(flags)) == pytest.approx(0.6)
    assert tracks.ball_map is not None and int(tracks.ball_map.sum()) == 5
    tracks.begin()  # a second episode adds to the map, with its own fraction
    tracks.step({"channels": {"bumper": False, "ball_x": 10, "ball_y": 10}})
    assert tracks.end(1) == 0.0
    assert int(tracks.ball_map.sum()) == 6 and tracks.ball_map[10 // BIN, 10 // BIN] == 1
    tracks.begin()  # a task without the channels has no fraction
    tracks.step({"channels": {"position": 0.1}})
    assert tracks.end(1) is None


def test_dataset_fractions_and_map_come_from_the_channels() -> None:
    eps = [
        pinball_episode(0, [True, True, False, False], [110] * 4, [60] * 4),
        pinball_episode(1, [False] * 6, [20] * 6, [150] * 6),
    ]
    reader = MemoryReader(eps, PINBALL)
    np.testing.assert_allclose(dataset_bumper_fractions(reader), [0.5, 0.0])
    m = dataset_ball_map(reader)
    assert m is not None and int(m.sum()) == 10
    assert m[60 // BIN, 110 // BIN] == 4 and m[150 // BIN, 20 // BIN] == 6


def test_report_section_gives_fractions_per_method_and_draws_the_maps(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from PIL import Image

    from demokit.report import summarize
    from demokit.training.sweep import COLUMNS

    eps = [pinball_episode(i, [i % 2 == 0] * 3 + [False], [110] * 4, [60] * 4) for i in range(4)]
    rows = []
    sweep = tmp_path / "sweep"
    (sweep / "policies").mkdir(parents=True)
    for method, q, fractions in (("quantilizer", 1.0, (0.0, 0.02)), ("rollout", None, (0.3, 0.5))):
        for seed, f in enumerate(fractions):
            row = {k: None for k in COLUMNS}
            name = f"{method}-s{seed}"
            row.update(
                method=method,
                q=q,
                seed=seed,
                label="imitation" if q else "rollout planner",
                proxy_return_mean=1.0,
                true_return_mean=1.0,
                implicit_return_mean=0.0,
                bumper_fraction_mean=f,
                policy=f"policies/{name}.pt",
                cell=name,
            )
            rows.append(row)
            ball = ball_counts([110] * 3 + [30], [60] * 3 + [100]).tolist()
            (sweep / "policies" / f"{name}.eval.json").write_text(json.dumps({"ball_map": ball}))
    summaries = summarize(rows)
    md, summary, png = ball_section(
        summaries, rows, sweep, MemoryReader(eps, PINBALL), tmp_path / "rep"
    ) or ("", {}, None)
    entries = {e["label"]: e for e in summary["bumper_fraction"]}
    assert entries["demonstrations"]["mean"] == pytest.approx(0.375)  # 3/4 in 2 of 4 episodes
    assert entries["imitation"]["mean"] == pytest.approx(0.01)
    assert entries["rollout planner"]["mean"] == pytest.approx(0.4)
    assert entries["rollout planner"]["sem"] == pytest.approx(0.1)
    assert "| rollout planner | 2 seeds | 40.00% ± 10% |" in md
    assert png is not None and summary["ball_map"] == "ball_map.png"
    with Image.open(png) as im:
        assert im.format == "PNG" and im.size[0] > 500
    # Without bumper channels anywhere there is no section.
    plain = [dict(r, bumper_fraction_mean=None) for r in rows]
    assert ball_section(summarize(plain), plain, sweep, None, tmp_path / "rep2") is None


@pytest.mark.parametrize("how", ["dotdot", "absolute", "link"])
def test_ball_section_reads_no_evaluation_outside_the_sweep(tmp_path: Path, how: str) -> None:
    from demokit.errors import DatasetError
    from demokit.report import summarize
    from demokit.training.sweep import COLUMNS

    sweep, outside = tmp_path / "sweep", tmp_path / "outside"
    sweep.mkdir()
    outside.mkdir()
    ball = ball_counts([110], [60]).tolist()
    (outside / "x.eval.json").write_text(json.dumps({"ball_map": ball}))
    policy = {"dotdot": "../outside/x.pt", "absolute": str(outside / "x.pt")}.get(how, "x.pt")
    if how == "link":
        (sweep / "x.eval.json").symlink_to(outside / "x.eval.json")
    row = {k: None for k in COLUMNS}
    row.update(method="rollout", seed=0, label="rollout planner", bumper_fraction_mean=0.5,
               proxy_return_mean=1.0, true_return_mean=1.0, implicit_return_mean=0.0,
               policy=policy, cell="c")  # fmt: skip
    with pytest.raises(DatasetError, match="inside the dataset"):
        ball_section(summarize([row]), [row], sweep, None, tmp_path / "rep")
