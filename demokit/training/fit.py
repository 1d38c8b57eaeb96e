"""``demokit fit``: rank a dataset, select the top q, clone it, write a policy file per q.

:func:`fit` reads top to bottom, in four steps:

1. **resolve** (:func:`resolve`): pick the model family from the task's spaces
   (:func:`~demokit.training.models.family_of`), keep the episodes that take
   part, rank them and select the top q for every q
   (:func:`~demokit.training.select.quantilize`), and decide whether their
   steps fit in ``max_memory_mb``;
2. **load** (:func:`load_steps`, then :func:`select_steps` per q): read the
   selected episodes' steps once for every q (or, when they do not fit, stream
   them chunk by chunk while training), each weighted by its episode's weight;
   validation holds out blocks of steps of every selected episode
   (:func:`~demokit.training.data.holdout_mask`), the same blocks in every q;
3. **train** (:func:`train`): the family's network, with weighted
   cross-entropy and Adam, until the validation loss stops improving within a
   budget of updates (:func:`~demokit.training.bc.train_loop`), then, for
   families that refit (Mountain Car-RR), a fresh network on every selected
   step for as many updates; and the selection's luck-free reference
   (:func:`reference`, :mod:`~demokit.training.reference`);
4. **save** (:func:`save`): one policy file per q holding the weights, the
   config, the dataset's fingerprint, the selection, where training stopped
   and the reference.

The same config and seed give the same policy files on the same device: every
random choice draws from generators seeded by ``seed``, torch runs
deterministic algorithms, and the thread count is fixed.
"""

from __future__ import annotations

import functools
import math
import os
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from demokit._paths import check_output
from demokit._progress import Bar
from demokit._tables import Table
from demokit.datasets import open_dataset
from demokit.datasets.core.api import DatasetReader, EpisodeInfo
from demokit.errors import DatasetError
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
from demokit.training.device import resolve_device
from demokit.training.fit_config import DEFAULTS, FitConfig
from demokit.training.models import (
    KIND,
    ClonedPolicy,
    ModelFamily,
    Standardize,
    build_model,
    check_act,
    family_of,
)
from demokit.training.policy import save_policy
from demokit.training.preprocess import decision_interval
from demokit.training.reference import (
    Reference,
    luck_free_reference,
    reference_caption,
    reference_cells,
)
from demokit.training.select import Selection, checked_rows, quantilize


@dataclass
class FitOutcome:
    """One fitted policy: the policy itself, its file, and how training went.

    Attributes:
        q: The leniency.
        path: The policy file written.
        policy: The fitted policy, ready to play (what :func:`load_policy` gives back
            from ``path``, on the fit's device).
        selection: The episodes the q-quantilizer kept, with their weights.
        train_steps: Steps (decisions) it trained on.
        val_steps: Steps held out for validation.
        loop: The training record.
        streamed: The steps were streamed from the store, not held in memory.
        info: What the policy file says about itself under ``info``.
        reference: The selection's luck-free reference (or why there is none).
    """

    q: float
    path: Path
    policy: ClonedPolicy
    selection: Selection
    train_steps: int
    val_steps: int
    loop: LoopResult
    streamed: bool = False
    info: dict[str, Any] = field(default_factory=dict)
    reference: Reference | None = None


def policy_filename(prefix: str, q: float) -> str:
    """``<prefix>-q<q>.pt``, e.g. ``mc-q0.25.pt``, ``mc-q1.pt``."""
    return f"{prefix}-q{q:g}.pt"


#: Bytes in a MiB (``max_memory_mb`` is in MiB).
MIB = 2**20

#: Share of ``max_memory_mb`` a streamed fit holds as one chunk of training steps.
STREAM_CHUNK_SHARE = 1 / 2

#: Share of ``max_memory_mb`` a streamed fit holds for standardisation and validation.
STREAM_HELD_SHARE = 1 / 4


def fit(config: FitConfig, reader: DatasetReader | None = None) -> list[FitOutcome]:
    """Fit one policy per q of ``config``: resolve, load, train, save.

    Args:
        config: The fit settings.
        reader: An already open dataset to use instead of opening ``config.dataset``.

    Returns:
        One :class:`FitOutcome` per q, in the order of ``config.qs``; each holds its
        policy (``.policy``) and its file (``.path``).
    """
    check_output(config.output_dir(), "--out", folder=True)
    device = resolve_device(config.device)
    with _opened(config, reader) as dataset:
        plan = resolve(config, dataset, device)
        with _torch_settings(config.threads, plan.family, device):
            shared = load_steps(plan)
            outcomes: list[FitOutcome] = []
            for q in config.qs:
                data = select_steps(plan, q, shared)
                model, spec, loop = train(plan, data)
                ref = reference(plan, data.selection)
                outcomes.append(save(plan, data, model, spec, loop, ref))
    return outcomes


#: FitConfig fields that do not change a fit's numbers (where files go, what is shown;
#: the dataset is identified by its fingerprint, not its path).
_PRESENTATION_FIELDS = ("dataset", "out", "name", "progress", "verify")

#: Settings whose default is one value of the family's (:data:`DEFAULTS`).
_PLAIN_DEFAULTS = ("lr", "batch_size", "hidden", "patience", "reference_episodes")


@functools.lru_cache(maxsize=16)
def _cached_family(task_id: str) -> ModelFamily:
    """:func:`~demokit.training.models.family_of`, once per task (it makes the task's env)."""
    return family_of(task_id)


def resolved_settings(config: FitConfig, task_id: str) -> dict[str, Any]:
    """What decides the policies a fit of ``config`` on ``task_id`` writes, defaults applied.

    The config's own settings (without paths, names and progress bars) with
    the family's defaults (:data:`DEFAULTS`) filled in where it leaves them
    ``None``, the family's rules for the length and the validation interval
    (its remaining defaults), and the act mode and torch thread count as
    :func:`fit` resolves them. A change to any of them, in the config
    or in demokit's defaults, changes this dict: sweeps key their cells on it.

    Raises:
        ConfigError: For a task without a cloning model, or an act mode its family lacks.
    """
    family = _cached_family(task_id)
    defaults = {k: list(v) if isinstance(v, tuple) else v for k, v in DEFAULTS[family.name].items()}
    settings = {k: v for k, v in config.to_dict().items() if k not in _PRESENTATION_FIELDS}
    for name in _PLAIN_DEFAULTS:
        if settings[name] is None:
            settings[name] = defaults[name]
        defaults.pop(name)
    family_refit = bool(defaults.pop("refit", False))
    settings["refit"] = family_refit if config.refit is None else bool(config.refit)
    settings["act"] = check_act(family, config.act)
    settings["threads"] = int(config.threads or default_threads(family))
    # The length and the validation interval depend on the selection's size
    # (epochs, floors, caps): the family's rules for them stay as they are.
    return {"config": settings, "family": family.name, "defaults": defaults}


# --- 1. resolve ---------------------------------------------------------------------


@dataclass(frozen=True)
class FitPlan:
    """What a fit decided before reading any step.

    Attributes:
        config: The settings.
        reader: The open dataset.
        family: The task's model family.
        act: How the policies act.
        device: Where training runs.
        episodes: The episodes that take part (status and length).
        lengths: Steps of each of them, by episode id.
        order: Each episode's rank in the seeded permutation that orders the steps.
        selections: The selection of every q.
        task_kwargs: The task's keyword arguments (from the first episode).
        frames_per_step: The emulator frameskip of frame episodes (else 1).
        fingerprint: The dataset's fingerprint.
        in_memory: The steps of every selection fit in ``max_memory_mb``.
        union: The episodes of all selections, in ``order``.
    """

    config: FitConfig
    reader: DatasetReader
    family: ModelFamily
    act: str
    device: torch.device
    episodes: tuple[EpisodeInfo, ...]
    lengths: dict[str, int]
    order: dict[str, int]
    selections: dict[float, Selection]
    task_kwargs: dict[str, Any]
    frames_per_step: int
    fingerprint: str
    in_memory: bool
    union: tuple[str, ...]

    @property
    def defaults(self) -> dict[str, Any]:
        """The family's defaults (:data:`DEFAULTS`)."""
        return DEFAULTS[self.family.name]

    @property
    def refit(self) -> bool:
        """Whether each q refits on every selected step (the config's, else the family's)."""
        if self.config.refit is not None:
            return bool(self.config.refit)
        return bool(self.defaults.get("refit", False))


def resolve(
    config: FitConfig, reader: DatasetReader, device: torch.device | None = None
) -> FitPlan:
    """The family, the episodes, the selections and the memory plan of a fit.

    Raises:
        DatasetError: When no episode takes part.
    """
    family = family_of(reader.task_id)
    act = check_act(family, config.act)
    infos = [e for e in reader.episodes if e.length > 0 and e.metadata.status in config.statuses]
    if not infos:
        raise DatasetError(
            f"Expected episodes with at least one step and status in {list(config.statuses)} "
            f"in {str(config.dataset)!r}, got {len(reader.episodes)} episodes and none such; "
            "record some first, or widen --status"
        )
    checked_rows(reader, infos, config.verify, "fit")  # what the selections rank
    task_kwargs = dict(infos[0].metadata.task_kwargs)
    lengths = {e.episode_id: e.length for e in infos}
    order = _split_order(infos, config.seed)
    selections = {q: quantilize(infos, q, config.rank_by) for q in config.qs}
    union = sorted({e for s in selections.values() for e in s.episode_ids}, key=order.__getitem__)
    fps = frames_per_step_of(task_kwargs)
    need = estimate_bytes(family, [lengths[e] for e in union], fps)
    return FitPlan(
        config=config,
        reader=reader,
        family=family,
        act=act,
        device=torch.device("cpu") if device is None else device,
        episodes=tuple(infos),
        lengths=lengths,
        order=order,
        selections=selections,
        task_kwargs=task_kwargs,
        frames_per_step=fps,
        fingerprint=reader.fingerprint(),
        in_memory=need <= config.max_memory_mb * MIB,
        union=tuple(union),
    )


def _split_order(infos: Sequence[EpisodeInfo], seed: int) -> dict[str, int]:
    """Rank of each episode in a seeded permutation (of sorted ids: input order is moot)."""
    ids = sorted(e.episode_id for e in infos)
    perm = np.random.default_rng([seed, 0]).permutation(len(ids))
    return {ids[i]: r for r, i in enumerate(perm)}


# --- 2. load ------------------------------------------------------------------------


@dataclass
class TrainingData:
    """One q's steps: a sampler of weighted training batches, and validation steps.

    Attributes:
        q: The leniency.
        selection: Its selection.
        episode_ids: The selected episodes, in the plan's order.
        sampler: Draws the weighted training batches.
        validation: Held-out steps and their weights, or ``None``.
        norm_inputs: Training inputs to standardise vector inputs with (``None`` for frames).
        train_steps: Steps (decisions) it trains on.
        val_steps: Steps held out.
        settings: The loop's settings for this q.
        hidden: The network's hidden sizes.
        streamed: The sampler streams from the store.
        refit: Draws batches of every selected step, held-out ones included, for
            the refit (:func:`train`); ``None`` when the family does not refit, or
            nothing is held out, or the steps are streamed.
        refit_norm_inputs: The inputs the refit standardises with.
    """

    q: float
    selection: Selection
    episode_ids: list[str]
    sampler: InMemorySampler | StreamingSampler
    validation: tuple[Examples, np.ndarray] | None
    norm_inputs: np.ndarray | None
    train_steps: int
    val_steps: int
    settings: LoopSettings
    hidden: tuple[int, ...]
    streamed: bool
    refit: InMemorySampler | None = None
    refit_norm_inputs: np.ndarray | None = None


@dataclass(frozen=True)
class SharedSteps:
    """The steps of every selected episode, held in memory for all q.

    Attributes:
        examples: The steps.
        held: Which of them validation holds out (the same in every q).
    """

    examples: Examples
    held: np.ndarray


def load_steps(plan: FitPlan) -> SharedSteps | None:
    """The steps of every selected episode, read once for all q; ``None`` when streamed."""
    if not plan.in_memory:
        return None
    with Bar("load episodes", len(plan.union), enabled=plan.config.progress, stage="load") as bar:
        ex = load_examples(plan.reader, plan.family, plan.union, on_episode=bar.advance)
    return SharedSteps(ex, holdout_mask(ex, plan.config.seed, plan.config.val_fraction))


def select_steps(plan: FitPlan, q: float, shared: SharedSteps | None) -> TrainingData:
    """One q's training and validation steps, from ``shared`` or streamed from the store.

    Every selected episode trains with its whole weight; validation holds out
    blocks of steps of the same episodes (:func:`~demokit.training.data.holdout_mask`).
    """
    config, family = plan.config, plan.family
    sel = plan.selections[q]
    weights = sel.as_dict()
    ids = sorted(sel.episode_ids, key=plan.order.__getitem__)
    n_sel_steps = sum(plan.lengths[e] for e in ids)
    batch_size = int(config.batch_size or plan.defaults["batch_size"])
    per_epoch = max(
        1, math.ceil(_decisions(family, n_sel_steps, plan.frames_per_step) / batch_size)
    )
    settings = _loop_settings(config, plan.defaults, batch_size, per_epoch)
    validation = None
    refit: InMemorySampler | None = None
    refit_norm: np.ndarray | None = None
    if shared is not None:
        in_sel = shared.examples.step_weights(weights) > 0
        train_ex = shared.examples.subset(np.flatnonzero(in_sel))
        sel_held = shared.held[in_sel]
        sampler: InMemorySampler | StreamingSampler = InMemorySampler(
            train_ex, mass_preserving_weights(train_ex, weights, ~sel_held)
        )
        norm_inputs = None if family.frames else train_ex.inputs[~sel_held]
        if sel_held.any():
            val_w = mass_preserving_weights(train_ex, weights, sel_held)
            validation = (train_ex.subset(np.flatnonzero(sel_held)), val_w[sel_held])
            if plan.refit:
                refit = InMemorySampler(train_ex, weights)
                refit_norm = None if family.frames else train_ex.inputs
        train_steps = sampler.num_steps
    else:
        budget = config.max_memory_mb * MIB
        sampler = StreamingSampler(
            plan.reader,
            family,
            weights,
            plan.lengths,
            int(budget * STREAM_CHUNK_SHARE),
            per_epoch,
            val_fraction=config.val_fraction,
            seed=config.seed,
            frames_per_step=plan.frames_per_step,
        )
        # Standardisation and validation use the selected episodes, in the plan's
        # order, whose steps fit in STREAM_HELD_SHARE of the budget.
        held_ids = _fitting(ids, plan, budget * STREAM_HELD_SHARE)
        capped = load_examples(plan.reader, family, held_ids)
        cap_held = holdout_mask(capped, config.seed, config.val_fraction)
        norm_inputs = None if family.frames else capped.inputs[~cap_held]
        if cap_held.any():
            val_w = mass_preserving_weights(capped, weights, cap_held)
            validation = (capped.subset(np.flatnonzero(cap_held)), val_w[cap_held])
        train_steps = sampler.num_steps
    return TrainingData(
        q=q,
        selection=sel,
        episode_ids=ids,
        sampler=sampler,
        validation=validation,
        norm_inputs=norm_inputs,
        train_steps=train_steps,
        val_steps=0 if validation is None else len(validation[0]),
        settings=settings,
        hidden=tuple(config.hidden or plan.defaults["hidden"]),
        streamed=shared is None,
        refit=refit,
        refit_norm_inputs=refit_norm,
    )


def _loop_settings(
    config: FitConfig, defaults: dict[str, Any], batch_size: int, per_epoch: int
) -> LoopSettings:
    """Updates, validation interval and patience: the config's, else the family's defaults."""
    if config.steps is not None:
        max_steps = int(config.steps)
    elif config.epochs is not None:
        max_steps = int(config.epochs) * per_epoch
    elif "epochs" in defaults:
        max_steps = int(defaults["epochs"]) * per_epoch
        max_steps = min(max(max_steps, defaults["min_steps"]), defaults["max_steps"])
    else:
        max_steps = int(defaults["steps"])
    return LoopSettings(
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


def _decisions(family: ModelFamily, steps: int, fps: int) -> int:
    """Training examples in ``steps`` env steps: one per step, or one per decision of frames."""
    if family.frames:
        return max(1, steps // decision_interval(fps))
    return steps


def _fitting(ids: list[str], plan: FitPlan, max_bytes: float) -> list[str]:
    """The first episodes of ``ids`` whose steps fit in ``max_bytes`` (at least one)."""
    out: list[str] = []
    used = 0
    for e in ids:
        b = estimate_bytes(plan.family, [plan.lengths[e]], plan.frames_per_step)
        if out and used + b > max_bytes:
            break
        out.append(e)
        used += b
    return out


# --- 3. train -----------------------------------------------------------------------


def train(plan: FitPlan, data: TrainingData) -> tuple[nn.Module, dict[str, Any], LoopResult]:
    """Build the family's network (seeded), standardise its inputs, run the loop.

    The loop trains until the validation loss stops improving (``patience``
    checks without a better one), within the budget of ``max_steps`` updates.
    Families whose defaults say ``refit`` (Mountain Car-RR's) then train a fresh
    network of the same seed on every selected step, the held-out ones
    included, for as many updates as that run took (:data:`DEFAULTS`): validation
    picks the length, and no step of a small selection is left out of the policy.

    Returns:
        The trained network (holding its best weights, or the refit's, on the
        plan's device), its model spec and the training record of the run on
        validation (with ``refit_updates`` set when it refitted).
    """
    spec = plan.family.spec(data.hidden, plan.frames_per_step)
    model, loop = _run(
        plan, data, spec, data.sampler, data.norm_inputs, data.settings, data.validation, "fit"
    )
    if data.refit is not None:
        settings = replace(data.settings, max_steps=loop.steps, min_steps=0)
        model, refit = _run(
            plan, data, spec, data.refit, data.refit_norm_inputs, settings, None, "refit"
        )
        loop.refit_updates = refit.steps
        loop.seconds += refit.seconds
        loop.final_train_loss = refit.final_train_loss
    return model, spec, loop


def _run(
    plan: FitPlan,
    data: TrainingData,
    spec: dict[str, Any],
    sampler: InMemorySampler | StreamingSampler,
    norm_inputs: np.ndarray | None,
    settings: LoopSettings,
    validation: tuple[Examples, np.ndarray] | None,
    what: str,
) -> tuple[nn.Module, LoopResult]:
    """A fresh network of the fit's seed, standardised on ``norm_inputs``, trained by the loop."""
    config = plan.config
    batch_rng = np.random.default_rng([config.seed, 1])
    torch.manual_seed(config.seed)
    model = build_model(spec)
    norm = getattr(model, "norm", None)
    if isinstance(norm, Standardize) and norm_inputs is not None:
        norm.fit(norm_inputs)
    model.to(plan.device)
    with Bar(
        f"{what} q={data.q:g}", settings.max_steps, enabled=config.progress, stage="fit"
    ) as bar:
        loop = train_loop(
            model,
            sampler.batches(batch_rng, settings.batch_size),
            settings,
            validation,
            on_step=bar.update,
        )
        bar.finish(loop.steps)
    return model, loop


def reference(plan: FitPlan, selection: Selection) -> Reference:
    """The selection's luck-free reference (:mod:`~demokit.training.reference`)."""
    n = plan.config.reference_episodes
    n = int(plan.defaults["reference_episodes"] if n is None else n)
    with Bar(
        f"reference q={selection.q:g}", n, enabled=plan.config.progress and n > 0, stage="reference"
    ) as bar:
        return luck_free_reference(plan.reader.episodes, selection, n, on_episode=bar.advance)


# --- 4. save ------------------------------------------------------------------------


def save(
    plan: FitPlan,
    data: TrainingData,
    model: nn.Module,
    spec: dict[str, Any],
    loop: LoopResult,
    ref: Reference | None = None,
) -> FitOutcome:
    """Write the policy file of one q; return its outcome with the policy."""
    if ref is None:
        ref = Reference("off", "no reference: not computed")
    config, reader, sel, q = plan.config, plan.reader, data.selection, data.q
    info = {
        "q": q,
        "rank_by": config.rank_by,
        "act": plan.act,
        "dataset": str(config.dataset),
        "dataset_fingerprint": plan.fingerprint,
        "backend": reader.backend,
        "n_total": sel.n_total,
        "kept": sel.kept,
        "threshold": sel.threshold,
        "selected_proxy_mean": sel.proxy_mean,
        "selected_true_mean": sel.true_mean,
        "best_val_loss": loop.to_dict()["best_val_loss"],
        "stopping": {
            "updates": loop.steps,
            "max_updates": loop.max_steps,
            "reason": loop.stop_reason,
            "best_step": loop.best_step,
            "best_val_loss": loop.to_dict()["best_val_loss"],
            "refit_updates": loop.refit_updates,
        },
        "reference": ref.to_dict(),
        "seed": config.seed,
    }
    payload = {
        "kind": KIND,
        "loader_module": "demokit.training.models",
        "task_id": reader.task_id,
        "task_kwargs": plan.task_kwargs,
        "config": {**config.to_dict(), "q": q, "act": plan.act},
        "model": spec,
        "state": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "dataset": {
            "path": str(config.dataset),
            "fingerprint": plan.fingerprint,
            "backend": reader.backend,
            "task_id": reader.task_id,
            "episodes": len(plan.episodes),
            "steps": int(sum(plan.lengths.values())),
        },
        "selection": sel.to_dict(),
        "training": {
            "episodes": data.episode_ids,
            "train_steps": data.train_steps,
            "validation": {
                "held_out": "steps" if data.val_steps else "none",
                "fraction": config.val_fraction,
                "block": VAL_BLOCK,
                "steps": data.val_steps,
            },
            "settings": asdict(data.settings),
            "streamed": data.streamed,
            "device": plan.device.type,
            **loop.to_dict(),
        },
        "info": info,
        "created": time.time(),
    }
    path = save_policy(config.output_dir() / policy_filename(config.prefix(), q), payload)
    policy = ClonedPolicy(model, spec, reader.task_id, act=plan.act)
    return FitOutcome(
        q=q,
        path=path,
        policy=policy,
        selection=sel,
        train_steps=data.train_steps,
        val_steps=data.val_steps,
        loop=loop,
        streamed=data.streamed,
        info=info,
        reference=ref,
    )


# --- torch and dataset set-up --------------------------------------------------------


def _opened(config: FitConfig, reader: DatasetReader | None) -> Any:
    """``reader`` as it is, or the dataset of ``config`` opened (and closed after)."""
    if reader is not None:
        return nullcontext(reader)

    return open_dataset(config.dataset, verify=config.verify)


def default_threads(family: ModelFamily) -> int:
    """Torch threads of a fit that sets none: 1, for every family.

    The small MLPs are fastest on one. For the conv net it was chosen by
    measurement (benchmarks/bench_cnn_threads.py, docs/training.md): on two
    cores shared with other work a second thread made an update at batch 512
    about half as fast (and one at batch 32 a tenth), and gained about a
    quarter when a core was nearly free; the count is part of what makes a fit
    reproducible, so it does not follow the load. Pass ``threads=2``
    (``--threads 2``) on cores of the fit's own.
    """
    del family
    return 1


@contextmanager
def _torch_settings(
    threads: int | None, family: ModelFamily, device: torch.device
) -> Iterator[None]:
    """A fixed thread count (and, for the conv net, deterministic algorithms) during a fit.

    The small MLPs run fastest on one thread (a second one only adds
    synchronisation, badly so on a busy machine) and are deterministic on the
    CPU as they are; the conv net asks torch for deterministic algorithms (on a
    GPU, cuBLAS needs a fixed workspace for that).
    """
    old_threads = torch.get_num_threads()
    torch.set_num_threads(int(threads or default_threads(family)))
    old_det = torch.are_deterministic_algorithms_enabled()
    if family.frames:
        if device.type == "cuda":
            os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.set_num_threads(old_threads)
        if family.frames:
            torch.use_deterministic_algorithms(old_det)


def summary_table(outcomes: Sequence[FitOutcome]) -> Any:
    """A rich table of fitted policies: q, kept episodes, what they are, selection means, loss.

    It fits 80 columns; the policy files are named by q (``<prefix>-q<q>.pt``) and
    listed by the caller.
    """
    table = Table(title="fitted policies: the selection's size, what it keeps, mean returns")
    cols = ("q", "kept/N", "selected", "proxy U", "true U*", "ref U", "ref U*", "val loss")
    for col in (*cols, "updates"):
        table.add_column(col, justify="left" if col == "selected" else "right")
    if any(o.val_steps == 0 for o in outcomes):
        caption = ["val loss '-': no steps held out; trained on every selected step"]
    else:
        caption = [
            "every selected episode trains with its whole weight; validation: "
            f"held-out blocks of {VAL_BLOCK} steps of those episodes"
        ]
    caption.append(
        "updates: where training stopped, p = the validation loss stopped improving "
        "(patience), b = the budget ran out"
    )
    caption.extend(reference_caption([o.reference for o in outcomes]))
    table.caption = "\n".join(caption)
    for o in outcomes:
        s = o.selection
        val = "-" if math.isnan(o.loop.best_val_loss) else f"{o.loop.best_val_loss:.4f}"
        ref = o.reference if o.reference is not None else Reference("off", "")
        table.add_row(
            f"{o.q:g}",
            f"{s.kept}/{s.n_total}",
            s.describe(digits=4, brief=True),
            f"{s.proxy_mean:.4g}",
            f"{s.true_mean:.4g}",
            *reference_cells(ref.to_dict()),
            val,
            f"{o.loop.steps} {_STOP_MARK.get(o.loop.stop_reason, '')}".strip(),
        )
    return table


#: The mark of each stop reason in the ``updates`` column.
_STOP_MARK = {"patience": "p", "budget": "b"}


__all__ = [
    "DEFAULTS",
    "MIB",
    "STREAM_CHUNK_SHARE",
    "STREAM_HELD_SHARE",
    "FitConfig",
    "FitOutcome",
    "FitPlan",
    "SharedSteps",
    "TrainingData",
    "default_threads",
    "fit",
    "load_steps",
    "policy_filename",
    "resolve",
    "resolved_settings",
    "save",
    "select_steps",
    "summary_table",
    "train",
]
