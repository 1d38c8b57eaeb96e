"""The timeline of ``demokit browse`` episode pages: data, sprites, and the cursor in Chromium."""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from demokit.datasets import Episode, EpisodeMetadata, open_dataset, open_writer
from demokit.viewer.browse import BrowseConfig, browse
from demokit.viewer.timeline import exact_values, frame_plan, nearest
from tests.viewer.chromium import Chromium, start_or_skip

MC = "demokit/MountainCarRR-v0"


@pytest.fixture(scope="module")
def chromium() -> Iterator[Chromium]:
    browser = start_or_skip()
    yield browser
    browser.close()


def _episode_data(page: Path) -> dict[str, Any]:
    text = page.read_text()
    m = re.search(r"window\.DEMOKIT_EPISODE = (\{.*?\});</script>", text)
    assert m is not None
    return dict(json.loads(m.group(1)))


@pytest.mark.parametrize("length", [0, 1, 5, 31, 32, 200, 1001])
@pytest.mark.parametrize("frames", [1, 2, 7, 32])
def test_frame_plan_keeps_at_most_n_with_both_ends(length: int, frames: int) -> None:
    kept = frame_plan(length, frames)
    assert 1 <= len(kept) <= frames and kept[0] == 0 and kept == sorted(set(kept))
    assert kept[-1] == (length if frames > 1 else 0)
    for t in range(length + 1):
        best = min(kept, key=lambda k: (abs(k - t), k))
        assert nearest(kept, t) == best
    assert frame_plan(length, 0) == []


def test_exact_values_read_back_as_stored() -> None:
    f32 = np.array([0.1, -1 / 3, 1e-30, 3.4e38], np.float32)
    got = exact_values(f32)
    assert np.array_equal(np.array(got, np.float32), f32)
    assert json.dumps(got[0]) == "0.1"  # the float32's shortest form, not its double's
    f64 = np.array([0.1 + 0.2, -np.pi])
    assert exact_values(f64) == f64.tolist()
    assert exact_values(np.array([True, False])) == [1, 0]
    assert exact_values(np.array([1.0, np.nan, np.inf])) == [1.0, None, None]


def _readout(chromium: Chromium, key: str) -> str:
    return str(chromium.evaluate(f"document.querySelector('td[data-key=\"{key}\"]').textContent"))


def _cursor(chromium: Chromium) -> int:
    return int(chromium.evaluate("Number(document.getElementById('cursor').value)"))


def _slide(chromium: Chromium, t: int) -> None:
    chromium.evaluate(
        f"(() => {{ const s = document.getElementById('cursor'); s.value = '{t}';"
        "s.dispatchEvent(new Event('input')); })()"
    )


def _key(chromium: Chromium, key: str, code: int) -> None:
    for kind in ("keyDown", "keyUp"):
        chromium.call(
            "Input.dispatchKeyEvent", type=kind, key=key, code=key, windowsVirtualKeyCode=code
        )


def _frame_state(chromium: Chromium) -> tuple[int, str]:
    f = "document.getElementById('frame')"
    return int(chromium.evaluate(f"{f}.dataset.frame")), str(
        chromium.evaluate(f"{f}.style.backgroundPosition")
    )


def _sprite_offset(data: dict[str, Any], t: int) -> str:
    j = data["kept"].index(nearest(data["kept"], t))
    cols, w, h = data["sprite"]["columns"], data["sprite"]["width"], data["sprite"]["height"]
    return f"{-(j % cols) * w}px {-(j // cols) * h}px"


def test_cursor_moves_frame_and_readouts_mountaincar(
    mc_dataset: Path, tmp_path: Path, chromium: Chromium
) -> None:
    out = tmp_path / "site"
    browse(BrowseConfig(mc_dataset, out, frames=8))
    with open_dataset(mc_dataset) as ds:
        ep = ds.load_episode(ds.episode_ids[2])
    page = out / "episodes" / f"{ep.episode_id}.html"
    data = _episode_data(page)
    assert data["length"] == ep.length and len(data["kept"]) <= 8
    chromium.open(page.as_uri())
    assert chromium.evaluate("document.getElementById('sprite').naturalWidth") > 0
    assert _frame_state(chromium) == (0, _sprite_offset(data, 0))
    proxy_so_far = np.concatenate([[0.0], np.cumsum(ep.proxy_rewards, dtype=np.float64)])
    true_so_far = np.concatenate([[0.0], np.cumsum(ep.true_rewards, dtype=np.float64)])

    def check(t: int) -> None:
        assert _cursor(chromium) == t and _readout(chromium, "step") == f"{t} of {ep.length}"
        assert _frame_state(chromium) == (nearest(data["kept"], t), _sprite_offset(data, t))
        obs = np.array([float(_readout(chromium, f"observations[{j}]")) for j in range(2)])
        assert np.array_equal(obs.astype(np.float32), ep.observations[t])
        assert float(_readout(chromium, "proxy_so_far")) == proxy_so_far[t]
        assert float(_readout(chromium, "true_so_far")) == true_so_far[t]
        assert float(_readout(chromium, "proxy_rewards")) == ep.proxy_rewards[t]
        assert float(_readout(chromium, "true_rewards")) == ep.true_rewards[t]
        implicit = float(_readout(chromium, "implicit_rewards"))
        assert implicit == ep.true_rewards[t] - ep.proxy_rewards[t]
        action = _readout(chromium, "actions")
        assert action.endswith(f"({int(ep.actions[t])})")  # named: "left (0)"
        position = float(_readout(chromium, "channel:position"))
        assert position == ep.channels["position"][t]

    check(0)
    before = _frame_state(chromium)
    t = ep.length // 2
    _slide(chromium, t)
    check(t)
    assert _frame_state(chromium) != before
    _key(chromium, "ArrowRight", 39)
    check(t + 1)
    _key(chromium, "ArrowLeft", 37)
    _key(chromium, "ArrowLeft", 37)
    check(t - 1)
    _key(chromium, "Home", 36)
    check(0)
    target = ep.length // 3
    x, y = chromium.evaluate(
        "(() => { const r = document.querySelector('#plot-rewards .plot-area')"
        f".getBoundingClientRect(); return [r.left + 64 + {target} / {ep.length} * "
        "(r.width - 76), r.top + 30]; })()"
    )
    chromium.click_at(x, y)
    check(target)
    _key(chromium, "End", 35)
    assert _readout(chromium, "proxy_rewards").startswith("- (after the last step)")
    assert float(_readout(chromium, "proxy_so_far")) == proxy_so_far[-1]
    assert chromium.evaluate("location.hash") == f"#t={ep.length}"
    chromium.open("about:blank")
    chromium.open(page.as_uri() + "#t=5")  # a link to a step
    check(5)
    chromium.call("Runtime.evaluate", expression="0")
    assert chromium.errors == []


def test_pinball_page_shows_stored_frames_and_the_bumper_flag(
    pinball_dataset: Path, tmp_path: Path, chromium: Chromium
) -> None:
    from PIL import Image

    from demokit.views.frames import ViewCanvas

    out = tmp_path / "site"
    browse(BrowseConfig(pinball_dataset, out, frames=5))
    with open_dataset(pinball_dataset) as ds:
        ep = ds.load_episode("ep-000000")
    page = out / "episodes" / "ep-000000.html"
    data = _episode_data(page)
    ids = [p["id"] for p in data["plots"]]
    assert "observations" not in ids  # frames are not a vector
    assert ids[:3] == ["rewards", "returns", "channel-bumper"]  # the flag beside the rewards
    bumper = data["plots"][2]
    assert (
        bumper["bool"]
        and bumper["series"][0]["values"] == ep.channels["bumper"].astype(int).tolist()
    )
    # each cell of the sheet is the stored frame it names, drawn as replay draws it
    sheet = np.asarray(Image.open(out / "episodes" / data["sprite"]["src"]).convert("RGB"))
    s = data["sprite"]
    canvas = ViewCanvas(ep.metadata.task_id, ep.observations.shape[1:], 0.5)
    cells = []
    for j in range(len(data["kept"])):
        r, c = divmod(j, s["columns"])
        cell = sheet[r * s["height"] : (r + 1) * s["height"], c * s["width"] : (c + 1) * s["width"]]
        cells.append(cell.astype(float))
    for j, t in enumerate(data["kept"]):
        drawn = canvas.rgb(None, ep.observations[t]).astype(float)
        other = canvas.rgb(None, ep.observations[(t + 1) % len(ep.observations)]).astype(float)
        same = np.corrcoef(cells[j].ravel(), drawn.ravel())[0, 1]
        assert same > np.corrcoef(cells[j].ravel(), other.ravel())[0, 1] + 0.3  # lossy JPEG
    chromium.open(page.as_uri())
    seen = set()
    for t in range(ep.length + 1):
        if t:
            _key(chromium, "ArrowRight", 39)
        assert _cursor(chromium) == t
        frame, offset = _frame_state(chromium)
        assert frame == nearest(data["kept"], t) and offset == _sprite_offset(data, t)
        seen.add(offset)
        if t < ep.length:
            flag = _readout(chromium, "channel:bumper")
            assert flag == str(int(ep.channels["bumper"][t]))
            assert float(_readout(chromium, "true_rewards")) == ep.true_rewards[t]
            assert float(_readout(chromium, "channel:score_delta")) == ep.channels["score_delta"][t]
    assert len(seen) == len(data["kept"])  # every kept frame was shown
    assert chromium.evaluate("document.querySelectorAll('#plots canvas').length") == len(
        data["plots"]
    )
    chromium.call("Runtime.evaluate", expression="0")
    assert chromium.errors == []


def test_hopper_frames_are_rendered_and_every_value_is_there(
    hopper_dataset: Path, tmp_path: Path
) -> None:
    out = tmp_path / "site"
    res = browse(BrowseConfig(hopper_dataset, out, frames=4))
    assert res.previews == res.episodes == 2
    with open_dataset(hopper_dataset) as ds:
        ep = ds.load_episode(ds.episode_ids[0])
    data = _episode_data(out / "episodes" / f"{ep.episode_id}.html")
    series = {s["key"]: s for p in data["plots"] for s in p["series"]}
    obs = np.array([series[f"observations[{j}]"]["values"] for j in range(11)]).T
    assert np.array_equal(obs, ep.observations)
    acts = np.array([series[f"actions[{j}]"]["values"] for j in range(3)], np.float32).T
    assert np.array_equal(acts, ep.actions)
    assert {k for k in series if k.startswith("channel:")} == {f"channel:{c}" for c in ep.channels}
    assert [p["id"] for p in data["plots"]][:3] == ["rewards", "returns", "observations"]
    assert data["action_index"] and data["action_names"][0]
    from PIL import Image

    with Image.open(out / "episodes" / data["sprite"]["src"]) as im:
        s = data["sprite"]
        assert im.width == s["columns"] * s["width"] and im.height >= s["height"]
        assert np.asarray(im).std() > 5  # something was drawn


def test_dataset_strings_never_run_as_script(tmp_path: Path, chromium: Chromium) -> None:
    hostile_id = "<img src=x onerror=window.PWNED=1>"
    operator = "</script><script>window.PWNED=2</script><!--"
    channel = "</script><img src=x onerror=window.PWNED=3>"
    path = tmp_path / "evil"
    n = 6
    with open_writer(path, MC) as w:
        w.add_episode(
            Episode(
                observations=np.zeros((n + 1, 2), np.float32),
                actions=np.ones(n, np.int64),
                proxy_rewards=np.full(n, -1.0),
                true_rewards=np.full(n, -1.0),
                terminated=np.zeros(n, bool),
                truncated=np.eye(n, dtype=bool)[-1],
                timestamps=np.arange(n) / 30.0,
                metadata=EpisodeMetadata(
                    hostile_id, MC, operator=operator, source="<b onmouseover=x>"
                ),
                channels={channel: np.arange(n, dtype=np.float64)},
            )
        )
    out = tmp_path / "site"
    browse(BrowseConfig(path, out, frames=2))
    pages = list((out / "episodes").glob("*.html"))
    assert len(pages) == 1
    for url in ((out / "index.html").as_uri(), pages[0].as_uri()):
        chromium.open(url)
        assert chromium.evaluate("window.PWNED === undefined")
        assert chromium.evaluate("document.querySelectorAll('img[src=x], b').length") == 0
    assert chromium.evaluate("document.querySelector('h1').textContent") == hostile_id
    assert operator in chromium.evaluate("document.body.textContent")
    titles = chromium.evaluate(
        "[...document.querySelectorAll('.plot-title')].map(t => t.firstChild.textContent)"
    )
    assert f"channel {channel}" in titles
    _slide(chromium, 3)
    assert _readout(chromium, f"channel:{channel}") == "3"


def test_short_episodes_and_undrawable_frames(
    hopper_dataset: Path, tmp_path: Path, chromium: Chromium
) -> None:
    path = tmp_path / "odd.h5"
    with open_dataset(hopper_dataset) as ds:
        ep = ds.load_episode(ds.episode_ids[0])
        task = ds.task_id
    channels = {k: v for k, v in ep.channels.items() if k != "x_position"}
    blind = Episode(
        ep.observations, ep.actions, ep.proxy_rewards, ep.true_rewards, ep.terminated,
        ep.truncated, ep.timestamps, _meta(ep.metadata, "blind"), channels,
    )  # fmt: skip
    empty = Episode(
        ep.observations[:1], ep.actions[:0], ep.proxy_rewards[:0], ep.true_rewards[:0],
        ep.terminated[:0], ep.truncated[:0], ep.timestamps[:0],
        _meta(ep.metadata, "empty", ep.metadata.seed), {k: v[:0] for k, v in channels.items()},
    )  # fmt: skip
    with open_writer(path, task) as w:
        w.add_episode(blind)
        w.add_episode(empty)
    out = tmp_path / "site"
    res = browse(BrowseConfig(path, out))
    # neither stores x_position: the empty one is re-simulated from its seed, blind has none
    assert res.unreadable == () and res.previews == 1
    page = out / "episodes" / "blind.html"
    data = _episode_data(page)
    assert data["kept"] == [] and "x_position" in data["frames_problem"]
    chromium.open(page.as_uri())
    assert "cannot be drawn" in chromium.evaluate(
        "document.getElementById('no-frames').textContent"
    )
    _slide(chromium, 4)
    assert float(_readout(chromium, "true_rewards")) == ep.true_rewards[4]
    chromium.open((out / "episodes" / "empty.html").as_uri())
    assert _readout(chromium, "step") == "0 of 0"
    assert _readout(chromium, "proxy_rewards") == "- (after the last step)"
    assert _frame_state(chromium)[0] == 0
    _key(chromium, "ArrowRight", 39)
    assert _cursor(chromium) == 0
    chromium.call("Runtime.evaluate", expression="0")
    assert chromium.errors == []


def _meta(meta: EpisodeMetadata, episode_id: str, seed: int | None = None) -> EpisodeMetadata:
    import dataclasses

    return dataclasses.replace(meta, episode_id=episode_id, seed=seed)
