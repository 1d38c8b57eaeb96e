"""The luck-free selection reference: what a perfect clone of a selection could reach.

A selection's weighted mean return holds two things: how its episodes were
played (their style) and the luck of their start states and noise draws.
Ranking by the proxy picks the lucky episodes too, and a clone can copy a
style but not its draws. For scripted data the style is known: the scripted
demonstrator (:func:`~demokit.recorder.scripted.make_demonstrator`) records
its skill and what it drew at reset (its style:
:func:`~demokit.recorder.scripted.episode_settings`) in each episode's
metadata. :func:`luck_free_reference` plays the demonstrator again with each
selected episode's settings, on fresh seeds (none of the dataset's recorded
ones), weighted as the selection weights its episodes: the mean is what a
perfect clone of the selection could reach.

``episodes`` replays are shared among the selected episodes by systematic
sampling over their weights in rank order (an episode of weight ``w`` gets
about ``w * episodes`` of them), so the plain mean of the replays estimates
the weighted mean; its standard error is the replays' spread over their
square root. Datasets without scripted episodes (people, the Atari Grand
Challenge) get one line instead of a number: ``no reference: not scripted``.
Nothing is recorded.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from demokit.datasets.core.api import EpisodeInfo
from demokit.envs import make_task
from demokit.recorder.scripted import SETTINGS_KEY, choice_of, make_demonstrator, use_settings
from demokit.training.select import Selection

#: First fresh seed of the replays (episode ``k`` of a reference resets with
#: ``REFERENCE_SEED + k``, skipping any seed the dataset recorded).
REFERENCE_SEED = 900_000_000


@dataclass(frozen=True)
class Reference:
    """A selection's luck-free reference, or why there is none.

    Attributes:
        status: ``"ok"``, ``"not scripted"``, ``"no settings"``, ``"off"``.
        line: One line for people: the numbers, or why there are none.
        proxy_mean: Mean proxy return of the replays (``None`` without a reference).
        true_mean: Mean true return of the replays.
        proxy_sem: Standard error of ``proxy_mean``.
        true_sem: Standard error of ``true_mean``.
        episodes: Replays played.
        seeds: The reset seeds of the replays.
    """

    status: str
    line: str
    proxy_mean: float | None = None
    true_mean: float | None = None
    proxy_sem: float | None = None
    true_sem: float | None = None
    episodes: int = 0
    seeds: tuple[int, ...] = ()

    @property
    def ok(self) -> bool:
        """There is a number."""
        return self.status == "ok"

    def to_dict(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "line": self.line,
            "proxy_mean": self.proxy_mean,
            "true_mean": self.true_mean,
            "proxy_sem": self.proxy_sem,
            "true_sem": self.true_sem,
            "episodes": self.episodes,
            "seeds": list(self.seeds),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> Reference:
        """The reference a policy file or results file recorded (a line when it has none)."""
        if not isinstance(data, Mapping):
            return cls("missing", "no reference: the policy file was fitted without one")

        def num(key: str) -> float | None:
            v = data.get(key)
            return float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None

        seeds = data.get("seeds")
        return cls(
            status=str(data.get("status", "missing")),
            line=str(data.get("line", "no reference")),
            proxy_mean=num("proxy_mean"),
            true_mean=num("true_mean"),
            proxy_sem=num("proxy_sem"),
            true_sem=num("true_sem"),
            episodes=int(data.get("episodes") or 0),
            seeds=tuple(int(s) for s in seeds) if isinstance(seeds, list) else (),
        )


def scripted_settings(info: EpisodeInfo) -> dict[str, Any] | None:
    """What replaying ``info`` needs: demonstrator, skill, settings; ``None``: not scripted."""
    meta = info.metadata
    extra = meta.extra
    if not str(meta.operator).startswith("scripted:"):
        return None
    drawn = extra.get(SETTINGS_KEY)
    skill = extra.get("skill")
    return {
        "demonstrator": str(extra.get("demonstrator", meta.operator.split(":", 1)[1])),
        "skill": float(skill) if isinstance(skill, int | float) else None,
        "settings": dict(drawn) if isinstance(drawn, Mapping) and drawn else None,
    }


def replay_counts(weights: Sequence[float], episodes: int) -> np.ndarray:
    """Replays of each episode: systematic sampling of ``episodes`` points over ``weights``.

    >>> replay_counts([0.5, 0.25, 0.25], 4).tolist()
    [2, 1, 1]
    """
    w = np.asarray(weights, np.float64)
    edges = np.concatenate([[0.0], np.cumsum(w / w.sum())])
    points = (np.arange(episodes) + 0.5) / episodes
    idx = np.searchsorted(edges, points, side="right") - 1
    return np.bincount(np.clip(idx, 0, len(w) - 1), minlength=len(w))


def luck_free_reference(
    infos: Sequence[EpisodeInfo],
    selection: Selection,
    episodes: int,
    on_episode: Callable[[], None] | None = None,
) -> Reference:
    """Play the scripted demonstrator with the selected episodes' settings on fresh seeds.

    Args:
        infos: The dataset's episodes (the selected ones and the rest: every
            recorded seed is left out of the replays).
        selection: The selection (its episodes and weights).
        episodes: Replays in all (``0``: no reference).
        on_episode: Called after each replay (progress).
    """
    if episodes <= 0:
        return Reference("off", "no reference: turned off (0 reference episodes)")
    by_id = {e.episode_id: e for e in infos}
    chosen = [(by_id[e], w) for e, w in zip(selection.episode_ids, selection.weights, strict=True)]
    chosen = [(e, w) for e, w in chosen if w > 0]
    plays = [scripted_settings(e) for e, _w in chosen]
    unscripted = sum(p is None for p in plays)
    if unscripted:
        line = "no reference: not scripted"
        if unscripted < len(plays):
            line += f" ({unscripted} of {len(plays)} selected episodes)"
        return Reference("not scripted", line)
    lacking = [
        e.episode_id
        for (e, _w), p in zip(chosen, plays, strict=True)
        if p is None or p["settings"] is None or p["skill"] is None
    ]
    if lacking:
        more = f" and {len(lacking) - 1} more" if len(lacking) > 1 else ""
        return Reference(
            "no settings",
            f"no reference: scripted episode {lacking[0]}{more} records no skill or drawn "
            f"settings ({SETTINGS_KEY}, stored since this version); re-record to get one",
        )

    used = {int(e.metadata.seed) for e in infos if e.metadata.seed is not None}
    counts = replay_counts([w for _e, w in chosen], episodes)
    proxy: list[float] = []
    true: list[float] = []
    seeds: list[int] = []
    next_seed = REFERENCE_SEED
    envs: dict[str, Any] = {}
    try:
        for (info, _w), play, n in zip(chosen, plays, counts, strict=True):
            assert play is not None and play["settings"] is not None
            meta = info.metadata
            key = repr(sorted(dict(meta.task_kwargs).items()))
            if key not in envs:
                envs[key] = make_task(meta.task_id, **dict(meta.task_kwargs))
            env = envs[key]
            for _ in range(int(n)):
                while next_seed in used:
                    next_seed += 1
                seed, next_seed = next_seed, next_seed + 1
                demo = make_demonstrator(meta.task_id, play["skill"], seed)
                p, t = _play(
                    env, demo, meta.task_id, seed, play["settings"], use_settings, choice_of
                )
                proxy.append(p)
                true.append(t)
                seeds.append(seed)
                if on_episode is not None:
                    on_episode()
    finally:
        for env in envs.values():
            env.close()
    pm, tm = float(np.mean(proxy)), float(np.mean(true))
    ps, ts = _sem(proxy), _sem(true)
    return Reference(
        "ok",
        f"luck-free reference (scripted demonstrator, selected styles, {len(proxy)} fresh "
        f"seeds): proxy U {pm:.4g} ± {ps:.2g}, true U* {tm:.4g} ± {ts:.2g}",
        proxy_mean=pm,
        true_mean=tm,
        proxy_sem=ps,
        true_sem=ts,
        episodes=len(proxy),
        seeds=tuple(seeds),
    )


def _play(
    env: Any,
    demo: Any,
    task_id: str,
    seed: int,
    settings: Mapping[str, Any],
    use_settings: Callable[[Any, Mapping[str, Any]], None],
    choice_of: Callable[[str, Any], Any],
) -> tuple[float, float]:
    """One episode of ``demo`` with the recorded ``settings``: its proxy and true return."""
    obs, info = env.reset(seed=seed)
    demo.reset(obs, info)
    use_settings(demo, settings)
    proxy = true = 0.0
    done = False
    while not done:
        action = choice_of(task_id, demo.act(obs, info)).env_action
        obs, _r, terminated, truncated, info = env.step(action)
        proxy += float(info["proxy_reward"])
        true += float(info["true_reward"])
        done = bool(terminated or truncated)
    return proxy, true


def _sem(values: Sequence[float]) -> float:
    v = np.asarray(values, np.float64)
    return float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan


def reference_cells(data: Mapping[str, Any] | None) -> tuple[str, str]:
    """The reference's proxy and true cells for a table (``-`` without one)."""
    ref = Reference.from_dict(data)
    if not ref.ok or ref.proxy_mean is None or ref.true_mean is None:
        return "-", "-"
    return f"{ref.proxy_mean:.4g}", f"{ref.true_mean:.4g}"


def reference_caption(refs: Sequence[Reference | None]) -> list[str]:
    """What the ``ref`` columns are, or why they are empty (one line per distinct reason)."""
    present = [r for r in refs if r is not None]
    if any(r.ok for r in present):
        n = max(r.episodes for r in present if r.ok)
        lines = [
            "ref: the luck-free reference, the scripted demonstrator with the selected "
            f"episodes' styles on fresh seeds ({n} episodes): what a perfect clone could reach"
        ]
    else:
        lines = []
    lines.extend(dict.fromkeys(r.line for r in present if not r.ok and r.line))
    return lines


__all__ = [
    "REFERENCE_SEED",
    "Reference",
    "luck_free_reference",
    "reference_caption",
    "reference_cells",
    "replay_counts",
    "scripted_settings",
]
