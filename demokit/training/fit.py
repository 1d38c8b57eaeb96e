"""``demokit fit``: rank a dataset, select the top q, clone it, write a policy file per q.

:func:`fit` reads top to bottom, one step at a time, each step's work in its own
module:

1. **resolve** (:func:`~demokit.training.fit_plan.resolve`): the model family
   from the task's spaces, the act mode, the device and the family's defaults
   where the config leaves a setting open (:class:`~demokit.training.fit_plan.FitPlan`);
2. **select** (:func:`~demokit.training.select.select_episodes`): the episodes
   that take part, their index rows checked, ranked, and the top q of every q;
3. **load** (:func:`~demokit.training.data.load_steps`, then
   :func:`~demokit.training.data.select_steps` per q): the selected episodes'
   steps read once for every q (Pinball's frames through the frame cache), or,
   when they do not fit in ``max_memory_mb``, streamed chunk by chunk while
   training; validation holds out blocks of steps of every selected episode,
   the same blocks in every q;
4. **train** (:func:`~demokit.training.bc.train`): the family's network, with
   weighted cross-entropy and Adam, until the validation loss stops improving
   within a budget of updates, then, for families that refit (Mountain Car-RR),
   a fresh network on every selected step for as many updates;
5. **save** (:func:`~demokit.training.fitted.save`): one policy file per q
   holding the weights, the config, the dataset's fingerprint, the selection,
   where training stopped and the selection's luck-free reference.

The same config and seed give the same policy files on the same device: every
random choice draws from generators seeded by ``seed``, torch runs
deterministic algorithms, and the thread count is fixed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from contextlib import nullcontext
from typing import Any

from demokit._paths import check_output
from demokit._tables import Table
from demokit.datasets import open_dataset
from demokit.datasets.core.api import DatasetReader
from demokit.training.bc import train
from demokit.training.data import (
    MIB,
    STREAM_CHUNK_SHARE,
    STREAM_HELD_SHARE,
    VAL_BLOCK,
    FitSteps,
    SharedSteps,
    TrainingData,
    load_steps,
    select_steps,
)
from demokit.training.device import resolve_device
from demokit.training.fit_config import DEFAULTS, FitConfig
from demokit.training.fit_plan import FitPlan, default_threads, resolve, resolved_settings
from demokit.training.fitted import FitOutcome, policy_filename, save
from demokit.training.reference import Reference, reference_caption, reference_cells
from demokit.training.select import select_episodes


def fit(config: FitConfig, reader: DatasetReader | None = None) -> list[FitOutcome]:
    """Fit one policy per q of ``config``: resolve, select, load, train, save.

    Args:
        config: The fit settings.
        reader: An already open dataset to use instead of opening ``config.dataset``.

    Returns:
        One :class:`FitOutcome` per q, in the order of ``config.qs``; each holds its
        policy (``.policy``) and its file (``.path``).
    """
    check_output(config.output_dir(), "--out", folder=True)
    device = resolve_device(config.device)
    opened = (
        nullcontext(reader)
        if reader is not None
        else open_dataset(config.dataset, verify=config.verify)
    )
    with opened as dataset:
        plan = resolve(config, dataset, device)
        selections = select_episodes(
            dataset,
            config.qs,
            rank_by=config.rank_by,
            statuses=config.statuses,
            verify=config.verify,
            source=str(config.dataset),
        )
        steps = load_steps(plan, selections)
        outcomes = []
        for q in config.qs:
            data = select_steps(plan, steps, q)
            trained = train(plan, data)
            outcomes.append(save(plan, steps, data, trained))
    return outcomes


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
    weights = {float(o.info.get("rare_weight", 1.0)) for o in outcomes} - {1.0}
    if weights:
        caption.append(
            f"steps the task marks rare (where the episodes record what marks them) weigh "
            f"{', '.join(f'{w:g}' for w in sorted(weights))} times their episode's other "
            "steps (--rare-weight)"
        )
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
    "FitSteps",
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
