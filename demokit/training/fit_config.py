"""``demokit fit``'s settings (:class:`FitConfig`) and each model family's defaults.

Apart from :mod:`demokit.training.fit` so that the command line reads every
option's default and help from here without importing torch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from demokit._options import setting
from demokit.datasets.core.schema import STATUSES
from demokit.errors import ConfigError
from demokit.training.device import check_device, device_setting
from demokit.training.select import RANK_BY, check_q

#: Defaults per model family (:data:`~demokit.training.models.FAMILIES`).
#: Every family trains until its validation loss stops improving (``patience``
#: checks without a better loss), within a budget of updates.
#: ``atari_cnn`` (Video Pinball-RR): the paper's cloning settings (lr 1e-3, batch
#: 512, a budget of 10,000 updates, linear 512), checked every 500 updates.
#: ``discrete_mlp`` and ``joint_mlp`` (Mountain Car-RR, Hopper-RR): the paper's
#: networks (two hidden layers of 20), Adam. ``joint_mlp``: lr 1e-3, batches of
#: 256, validation every epoch (250 to 1,000 updates), patience 5, up to 20
#: epochs but at least 5,000 and at most 10,000 updates. ``discrete_mlp``:
#: batches of 4,096 at lr 1e-2 (an update of this small network at 4,096 costs
#: a few times one at 256, far less than 16 times), a budget of 5,000 updates, checks every
#: 100, patience 10, no stop before 500; then ``refit``: a fresh network of the
#: same seed trains on every selected step, the held-out ones included, for as
#: many updates as that run took. Validation decides the length; the refit keeps
#: the held-out blocks, which a small selection of hoverers cannot spare, in the
#: policy. Why these values, and what they reach, is in docs/training.md
#: ("Cloning that follows the selection"). ``reference_episodes``: the luck-free
#: reference's episodes (:mod:`~demokit.training.reference`), few for Pinball's
#: slow scripted player. ``rare_weight``: the weight of the steps a task marks
#: rare (Video Pinball-RR: the ball resting on the plunger) against the other
#: steps of their episode; 10 for Pinball, whose clones of small selections
#: otherwise never learn to launch the ball (docs/pinball.md, "Rare states").
DEFAULTS: dict[str, dict[str, Any]] = {
    "discrete_mlp": {
        "lr": 1e-2,
        "batch_size": 4096,
        "steps": 5000,
        "min_steps": 500,
        "eval_every": 100,
        "patience": 10,
        "hidden": (20, 20),
        "refit": True,
        "reference_episodes": 100,
        "rare_weight": 1.0,
    },
    "joint_mlp": {
        "lr": 1e-3,
        "batch_size": 256,
        "epochs": 20,
        "min_steps": 5000,
        "max_steps": 10_000,
        "min_eval_every": 250,
        "patience": 5,
        "hidden": (20, 20),
        "reference_episodes": 50,
        "rare_weight": 1.0,
    },
    "atari_cnn": {
        "lr": 1e-3,
        "batch_size": 512,
        "steps": 10_000,
        "patience": 5,
        "hidden": (512,),
        "eval_every": 500,
        "reference_episodes": 4,
        "rare_weight": 10.0,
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
            or ``"sample"`` (Mountain Car and Pinball default).
        epochs: Most passes over the training steps (Hopper-RR's budget).
        steps: Most updates (the budget); overrides ``epochs`` and the family's
            floor (Mountain Car-RR default 5,000, Pinball 10,000).
        batch_size: Steps per update.
        lr: Adam's learning rate.
        hidden: Hidden layer sizes (Pinball: the width of the linear layer).
        val_fraction: Share of each selected episode's blocks of steps held out for
            validation (:func:`~demokit.training.data.holdout_mask`).
        patience: Validation checks without improvement before stopping.
        eval_every: Updates between validation checks (default: one epoch).
        max_memory_mb: Above this, training examples are streamed from the store.
        threads: Torch threads (default: 1, see :func:`default_threads`).
        device: ``"auto"`` (CUDA when torch sees a GPU, else the CPU), ``"cpu"`` or
            ``"cuda"`` (:mod:`demokit.training.device`).
        name: Prefix of the policy files (default: the dataset's name).
        progress: Show progress bars.
        verify: Check every episode's checksum as it is read (damage stops the fit).
        statuses: Which episodes take part in ranking and cloning, by status. The
            default leaves out ``salvaged`` ones: a crash fragment of a Mountain Car
            episode has few (negative) proxy rewards and would top a proxy ranking.
            ``ended_by_operator`` stays in (Atari Grand Challenge players who quit).
        reference_episodes: Replays of the scripted demonstrator behind each
            selection's luck-free reference (:mod:`~demokit.training.reference`;
            ``0``: none; default: the family's, 4 for Pinball's slow player).
        refit: After the run on validation, train a fresh network on every
            selected step for as many updates (default: the family's; Mountain
            Car-RR's does).
        rare_weight: How much more than another step of its episode a step the
            task marks rare weighs in the loss
            (:attr:`~demokit.envs.registry.TaskSpec.rare_steps`; Video
            Pinball-RR: the ball resting on the plunger). Each episode keeps its
            selection weight. Default: 10 for Pinball, 1 (none) elsewhere.
    """

    dataset: Path = setting(help="The demonstrations (mcap folder or .h5 file).")
    qs: Sequence[float] = setting(
        (0.25,),
        help=(
            "Leniency: keep the top q by proxy return (1 = the imitator); repeat it "
            "for more policies."
        ),
    )
    seed: int = setting(0, help="Seed of the split, the weights and the batches.")
    out: Path | None = setting(
        None, help="Folder for the policy files.", shown="policies/ next to the dataset"
    )
    rank_by: str = setting(
        "proxy", help="Rank by the 'proxy' return, or by the 'true' one (diagnosis)."
    )
    act: str | None = setting(
        None,
        help="How the policy acts: expected, argmax or sample.",
        shown="expected on Hopper-RR, else sample",
    )
    epochs: int | None = setting(
        None, help="Most passes over the selected steps.", shown="Hopper-RR: 20; else none"
    )
    steps: int | None = setting(
        None,
        help=(
            "Most updates (the budget; training stops sooner when the validation loss"
            " stops improving); overrides --epochs."
        ),
        shown="Mountain Car-RR: 5000; Pinball: 10000",
    )
    batch_size: int | None = setting(
        None,
        help="Steps per update.",
        shown="4096 on Mountain Car-RR, 256 on Hopper-RR, 512 on Pinball",
    )
    lr: float | None = setting(
        None, help="Adam learning rate.", shown="1e-2 on Mountain Car-RR, else 1e-3"
    )
    hidden: Sequence[int] | None = setting(
        None,
        help="Hidden layer sizes, e.g. 20,20 (Pinball: the linear layer's width).",
        shown="20,20; Pinball: 512",
    )
    val_fraction: float = setting(
        0.1, help="Share of each selected episode's steps held out for validation."
    )
    patience: int | None = setting(
        None,
        help="Validation checks without improvement before stopping.",
        shown="10 on Mountain Car-RR, else 5",
    )
    eval_every: int | None = None
    max_memory_mb: float = setting(
        2048, help="Above this, training steps are streamed from the store."
    )
    threads: int | None = setting(None, help="Torch threads.", shown="1")
    device: str = device_setting()
    name: str | None = None
    progress: bool = True
    verify: bool = setting(True, help="Check each episode's checksum as it is read.")
    statuses: Sequence[str] = setting(
        ("complete", "ended_by_operator"),
        help=(
            "Episode statuses to rank and clone; repeat it (salvaged crash fragments "
            "are left out unless named)."
        ),
    )
    reference_episodes: int | None = setting(
        None,
        help=(
            "Episodes of the scripted demonstrator behind each selection's luck-free "
            "reference (0: none)."
        ),
        shown="100; Hopper-RR: 50; Pinball: 4",
    )
    refit: bool | None = setting(
        None,
        help=(
            "After stopping, train again on every selected step (held-out ones "
            "included) for as many updates."
        ),
        shown="on for Mountain Car-RR",
    )
    rare_weight: float | None = setting(
        None,
        help=(
            "Weight of the steps the task marks rare (Pinball: the ball resting on the "
            "plunger) against the other steps of their episode (1: none)."
        ),
        shown="10 for Pinball, 1 elsewhere",
    )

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
        if self.reference_episodes is not None and int(self.reference_episodes) < 0:
            raise ConfigError(
                f"Expected reference_episodes >= 0, got {self.reference_episodes}; "
                "pass 0 to skip the luck-free reference"
            )
        if self.rare_weight is not None and not (
            math.isfinite(self.rare_weight) and self.rare_weight > 0
        ):
            raise ConfigError(
                f"Expected a rare-step weight > 0, got {self.rare_weight}; pass 1 to weigh "
                "every step alike"
            )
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
        check_device(self.device)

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


__all__ = ["DEFAULTS", "FitConfig"]
