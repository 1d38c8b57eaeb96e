"""Behavioural cloning: weighted cross-entropy, Adam, early stopping on validation loss.

The objective is the weighted cross-entropy of the network's action
distribution against the demonstrated actions, each step weighted by its
episode's selection weight. Training estimates it with batches of steps
sampled in proportion to those weights; validation computes it exactly on the
held-out steps. Every ``eval_every`` updates the validation loss is
measured; the weights with the best validation loss so far are kept, and
training stops after ``patience`` measurements without improvement
(:attr:`LoopResult.stop_reason` ``"patience"``) or at ``max_steps`` (the
budget, ``"budget"``). Before ``min_steps`` updates neither happens: a small
selection's validation loss can bottom out after a few hundred updates, long
before the policy plays like its selection (measured on Mountain Car-RR: a
3-episode selection stopped at 1,500 updates with its best loss at 250 and
played the finishing policy of the whole dataset). Without validation steps
(``val_fraction = 0``, or a refit) it runs ``max_steps`` updates and keeps the
last weights (``"no validation"``).
"""

from __future__ import annotations

import copy
import math
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch
from torch import nn

from demokit._progress import Bar
from demokit.training.data import Examples, InMemorySampler, StreamingSampler, TrainingData
from demokit.training.fit_plan import FitPlan
from demokit.training.models import Standardize, build_model, per_sample_loss


@dataclass(frozen=True)
class LoopSettings:
    """What the loop needs (a fit's: :func:`loop_settings`)."""

    max_steps: int
    batch_size: int
    lr: float
    eval_every: int
    patience: int
    min_delta: float = 1e-4
    weight_decay: float = 0.0
    min_steps: int = 0


@dataclass
class LoopResult:
    """What a run of :func:`train_loop` did."""

    steps: int = 0
    best_step: int = 0
    best_val_loss: float = math.nan
    final_train_loss: float = math.nan
    stopped_early: bool = False
    seconds: float = 0.0
    history: list[dict[str, float]] = field(default_factory=list)
    max_steps: int = 0
    refit_updates: int | None = None

    @property
    def stop_reason(self) -> str:
        """Why training stopped: ``patience`` (the validation loss stopped improving),
        ``budget`` (``max_steps`` reached first) or ``no validation`` (nothing held out)."""
        if self.stopped_early:
            return "patience"
        return "budget" if not math.isnan(self.best_val_loss) else "no validation"

    def describe(self) -> str:
        """The stopping point in words, e.g. ``"1,250 of 5,000 updates (patience; ...)"``."""
        text = f"{self.steps:,} of {self.max_steps:,} updates ({self.stop_reason}"
        if not math.isnan(self.best_val_loss):
            text += f"; best val loss {self.best_val_loss:.4f} at {self.best_step:,}"
        if self.refit_updates is not None:
            text += f"; refit on every step for {self.refit_updates:,}"
        return text + ")"

    def to_dict(self) -> dict[str, Any]:
        return {
            "steps": self.steps,
            "max_steps": self.max_steps,
            "stop_reason": self.stop_reason,
            "refit_updates": self.refit_updates,
            "best_step": self.best_step,
            "best_val_loss": None if math.isnan(self.best_val_loss) else self.best_val_loss,
            "final_train_loss": None
            if math.isnan(self.final_train_loss)
            else self.final_train_loss,
            "stopped_early": self.stopped_early,
            "seconds": self.seconds,
            "history": self.history,
        }


#: Steps scored per forward pass of validation (vector inputs).
EVAL_BATCH = 4096

#: Decisions scored per forward pass of validation on frames: the conv net's
#: activations for 4,096 stacks of frames take about a gigabyte.
FRAME_EVAL_BATCH = 256


@torch.no_grad()
def weighted_loss(
    model: nn.Module, examples: Examples, step_weights: np.ndarray, batch_size: int | None = None
) -> float:
    """The exact weighted cross-entropy ``sum(w * ce) / sum(w)`` over ``examples``.

    ``batch_size`` defaults to :data:`EVAL_BATCH`, or :data:`FRAME_EVAL_BATCH` for frames.
    """
    if batch_size is None:
        batch_size = FRAME_EVAL_BATCH if examples.stack_index is not None else EVAL_BATCH
    was_training = model.training
    model.eval()
    device = _device_of(model)
    total = 0.0
    w_all = np.asarray(step_weights, np.float64)
    for i in range(0, len(examples), batch_size):
        idx = np.arange(i, min(i + batch_size, len(examples)))
        x, y = examples.batch(idx)
        ce = per_sample_loss(model(x.to(device)), y.to(device)).double().cpu().numpy()
        total += float(np.dot(ce, w_all[idx]))
    model.train(was_training)
    return total / float(w_all.sum())


#: Progress is reported every 50 updates, or sooner when updates are slow (frames, CPU):
#: at least this often, so the bar moves and its time-left estimate has samples.
REPORT_SECONDS = 0.5


def train_loop(
    model: nn.Module,
    batches: Iterator[tuple[torch.Tensor, torch.Tensor]],
    settings: LoopSettings,
    validation: tuple[Examples, np.ndarray] | None = None,
    on_step: Callable[[int, str], None] | None = None,
) -> LoopResult:
    """Fit ``model`` on weighted batches; keep the weights with the best validation loss.

    Batches are moved to the device the model is on.

    Args:
        model: The network (trained in place; ends holding the best weights).
        batches: Endless weighted batches of (inputs, targets).
        settings: Steps, batch size, learning rate, early stopping.
        validation: Held-out examples and their step weights, or ``None``.
        on_step: Progress callback ``(steps done, status text)``.
    """
    opt = torch.optim.Adam(model.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
    result = LoopResult(max_steps=settings.max_steps)
    best_state: dict[str, torch.Tensor] | None = None
    since_best = 0
    running = math.nan
    t0 = reported = time.perf_counter()
    device = _device_of(model)
    model.train()
    for step in range(1, settings.max_steps + 1):
        x, y = next(batches)
        loss = per_sample_loss(model(x.to(device)), y.to(device)).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        value = float(loss.detach())
        running = value if math.isnan(running) else 0.95 * running + 0.05 * value
        result.steps = step
        last = step == settings.max_steps
        if validation is not None and (step % settings.eval_every == 0 or last):
            val = weighted_loss(model, validation[0], validation[1])
            result.history.append({"step": step, "train_loss": running, "val_loss": val})
            if step < settings.min_steps:
                if on_step:
                    on_step(step, f"train {running:.4f} val {val:.4f}")
                continue
            if math.isnan(result.best_val_loss) or val < result.best_val_loss - settings.min_delta:
                result.best_val_loss, result.best_step = val, step
                best_state = copy.deepcopy(model.state_dict())
                since_best = 0
            else:
                since_best += 1
            if on_step:
                on_step(
                    step, f"train {running:.4f} val {val:.4f} (best {result.best_val_loss:.4f})"
                )
            if since_best >= settings.patience:
                result.stopped_early = True
                break
        elif validation is None and (step % settings.eval_every == 0 or last):
            result.history.append({"step": step, "train_loss": running})
            if on_step:
                on_step(step, f"train {running:.4f}")
        elif on_step and (step % 50 == 0 or time.perf_counter() - reported >= REPORT_SECONDS):
            on_step(step, f"train {running:.4f}")
            reported = time.perf_counter()
    result.final_train_loss = running
    if best_state is not None:
        model.load_state_dict(best_state)
    else:
        result.best_step = result.steps
    model.eval()
    result.seconds = time.perf_counter() - t0
    return result


def _device_of(model: nn.Module) -> torch.device:
    """The device of a network's parameters."""
    return next(model.parameters()).device


# --- a fit's training step ------------------------------------------------------------


@dataclass
class Trained:
    """One q's trained network and how its training went.

    Attributes:
        model: The network, holding its best weights (or the refit's), on the plan's device.
        spec: Its model spec.
        loop: The training record of the run on validation (``refit_updates`` set
            when it refitted).
        settings: The loop's settings.
    """

    model: nn.Module
    spec: dict[str, Any]
    loop: LoopResult
    settings: LoopSettings


def train(plan: FitPlan, data: TrainingData) -> Trained:
    """Build the family's network (seeded), standardise its inputs, run the loop.

    The loop trains until the validation loss stops improving (``patience``
    checks without a better one), within the budget of ``max_steps`` updates
    (:func:`loop_settings`). Families whose defaults say ``refit`` (Mountain
    Car-RR's) then train a fresh network of the same seed on every selected
    step, the held-out ones included, for as many updates as that run took:
    validation picks the length, and no step of a small selection is left out
    of the policy. Torch runs with the fit's thread count (:func:`torch_settings`).
    """
    spec = plan.family.spec(plan.hidden, data.frames_per_step)
    with torch_settings(plan):
        settings = loop_settings(plan, data.per_epoch)
        model, loop = _run(
            plan, data, spec, data.sampler, data.norm_inputs, settings, data.validation, "fit"
        )
        if data.refit is not None:
            again = replace(settings, max_steps=loop.steps, min_steps=0)
            model, refit = _run(
                plan, data, spec, data.refit, data.refit_norm_inputs, again, None, "refit"
            )
            loop.refit_updates = refit.steps
            loop.seconds += refit.seconds
            loop.final_train_loss = refit.final_train_loss
    return Trained(model, spec, loop, settings)


@contextmanager
def torch_settings(plan: FitPlan) -> Iterator[None]:
    """A fixed thread count (and, for the conv net, deterministic algorithms) while it trains.

    The small MLPs run fastest on one thread (a second one only adds
    synchronisation, badly so on a busy machine) and are deterministic on the
    CPU as they are; the conv net asks torch for deterministic algorithms (on a
    GPU, cuBLAS needs a fixed workspace for that).
    """
    family = plan.family
    old_threads = torch.get_num_threads()
    torch.set_num_threads(plan.threads)
    old_det = torch.are_deterministic_algorithms_enabled()
    if family.frames:
        if plan.device.type == "cuda":
            os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
        torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        torch.set_num_threads(old_threads)
        if family.frames:
            torch.use_deterministic_algorithms(old_det)


def loop_settings(plan: FitPlan, per_epoch: int) -> LoopSettings:
    """Updates, validation interval and patience: the config's, else the family's rules.

    ``per_epoch`` is the number of batches in one pass over the selection's steps:
    families that count in epochs (Hopper-RR's) train a number of passes within a
    floor and a cap of updates, and validate every pass within bounds.
    """
    config, defaults = plan.config, plan.defaults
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
        batch_size=plan.batch_size,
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


__all__ = [
    "EVAL_BATCH",
    "FRAME_EVAL_BATCH",
    "LoopResult",
    "LoopSettings",
    "Trained",
    "loop_settings",
    "torch_settings",
    "train",
    "train_loop",
    "weighted_loss",
]
