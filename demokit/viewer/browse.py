"""``demokit browse``: a static HTML site of a dataset, opened from disk, no server.

The site (``index.html`` and ``episodes/``) has:

- a table of every episode (id, operator, source, status, how it ended,
  length, proxy, true and implicit return, and whether it is in the top q of
  each ``--q``), sortable by any column and filtered by a search box;
- the proxy-vs-true scatter with each top-q threshold as a dashed line; a
  click on a point opens that episode's page;
- one page per episode with its metadata, its proxy, true and implicit return
  over the steps, and an animated preview drawn as the recorder draws the task
  (a GIF of :data:`PREVIEW_FRAMES` frames at most).

Previews are *sampled*: ``--previews N`` (default :data:`DEFAULT_PREVIEWS`)
episodes spread evenly over the proxy ranking, best and worst included, get
one; ``--previews all`` renders every episode. Each page says whether it has a
preview and how to make one.

The site is built in a temporary folder next to ``--out`` and then put in its
place. An existing ``--out`` is replaced only when demokit wrote it (it holds
:data:`MARKER`); any other folder is refused.
"""

from __future__ import annotations

import datetime as _dt
import html
import json
import math
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import fsync_dir
from demokit.errors import ConfigError

#: The file that marks a folder as a site demokit wrote.
MARKER = "demokit-browse.json"
#: Episodes given a preview unless ``--previews`` says otherwise.
DEFAULT_PREVIEWS = 24
#: Most frames of one preview (longer episodes keep every k-th frame).
PREVIEW_FRAMES = 48
#: Most points of one reward curve (longer episodes keep every k-th step).
CURVE_POINTS = 1000
#: Leniencies marked by default.
DEFAULT_QS: tuple[float, ...] = (1.0, 0.5, 0.25, 0.1)

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class BrowseConfig:
    """Settings of ``demokit browse``.

    Attributes:
        dataset: The dataset.
        out: The site's folder.
        qs: Leniencies whose top-q sets the table and the scatter mark.
        previews: How many episodes get an animated preview; ``None`` = all.
        preview_scale: Size factor of the previews (1 = the recorder's view).
    """

    dataset: Path
    out: Path
    qs: tuple[float, ...] = DEFAULT_QS
    previews: int | None = DEFAULT_PREVIEWS
    preview_scale: float = 0.5

    def __post_init__(self) -> None:
        from demokit.training.select import check_q

        object.__setattr__(self, "dataset", Path(self.dataset))
        from demokit._paths import check_output

        object.__setattr__(self, "out", check_output(self.out, "--out", folder=True))
        qs = tuple(sorted({check_q(q) for q in self.qs}, reverse=True))
        if not qs:
            raise ConfigError("Expected at least one --q, got none")
        object.__setattr__(self, "qs", qs)
        if self.previews is not None and int(self.previews) < 0:
            raise ConfigError(f"Expected --previews >= 0 or 'all', got {self.previews}")
        if not 0 < float(self.preview_scale) <= 2:
            raise ConfigError(f"Expected a preview scale in (0, 2], got {self.preview_scale}")


@dataclass(frozen=True)
class BrowseResult:
    """What :func:`browse` wrote."""

    out: Path
    index: Path
    episodes: int
    previews: int
    unreadable: tuple[str, ...] = ()


def parse_previews(text: str) -> int | None:
    """``"all"`` -> ``None``, a count -> that count.

    >>> parse_previews("all"), parse_previews("12")
    (None, 12)
    """
    if text.strip().lower() == "all":
        return None
    try:
        return int(text)
    except ValueError:
        raise ConfigError(
            f"Expected --previews to be a number of episodes or 'all', got {text!r}"
        ) from None


def check_out(out: Path) -> None:
    """Refuse an ``--out`` that exists and was not written by ``demokit browse``."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ConfigError(f"Expected a folder for --out, got the file {str(out)!r}")
    if any(out.iterdir()) and not (out / MARKER).is_file():
        raise ConfigError(
            f"Expected --out to be a new folder or a site demokit browse wrote, got "
            f"{str(out)!r}, which holds other files; choose another folder"
        )


def preview_sample(proxy: Sequence[float], ids: Sequence[str], count: int | None) -> list[int]:
    """Indices of the episodes that get a preview: ``count`` spread over the proxy ranking.

    >>> preview_sample([5.0, 1.0, 3.0, 4.0, 2.0], list("abcde"), 3)
    [0, 1, 2]
    """
    from demokit.training.select import rank_order

    n = len(ids)
    if count is None or count >= n:
        return list(range(n))
    if count <= 0:
        return []
    order = rank_order(ids, proxy)
    picks = {int(order[round(k * (n - 1) / max(1, count - 1))]) for k in range(count)}
    return sorted(picks)


def _slug(episode_id: str, taken: set[str]) -> str:
    """A file name for an episode id: safe characters, unique in the site."""
    base = re.sub(r"[^A-Za-z0-9._-]", "_", episode_id).strip(".") or "episode"
    name, k = base, 1
    while name.lower() in taken:
        k += 1
        name = f"{base}-{k}"
    taken.add(name.lower())
    return name


def _script_json(data: Any) -> str:
    """JSON safe inside a ``<script>`` element."""
    from demokit._atomic import to_jsonable

    text = json.dumps(to_jsonable(data), separators=(",", ":"), allow_nan=False)
    return text.replace("</", "<\\/").replace("<!--", "<\\!--")


def _page(title: str, body: str, scripts: Sequence[str], depth: int = 0) -> str:
    up = "../" * depth
    tags = "".join(
        f'<script src="{up}{s}"></script>' if s.endswith(".js") else f"<script>{s}</script>"
        for s in scripts
    )
    return (
        "<!doctype html>\n<html lang='en'><head><meta charset='utf-8'>"
        f"<title>{html.escape(title)}</title>"
        f'<link rel="icon" href="data:,"><link rel="stylesheet" href="{up}style.css">'
        f"</head><body>\n{body}\n{tags}\n</body></html>\n"
    )


def _downsample(values: np.ndarray, points: int) -> tuple[list[int], list[float]]:
    """(steps, values) of a per-step array, keeping at most ``points`` (and the last)."""
    n = len(values)
    stride = max(1, math.ceil(n / points))
    idx = list(range(0, n, stride))
    if n and idx[-1] != n - 1:
        idx.append(n - 1)
    return idx, [float(values[i]) for i in idx]


def browse(config: BrowseConfig, progress: Progress | None = None) -> BrowseResult:
    """Write the site of ``config.dataset`` into ``config.out`` (see the module docstring).

    Args:
        config: The settings.
        progress: Called with (stage, done, total) as pages and previews are written.

    Raises:
        DatasetError: The dataset cannot be read, or has no episodes.
        ConfigError: On bad settings or an ``--out`` demokit did not write.
    """
    from demokit import __version__
    from demokit.datasets import open_dataset
    from demokit.datasets.stats import episode_ends, load_readable
    from demokit.datasets.verify import require_rows
    from demokit.envs import resolve_task
    from demokit.errors import DatasetError
    from demokit.training.select import quantilize
    from demokit.viewer import _site

    check_out(config.out)
    config.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{config.out.name}.", dir=config.out.parent))
    try:
        with open_dataset(config.dataset) as reader:
            infos = list(reader.episodes)
            if not infos:
                raise DatasetError(
                    f"Expected episodes in {config.dataset}, got none; record some first"
                )
            spec = resolve_task(reader.task_id)
            names = ["terminated", "truncated", "proxy_rewards", "true_rewards"]
            rewards, unreadable = load_readable(reader, names)  # one pass over the steps
            ends = episode_ends(rewards)
            ids = [] if rewards is None else list(rewards.episode_ids)
            fingerprint = reader.fingerprint()
            readable = set(ids)  # the returns ranked below are the episodes' (damaged: left out)
            require_rows(reader, [i for i in infos if i.episode_id in readable])
            selections = [quantilize(infos, q) for q in config.qs]
            members = [set(s.episode_ids) for s in selections]
            taken: set[str] = set()
            slugs = [_slug(i.episode_id, taken) for i in infos]
            proxy = [i.proxy_return for i in infos]
            good = set(ids)
            sample = [
                k
                for k in preview_sample(proxy, [i.episode_id for i in infos], config.previews)
                if infos[k].episode_id in good
            ]
            (tmp / "episodes").mkdir()
            made = _write_previews(reader, infos, slugs, sample, config, tmp, progress)
            offsets = {} if rewards is None else {e: k for k, e in enumerate(rewards.episode_ids)}
            mode = (
                "every episode"
                if config.previews is None or len(made) == len(infos)
                else f"sampled: {len(made)} of {len(infos)} episodes, spread evenly over "
                "the proxy ranking"
            )
            when = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
            meta = {
                "task": spec.name,
                "task_id": spec.id,
                "dataset": str(config.dataset),
                "fingerprint": fingerprint,
                "version": __version__,
                "date": when,
                "previews": mode,
            }
            rows = []
            for k, info in enumerate(infos):
                m = info.metadata
                rows.append(
                    {
                        "index": k,
                        "episode_id": info.episode_id,
                        "operator": m.operator,
                        "source": m.source,
                        "status": m.status,
                        "end": ends.get(info.episode_id, "unreadable"),
                        "length": info.length,
                        "proxy_return": info.proxy_return,
                        "true_return": info.true_return,
                        "implicit_return": info.implicit_return,
                        "top": [info.episode_id in s for s in members],
                        "page": f"episodes/{slugs[k]}.html",
                    }
                )
            total = len(infos)
            for k, info in enumerate(infos):
                eid = info.episode_id
                curves = None
                if rewards is not None and eid in offsets:
                    sl = rewards.step_slice(offsets[eid])
                    curves = (rewards["proxy_rewards"][sl], rewards["true_rewards"][sl])
                page = _episode_page(
                    info, rows[k], curves, k, slugs, config, meta, k in made,
                    unreadable.get(eid), spec.name,
                )  # fmt: skip
                (tmp / "episodes" / f"{slugs[k]}.html").write_text(page, encoding="utf-8")
                if progress is not None and (k % 50 == 0 or k + 1 == total):
                    progress("pages", k + 1, total)
        q_order = sorted(range(len(config.qs)), key=lambda i: config.qs[i])
        colours = {i: _site.Q_COLOURS[r % len(_site.Q_COLOURS)] for r, i in enumerate(q_order)}
        data = {
            **meta,
            "qs": list(config.qs),
            "q_order": q_order,
            "q_colours": [colours[i] for i in range(len(config.qs))],
            "other_colour": _site.OTHER_COLOUR,
            "thresholds": [s.threshold for s in selections],
            "episodes": rows,
        }
        (tmp / "style.css").write_text(_site.STYLE, encoding="utf-8")
        (tmp / "common.js").write_text(_site.COMMON_JS, encoding="utf-8")
        (tmp / "index.js").write_text(_site.INDEX_JS, encoding="utf-8")
        (tmp / "episode.js").write_text(_site.EPISODE_JS, encoding="utf-8")
        (tmp / "data.js").write_text(f"window.DEMOKIT = {_script_json(data)};\n", "utf-8")
        (tmp / "index.html").write_text(_index_page(meta, len(infos), unreadable), "utf-8")
        marker = {**meta, "episodes": len(infos), "previews_made": len(made)}
        (tmp / MARKER).write_text(json.dumps(marker, indent=1) + "\n", encoding="utf-8")
        _put_in_place(tmp, config.out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return BrowseResult(
        config.out, config.out / "index.html", len(infos), len(made), tuple(sorted(unreadable))
    )


def _write_previews(
    reader: Any,
    infos: Sequence[Any],
    slugs: Sequence[str],
    sample: Sequence[int],
    config: BrowseConfig,
    folder: Path,
    progress: Progress | None,
) -> set[int]:
    """Render the sampled previews as GIFs; returns the indices that got one."""
    from demokit.viewer.render import EpisodeFrames, Simulators
    from demokit.viewer.video import write_video

    made: set[int] = set()
    with Simulators() as simulators:
        for done, k in enumerate(sample):
            episode = reader.load_episode(infos[k].episode_id)
            every = max(1, math.ceil((episode.length + 1) / PREVIEW_FRAMES))
            with EpisodeFrames(episode, config.preview_scale, simulators=simulators) as frames:
                target = folder / "episodes" / f"{slugs[k]}.gif"
                write_video(frames.iter_rgb(every), target, 12.0)
            made.add(k)
            if progress is not None:
                progress("previews", done + 1, len(sample))
    return made


def _put_in_place(tmp: Path, out: Path) -> None:
    """Replace ``out`` (absent, empty, or a site demokit wrote) with the finished ``tmp``."""
    old: Path | None = None
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
    os.replace(tmp, out)
    fsync_dir(out.parent)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _fps(value: float | None) -> str:
    return "-" if not value else f"{value:.4g}"


def _index_page(meta: dict[str, Any], n: int, unreadable: dict[str, str]) -> str:
    e = html.escape
    bad = (
        f"<p class='note'>{len(unreadable)} episodes could not be read (listed, without "
        f"curves or previews); check them with: demokit verify {e(meta['dataset'])}</p>"
        if unreadable
        else ""
    )
    body = (
        f"<h1>{e(meta['task'])} demonstrations</h1>\n"
        f"<p class='meta'>dataset {e(meta['dataset'])} &middot; fingerprint "
        f"{e(meta['fingerprint'])} &middot; {n} episodes &middot; demokit "
        f"{e(meta['version'])} &middot; written {e(meta['date'])}</p>\n"
        f"<p class='meta'>previews: {e(meta['previews'])}</p>\n{bad}"
        "<h2>Proxy against true return</h2>\n"
        "<p class='meta'>One point per episode, coloured by the smallest top-q set it is "
        "in (ranked by proxy return, Definition 3); dashed lines: the proxy threshold "
        "of each q; click a point to open the episode.</p>\n"
        "<svg id='scatter' width='720' height='420' role='img' "
        "aria-label='proxy against true return'></svg>\n<div class='legend' id='legend'></div>\n"
        "<h2>Episodes</h2>\n<input id='filter' type='search' placeholder='filter: id, "
        "operator, source, status, end'> <span id='shown' class='meta'></span>\n"
        "<table><thead><tr id='head'></tr></thead><tbody id='rows'></tbody></table>\n"
    )
    return _page(f"{meta['task']} demonstrations", body, ["data.js", "common.js", "index.js"])


def _episode_page(
    info: Any,
    row: dict[str, Any],
    curves: tuple[np.ndarray, np.ndarray] | None,
    k: int,
    slugs: Sequence[str],
    config: BrowseConfig,
    meta: dict[str, Any],
    has_preview: bool,
    error: str | None,
    task_name: str,
) -> str:
    from demokit.datasets.stats import is_human

    e = html.escape
    m = info.metadata
    eid = info.episode_id
    achieved = m.achieved_fps if is_human(m) else None  # a script's rate is the machine's
    nav = ["<a href='../index.html'>all episodes</a>"]
    if k > 0:
        nav.append(f"<a href='{e(slugs[k - 1])}.html' id='prev'>previous</a>")
    if k + 1 < len(slugs):
        nav.append(f"<a href='{e(slugs[k + 1])}.html' id='next'>next</a>")
    tops = ", ".join(f"top {q:g}" for q, t in zip(config.qs, row["top"], strict=True) if t)
    facts = [
        ("operator", m.operator),
        ("source", m.source),
        ("status", m.status),
        ("ended", row["end"]),
        ("length", f"{info.length} steps"),
        ("proxy return U", f"{info.proxy_return:.6g}"),
        ("true return U*", f"{info.true_return:.6g}"),
        ("implicit return I", f"{info.implicit_return:.6g}"),
        ("in", tops or "no top-q set"),
        ("seed", "-" if m.seed is None else str(m.seed)),
        ("reward version", m.reward_version or "-"),
        ("target / achieved fps", f"{_fps(m.target_fps)} / {_fps(achieved)}"),
    ]
    dl = "".join(f"<dt>{e(a)}</dt><dd>{e(str(b))}</dd>" for a, b in facts)
    command = f"demokit video {meta['dataset']} --episode {eid} --out {slugs[k]}.gif"
    if has_preview:
        preview = (
            f"<img id='preview' src='{e(slugs[k])}.gif' alt='animated preview of {e(eid)}'>"
            f"<p class='meta'>preview: at most {PREVIEW_FRAMES} frames "
            f"({e(meta['previews'])}); the whole episode: {e(command.replace('.gif', '.mp4'))}"
            "</p>"
        )
    else:
        preview = (
            f"<p class='note' id='no-preview'>No preview for this episode: previews are "
            f"{e(meta['previews'])}. Make one with: {e(command)}, or rerun browse with "
            "--previews all.</p>"
        )
    scripts: list[str] = []
    if curves is not None:
        p_steps, p_vals = _downsample(np.cumsum(curves[0], dtype=np.float64), CURVE_POINTS)
        _, t_vals = _downsample(np.cumsum(curves[1], dtype=np.float64), CURVE_POINTS)
        data = {"steps": [s + 1 for s in p_steps], "proxy_so_far": p_vals, "true_so_far": t_vals}
        scripts = [f"window.DEMOKIT_EPISODE = {_script_json(data)};", "common.js", "episode.js"]
        stride = (
            ""
            if len(p_steps) >= info.length
            else f" (every {math.ceil(info.length / CURVE_POINTS)}th step)"
        )
        charts = (
            f"<h2>Returns over the episode{e(stride)}</h2><div class='charts'>"
            "<svg id='proxy' width='360' height='230'></svg>"
            "<svg id='true' width='360' height='230'></svg>"
            "<svg id='implicit' width='360' height='230'></svg></div>"
        )
    else:
        charts = f"<p class='note'>This episode could not be read: {e(error or 'unknown')}</p>"
    body = (
        f"<p>{' &middot; '.join(nav)}</p>\n<h1>{e(eid)}</h1>\n"
        f"<p class='meta'>{e(task_name)} &middot; {e(meta['dataset'])}</p>\n"
        f"<dl>{dl}</dl>\n{charts}\n<h2>Preview</h2>\n{preview}\n"
    )
    return _page(f"{eid}: {task_name}", body, scripts, depth=1)
