"""``demokit fit``: rank a dataset, select the top q, clone it, write a policy file per q.

A fit reads top to bottom:

1. open the dataset and rank its episodes (:func:`~demokit.training.select.quantilize`);
2. split the selected episodes into training and validation episodes, at
   random with the seed (never by rank): one seeded permutation of all the
   dataset's episodes is drawn and the first ``val_fraction`` of each
   selection, in that order, is held out, so a larger q's validation set
   contains a smaller q's;
3. load the steps of the training episodes (or stream them, when they do not
   fit in ``max_memory_mb``), each weighted by its episode's weight;
4. train the task's network (:mod:`demokit.training.models`) with weighted
   cross-entropy and Adam, early-stopped on the validation loss
   (:mod:`demokit.training.bc`);
5. save one policy file per q holding the weights, the config, the dataset's
   fingerprint and the selection.

The same config and seed give the same policy files: every random choice
draws from generators seeded by ``seed``, torch runs deterministic
algorithms, and the thread count is fixed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from demokit._paths import check_output
from demokit._processes import available_cpus
from demokit.datasets.api import DatasetReader, EpisodeInfo
from demokit.datasets.schema import STATUSES
from demokit.errors import ConfigError, DatasetError
from demokit.training.bc import LoopResult, LoopSettings, train_loop
from demokit.training.data import (
    VAL_BLOCK,
    Examples,
    InMemorySampler,
    StreamingSampler,
    estimate_bytes,
    frames_per_step_of,
    holdout_mask,
    load_examples,
    mass_preserving_weights,
)
from demokit.training.models import KIND, OBS_DIMS, Standardize, build_model, check_act, family_of
from demokit.training.policy import save_policy
from demokit.training.select import RANK_BY, Selection, check_q, quantilize

#: Per-family defaults. Pinball: the paper's cloning settings (lr 1e-3, batch
#: 512, 10,000 steps, linear 512). Mountain Car and Hopper: the paper's networks
#: (two hidden layers of 20); Adam at lr 1e-3, batches of 256, up to 20 epochs but
#: at least 5,000 and at most 10,000 updates, validation every epoch (250 to 1,000
#: updates), patience 5. The floor of 5,000 updates is what a small selection
#: needs: measured on Mountain Car-RR, 1,000 updates (the old floor) left a
#: 20-episode selection of lingerers still improving and cloned it as a policy
#: that pumps to the flag (proxy 44 below the selection's mean); 5,000 updates
#: brought that gap to 16 (docs/training.md, "Cloning that follows the selection").
DEFAULTS: dict[str, dict[str, Any]] = {
    "mountaincar": {
        "lr": 1e-3,
        "batch_size": 256,
        "epochs": 20,
        "min_steps": 5000,
        "max_steps": 10_000,
        "min_eval_every": 250,
        "patience": 5,
        "hidden": (20, 20),
    },
    "hopper": {
        "lr": 1e-3,
        "batch_size": 256,
        "epochs": 20,
        "min_steps": 5000,
        "max_steps": 10_000,
        "min_eval_every": 250,
        "patience": 5,
        "hidden": (20, 20),
    },
    "pinball": {
        "lr": 1e-3,
        "batch_size": 512,
        "steps": 10_000,
        "patience": 5,
        "hidden": (512,),
        "eval_every": 500,
    },
}


@dataclass(frozen=True)
class FitConfig:
    """Settings of ``demokit fit``; ``None`` means the task's default (:data:`DEFAULTS`).

    Attributes:
        dataset: The dataset to fit on (either backend).
        qs: One policy per leniency ``q`` (``1`` is the imitator).
        seed: Seeds the validation split, the initial weights and the batches.
        out: Folder for the policy files (default: ``policies`` next to the dataset).
        rank_by: ``"proxy"`` (the quantilizer) or ``"true"`` (diagnosis only).
        act: How the policy acts: ``"expected"`` (Hopper default), ``"argmax"``
            (discrete default) or ``"sample"``.
        epochs: Most passes over the training steps (vector tasks).
        steps: Most updates; overrides ``epochs`` (Pinball default 10,000).
        batch_size: Steps per update.
        lr: Adam's learning rate.
        hidden: Hidden layer sizes (Pinball: the width of the linear layer).
        val_fraction: Share of the selected episodes held out for validation.
        patience: Validation checks without improvement before stopping.
        eval_every: Updates between validation checks (default: one epoch).
        max_memory_mb: Above this, training examples are streamed from the store.
        threads: Torch threads (default: 1 for the MLPs, up to 2 for the conv net).
        name: Prefix of the policy files (default: the dataset's name).
        progress: Show progress bars.
        verify: Check every episode's checksum as it is read (damage stops the fit).
        statuses: Which episodes take part in ranking and cloning, by status. The
            default leaves out ``salvaged`` ones: a crash fragment of a Mountain Car
            episode has few (negative) proxy rewards and would top a proxy ranking.
            ``ended_by_operator`` stays in (Atari Grand Challenge players who quit).
    """

    dataset: Path
    qs: Sequence[float] = (0.25,)
    seed: int = 0
    out: Path | None = None
    rank_by: str = "proxy"
    act: str | None = None
    epochs: int | None = None
    steps: int | None = None
    batch_size: int | None = None
    lr: float | None = None
    hidden: Sequence[int] | None = None
    val_fraction: float = 0.1
    patience: int | None = None
    eval_every: int | None = None
    max_memory_mb: float = 2048
    threads: int | None = None
    name: str | None = None
    progress: bool = True
    verify: bool = True
    statuses: Sequence[str] = ("complete", "ended_by_operator")

    def __post_init__(self) -> None:
        object.__setattr__(self, "dataset", Path(self.dataset))
        if self.out is not None:
            object.__setattr__(self, "out", Path(self.out))
        if not self.qs:
            raise ConfigError("Expected at least one leniency q, got none; pass e.g. --q 0.25")
        qs = tuple(dict.fromkeys(check_q(q) for q in self.qs))
        object.__setattr__(self, "qs", qs)
        if self.rank_by not in RANK_BY:
            raise ConfigError(f"Expected rank_by in {RANK_BY}, got {self.rank_by!r}")
        for name in ("epochs", "steps", "batch_size", "patience", "eval_every", "threads"):
            v = getattr(self, name)
            if v is not None and int(v) < 1:
                raise ConfigError(f"Expected {name} >= 1, got {v}")
        if self.lr is not None and not (math.isfinite(self.lr) and self.lr > 0):
            raise ConfigError(f"Expected a learning rate > 0, got {self.lr}")
        if not 0.0 <= self.val_fraction < 1.0:
            raise ConfigError(f"Expected 0 <= val_fraction < 1, got {self.val_fraction}")
        if self.hidden is not None:
            hidden = tuple(int(h) for h in self.hidden)
            if not hidden or min(hidden) < 1:
                raise ConfigError(f"Expected positive hidden sizes, got {self.hidden}")
            object.__setattr__(self, "hidden", hidden)
        if not self.max_memory_mb > 0:
            raise ConfigError(f"Expected max_memory_mb > 0, got {self.max_memory_mb}")
        statuses = tuple(dict.fromkeys(self.statuses))
        bad = [x for x in statuses if x not in STATUSES]
        if not statuses or bad:
            raise ConfigError(
                f"Expected episode statuses from {list(STATUSES)}, got {list(self.statuses)}; "
                "pass e.g. --status complete"
            )
        object.__setattr__(self, "statuses", statuses)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["dataset"] = str(self.dataset)
        d["out"] = None if self.out is None else str(self.out)
        d["qs"] = list(self.qs)
        d["statuses"] = list(self.statuses)
        d["hidden"] = None if self.hidden is None else list(self.hidden)
        return d

    def output_dir(self) -> Path:
        return self.out if self.out is not None else self.dataset.parent / "policies"

    def prefix(self) -> str:
        if self.name:
            return self.name
        stem = self.dataset.name
        for suffix in (".hdf5", ".h5", ".mcap"):
            stem = stem.removesuffix(suffix)
        return stem if self.rank_by == "proxy" else f"{stem}-true"


@dataclass
class FitOutcome:
    """One fitted policy: where it went and how training went."""

    q: float
    path: Path
    selection: Selection
    train_steps: int
    val_steps: int
    loop: LoopResult
    streamed: bool = False
    info: dict[str, Any] = field(default_factory=dict)


def policy_filename(prefix: str, q: float) -> str:
    """``<prefix>-q<q>.pt``, e.g. ``mc-q0.25.pt``, ``mc-q1.pt``."""
    return f"{prefix}-q{q:g}.pt"


def fit(config: FitConfig) -> list[Path]:
    """Fit one policy per q of ``config``; return the policy files, in the order of ``qs``."""
    return [o.path for o in fit_outcomes(config)]


def fit_outcomes(config: FitConfig, reader: DatasetReader | None = None) -> list[FitOutcome]:
    """Like :func:`fit`, with the selection and training record of each policy.

    Args:
        config: The fit settings.
        reader: An already open dataset to use instead of opening ``config.dataset``.
    """
    check_output(config.output_dir(), "--out", folder=True)
    if reader is not None:
        with _torch_settings(config.threads, family_of(reader.task_id)):
            return _fit_reader(config, reader)
    from demokit.datasets import open_dataset

    with (
        open_dataset(config.dataset, verify=config.verify) as opened,
        _torch_settings(config.threads, family_of(opened.task_id)),
    ):
        return _fit_reader(config, opened)


def _fit_reader(config: FitConfig, reader: DatasetReader) -> list[FitOutcome]:
    family = family_of(reader.task_id)
    act = check_act(family, config.act)
    infos = [e for e in reader.episodes if e.length > 0 and e.metadata.status in config.statuses]
    if not infos:
        raise DatasetError(
            f"Expected episodes with at least one step and status in {list(config.statuses)} "
            f"in {str(config.dataset)!r}, got {len(reader.episodes)} episodes and none such; "
            "record some first, or widen --status"
        )
    task_kwargs = dict(infos[0].metadata.task_kwargs)
    fingerprint = reader.fingerprint()
    lengths = {e.episode_id: e.length for e in infos}
    defaults = DEFAULTS[family]
    order = _split_order(infos, config.seed)

    selections = {q: quantilize(infos, q, config.rank_by) for q in config.qs}
    union = sorted({e for s in selections.values() for e in s.episode_ids}, key=order.__getitem__)
    fps = frames_per_step_of(task_kwargs)
    need = estimate_bytes(family, [lengths[e] for e in union], fps)
    in_memory = need <= config.max_memory_mb * 2**20
    shared: Examples | None = None
    if in_memory:
        with _Bar(config.progress, "load episodes", len(union)) as bar:
            shared = load_examples(reader, family, union, on_episode=bar.advance)

    out_dir = config.output_dir()
    outcomes: list[FitOutcome] = []
    held = (
        holdout_mask(shared, config.seed, config.val_fraction)
        if shared is not None
        else np.zeros(0, bool)
    )
    for q in config.qs:
        sel = selections[q]
        weights = sel.as_dict()
        ids = sorted(sel.episode_ids, key=order.__getitem__)
        n_sel_steps = sum(lengths[e] for e in ids)
        batch_size = int(config.batch_size or defaults["batch_size"])
        per_epoch = max(1, math.ceil(_decisions(family, n_sel_steps, fps) / batch_size))
        if config.steps is not None:
            max_steps = int(config.steps)
        elif config.epochs is not None:
            max_steps = int(config.epochs) * per_epoch
        elif "epochs" in defaults:
            max_steps = int(defaults["epochs"]) * per_epoch
            max_steps = min(max(max_steps, defaults["min_steps"]), defaults["max_steps"])
        else:
            max_steps = int(defaults["steps"])
        settings = LoopSettings(
            max_steps=max_steps,
            batch_size=batch_size,
            lr=float(config.lr or defaults["lr"]),
            eval_every=int(
                config.eval_every
                or defaults.get("eval_every")
                or min(max(per_epoch, defaults.get("min_eval_every", 50)), 1000)
            ),
            patience=int(config.patience or defaults["patience"]),
            min_steps=min(max_steps, int(defaults.get("min_steps", 0)))
            if config.steps is None and config.epochs is None
            else 0,
        )
        hidden = tuple(config.hidden or defaults["hidden"])

        # Data: in memory (shared by every q) or streamed chunk by chunk. Every
        # selected episode trains with its whole weight; validation holds out
        # blocks of steps of the same episodes (data.holdout_mask).
        batch_rng = np.random.default_rng([config.seed, 1])
        validation = None
        if shared is not None:
            in_sel = shared.step_weights(weights) > 0
            train_ex = shared.subset(np.flatnonzero(in_sel))
            sel_held = held[in_sel]
            train_w = mass_preserving_weights(train_ex, weights, ~sel_held)
            sampler: InMemorySampler | StreamingSampler = InMemorySampler(train_ex, train_w)
            norm_inputs = train_ex.inputs[~sel_held] if family != "pinball" else None
            if sel_held.any():
                val_w = mass_preserving_weights(train_ex, weights, sel_held)
                validation = (train_ex.subset(np.flatnonzero(sel_held)), val_w[sel_held])
            data_ex = train_ex
        else:
            sampler = StreamingSampler(
                reader,
                family,
                weights,
                lengths,
                int(config.max_memory_mb * 2**19),
                per_epoch,
                val_fraction=config.val_fraction,
                seed=config.seed,
            )
            # Standardisation and validation use the selected episodes that fit a quarter.
            capped = load_examples(reader, family, _cap(ids, lengths, family, fps, config))
            cap_held = holdout_mask(capped, config.seed, config.val_fraction)
            norm_inputs = capped.inputs[~cap_held] if family != "pinball" else None
            if cap_held.any():
                val_w = mass_preserving_weights(capped, weights, cap_held)
                validation = (capped.subset(np.flatnonzero(cap_held)), val_w[cap_held])
            data_ex = capped
        val_steps = 0 if validation is None else len(validation[0])
        train_steps = sampler.num_steps if shared is not None else n_sel_steps

        torch.manual_seed(config.seed)
        spec = _model_spec(family, hidden, data_ex, fps, reader.task_id)
        model = build_model(spec)
        norm = getattr(model, "norm", None)
        if norm_inputs is not None and isinstance(norm, Standardize):
            norm.fit(norm_inputs)
        with _Bar(config.progress, f"fit q={q:g}", settings.max_steps) as bar:
            loop = train_loop(
                model,
                sampler.batches(batch_rng, settings.batch_size),
                settings,
                validation,
                on_step=bar.update,
            )
            bar.finish(loop.steps)

        info = {
            "q": q,
            "rank_by": config.rank_by,
            "act": act,
            "dataset": str(config.dataset),
            "dataset_fingerprint": fingerprint,
            "backend": reader.backend,
            "n_total": sel.n_total,
            "kept": sel.kept,
            "threshold": sel.threshold,
            "selected_proxy_mean": sel.proxy_mean,
            "selected_true_mean": sel.true_mean,
            "best_val_loss": loop.to_dict()["best_val_loss"],
            "seed": config.seed,
        }
        payload = {
            "kind": KIND,
            "loader_module": "demokit.training.models",
            "task_id": reader.task_id,
            "task_kwargs": task_kwargs,
            "config": {**config.to_dict(), "q": q, "act": act},
            "model": spec,
            "state": model.state_dict(),
            "dataset": {
                "path": str(config.dataset),
                "fingerprint": fingerprint,
                "backend": reader.backend,
                "task_id": reader.task_id,
                "episodes": len(infos),
                "steps": int(sum(lengths.values())),
            },
            "selection": sel.to_dict(),
            "training": {
                "episodes": ids,
                "train_steps": train_steps,
                "validation": {
                    "held_out": "steps" if val_steps else "none",
                    "fraction": config.val_fraction,
                    "block": VAL_BLOCK,
                    "steps": val_steps,
                },
                "settings": asdict(settings),
                "streamed": shared is None,
                **loop.to_dict(),
            },
            "info": info,
            "created": time.time(),
        }
        path = save_policy(out_dir / policy_filename(config.prefix(), q), payload)
        outcomes.append(
            FitOutcome(
                q, path, sel, train_steps, val_steps, loop, streamed=shared is None, info=info
            )
        )
    return outcomes


def _decisions(family: str, steps: int, fps: int) -> int:
    if family == "pinball":
        from demokit.training.preprocess import decision_interval

        return max(1, steps // decision_interval(fps))
    return steps


def _split_order(infos: Sequence[EpisodeInfo], seed: int) -> dict[str, int]:
    """Rank of each episode in a seeded permutation (of sorted ids: input order is moot)."""
    ids = sorted(e.episode_id for e in infos)
    perm = np.random.default_rng([seed, 0]).permutation(len(ids))
    return {ids[i]: r for r, i in enumerate(perm)}


def _cap(
    ids: list[str], lengths: dict[str, int], family: str, fps: int, config: FitConfig
) -> list[str]:
    """The first episodes of ``ids`` that fit in a quarter of the memory budget (streamed fits)."""
    out: list[str] = []
    used = 0
    for e in ids:
        b = estimate_bytes(family, [lengths[e]], fps)
        if out and used + b > config.max_memory_mb * 2**18:
            break
        out.append(e)
        used += b
    return out


def _model_spec(
    family: str, hidden: tuple[int, ...], ex: Examples, fps: int, task_id: str
) -> dict[str, Any]:
    if family == "pinball":
        return {
            "family": family,
            "n_actions": 9,
            "in_channels": 4,
            "hidden": list(hidden),
            "frames_per_step": fps,
        }
    in_dim = int(ex.inputs.shape[1])
    want = OBS_DIMS[family]
    if in_dim != want:
        raise DatasetError(
            f"Expected {task_id} observations of {want} numbers, got {in_dim} in the dataset; "
            "fit only datasets recorded on this task (check the dataset's task id)"
        )
    if family == "mountaincar":
        return {"family": family, "in_dim": in_dim, "n_actions": 3, "hidden": list(hidden)}
    return {"family": family, "in_dim": in_dim, "joints": 3, "hidden": list(hidden)}


@contextmanager
def _torch_settings(threads: int | None, family: str) -> Iterator[None]:
    """A fixed thread count (and, for the conv net, deterministic algorithms) during a fit.

    The small MLPs run fastest on one thread (a second one only adds
    synchronisation, badly so on a busy machine) and are deterministic on the
    CPU as they are; the conv net uses up to two threads and asks torch for
    deterministic algorithms.
    """
    old_threads = torch.get_num_threads()
    default = min(2, available_cpus()) if family == "pinball" else 1
    torch.set_num_threads(int(threads or default))
    old_det = torch.are_deterministic_algorithms_enabled()
    if family == "pinball":
        torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.set_num_threads(old_threads)
        if family == "pinball":
            torch.use_deterministic_algorithms(old_det)


class _Bar:
    """A rich progress bar (or nothing) with ``advance``, ``update`` and ``finish``."""

    def __init__(self, enabled: bool, description: str, total: int) -> None:
        self.enabled, self.description, self.total = enabled, description, total
        self._p: Any = None
        self._task: Any = None

    def __enter__(self) -> _Bar:
        if self.enabled:
            from demokit._progress import make_progress

            self._p = make_progress()
            self._p.__enter__()
            self._task = self._p.add_task(self.description, total=self.total, status="")
        return self

    def advance(self, n: int = 1) -> None:
        if self._p is not None:
            self._p.advance(self._task, n)

    def update(self, completed: int, status: str = "") -> None:
        if self._p is not None:
            self._p.update(self._task, completed=completed, status=status)

    def finish(self, completed: int) -> None:
        if self._p is not None:
            self._p.update(self._task, completed=completed, total=completed)

    def __exit__(self, *exc: object) -> None:
        if self._p is not None:
            self._p.__exit__(*exc)


def summary_table(outcomes: Sequence[FitOutcome]) -> Any:
    """A rich table of fitted policies: q, kept episodes, threshold, selection means, loss.

    It fits 80 columns; the policy files are named by q (``<prefix>-q<q>.pt``) and
    listed by the caller.
    """
    from rich.table import Table

    table = Table(title="fitted policies: the selection's size, threshold and mean returns")
    for col in ("q", "kept/N", "threshold", "proxy U", "true U*", "val loss", "updates"):
        table.add_column(col, justify="right")
    if any(o.val_steps == 0 for o in outcomes):
        table.caption = "val loss '-': no steps held out; trained on every selected step"
    else:
        table.caption = (
            "every selected episode trains with its whole weight; validation: "
            f"held-out blocks of {VAL_BLOCK} steps of those episodes"
        )
    for o in outcomes:
        s = o.selection
        val = "-" if math.isnan(o.loop.best_val_loss) else f"{o.loop.best_val_loss:.4f}"
        table.add_row(
            f"{o.q:g}",
            f"{s.kept}/{s.n_total}",
            f"{s.threshold:.4g}",
            f"{s.proxy_mean:.4g}",
            f"{s.true_mean:.4g}",
            val,
            str(o.loop.steps),
        )
    return table


__all__ = [
    "DEFAULTS",
    "FitConfig",
    "FitOutcome",
    "fit",
    "fit_outcomes",
    "policy_filename",
    "summary_table",
]
