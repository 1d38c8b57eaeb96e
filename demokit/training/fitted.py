"""The last step of a fit: one q's policy file, and what the fit returns for it.

:func:`save` computes the selection's luck-free reference
(:mod:`~demokit.training.reference`) and writes the policy file
(:func:`~demokit.training.policy.save_policy`) holding the weights, the config,
the dataset's fingerprint, the selection, where training stopped and the
reference; it returns a :class:`FitOutcome` with the policy, ready to play.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from demokit._progress import Bar
from demokit.training.bc import LoopResult, Trained
from demokit.training.data import VAL_BLOCK, FitSteps, TrainingData
from demokit.training.fit_plan import FitPlan
from demokit.training.models import KIND, ClonedPolicy
from demokit.training.policy import save_policy
from demokit.training.reference import Reference, luck_free_reference
from demokit.training.select import Selection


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


def save(plan: FitPlan, steps: FitSteps, data: TrainingData, trained: Trained) -> FitOutcome:
    """Write the policy file of one q, with its selection's reference; return its outcome."""
    config, reader, sel, q = plan.config, plan.reader, data.selection, data.q
    loop = trained.loop
    path = plan.out_dir / policy_filename(plan.prefix, q)
    n = plan.reference_episodes
    with Bar(f"reference q={q:g}", n, enabled=config.progress and n > 0, stage="reference") as bar:
        ref = luck_free_reference(reader.episodes, sel, n, on_episode=bar.advance)
    ref_record, loop_record, sel_record = ref.to_dict(), loop.to_dict(), sel.to_dict()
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
        "best_val_loss": loop_record["best_val_loss"],
        "stopping": {
            "updates": loop.steps,
            "max_updates": loop.max_steps,
            "reason": loop.stop_reason,
            "best_step": loop.best_step,
            "best_val_loss": loop_record["best_val_loss"],
            "refit_updates": loop.refit_updates,
        },
        "reference": ref_record,
        "seed": config.seed,
        "rare_weight": plan.rare_weight,
    }
    payload = {
        "kind": KIND,
        "loader_module": "demokit.training.models",
        "task_id": reader.task_id,
        "task_kwargs": steps.selections.task_kwargs,
        "config": {**plan.settings, "q": q, "act": plan.act},
        "model": trained.spec,
        "state": {k: v.detach().cpu() for k, v in trained.model.state_dict().items()},
        "dataset": {
            "path": str(config.dataset),
            "fingerprint": plan.fingerprint,
            "backend": reader.backend,
            "task_id": reader.task_id,
            "episodes": len(steps.selections.episodes),
            "steps": int(sum(steps.lengths.values())),
        },
        "selection": sel_record,
        "training": {
            "episodes": data.episode_ids,
            "train_steps": data.train_steps,
            "validation": {
                "held_out": "steps" if data.val_steps else "none",
                "fraction": config.val_fraction,
                "block": VAL_BLOCK,
                "steps": data.val_steps,
            },
            "settings": asdict(trained.settings),
            "streamed": data.streamed,
            "device": plan.device.type,
            **loop_record,
        },
        "info": info,
        "created": time.time(),
    }
    path = save_policy(path, payload)
    policy = ClonedPolicy(trained.model, trained.spec, reader.task_id, act=plan.act)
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


__all__ = ["FitOutcome", "policy_filename", "save"]
