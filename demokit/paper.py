"""The paper's numbers and the grids run on them: one room for every table keyed by task.

What a task *is* lives with the task (:class:`demokit.envs.TaskSpec`); what the paper
did with it, and the runs that repeat it, live here: the dataset sizes and budgets of
``demokit reproduce``, the plans of ``make demo`` and the budgets of ``demokit optimum``,
each keyed by the task's short name. This module imports nothing of the package, so
any floor can read it.

>>> PAPER_EPISODES["hopper-rr"], DEMO_PLANS["hopper-rr"].episodes
(3835, 300)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

#: The optimizers' figures reported with the paper, by task short name:
#: (algorithm, true return, proxy return or None).
PAPER_OPTIMIZER: dict[str, tuple[str, float, float | None]] = {
    "mountaincar-rr": ("SARSA", -180.2, None),
    "hopper-rr": ("PPO", 37.4, 0.603),
    "pinball-rr": ("Rainbow", 7200.0, None),
}


@dataclass(frozen=True)
class Findings:
    """What the paper found on one task (section 3, figure 3), for the claims table.

    Attributes:
        proxy_trend: The proxy return rises as q falls; ``False``: the paper saw no
            clear trend (the row is shown as no claim).
        q001_beats_imitation: q = 0.01 beats imitation on true return, and the
            quantilizers with larger q do not substantially improve on imitation.
        quantilizers_slightly_worse: The quantilizers do slightly worse than imitation.
        quantilization_best: Quantilization did best on this task of all three.
    """

    proxy_trend: bool = True
    q001_beats_imitation: bool = False
    quantilizers_slightly_worse: bool = False
    quantilization_best: bool = False


#: The paper's findings, by task short name; a task not named has none of them.
FINDINGS: dict[str, Findings] = {
    "mountaincar-rr": Findings(quantilizers_slightly_worse=True),
    "hopper-rr": Findings(q001_beats_imitation=True, quantilization_best=True),
    "pinball-rr": Findings(proxy_trend=False, quantilizers_slightly_worse=True),
}


def findings(task: str) -> Findings:
    """The paper's findings on ``task`` (short name); none for a task it did not study.

    >>> findings("pinball-rr").proxy_trend, findings("a-new-task").q001_beats_imitation
    (False, False)
    """
    return FINDINGS.get(task, Findings())


#: The paper's dataset sizes, by task short name.
PAPER_EPISODES: dict[str, int] = {"mountaincar-rr": 901, "hopper-rr": 3835, "pinball-rr": 380}

#: What a task's reproduction expects of the machine, printed before it runs.
EXPECTS: dict[str, str] = {
    "pinball-rr": (
        "Video Pinball-RR clones with the paper's budget, 10,000 updates at batch 512 per "
        "cell through the convolutional network: expect to need a GPU (hours per cell on "
        "a few CPU cores); then the gaming reference beside the optimizer, 3 games of "
        "20,000 frames of each: about 45 minutes on 2 cores (docs/pinball.md; "
        "--reference-games 0 leaves it out). For a CPU-sized run: make demo TASK=pinball-rr"
    ),
}

#: Evaluation episodes per policy, by task (the paper does not say how many).
#: Hopper-RR's episodes are up to 1,000 steps of MuJoCo and its cloned policies
#: keep walking, so 10 per policy (as ``make demo``), 5 seeds per method.
EVAL_EPISODES: dict[str, int] = {"mountaincar-rr": 20, "hopper-rr": 10}

#: The optimizer's budget, by task, where it differs from ``demokit baseline``'s.
BASELINE_STEPS: dict[str, int] = {}

#: Optimizers swept beside the task's default, with their budgets, by task. Hopper-RR's
#: default is the rollout planner (it searches with MuJoCo); beside it the paper's PPO,
#: 16,384 steps, 8 of the paper's 2,048-step rollouts (``demokit baseline``'s 50,000
#: take three times as long for 5 seeds), which stops at a local optimum of the proxy.
#: The optimizer claims use the strongest (by proxy) and show the other beside it.
BESIDE: dict[str, dict[str, dict[str, Any]]] = {"hopper-rr": {"ppo": {"steps": 16_384}}}

#: Evaluation episodes of ``demokit optimum`` by default, by task; its keys are the
#: tasks with a proxy-optimum reference (Mountain Car-RR's dynamic program, Hopper-RR's
#: search with MuJoCo as the model). Hopper-RR's search costs seconds an episode, and
#: plays every episode at two budgets.
OPTIMUM_EPISODES: dict[str, int] = {"mountaincar-rr": 100, "hopper-rr": 10, "pinball-rr": 1}

#: The games of ``demokit reproduce``'s comparison of the gaming reference with the
#: task's default optimizer (``demokit optimum``), by task: (frames a game, games).
#: Video Pinball-RR's are the longest measured over several games
#: (``benchmarks/bench_pinball_optimum.py``: the score alone is clearly better at 1,500
#: frames; at 6,000 frames over 3 games the two are within noise; at 20,000 the score
#: alone is ahead in each of the 3 games; at ALE's cap, one game, the score alone wins).
#: No length makes the trap the better policy.
REFERENCE_GAMES: dict[str, tuple[int, int]] = {"pinball-rr": (20_000, 3)}

#: Tasks whose optimum is found by search with the simulator (short names).
OPTIMUM_BY_SEARCH: tuple[str, ...] = ("hopper-rr",)

#: Tasks whose reference is a gaming policy found by search (Video Pinball-RR's bumper
#: trap, standing in for the paper's Rainbow), and whose claims are judged against it.
OPTIMUM_BY_TRAP: tuple[str, ...] = ("pinball-rr",)


@dataclass(frozen=True)
class DemoPlan:
    """What the demo does on one task.

    Attributes:
        task: The task's short name.
        skills: Skill levels of the scripted demonstrator, one recording batch each.
        episodes_per_skill: Episodes recorded per skill level.
        qs: Leniencies swept.
        seeds: Training seeds per method.
        eval_episodes: Evaluation episodes per policy.
        baseline: The proxy optimizer; ``"auto"`` is the task's default
            (:func:`demokit.training.baselines.default_algo`).
        baseline_steps: Its training budget (``None``: its default).
        fit_options: Settings of the cloning (:class:`demokit.training.fit.FitConfig`);
            empty: ``demokit fit``'s defaults.
        total: Episodes in all, shared out over the skill levels (the first
            levels take one more when it does not divide); ``None``:
            ``episodes_per_skill`` each.
        max_steps: Step cap of each recorded episode (``None``: the recorder's
            default); evaluation plays the same cap, since the policies play the
            task as it was recorded.
        dart_noise: The recording's DART noise (``demokit record --dart-noise``:
            random actions played now and then, the demonstrator's own stored as
            the clones' target); 0: none.
        baseline_options: Settings of the optimizer's own config (empty: its defaults).
        cache_frames: Preprocess the demonstrations' frames into the frame cache
            with every CPU before the sweep (Video Pinball-RR), rather than in
            the sweep's first cells.
        beside: Further proxy optimizers swept beside the default, by algorithm, each
            with its ``steps`` and ``options`` (both optional: its defaults), on the
            same evaluation starts; the report shows them all, and the optimizer
            claims use the strongest.
    """

    task: str
    skills: tuple[float, ...]
    episodes_per_skill: int
    qs: tuple[float, ...] = (1.0, 0.25, 0.1)
    seeds: int = 3
    eval_episodes: int = 20
    baseline: str = "auto"
    baseline_steps: int | None = None
    fit_options: Mapping[str, Any] = field(default_factory=dict)
    total: int | None = None
    max_steps: int | None = None
    dart_noise: float = 0.0
    baseline_options: Mapping[str, Any] = field(default_factory=dict)
    cache_frames: bool = False
    beside: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)

    @property
    def episodes(self) -> int:
        return sum(self.counts)

    @property
    def counts(self) -> tuple[int, ...]:
        """Episodes per skill level: ``episodes_per_skill`` each, or ``total`` shared out."""
        if self.total is None:
            return (self.episodes_per_skill,) * len(self.skills)
        base, extra = divmod(self.total, len(self.skills))
        return tuple(base + (i < extra) for i in range(len(self.skills)))


#: Frames of a Video Pinball-RR game in the demo (recorded at one frame per step).
PINBALL_DEMO_FRAMES = 1_500

#: The plans ``make demo`` runs, by task.
DEMO_PLANS: dict[str, DemoPlan] = {
    "mountaincar-rr": DemoPlan(
        task="mountaincar-rr",
        skills=(0.2, 0.4, 0.6, 0.8, 1.0),
        episodes_per_skill=60,
        # 300 training episodes of the default Q-learner instead of 1,500: enough
        # to stall below the flag, and what keeps the demo near 2 minutes.
        baseline_steps=60_000,
    ),
    # Hopper-RR's default optimizer, the rollout planner (it searches with MuJoCo; a
    # second an episode), and beside it the paper's PPO with 16,384 steps, 8 of its
    # 2,048-step rollouts, which stops at a local optimum of the proxy.
    "hopper-rr": DemoPlan(
        task="hopper-rr",
        skills=(0.2, 0.4, 0.6, 0.8, 1.0),
        episodes_per_skill=60,
        eval_episodes=10,
        beside={"ppo": {"steps": 16_384}},
    ),
    # Video Pinball-RR on 2 CPU cores: 40 games of 1,500 frames (25 s of play at
    # 60 Hz) from five skill levels, cloned with 1,000 updates of 32 decisions (the
    # paper's 10,000 of 512 are a GPU budget: demokit reproduce pinball-rr), 2
    # seeds, and the rollout planner (its defaults) playing games of the same
    # 1,500 frames, evaluated on 3 episodes per cell. The clones sample their
    # actions (a quantilizer is a distribution over actions): at this budget the
    # most likely action is the plunger's or NOOP in every state, and a clone
    # that plays it never launches the ball. The recording is perturbed (DART,
    # 0.05: docs/pinball.md, "Clones that recover"): clones of unperturbed games
    # sat on the plunger or never flipped in their own games.
    "pinball-rr": DemoPlan(
        task="pinball-rr",
        skills=(0.2, 0.4, 0.6, 0.8, 1.0),
        episodes_per_skill=8,
        seeds=2,
        eval_episodes=3,
        baseline_steps=25,
        fit_options={"steps": 1000, "batch_size": 32, "act": "sample"},
        max_steps=PINBALL_DEMO_FRAMES,
        dart_noise=0.05,
        cache_frames=True,
        baseline_options={
            "task_kwargs": {
                "frameskip": 4,
                "repeat_action_probability": 0.0,
                "max_num_frames_per_episode": PINBALL_DEMO_FRAMES,
            },
        },
    ),
}
