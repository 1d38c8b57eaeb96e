"""One colour per method in stats --plot, browse and the report, readable by colour-blind people.

The colour-blindness check simulates protanopia, deuteranopia and tritanopia
with the matrices of Machado, Oliveira and Fernandes (2009, severity 1, applied
to linear RGB) and measures CIEDE2000 differences in CIELAB (D65). Thresholds:
a difference of about 2 is just noticeable side by side; methods told apart by
colour alone (the optimizer, the proxy optimum, the demonstrations and each
quantilizer) must differ by at least 15 under every kind of vision, and
neighbouring leniencies of the usual ladder (1, 0.5, 0.25, 0.1, 0.05, 0.01),
which the ramp's order and the legend also tell apart, by at least 7; the
ramp's lightness must fall with q under every kind of vision, so its order
reads without hue.
"""

from __future__ import annotations

import itertools
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from demokit._colours import DEMONSTRATIONS, OPTIMIZER, REFERENCE, method_colour, q_colour
from demokit.report import ReportConfig, report
from demokit.training.sweep import SweepConfig, write_results
from demokit.viewer.browse import BrowseConfig, browse
from demokit.viewer.stats import StatsConfig, collect_stats
from tests.report.test_report import synthetic_rows
from tests.training.test_sweep import TASK, make_mc_dataset

SIMULATE = {
    "normal": np.eye(3),
    "protanopia": np.array(
        [[0.152286, 1.052583, -0.204868], [0.114503, 0.786281, 0.099216],
         [-0.003882, -0.048116, 1.051998]]
    ),
    "deuteranopia": np.array(
        [[0.367322, 0.860646, -0.227968], [0.280085, 0.672501, 0.047413],
         [-0.011820, 0.042940, 0.968881]]
    ),
    "tritanopia": np.array(
        [[1.255528, -0.076749, -0.178779], [-0.078411, 0.930809, 0.147602],
         [0.004733, 0.691367, 0.303900]]
    ),
}  # fmt: skip
LADDER = (1.0, 0.5, 0.25, 0.1, 0.05, 0.01)


def lab(colour: str, vision: str = "normal") -> tuple[float, float, float]:
    """CIELAB (D65) of an sRGB hex colour as seen with ``vision``."""
    c = np.array([int(colour[i : i + 2], 16) / 255 for i in (1, 3, 5)])
    linear = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    linear = np.clip(SIMULATE[vision] @ linear, 0.0, 1.0)
    xyz = np.array(
        [[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750],
         [0.0193339, 0.1191920, 0.9503041]]
    ) @ linear / np.array([0.95047, 1.0, 1.08883])  # fmt: skip
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return (116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2]))


def ciede2000(one: tuple[float, float, float], two: tuple[float, float, float]) -> float:
    """The CIEDE2000 colour difference (Sharma, Wu and Dalal 2005)."""
    (l1, a1, b1), (l2, a2, b2) = one, two
    cbar = (math.hypot(a1, b1) + math.hypot(a2, b2)) / 2
    g = 0.5 * (1 - math.sqrt(cbar**7 / (cbar**7 + 25**7)))
    a1p, a2p = (1 + g) * a1, (1 + g) * a2
    c1, c2 = math.hypot(a1p, b1), math.hypot(a2p, b2)
    h1 = math.degrees(math.atan2(b1, a1p)) % 360
    h2 = math.degrees(math.atan2(b2, a2p)) % 360
    dh = 0.0 if c1 * c2 == 0 else (h2 - h1 + 180) % 360 - 180
    dhh = 2 * math.sqrt(c1 * c2) * math.sin(math.radians(dh / 2))
    lbar, cbarp = (l1 + l2) / 2, (c1 + c2) / 2
    if c1 * c2 == 0:
        hbar = h1 + h2
    elif abs(h1 - h2) <= 180:
        hbar = (h1 + h2) / 2
    else:
        hbar = (h1 + h2 + 360) / 2 if h1 + h2 < 360 else (h1 + h2 - 360) / 2
    t = (
        1
        - 0.17 * math.cos(math.radians(hbar - 30))
        + 0.24 * math.cos(math.radians(2 * hbar))
        + 0.32 * math.cos(math.radians(3 * hbar + 6))
        - 0.20 * math.cos(math.radians(4 * hbar - 63))
    )
    rc = 2 * math.sqrt(cbarp**7 / (cbarp**7 + 25**7))
    rt = -math.sin(math.radians(60 * math.exp(-(((hbar - 275) / 25) ** 2)))) * rc
    sl = 1 + 0.015 * (lbar - 50) ** 2 / math.sqrt(20 + (lbar - 50) ** 2)
    sc, sh = 1 + 0.045 * cbarp, 1 + 0.015 * cbarp * t
    dl, dc = (l2 - l1) / sl, (c2 - c1) / sc
    return math.sqrt(dl**2 + dc**2 + (dhh / sh) ** 2 + rt * dc * (dhh / sh))


@pytest.mark.parametrize(
    ("one", "two", "expected"),
    [  # pairs of Sharma, Wu and Dalal's published test data
        ((50, 2.6772, -79.7751), (50, 0, -82.7485), 2.0425),
        ((50, 0, 0), (50, -1, 2), 2.3669),
        ((50, 2.49, -0.001), (50, -2.49, 0.0009), 7.1792),
        ((50, 2.5, 0), (73, 25, -18), 27.1492),
        ((50, 2.5, 0), (56, -27, -3), 31.9030),
        ((50, 2.5, 0), (50, 0, -2.5), 4.3065),
    ],
)
def test_the_colour_difference_formula_matches_its_published_test_data(
    one: tuple[float, float, float], two: tuple[float, float, float], expected: float
) -> None:
    assert ciede2000(one, two) == pytest.approx(expected, abs=1e-4)


def test_the_palette_is_told_apart_under_colour_blindness() -> None:
    methods = {f"q={q:g}": method_colour("quantilizer", q) for q in LADDER}
    methods |= {"optimizer": OPTIMIZER, "proxy optimum": REFERENCE, "demos": DEMONSTRATIONS}
    for vision in SIMULATE:
        seen = {name: lab(colour, vision) for name, colour in methods.items()}
        for a, b in itertools.combinations(methods, 2):
            ramp = a.startswith("q=") and b.startswith("q=")
            if not ramp:
                assert ciede2000(seen[a], seen[b]) >= 15, (vision, a, b)
        for high, low in itertools.pairwise(LADDER):
            one, two = seen[f"q={high:g}"], seen[f"q={low:g}"]
            assert ciede2000(one, two) >= 7 and one[0] > two[0], (vision, high, low)


def test_a_colour_belongs_to_the_method_not_its_place() -> None:
    assert method_colour("quantilizer", 1.0) == method_colour("quantilizer") == q_colour(1)
    assert len({method_colour("quantilizer", q) for q in LADDER}) == len(LADDER)
    assert method_colour("sarsa") == method_colour("ppo") == OPTIMIZER
    assert method_colour("optimum") == REFERENCE
    assert method_colour("demonstrations") == DEMONSTRATIONS


def _pixels(path: Path) -> set[tuple[int, int, int]]:
    from PIL import Image

    with Image.open(path) as im:
        rgb = np.asarray(im.convert("RGB")).reshape(-1, 3)
    return {(int(r), int(g), int(b)) for r, g, b in np.unique(rgb, axis=0)}


def _rgb(colour: str) -> tuple[int, int, int]:
    return (int(colour[1:3], 16), int(colour[3:5], 16), int(colour[5:7], 16))


def test_stats_browse_and_the_report_give_a_method_one_colour(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    dataset = make_mc_dataset(tmp_path / "demos", 12, seed=4)
    cfg = SweepConfig(dataset=dataset, qs=(1.0, 0.1), seeds=3, out=tmp_path / "sweep")
    write_results(cfg, TASK, "f" * 16, synthetic_rows(np.random.default_rng(1)))
    rep = report(ReportConfig(results=tmp_path / "sweep", out=tmp_path / "rep"))
    page = rep.files["html"].read_text()
    swatches = dict(
        (label, colour)
        for colour, label in re.findall(r"background:(#[0-9a-f]{6})'></span>([^<]+)</td>", page)
    )
    assert swatches == {
        "imitation": q_colour(1.0),
        "0.1-quantilizer": q_colour(0.1),
        "SARSA": OPTIMIZER,
    }
    site = tmp_path / "site"
    browse(BrowseConfig(dataset, site, qs=(1.0, 0.1), previews=0))
    text = (site / "data.js").read_text()
    data = json.loads(text[text.index("{") : text.rindex("}") + 1])
    assert data["q_colours"] == [q_colour(1.0), q_colour(0.1)]
    assert data["other_colour"] == DEMONSTRATIONS
    plot = tmp_path / "stats.png"
    collect_stats(StatsConfig(dataset, qs=(1.0, 0.1), plot=plot))
    for png in (plot, rep.files["demonstrations"]):  # the 0.1 threshold line, the points
        assert {_rgb(q_colour(0.1)), _rgb(DEMONSTRATIONS)} <= _pixels(png), png
    comparison = _pixels(rep.files["comparison"])
    assert {_rgb(method_colour(s.method, s.q)) for s in rep.summaries} <= comparison


def test_the_bumper_gap_outline_stands_out_of_the_ball_maps_colour_map() -> None:
    matplotlib = pytest.importorskip("matplotlib")
    from matplotlib.colors import to_hex

    from demokit._colours import BUMPER_GAP

    magma = [to_hex(matplotlib.colormaps["magma"](i / 50)) for i in range(51)]
    for vision in SIMULATE:
        gap = lab(BUMPER_GAP, vision)
        assert min(ciede2000(gap, lab(c, vision)) for c in magma) >= 15, vision
