"""``demokit stats``: groups, ends and success, top-q table, action and key usage, plot, JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from demokit.cli import main
from demokit.datasets import Episode, EpisodeMetadata, open_dataset, open_writer
from demokit.training.select import quantilize
from demokit.viewer.stats import StatsConfig, collect_stats, format_report

MC = "demokit/MountainCarRR-v0"


def _episode(eid: str, operator: str, length: int, end: str, seed: int, **meta: object) -> Episode:
    rng = np.random.default_rng(seed)
    terminated = np.zeros(length, bool)
    truncated = np.zeros(length, bool)
    if end == "terminated":
        terminated[-1] = True
    elif end == "truncated":
        truncated[-1] = True
    keymap = {"key_order": ["left", "right"]} if operator == "alice" else {}
    keys = rng.integers(0, 4, length)  # bit 0 left, bit 1 right
    channels = {"position": rng.normal(size=length)}
    if keymap:
        channels["keys_held"] = keys
    return Episode(
        observations=rng.normal(size=(length + 1, 2)).astype(np.float32),
        actions=rng.integers(0, 3, length),
        proxy_rewards=rng.normal(size=length),
        true_rewards=-np.ones(length),
        terminated=terminated,
        truncated=truncated,
        timestamps=np.arange(length) / 30.0,
        metadata=EpisodeMetadata(
            eid,
            MC,
            operator=operator,
            source="record",
            achieved_fps=29.0,
            keymap=keymap,
            **meta,  # type: ignore[arg-type]
        ),
        channels=channels,
    )


@pytest.fixture
def mixed(tmp_path: Path) -> tuple[Path, list[Episode]]:
    eps = [
        _episode("ep-0", "alice", 20, "terminated", 0, extra={"agent": "human"}),
        _episode("ep-1", "alice", 30, "truncated", 1, extra={"agent": "human"}),
        _episode("ep-2", "scripted:mc-pump", 25, "terminated", 2, extra={"skill": 0.5}),
        _episode(
            "ep-3",
            "scripted:mc-pump",
            15,
            "none",
            3,
            extra={"skill": 0.9},
            status="ended_by_operator",
        ),
        _episode("ep-4", "scripted:mc-pump", 40, "terminated", 4, extra={"skill": 0.5}),
    ]
    path = tmp_path / "mixed"  # mcap: episodes may differ in channels
    with open_writer(path, MC) as w:
        for e in eps:
            w.add_episode(e)
    return path, eps


def test_groups_ends_success_and_correlation(mixed: tuple[Path, list[Episode]]) -> None:
    path, eps = mixed
    stats = collect_stats(StatsConfig(path, by="operator"))
    assert stats["ends"] == {"terminated": 3, "truncated": 1, "none": 1}
    assert stats["success_on"] == "terminated" and stats["success_rate"] == pytest.approx(0.6)
    rows = {r["operator"]: r for r in stats["groups"]["rows"]}
    assert rows["scripted:mc-pump"]["episodes"] == 3
    assert rows["scripted:mc-pump"]["success_rate"] == pytest.approx(2 / 3)
    assert rows["alice"]["terminated"] == 1 and rows["alice"]["truncated"] == 1
    scripted = eps[2:]
    proxy = [e.proxy_return for e in scripted]
    assert rows["scripted:mc-pump"]["proxy_return_mean"] == pytest.approx(np.mean(proxy))
    true = [e.true_return for e in scripted]
    corr = np.corrcoef(proxy, true)[0, 1]
    assert rows["scripted:mc-pump"]["proxy_true_correlation"] == pytest.approx(corr)
    skills = {
        r["skill"]: r["episodes"]
        for r in collect_stats(StatsConfig(path, by="skill"))["groups"]["rows"]
    }
    assert skills == {"0.5": 2, "0.9": 1, "-": 2}
    status = collect_stats(StatsConfig(path, by="status"))["groups"]["rows"]
    assert [(r["status"], r["episodes"]) for r in status] == [
        ("complete", 4),
        ("ended_by_operator", 1),
    ]


def test_fps_only_from_people(mixed: tuple[Path, list[Episode]]) -> None:
    path, _ = mixed
    stats = collect_stats(StatsConfig(path))
    assert stats["achieved_fps_episodes"] == 2 and stats["achieved_fps"]["mean"] == 29.0


def test_top_q_action_and_key_usage(mixed: tuple[Path, list[Episode]]) -> None:
    path, eps = mixed
    stats = collect_stats(StatsConfig(path, qs=(0.5, 1.0)))
    with open_dataset(path) as ds:
        infos = list(ds.episodes)
    assert [r["q"] for r in stats["top_q"]] == [1.0, 0.5]
    sel = quantilize(infos, 0.5)
    half = stats["top_q"][1]
    assert half["episodes"] == sel.kept == 3 and half["threshold"] == sel.threshold
    assert half["proxy_return_mean"] == pytest.approx(sel.proxy_mean)
    actions = np.concatenate([e.actions for e in eps])
    usage = {r["name"]: r["steps"] for r in stats["actions"]["rows"]}
    assert usage == {n: int(np.sum(actions == i)) for i, n in enumerate(("left", "none", "right"))}
    keys = np.concatenate([e.channels["keys_held"] for e in eps[:2]])
    held = {r["key"]: r["steps"] for r in stats["keys"]["rows"]}
    assert held == {"left": int(np.sum(keys & 1)), "right": int(np.sum(keys >> 1 & 1))}
    assert stats["keys"]["no_key_share"] == pytest.approx(np.mean(keys == 0))


def test_command_text_json_episodes_and_plot(
    mixed: tuple[Path, list[Episode]], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, eps = mixed
    png = tmp_path / "plots" / "returns.png"
    argv = ["stats", str(path), "--by", "operator", "--q", "0.5", "--episodes", "--plot", str(png)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "by operator:" in text and "top q by proxy return" in text and "keys held" in text
    assert all(e.episode_id in text for e in eps) and "ended_by_operator" in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in png.parent.iterdir()] == ["returns.png"]
    assert main([*argv, "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert {"groups", "top_q", "actions", "keys", "episode_rows", "ends"} <= set(data)
    assert [r["episode_id"] for r in data["episode_rows"]] == [e.episode_id for e in eps]
    assert data["episode_rows"][3]["end"] == "none"


def test_scripted_data_prints_no_fps(mc_dataset: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["stats", str(mc_dataset)]) == 0
    assert "(no human recordings)" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["--by", "colour"], "--by one of operator"),
        (["--q", "0"], "0 < q <= 1"),
        (["--plot", "x.svg"], ".png"),
    ],
)
def test_bad_options_are_one_line_errors(
    mixed: tuple[Path, list[Episode]],
    argv: list[str],
    words: str,
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["stats", str(mixed[0]), *argv]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and words in err


def test_top_q_table_says_what_each_selection_keeps(mixed: tuple[Path, list[Episode]]) -> None:
    path, _eps = mixed
    with open_dataset(path) as ds:
        infos = list(ds.episodes)
    qs = (1.0, 0.5, 0.4)  # of 5 episodes
    stats = collect_stats(StatsConfig(path, qs=qs))
    for row, q in zip(stats["top_q"], sorted(qs, reverse=True), strict=True):
        sel = quantilize(infos, q)
        assert row["selected"] == sel.describe(brief=True)
        assert row["description"] == sel.describe()
    text = format_report(stats)
    assert "selected" in text and stats["top_q"][1]["selected"] in text
    whole = quantilize(infos, 0.4)  # qN = 2: the threshold episode gets weight 0
    assert whole.weight_of(whole.threshold_episode) == 0 and whole.n_at_threshold == 1
    assert stats["top_q"][2]["selected"] == f"proxy > {whole.threshold:.6g}"
    assert "0.5 of a full weight" in stats["top_q"][1]["description"]  # qN = 2.5
