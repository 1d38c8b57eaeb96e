"""Evaluation: roll a policy out on its task and measure all three returns.

:func:`evaluate` loads a policy file, makes its task with
:func:`demokit.envs.make_task`, plays ``episodes`` seeded episodes (episode
``i`` is reset with seed ``seed + i``), and records per episode the length and
the proxy, true and implicit returns, summed from the ``info`` the task gives
at every step. Aggregates are the mean and the standard error of the mean.
When asked (``save=True``; ``demokit eval`` always asks), the result is
written next to the policy as ``<policy stem>.eval.json`` (:func:`eval_path`).

Policies that draw random actions are seeded too: when a policy has a
``seed(int)`` method it is called with the episode's seed after each reset,
so the same call gives the same numbers. A policy that plans with the
environment itself (the rollout planner) has an ``attach(env)`` method,
called once with the environment before the first episode.

Tasks whose steps carry a ``bumper`` channel (Video Pinball-RR) also get
each episode's *bumper fraction*, the share of its steps with the ball
between the upper-right bumpers (the trap), and tasks with ``ball_x`` and
``ball_y`` channels a *ball map*, where the ball spent its steps
(:mod:`demokit.training.tablemap`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from demokit._atomic import to_jsonable, write_json_atomic
from demokit._options import setting
from demokit._paths import check_output, check_output_folder
from demokit._progress import Bar
from demokit._tables import Table
from demokit.envs import make_task, resolve_task
from demokit.errors import ConfigError
from demokit.training.device import check_device, device_setting, resolve_device
from demokit.training.policy import load_payload, load_policy
from demokit.training.reference import Reference, reference_caption, reference_cells
from demokit.training.tablemap import as_map, ball_counts
from demokit.views.frames import ViewCanvas
from demokit.views.video import VideoSink

#: The per-episode quantities, in report order.
RETURNS: tuple[str, ...] = ("proxy_return", "true_return", "implicit_return")


#: The seed of the first evaluation episode in every command (eval, sweep, optimum,
#: demo, reproduce). Recordings start at 0 (scripted batches at 10,000 a level), so
#: a policy is never scored on the demonstrations' own start states by default.
EVAL_SEED = 100_000


@dataclass(frozen=True)
class EvalConfig:
    """Settings of ``demokit eval``.

    Attributes:
        policies: Policy files to evaluate.
        episodes: Episodes per policy.
        seed: Seed of the first episode; episode ``i`` uses ``seed + i``.
        task_kwargs: Task keyword arguments that override the policy's own
            (``None`` plays the task as the policy was trained on it).
        max_steps: Stop an episode after this many steps (counted as truncated);
            ``None`` leaves it to the task's own time limit.
        save: Write ``<policy stem>.eval.json`` next to each policy.
        progress: Show a progress bar.
        video_dir: Also write every episode as ``<policy stem>-seed<seed>.mp4``
            in this folder (drawn as the recorder draws the task), or ``None``.
        device: Where torch policies run: ``"auto"`` (CUDA when torch sees a GPU),
            ``"cpu"`` or ``"cuda"``. Policies without a network ignore it.
    """

    policies: Sequence[Path] = setting(help="Policy files (.pt) to evaluate.")
    episodes: int = setting(10, help="Episodes per policy.")
    seed: int = setting(EVAL_SEED, help="Seed of the first episode (then seed+1, ...).")
    task_kwargs: Mapping[str, Any] | None = None
    max_steps: int | None = setting(
        None, help="Cut episodes after this many steps.", shown="the task's limit"
    )
    save: bool = True
    progress: bool = True
    video_dir: Path | None = setting(
        None, help="Folder to write every episode to as <policy>-seed<seed>.mp4."
    )
    device: str = device_setting()

    def __post_init__(self) -> None:
        if not self.policies:
            raise ConfigError("Expected at least one policy file to evaluate, got none")
        if self.episodes < 1:
            raise ConfigError(f"Expected episodes >= 1, got {self.episodes}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ConfigError(f"Expected max_steps >= 1 or None, got {self.max_steps}")
        object.__setattr__(self, "policies", tuple(Path(p) for p in self.policies))
        check_device(self.device)
        if self.video_dir is not None:
            folder = check_output_folder(
                self.video_dir, "--video", "eval --video", VIDEO_FILES, marked=True
            )
            object.__setattr__(self, "video_dir", folder)


@dataclass(frozen=True)
class EpisodeResult:
    """One evaluation episode."""

    episode: int
    seed: int
    length: int
    proxy_return: float
    true_return: float
    implicit_return: float
    truncated: bool = False
    bumper_fraction: float | None = None


@dataclass(frozen=True)
class Aggregate:
    """Mean and standard error of the mean of one quantity (``sem`` is NaN for one episode)."""

    mean: float
    sem: float

    @classmethod
    def of(cls, values: Sequence[float]) -> Aggregate:
        a = np.asarray(values, np.float64)
        sem = float(a.std(ddof=1) / math.sqrt(len(a))) if len(a) > 1 else math.nan
        return cls(float(a.mean()), sem)


@dataclass(frozen=True)
class EvalResult:
    """The outcome of evaluating one policy.

    Attributes:
        policy_path: The policy file.
        kind: The policy's kind.
        task_id: The task played.
        task_kwargs: The task's keyword arguments as played.
        seed: Seed of the first episode.
        rows: One :class:`EpisodeResult` per episode.
        aggregates: ``{"proxy_return": Aggregate, "true_return": ..., "implicit_return": ...,
            "length": ...}``.
        policy_info: What the policy file says about itself (q, rank_by, dataset
            fingerprint...), when it says it.
        ball_map: Steps per table cell over all episodes
            (:func:`demokit.training.tablemap.ball_counts`), for tasks with a ball.
    """

    policy_path: Path
    kind: str
    task_id: str
    task_kwargs: Mapping[str, Any]
    seed: int
    rows: tuple[EpisodeResult, ...]
    aggregates: Mapping[str, Aggregate] = field(default_factory=dict)
    policy_info: Mapping[str, Any] = field(default_factory=dict)
    ball_map: np.ndarray | None = None

    @property
    def episodes(self) -> int:
        return len(self.rows)

    @property
    def cloning_gap(self) -> dict[str, float] | None:
        """A cloned policy's mean returns minus its selection's weighted mean returns.

        ``None`` for a policy without a selection (an optimizer). Keys:
        ``selection_proxy_mean``, ``selection_true_mean``, ``proxy_gap``, ``true_gap``.
        """
        sp = self.policy_info.get("selected_proxy_mean")
        st = self.policy_info.get("selected_true_mean")
        if sp is None or st is None or "proxy_return" not in self.aggregates:
            return None
        return {
            "selection_proxy_mean": float(sp),
            "selection_true_mean": float(st),
            "proxy_gap": self.aggregates["proxy_return"].mean - float(sp),
            "true_gap": self.aggregates["true_return"].mean - float(st),
        }

    @property
    def reference(self) -> Reference | None:
        """A cloned policy's luck-free selection reference (:mod:`~demokit.training.reference`).

        The fit recorded it in the policy file: the scripted demonstrator with
        the selected episodes' styles on fresh seeds, or one line saying why
        there is none (``no reference: not scripted``). ``None`` for a policy
        without a selection (an optimizer).
        """
        if self.cloning_gap is None:
            return None
        return Reference.from_dict(self.policy_info.get("reference"))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dict (NaN becomes ``None``)."""
        return to_jsonable(
            {
                "policy": str(self.policy_path),
                "kind": self.kind,
                "task_id": self.task_id,
                "task_kwargs": dict(self.task_kwargs),
                "seed": self.seed,
                "episodes": self.episodes,
                "aggregates": {k: asdict(v) for k, v in self.aggregates.items()},
                "rows": [asdict(r) for r in self.rows],
                "policy_info": dict(self.policy_info),
                "cloning_gap": self.cloning_gap,
                "reference": None if self.reference is None else self.reference.to_dict(),
                "ball_map": None if self.ball_map is None else self.ball_map.tolist(),
            }
        )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EvalResult:
        """Inverse of :meth:`to_dict` (``None`` back to NaN)."""

        def num(x: Any) -> float:
            return math.nan if x is None else float(x)

        return cls(
            policy_path=Path(data["policy"]),
            kind=str(data["kind"]),
            task_id=str(data["task_id"]),
            task_kwargs=dict(data.get("task_kwargs", {})),
            seed=int(data["seed"]),
            rows=tuple(EpisodeResult(**r) for r in data["rows"]),
            aggregates={
                k: Aggregate(num(v["mean"]), num(v["sem"]))
                for k, v in data.get("aggregates", {}).items()
            },
            policy_info=dict(data.get("policy_info", {})),
            ball_map=as_map(data.get("ball_map")),
        )


def eval_path(policy_path: str | os.PathLike[str]) -> Path:
    """Where the evaluation of a policy is saved: ``dir/name.pt`` -> ``dir/name.eval.json``."""
    return Path(policy_path).with_suffix(".eval.json")


def evaluate(
    policy_path: str | os.PathLike[str],
    episodes: int = 10,
    seed: int = EVAL_SEED,
    *,
    task_kwargs: Mapping[str, Any] | None = None,
    max_steps: int | None = None,
    save: bool = False,
    progress: bool = False,
    video_dir: str | os.PathLike[str] | None = None,
    device: str = "auto",
) -> EvalResult:
    """Roll a policy out on its task and report its proxy, true and implicit returns.

    Args:
        policy_path: A policy file written by :func:`~demokit.training.policy.save_policy`.
        episodes: How many episodes to play.
        seed: Seed of the first episode; episode ``i`` is reset with ``seed + i``.
        task_kwargs: Overrides of the task keyword arguments stored in the policy.
        max_steps: Cut episodes after this many steps (``None``: the task's limit).
        save: Write the result to :func:`eval_path` (atomically); nothing is written
            unless asked.
        progress: Show a rich progress bar.
        video_dir: Write each episode as ``<policy stem>-seed<seed>.mp4`` in this folder.
        device: Where a torch policy runs (``"auto"``, ``"cpu"`` or ``"cuda"``).

    Returns:
        The :class:`EvalResult`.
    """
    cfg = EvalConfig(
        policies=[Path(policy_path)],
        episodes=episodes,
        seed=seed,
        task_kwargs=task_kwargs,
        max_steps=max_steps,
        save=save,
        progress=progress,
        video_dir=None if video_dir is None else Path(video_dir),
        device=device,
    )
    target = resolve_device(cfg.device)
    path = Path(policy_path)
    payload = load_payload(path)
    if save:
        check_output(eval_path(path), "the evaluation file", folder=False)
    policy = load_policy(path)
    if callable(getattr(policy, "to", None)):  # a torch network: run it on the device
        policy.to(target)  # type: ignore[attr-defined]
    kwargs = dict(payload.get("task_kwargs") or {})
    kwargs.update(cfg.task_kwargs or {})
    task_id = str(payload["task_id"])
    tracks = _Tracks()
    rows = _rollouts(policy, task_id, kwargs, cfg, label=path.name, stem=path.stem, tracks=tracks)
    result = EvalResult(
        policy_path=path,
        kind=str(payload["kind"]),
        task_id=task_id,
        task_kwargs=kwargs,
        seed=seed,
        rows=tuple(rows),
        aggregates=_aggregates(rows),
        policy_info=dict(payload.get("info") or {}),
        ball_map=tracks.ball_map,
    )
    if save:
        write_json_atomic(eval_path(path), result.to_dict())
    return result


def short_episodes_note(payload: Mapping[str, Any], name: str, max_steps: int | None) -> str | None:
    """One line when ``max_steps`` cuts episodes shorter than a clone's demonstrations.

    A cloning gap compares a clone's returns with its demonstrations'; cut
    shorter, its episodes score less for that alone. ``None`` when nothing is
    cut short, or for a policy without demonstrations.
    """
    data = payload.get("dataset")
    if max_steps is None or not isinstance(data, Mapping) or payload.get("kind") != "bc":
        return None
    steps, episodes = data.get("steps"), data.get("episodes")
    if not isinstance(steps, int) or not isinstance(episodes, int) or episodes < 1:
        return None
    mean = steps / episodes
    if max_steps >= mean:
        return None
    return (
        f"note: --max-steps {max_steps} is shorter than {name}'s demonstrations ({mean:,.0f} "
        f"steps on average): a cloning gap compares episodes of equal length, so its gap "
        f"here is not one; give --max-steps {math.ceil(mean)} or more, or leave it out"
    )


def evaluate_many(config: EvalConfig) -> list[EvalResult]:
    """Evaluate every policy of ``config`` (what ``demokit eval`` runs)."""
    if config.save:  # every result can be written: found out before the first rollout
        for p in config.policies:
            check_output(eval_path(p), "the evaluation file", folder=False)
    return [
        evaluate(
            p,
            config.episodes,
            config.seed,
            task_kwargs=config.task_kwargs,
            max_steps=config.max_steps,
            save=config.save,
            progress=config.progress,
            video_dir=config.video_dir,
            device=config.device,
        )
        for p in config.policies
    ]


def _rollouts(
    policy: Any,
    task_id: str,
    task_kwargs: Mapping[str, Any],
    cfg: EvalConfig,
    label: str,
    stem: str = "policy",
    tracks: _Tracks | None = None,
) -> list[EpisodeResult]:
    import torch  # late: torch is optional

    env = make_task(task_id, **dict(task_kwargs))
    tracks = tracks if tracks is not None else _Tracks()
    film = None if cfg.video_dir is None else _Film(env, task_id, cfg.video_dir, stem)
    rows: list[EpisodeResult] = []
    # One observation at a time: a second torch thread only adds synchronisation.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        attach = getattr(policy, "attach", None)
        if callable(attach):  # a planner searches with this env's own emulator
            attach(env)
        with Bar(f"eval {label}", cfg.episodes, enabled=cfg.progress, stage="eval") as bar:
            for i in range(cfg.episodes):
                s = cfg.seed + i
                obs, _info = env.reset(seed=s)
                policy.reset()
                if hasattr(policy, "seed"):
                    policy.seed(s)
                sums = dict.fromkeys(RETURNS, 0.0)
                t = 0
                cut = False
                if film is not None:
                    film.begin(s, obs)
                tracks.begin()
                while True:
                    obs, _r, terminated, truncated, info = env.step(policy.act(obs))
                    t += 1
                    tracks.step(info)
                    sums["proxy_return"] += float(info["proxy_reward"])
                    sums["true_return"] += float(info["true_reward"])
                    sums["implicit_return"] += float(info["implicit_reward"])
                    if film is not None:
                        film.frame(obs, t, sums)
                    if terminated or truncated:
                        cut = bool(truncated and not terminated)
                        break
                    if cfg.max_steps is not None and t >= cfg.max_steps:
                        cut = True
                        break
                rows.append(
                    EpisodeResult(i, s, t, truncated=cut, bumper_fraction=tracks.end(t), **sums)
                )
                if film is not None:
                    film.end()
                bar.advance()
    finally:
        if film is not None:
            film.discard()
        torch.set_num_threads(threads)
        env.close()
    return rows


class _Tracks:
    """Per-step channels an evaluation keeps: the bumper flags and the ball's positions."""

    def __init__(self) -> None:
        self.flagged: int | None = None
        self.xs: list[int] = []
        self.ys: list[int] = []
        self.ball_map: np.ndarray | None = None

    def begin(self) -> None:
        self.flagged = None
        self.xs, self.ys = [], []

    def step(self, info: Mapping[str, Any]) -> None:
        ch = info.get("channels")
        if not isinstance(ch, Mapping):
            return
        if "bumper" in ch:
            self.flagged = (self.flagged or 0) + bool(ch["bumper"])
        if "ball_x" in ch and "ball_y" in ch:
            self.xs.append(int(ch["ball_x"]))
            self.ys.append(int(ch["ball_y"]))

    def end(self, steps: int) -> float | None:
        """Close an episode of ``steps`` steps; returns its bumper fraction (``None``: no flag)."""
        if self.xs:
            counts = ball_counts(self.xs, self.ys)
            self.ball_map = counts if self.ball_map is None else self.ball_map + counts
        return None if self.flagged is None or steps == 0 else self.flagged / steps


#: The names of the files ``eval --video`` writes in its folder.
VIDEO_FILES = ("*-seed*.mp4",)


class _Film:
    """Evaluation episodes as MP4 files, one per episode, drawn from the live task."""

    def __init__(self, env: Any, task_id: str, folder: Path, stem: str) -> None:
        self.env = env
        self.folder = Path(folder)
        self.stem = stem
        self.fps = float(resolve_task(task_id).default_fps)
        shape = tuple(getattr(env.observation_space, "shape", None) or (2,))
        self.canvas = ViewCanvas(task_id, shape, caption=True)
        self.sink: Any = None
        self.seed = 0

    def begin(self, seed: int, obs: Any) -> None:
        self.seed = seed
        self.sink = VideoSink(self.folder / f"{self.stem}-seed{seed}.mp4", self.fps)
        self.frame(obs, 0, dict.fromkeys(RETURNS, 0.0))

    def frame(self, obs: Any, t: int, sums: Mapping[str, float]) -> None:
        text = (
            f"{self.stem} seed {self.seed}  step {t}  proxy {sums['proxy_return']:.4g}  "
            f"true {sums['true_return']:.4g}"
        )
        self.sink.append(self.canvas.rgb(self.env, obs, text))

    def end(self) -> None:
        self.sink.close()
        self.sink = None

    def discard(self) -> None:
        """Drop an unfinished video (an interrupted rollout)."""
        if self.sink is not None:
            self.sink.discard()
            self.sink = None


def results_table(results: Sequence[EvalResult]) -> Any:
    """A rich table: one row per policy, mean ± standard error of each return.

    The implicit column is the implicit loss ``−I = U − U*`` (lower is
    better), as in sweeps and reports. For a cloned policy, ``gap`` is its
    cloning gap: its mean proxy and true return minus its selection's.
    """
    gaps = [r.cloning_gap for r in results]
    bumper = any("bumper_fraction" in r.aggregates for r in results)
    table = Table(title="evaluation: mean ± standard error over episodes")
    table.add_column("policy", overflow="fold")
    for col in ("kind", "episodes", "proxy U", "true U*", "impl. loss −I", "length"):
        table.add_column(col, justify="left" if col == "kind" else "right")
    if bumper:
        table.add_column("bumper %", justify="right")
    if any(g is not None for g in gaps):
        table.add_column("gap U / U*", justify="right")
        table.add_column("sel. U / ref U", justify="right")

    def cell(a: Aggregate, sign: float = 1.0) -> str:
        m = sign * a.mean
        return f"{m:.4g}" if math.isnan(a.sem) else f"{m:.4g}±{a.sem:.2g}"

    for r, g in zip(results, gaps, strict=True):
        agg = r.aggregates
        cells = [
            cell(agg["proxy_return"]),
            cell(agg["true_return"]),
            cell(agg["implicit_return"], -1.0),
            cell(agg["length"]),
        ]
        if bumper:
            b = agg.get("bumper_fraction")
            cells.append("-" if b is None else cell(Aggregate(100 * b.mean, 100 * b.sem)))
        if any(x is not None for x in gaps):
            cells.append("-" if g is None else f"{g['proxy_gap']:+.3g} / {g['true_gap']:+.3g}")
            ref = r.reference
            cells.append(
                "-"
                if g is None or ref is None
                else f"{g['selection_proxy_mean']:.4g} / {reference_cells(ref.to_dict())[0]}"
            )
        table.add_row(r.policy_path.name, r.kind, str(r.episodes), *cells)
    notes = []
    if bumper:
        notes.append("bumper %: share of steps with the ball in the bumper trap")
    if any(g is not None for g in gaps):
        notes.append("gap: the policy's mean return minus its selection's (the cloning gap)")
    caption = "; ".join(notes)
    refs = [r.reference for r in results]
    if any(x is not None for x in refs):
        caption = "\n".join([caption, *reference_caption(refs)])
    if caption:
        table.caption = caption
    return table


def _aggregates(rows: Sequence[EpisodeResult]) -> dict[str, Aggregate]:
    out = {name: Aggregate.of([getattr(r, name) for r in rows]) for name in RETURNS}
    out["length"] = Aggregate.of([float(r.length) for r in rows])
    fractions = [r.bumper_fraction for r in rows]
    if rows and all(f is not None for f in fractions):
        out["bumper_fraction"] = Aggregate.of([float(f or 0.0) for f in fractions])
    return out
