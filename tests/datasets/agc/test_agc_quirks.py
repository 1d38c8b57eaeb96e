"""Actions and colours that need care: DOWNFIRE launches, and a shifted colour near two."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from demokit.cli import main
from demokit.datasets import open_dataset
from demokit.datasets.agc import ImportConfig, import_agc
from demokit.datasets.agc.palette import AMBIGUITY_RATIO, PaletteMap
from tests.datasets.agc.conftest import QUIRK_NEAREST, QUIRK_SHIFTED, QUIRK_TRUE, Quirks

pytest.importorskip("ale_py")


def _hex(rgb: tuple[int, int, int]) -> str:
    return "#{:02x}{:02x}{:02x}".format(*rgb)


def test_the_shifted_colour_is_flagged_not_silently_mapped() -> None:
    pm = PaletteMap.for_game("pinball")
    m = pm.match(QUIRK_SHIFTED)
    # The nearest palette colour is the wrong one: no rule on the colour alone
    # can restore it, so the mapping must say it is unsure.
    assert _hex(QUIRK_NEAREST) == f"#{m.ale:06x}" and _hex(QUIRK_TRUE) == f"#{m.runner_up:06x}"
    assert m.runner_up_distance < AMBIGUITY_RATIO * m.distance
    assert m.status == "uncertain"
    frame = np.array([[QUIRK_SHIFTED, (24, 59, 157)]], np.uint8)
    pm.apply(frame)
    assert pm.ambiguous == {int(_hex(QUIRK_SHIFTED)[1:], 16)}
    # A colour near one palette colour only is mapped without a flag.
    assert PaletteMap.for_game("pinball").match((28, 56, 144)).status == "mapped"


def test_unflagged_mappings_are_right_below_the_bound() -> None:
    from demokit.datasets.agc.palette import NTSC_PALETTE

    rng = np.random.default_rng(0)
    pm = PaletteMap()
    pal = NTSC_PALETTE.astype(np.float64)
    gaps = np.sqrt(((pal[:, None] - pal[None]) ** 2).sum(-1))
    np.fill_diagonal(gaps, np.inf)
    wrong = unflagged = 0
    for _ in range(1500):
        t = int(rng.integers(128))
        shift = rng.normal(size=3)
        shift *= rng.uniform(0, 1.2) * gaps[t].min() / np.linalg.norm(shift)
        seen = np.clip(np.rint(pal[t] + shift), 0, 255)
        m = pm.match(seen.astype(int).tolist())
        right = m.ale == int("".join(f"{v:02x}" for v in NTSC_PALETTE[t]), 16)
        wrong += not right
        if m.status == "mapped" and not right:
            unflagged += 1
            # Only a shift of at least 2/3 of the distance to the chosen colour goes unflagged.
            chosen = np.array([(m.ale >> 16) & 255, (m.ale >> 8) & 255, m.ale & 255], float)
            assert np.linalg.norm(seen - pal[t]) >= 2 / 3 * np.linalg.norm(chosen - pal[t]) - 1e-9
    # The sample reaches shifts that fool the nearest colour; most of those are flagged.
    assert wrong > 20 and unflagged < wrong / 2, (wrong, unflagged)


def test_import_keeps_full_ids_maps_by_behaviour_and_reports(
    agc_quirks: Quirks, tmp_path: Path
) -> None:
    from demokit.envs.pinball import FULL_TO_MINIMAL, MINIMAL_ACTIONS

    out = tmp_path / "quirks.h5"
    report = import_agc(ImportConfig(root=agc_quirks.root, out=out, workers=1, batch_size=7))
    assert len(report.imported) == 1
    steps = agc_quirks.actions[:-1]
    with open_dataset(out) as ds:
        ep = ds.load_episode(ds.episode_ids[0])
    np.testing.assert_array_equal(ep.channels["ale_action"], steps)
    fire = list(MINIMAL_ACTIONS).index(1)
    assert (ep.actions[steps == 13] == fire).all() and (steps == 13).sum() >= 4
    np.testing.assert_array_equal(ep.actions, FULL_TO_MINIMAL[steps])
    # The patch takes the nearest colour and the episode names it as uncertain.
    rows, cols = agc_quirks.patch
    assert (ep.observations[:, rows, cols] == QUIRK_NEAREST).all()
    assert ep.metadata.extra["palette_ambiguous"] == [_hex(QUIRK_SHIFTED)]
    # The report counts every full action and flags the colour.
    assert report.action_counts == np.bincount(steps, minlength=18).tolist()
    data = report.to_dict()
    downfire = data["actions"][13]
    assert downfire["name"] == "DOWNFIRE" and downfire["stored_as"] == "FIRE"
    assert downfire["steps"] == int((steps == 13).sum())
    assert data["actions"][6]["stored_as"] == "NOOP"  # UPRIGHT: the game ignores diagonals
    assert abs(sum(a["fraction"] for a in data["actions"]) - 1) < 1e-4
    (colour,) = data["colours"]
    assert colour["screen"] == _hex(QUIRK_SHIFTED) and colour["status"] == "uncertain"
    assert colour["ale"] == _hex(QUIRK_NEAREST) and colour["runner_up"] == _hex(QUIRK_TRUE)
    assert colour["episodes"] == 1
    assert "1 colours flagged" in report.summary()
    assert any("uncertain colour #ecc95a -> #ecc860" in line for line in report.details())


def test_cli_json_and_table_show_actions_and_colours(
    agc_quirks: Quirks, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cli"
    argv = ["import-agc", str(agc_quirks.root), "--out", str(out), "--workers", "1", "--json"]
    assert main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["actions"][13]["steps"] > 0 and data["colours"][0]["screen"] == "#ecc95a"
    out2 = tmp_path / "cli2"
    assert main(["import-agc", str(agc_quirks.root), "--out", str(out2), "--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert "DOWNFIRE -> FIRE" in text and "uncertain colour #ecc95a" in text


def test_a_copy_with_the_old_action_table_is_replaced(agc_quirks: Quirks, tmp_path: Path) -> None:
    from demokit.datasets import open_writer

    out = tmp_path / "old.h5"
    import_agc(ImportConfig(root=agc_quirks.root, out=out, workers=1))
    with open_dataset(out) as ds:
        eid = ds.episode_ids[0]
        ep = ds.load_episode(eid)
    # Rewrite the stored table as an earlier import (DOWNFIRE as DOWN) wrote it.
    old = ep.metadata.extra["full_to_minimal"].copy()
    old[13] = 5
    meta = dataclasses.replace(ep.metadata, extra={**ep.metadata.extra, "full_to_minimal": old})
    with open_writer(out, ep.metadata.task_id) as w:
        w.remove_episodes([eid])
        w.add_episode(dataclasses.replace(ep, metadata=meta))
    again = import_agc(ImportConfig(root=agc_quirks.root, out=out, workers=1))
    assert [r.reason for r in again.imported] == [
        "replaced a copy imported with another full-to-minimal action table"
    ]


def test_each_batch_reports_only_its_own_colours() -> None:
    from PIL import Image

    from demokit.datasets.agc.palette import colour_of

    pm = PaletteMap.for_game("pinball")
    odd = np.full((2, 2, 3), QUIRK_SHIFTED, np.uint8)
    plain = np.zeros((2, 2, 3), np.uint8)
    pm.apply(odd)
    assert pm.take_flagged() == (frozenset(), frozenset({int(_hex(QUIRK_SHIFTED)[1:], 16)}))
    pm.apply(plain)
    pm.apply_image(Image.fromarray(plain))
    assert pm.take_flagged() == (frozenset(), frozenset())
    pm.apply_image(Image.fromarray(odd))  # learnt already: still reported for this frame
    assert pm.take_flagged()[1] == {int(_hex(QUIRK_SHIFTED)[1:], 16)}
    assert colour_of(0xECC95A) == QUIRK_SHIFTED
