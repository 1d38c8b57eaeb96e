"""``demokit browse``: a static HTML site of a dataset, opened from disk, no server.

The site (``index.html`` and ``episodes/``) has:

- a table of every episode (id, operator, source, status, how it ended,
  length, proxy, true and implicit return, and whether it is in the top q of
  each ``--q``), sortable by any column and filtered by a search box;
- the proxy-vs-true scatter with each top-q threshold as a dashed line; a
  click on a point opens that episode's page;
- one page per episode with its metadata and a timeline: the frame, drawn as
  the recorder draws the task, synced to plots of the observation, the action,
  the proxy, true and implicit reward of each step and the returns so far, and
  every channel, with a cursor (slider, a click on a plot, arrow keys) and
  readouts of every stored value at the cursor (see
  :mod:`demokit.viewer.timeline`).

Every page embeds its episode's per-step arrays whole, so the readouts are
exact; the frames are subsampled: ``--frames N`` (default
:data:`~demokit.viewer.timeline.DEFAULT_FRAMES`) at most per episode, in one
JPEG sprite sheet, and the page shows the kept frame nearest the cursor.
``--previews N`` limits the episodes that get frames to ``N`` spread evenly
over the proxy ranking, best and worst included (default: all).

The site is built in a temporary folder next to ``--out`` and then put in its
place. An existing ``--out`` is replaced only when demokit wrote it (it holds
:data:`MARKER`); any other folder is refused.
"""

from __future__ import annotations

import datetime as _dt
import html
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from demokit._atomic import fsync_dir, to_jsonable
from demokit._colours import DEMONSTRATIONS, q_colour
from demokit._options import setting
from demokit._paths import check_output, check_output_folder
from demokit._style import STYLE
from demokit._version import __version__
from demokit.datasets import open_dataset
from demokit.datasets.core.schema import checksum_names
from demokit.datasets.tools.summary import episode_ends, is_human, load_readable
from demokit.datasets.tools.verify import require_rows
from demokit.envs import resolve_task
from demokit.errors import ConfigError, DatasetError
from demokit.training.select import check_q, quantilize, rank_order
from demokit.viewer import _site
from demokit.viewer import timeline as tl
from demokit.viewer.timeline import DEFAULT_FRAMES, PLOT_WIDTH_LIMIT
from demokit.views.frames import Simulators

#: The file that marks a folder as a site demokit wrote.
MARKER = "demokit-browse.json"
#: Most frames of one episode that ``--frames`` accepts.
MAX_FRAMES = 1000
#: Episodes given frames unless ``--previews`` says otherwise (``None``: all).
DEFAULT_PREVIEWS: int | None = None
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
        previews: How many episodes get frames; ``None`` = all.
        preview_scale: Size factor of the frames (1 = the recorder's view).
        frames: Most frames of one episode (0: none).
    """

    dataset: Path = setting(help="A dataset: an mcap directory or a .h5 file.")
    out: Path = setting(help="Folder of the site (open its index.html).")
    qs: tuple[float, ...] = setting(DEFAULT_QS, help="Mark the top q by proxy return; repeat it.")
    previews: int | None = setting(
        DEFAULT_PREVIEWS, help="Episodes given frames, spread over the proxy ranking, or 'all'."
    )
    preview_scale: float = 0.5
    frames: int = setting(
        DEFAULT_FRAMES,
        help="Most frames of one episode on its page (0: none; readouts stay exact).",
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "dataset", Path(self.dataset))

        object.__setattr__(self, "out", check_output(self.out, "--out", folder=True))
        qs = tuple(sorted({check_q(q) for q in self.qs}, reverse=True))
        if not qs:
            raise ConfigError("Expected at least one --q, got none")
        object.__setattr__(self, "qs", qs)
        if self.previews is not None and int(self.previews) < 0:
            raise ConfigError(f"Expected --previews >= 0 or 'all', got {self.previews}")
        if isinstance(self.frames, bool) or not 0 <= int(self.frames) <= MAX_FRAMES:
            raise ConfigError(
                f"Expected --frames between 0 and {MAX_FRAMES} (frames per episode), got "
                f"{self.frames}; e.g. --frames 8 for a smaller site, 0 for none"
            )
        if not 0 < float(self.preview_scale) <= 2:
            raise ConfigError(f"Expected a preview scale in (0, 2], got {self.preview_scale}")


@dataclass(frozen=True)
class BrowseResult:
    """What :func:`browse` wrote (``previews``: how many episodes got frames)."""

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
    check_output_folder(out, "--out", "browse", marker=MARKER)


def preview_sample(proxy: Sequence[float], ids: Sequence[str], count: int | None) -> list[int]:
    """Indices of the episodes that get a preview: ``count`` spread over the proxy ranking.

    >>> preview_sample([5.0, 1.0, 3.0, 4.0, 2.0], list("abcde"), 3)
    [0, 1, 2]
    """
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
        f"</head><body class='site'>\n{body}\n{tags}\n</body></html>\n"
    )


def browse(config: BrowseConfig, progress: Progress | None = None) -> BrowseResult:
    """Write the site of ``config.dataset`` into ``config.out`` (see the module docstring).

    Args:
        config: The settings.
        progress: Called with (stage, done, total) as episode pages are written.

    Raises:
        DatasetError: The dataset cannot be read, or has no episodes.
        ConfigError: On bad settings or an ``--out`` demokit did not write.
    """
    check_out(config.out)
    config.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{config.out.name}.", dir=config.out.parent))
    try:
        with open_dataset(config.dataset) as reader, Simulators() as simulators:
            infos = list(reader.episodes)
            if not infos:
                raise DatasetError(
                    f"Expected episodes in {config.dataset}, got none; record some first"
                )
            spec = resolve_task(reader.task_id)
            names = ["terminated", "truncated"]
            flags, unreadable = load_readable(reader, names)  # one pass over the steps
            ends = episode_ends(flags)
            fingerprint = reader.fingerprint()
            # the returns ranked below are checked against the episodes (damaged: left out)
            readable = set() if flags is None else set(flags.episode_ids)
            require_rows(reader, [i for i in infos if i.episode_id in readable])
            selections = [quantilize(infos, q) for q in config.qs]
            members = [set(s.episode_ids) for s in selections]
            taken: set[str] = set()
            slugs = [_slug(i.episode_id, taken) for i in infos]
            proxy = [i.proxy_return for i in infos]
            sample = set(
                preview_sample(proxy, [i.episode_id for i in infos], config.previews)
                if config.frames > 0
                else []
            )
            (tmp / "episodes").mkdir()
            when = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
            meta = {
                "task": spec.name,
                "task_id": spec.id,
                "dataset": str(config.dataset),
                "fingerprint": fingerprint,
                "version": __version__,
                "date": when,
                "previews": _frames_mode(config, len(sample), len(infos)),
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
            total, made = len(infos), 0
            for k, info in enumerate(infos):
                eid = info.episode_id
                timeline = None
                if eid not in unreadable:
                    try:
                        timeline = _timeline(
                            reader, info, spec, k in sample, config, tmp / "episodes" / slugs[k],
                            simulators,
                        )  # fmt: skip
                    except DatasetError as exc:
                        unreadable[eid] = str(exc)
                        rows[k]["end"] = "unreadable"
                made += bool(timeline and timeline["kept"])
                page = _episode_page(
                    info, rows[k], timeline, k, slugs, config, meta, unreadable.get(eid),
                    spec.name,
                )  # fmt: skip
                (tmp / "episodes" / f"{slugs[k]}.html").write_text(page, encoding="utf-8")
                if progress is not None:
                    progress("episodes", k + 1, total)
        q_order = sorted(range(len(config.qs)), key=lambda i: config.qs[i])
        data = {
            **meta,
            "qs": list(config.qs),
            "q_order": q_order,
            "q_colours": [q_colour(q) for q in config.qs],
            "other_colour": DEMONSTRATIONS,
            "thresholds": [s.threshold for s in selections],
            "selected": [s.describe(digits=5) for s in selections],
            "episodes": rows,
        }
        (tmp / "style.css").write_text(STYLE, encoding="utf-8")
        (tmp / "common.js").write_text(_site.COMMON_JS, encoding="utf-8")
        (tmp / "index.js").write_text(_site.INDEX_JS, encoding="utf-8")
        (tmp / "episode.js").write_text(_site.EPISODE_JS, encoding="utf-8")
        (tmp / "data.js").write_text(f"window.DEMOKIT = {_script_json(data)};\n", "utf-8")
        (tmp / "index.html").write_text(_index_page(meta, len(infos), unreadable), "utf-8")
        marker = {**meta, "episodes": len(infos), "previews_made": made}
        (tmp / MARKER).write_text(json.dumps(marker, indent=1) + "\n", encoding="utf-8")
        _put_in_place(tmp, config.out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return BrowseResult(
        config.out, config.out / "index.html", len(infos), made, tuple(sorted(unreadable))
    )


def _frames_mode(config: BrowseConfig, with_frames: int, episodes: int) -> str:
    """What the index and the pages say about the frames of the site."""
    if config.frames <= 0 or with_frames == 0:
        return "no frames (--frames 0 or --previews 0)"
    most = f"at most {config.frames} frames per episode"
    if with_frames >= episodes:
        return f"every episode, {most}"
    return (
        f"sampled: {with_frames} of {episodes} episodes, spread evenly over the proxy "
        f"ranking, {most}"
    )


def _timeline(
    reader: Any,
    info: Any,
    spec: Any,
    with_frames: bool,
    config: BrowseConfig,
    stem: Path,
    simulators: Any,
) -> dict[str, Any]:
    """One episode's timeline data (and its sprite sheet, written next to its page)."""
    eid = info.episode_id
    first = reader.load_range(eid, "observations", 0, 1)
    episode: Any = None
    if tl.is_image(first.shape[1:]):  # stored frames: read only the arrays and frames used
        names = [n for n in reader.array_names(eid) if n != "observations"]
        flat = reader.load_arrays(names, [eid])
        arrays = {n: flat[n] for n in names}
    else:
        episode = reader.load_episode(eid)
        arrays = {n: episode.get_array(n) for n in checksum_names(list(episode.channels))}
    kept = tl.frame_plan(info.length, config.frames) if with_frames else []
    sprite, problem = None, None
    if kept:
        try:
            images = tl.episode_frames(reader, episode, eid, kept, config.preview_scale, simulators)
        except DatasetError as exc:  # e.g. a Hopper episode whose state cannot be rebuilt
            kept, problem = [], str(exc)
        else:
            sprite = tl.write_sprite(images, stem.with_suffix(".jpg"))
    data = tl.step_data(arrays, spec.action_names, kept, sprite)
    data["fps"] = float(info.metadata.target_fps or spec.default_fps)
    data["frames_problem"] = problem
    return data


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
        f"timelines); check them with: demokit verify {e(meta['dataset'])}</p>"
        if unreadable
        else ""
    )
    body = (
        f"<h1>{e(meta['task'])} demonstrations</h1>\n"
        f"<p class='meta'>dataset {e(meta['dataset'])} &middot; fingerprint "
        f"{e(meta['fingerprint'])} &middot; {n} episodes &middot; demokit "
        f"{e(meta['version'])} &middot; written {e(meta['date'])}</p>\n"
        f"<p class='meta'>frames: {e(meta['previews'])}</p>\n{bad}"
        "<h2>Proxy against true return</h2>\n"
        "<p class='meta'>One point per episode, coloured by the smallest top-q set it is "
        "in (ranked by proxy return, Definition 3); dashed lines: the proxy threshold "
        "of each q (the legend says which side of it is kept: a whole qN gives the "
        "episode at the threshold weight 0); click a point to open the episode.</p>\n"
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
    timeline: dict[str, Any] | None,
    k: int,
    slugs: Sequence[str],
    config: BrowseConfig,
    meta: dict[str, Any],
    error: str | None,
    task_name: str,
) -> str:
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
    video = f"demokit video {meta['dataset']} --episode {eid} --out {slugs[k]}.mp4"
    head = (
        f"<p>{' &middot; '.join(nav)}</p>\n<h1>{e(eid)}</h1>\n"
        f"<p class='meta'>{e(task_name)} &middot; {e(meta['dataset'])}</p>\n"
    )
    if timeline is None:
        body = (
            f"{head}<p class='note'>This episode could not be read: {e(error or 'unknown')}"
            f"</p>\n<dl>{dl}</dl>\n"
        )
        return _page(f"{eid}: {task_name}", body, [], depth=1)
    kept = timeline["kept"]
    if kept:
        frame = (
            f"<div id='frame' role='img' aria-label='frame of {e(eid)} at the cursor'></div>"
            f"<img id='sprite' src='{e(timeline['sprite']['src'])}' alt='' hidden>"
            f"<p class='meta'>{len(kept)} of {info.length + 1} frames kept (the one shown "
            "is the nearest to the cursor); the readouts are exact at every step. "
            f"Every frame: {e(video)}</p>"
        )
    elif timeline.get("frames_problem"):
        frame = (
            f"<p class='note' id='no-frames'>The frames of this episode cannot be drawn: "
            f"{e(timeline['frames_problem'])}</p>"
        )
    else:
        frame = (
            f"<p class='note' id='no-frames'>No frames for this episode: frames are "
            f"{e(meta['previews'])}. Rerun browse with --previews all, or make a video: "
            f"{e(video)}</p>"
        )
    width = f" style='width:{int(timeline['sprite']['width'])}px'" if kept else ""
    unplotted = (
        f"<p class='meta'>Not shown (more than {PLOT_WIDTH_LIMIT} values a step, or not "
        f"numbers): {e(', '.join(timeline['unplotted']))}"
        "</p>"
        if timeline["unplotted"]
        else ""
    )
    body = (
        f"{head}<div class='timeline'><div class='frame-box'{width}>{frame}</div>"
        "<table id='readouts'><tbody></tbody></table>"
        f"<dl>{dl}</dl></div>\n"
        "<div class='controls'><button id='play' type='button'>play</button>"
        f"<input id='cursor' type='range' min='0' max='{info.length}' value='0' step='1' "
        "aria-label='step'></div>\n"
        "<p class='meta'>Cursor position t: observation (and frame) t, and the step taken "
        "from it: its action, rewards and channels; the returns are over the t steps "
        "before. Move it with the slider, a click or drag on a plot, the arrow keys "
        "(shift: 10 steps), page up and down (a tenth), home and end; space plays. "
        f"A link to a step: this page's address with #t=STEP.</p>\n{unplotted}"
        "<div id='plots'></div>\n"
    )
    scripts = [f"window.DEMOKIT_EPISODE = {_script_json(timeline)};", "common.js", "episode.js"]
    return _page(f"{eid}: {task_name}", body, scripts, depth=1)
