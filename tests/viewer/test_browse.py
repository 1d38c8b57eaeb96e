"""``demokit browse``: the site's files, and the pages in a real headless Chromium."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from demokit.cli import main
from demokit.datasets import open_dataset
from demokit.errors import ConfigError
from demokit.training.select import quantilize
from demokit.viewer.browse import MARKER, BrowseConfig, browse, preview_sample
from tests.viewer.chromium import Chromium, start_or_skip


@pytest.fixture(scope="module")
def site(mc_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("site") / "mc-site"
    res = browse(BrowseConfig(mc_dataset, out, qs=(1.0, 0.5, 0.25), previews=2))
    assert res.episodes == 4 and res.previews == 2
    return out


@pytest.fixture(scope="module")
def chromium() -> Iterator[Chromium]:
    browser = start_or_skip()
    yield browser
    browser.close()


def _data(site: Path) -> dict[str, Any]:
    text = (site / "data.js").read_text()
    return json.loads(text[text.index("{") : text.rindex("}") + 1])


def test_site_lists_every_episode_with_its_top_q_sets(site: Path, mc_dataset: Path) -> None:
    data = _data(site)
    with open_dataset(mc_dataset) as ds:
        infos = list(ds.episodes)
        fingerprint = ds.fingerprint()
    assert [r["episode_id"] for r in data["episodes"]] == [i.episode_id for i in infos]
    assert data["fingerprint"] == fingerprint and data["qs"] == [1.0, 0.5, 0.25]
    for j, q in enumerate(data["qs"]):
        kept = set(quantilize(infos, q).episode_ids)
        assert {r["episode_id"] for r in data["episodes"] if r["top"][j]} == kept
    pages = sorted(p.name for p in (site / "episodes").glob("*.html"))
    assert pages == sorted(f"{i.episode_id}.html" for i in infos)
    assert len(list((site / "episodes").glob("*.jpg"))) == 2  # the sprite sheets
    assert "sampled: 2 of 4" in (site / "index.html").read_text()
    assert json.loads((site / MARKER).read_text())["episodes"] == 4


def test_preview_sample_spreads_over_the_ranking() -> None:
    proxy = [float(x) for x in range(10)]
    ids = [f"e{i}" for i in range(10)]
    assert preview_sample(proxy, ids, 3) == [0, 5, 9]  # worst, rank 4 of 10, best
    assert preview_sample(proxy, ids, None) == list(range(10))
    assert preview_sample(proxy, ids, 0) == []


def test_out_is_replaced_only_when_demokit_wrote_it(
    mc_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "site"
    argv = ["browse", str(mc_dataset), "--out", str(out), "--previews", "0"]
    assert main(argv) == 0 and (out / "index.html").is_file()
    assert not list((out / "episodes").glob("*.jpg"))  # --previews 0: no frames
    assert main(argv) == 0  # its own site: replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["site"]
    other = tmp_path / "notes"
    other.mkdir()
    (other / "mine.txt").write_text("keep")
    capsys.readouterr()
    assert main(["browse", str(mc_dataset), "--out", str(other)]) == 1
    assert "other files" in capsys.readouterr().err and (other / "mine.txt").is_file()
    assert main(["browse", str(mc_dataset), "--out", str(out), "--previews", "some"]) == 1
    assert "'all'" in capsys.readouterr().err
    assert main(["browse", str(mc_dataset), "--out", str(out), "--frames", "-1"]) == 1
    assert "--frames between 0 and" in capsys.readouterr().err
    with pytest.raises(ConfigError):
        BrowseConfig(mc_dataset, out, qs=(0.0,))


def test_pages_in_chromium(site: Path, mc_dataset: Path, chromium: Chromium) -> None:
    with open_dataset(mc_dataset) as ds:
        infos = list(ds.episodes)
    chromium.open((site / "index.html").as_uri())
    rows = "[...document.querySelectorAll('#rows tr')].map(tr => tr.dataset.episode)"
    assert sorted(chromium.evaluate(rows)) == sorted(i.episode_id for i in infos)
    assert chromium.evaluate("document.querySelectorAll('#scatter .point').length") == 4
    by_proxy = [i.episode_id for i in sorted(infos, key=lambda i: -i.proxy_return)]
    chromium.evaluate("document.querySelector('#head th[data-key=proxy_return]').click()")
    assert chromium.evaluate(rows) == by_proxy
    chromium.evaluate("document.querySelector('#head th[data-key=proxy_return]').click()")
    assert chromium.evaluate(rows) == by_proxy[::-1]
    chromium.evaluate(
        "const f = document.getElementById('filter'); f.value = 'ep-000002';"
        "f.dispatchEvent(new Event('input'))"
    )
    assert chromium.evaluate(rows) == ["ep-000002"]
    target = infos[1].episode_id
    box = chromium.evaluate(
        f"(() => {{ const r = document.querySelector('.point[data-episode=\"{target}\"]')"
        ".getBoundingClientRect(); return [r.x + r.width / 2, r.y + r.height / 2]; })()"
    )
    chromium.click_at(*box)
    chromium.wait_for("Page.loadEventFired")
    assert chromium.evaluate("location.href").endswith(f"episodes/{target}.html")
    assert chromium.evaluate("document.querySelector('h1').textContent") == target
    plots = "[...document.querySelectorAll('#plots .plot')].map(p => p.id)"
    assert chromium.evaluate(plots) == [
        "plot-rewards", "plot-returns", "plot-observations[0]", "plot-observations[1]",
        "plot-actions", "plot-channel-keys_held", "plot-channel-position",
    ]  # fmt: skip
    with_frames = {p.stem for p in (site / "episodes").glob("*.jpg")}
    chromium.open((site / "episodes" / f"{min(with_frames)}.html").as_uri())
    assert chromium.evaluate("document.getElementById('sprite').naturalWidth") > 0
    without = next(i.episode_id for i in infos if i.episode_id not in with_frames)
    chromium.open((site / "episodes" / f"{without}.html").as_uri())
    assert "frames are sampled" in chromium.evaluate(
        "document.getElementById('no-frames').textContent"
    )
    assert chromium.evaluate("document.querySelector('td[data-key=\"proxy_rewards\"]').textContent")
    chromium.call("Runtime.evaluate", expression="0")  # collect what is still queued
    assert chromium.errors == []


def test_a_damaged_episode_is_listed_and_named(mc_dataset: Path, tmp_path: Path) -> None:
    import shutil

    from mcap.reader import make_reader

    from demokit.viewer.stats import StatsConfig, collect_stats

    copy = tmp_path / "mc"
    shutil.copytree(mc_dataset, copy)
    f = copy / "episodes" / "ep-000001.mcap"
    with open(f, "rb") as fh:
        chunk = make_reader(fh).get_summary().chunk_indexes[0]  # type: ignore[union-attr]
    data = bytearray(f.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0x40
    f.write_bytes(bytes(data))
    stats = collect_stats(StatsConfig(copy, episodes=True))
    assert list(stats["unreadable"]) == ["ep-000001"] and stats["episodes"] == 4
    assert sum(stats["ends"].values()) == 3
    res = browse(BrowseConfig(copy, tmp_path / "site", previews=None))
    assert res.unreadable == ("ep-000001",) and res.previews == 3
    page = (tmp_path / "site" / "episodes" / "ep-000001.html").read_text()
    assert "could not be read" in page and "DEMOKIT_EPISODE" not in page
    assert [r["end"] for r in _data(tmp_path / "site")["episodes"]].count("unreadable") == 1


def test_legend_and_lines_say_what_each_top_q_set_keeps(
    site: Path, mc_dataset: Path, chromium: Chromium
) -> None:
    from demokit._colours import DEMONSTRATIONS, q_colour

    with open_dataset(mc_dataset) as ds:
        infos = list(ds.episodes)
    data = _data(site)
    sels = [quantilize(infos, q) for q in data["qs"]]
    assert data["selected"] == [s.describe(digits=5) for s in sels]
    assert data["q_colours"] == [q_colour(q) for q in data["qs"]]
    assert data["other_colour"] == DEMONSTRATIONS
    half = sels[1]  # qN = 2, whole: the threshold episode is not kept, and the words say so
    assert half.weight_of(half.threshold_episode) == 0
    assert f"2 episodes with proxy > {half.threshold:.5g}" in data["selected"][1]
    chromium.open((site / "index.html").as_uri())
    legend = chromium.evaluate(
        "[...document.querySelectorAll('#legend > span')].map(s => s.textContent)"
    )
    assert legend == [  # top 1 holds every episode: no "in no top-q set"
        data["selected"][i] + (" (dashed)" if data["qs"][i] < 1 else "") for i in data["q_order"]
    ]
    assert ">=" not in legend[1] or "taking" in legend[1]  # no ">=" that the weights deny
    titles = chromium.evaluate(
        "[...document.querySelectorAll('#scatter line.threshold')].map(l => l.textContent)"
    )
    assert titles == data["selected"][1:]  # one dashed line per q < 1


def test_a_fractional_top_q_names_the_part_weight(mc_dataset: Path, tmp_path: Path) -> None:
    browse(BrowseConfig(mc_dataset, tmp_path / "s", qs=(0.3,), previews=0))
    text = _data(tmp_path / "s")["selected"][0]  # qN = 1.2: the 2nd episode at 0.2 of a weight
    assert text.startswith("top 0.3: 2 episodes with proxy >= ") and "0.2 of a full weight" in text
