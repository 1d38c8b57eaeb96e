"""Where the scripted player would flip or pull the plunger: does a Pinball clone do so?

For each policy file given (Video Pinball-RR clones), two measurements:

- **demonstrated states**: every decision (every 4th frame) of the dataset's
  first ``--data-episodes`` episodes, with the action the demonstrator meant
  there (the ``expert_action`` channel of a perturbed recording, else the
  stored action): at the decisions whose meant action is a flip (LEFT or
  RIGHT), the clone's mean probability of that flip; with the ball resting on
  the plunger, its mean probability of what was meant (DOWN, pulling it) and
  of DOWN and FIRE;
- **its own games**: ``--episodes`` games of ``--max-steps`` frames from
  ``--seed`` (evaluation's first seed, 100,000), the clone sampling its
  actions (seeded per game as ``demokit eval`` seeds it), with the skill-1
  scripted player fed the same frames beside it as the labeller: at the
  clone's decisions where that player would flip, the clone's mean
  probability of the flip; with the ball on the plunger, its probability of
  the player's action there (DOWN, then FIRE), of DOWN and of FIRE; and the
  games' scores, the games whose ball ever left the plunger, and the share of
  frames the ball rested there.

Beside them, on the same games (the first policy's task settings): the
skill-1 scripted player's mean score, and its score when it never flips
(launch, then NOOP), to show how much of a game's score flipping earns at
that length.

With ``--top`` the demonstrated decisions are those of the ``--data-episodes``
games of the highest proxy return (a selection's: ``--data-episodes 4 --top``
is what a clone of q = 0.1 of 40 games was trained on) instead of the first ones.

Usage: ``nice -n 5 python benchmarks/bench_pinball_flips.py DATASET POLICY.pt [...]
[--data-episodes 40] [--top] [--episodes 6] [--max-steps 1500]``; prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _machine import machine

FLIPS = (3, 4)  # RIGHT, LEFT (minimal action indices)
DOWN, FIRE = 5, 1


def _mean(values: list[float]) -> float | None:
    return round(float(np.mean(values)), 3) if values else None


def demonstrated(policy: Any, dataset: Path, episodes: int, top: bool = False) -> dict[str, Any]:
    """The clone's probabilities of the meant action at the dataset's decisions: of its
    first ``episodes`` episodes, or with ``top`` of the ``episodes`` of the highest proxy
    return (a selection's: a clone of q = 0.1 of 40 games trained on the top 4)."""
    from demokit.datasets import open_dataset
    from demokit.recorder.scripted import PinballDemonstrator
    from demokit.training.data import load_examples
    from demokit.training.models import family_of
    from demokit.training.preprocess import decision_steps

    with open_dataset(dataset) as reader:
        infos = list(reader.episodes)
        if top:
            infos.sort(key=lambda e: -e.proxy_return)
        infos = infos[:episodes]
        ex = load_examples(reader, family_of(reader.task_id), [e.episode_id for e in infos])
        on_plunger = []
        for e in infos:
            x = np.asarray(reader.load_range(e.episode_id, "channel:ball_x"))
            y = np.asarray(reader.load_range(e.episode_id, "channel:ball_y"))
            # the ball as the decision at step s saw it: after step s - 1 (s = 0: the reset)
            seen = np.concatenate([[True], (x == PinballDemonstrator.PLUNGER_BALL[0])[:-1]])
            seen &= np.concatenate([[True], (y == PinballDemonstrator.PLUNGER_BALL[1])[:-1]])
            on_plunger.append(seen[decision_steps(e.length, 1)])
    plunger = np.concatenate(on_plunger)
    probs = np.concatenate(
        [
            policy.probabilities(ex.batch(np.arange(i, min(i + 256, len(ex))))[0].numpy())
            for i in range(0, len(ex), 256)
        ]
    )
    meant = np.asarray(ex.targets)
    p_meant = probs[np.arange(len(meant)), meant]
    flip = np.isin(meant, FLIPS)
    return {
        "decisions": len(meant),
        "flip_decisions": int(flip.sum()),
        "p_flip": _mean(p_meant[flip].tolist()),
        "plunger_decisions": int(plunger.sum()),
        "plunger_p_meant": _mean(p_meant[plunger].tolist()),
        "plunger_p_down": _mean(probs[plunger, DOWN].tolist()),
        "plunger_p_fire": _mean(probs[plunger, FIRE].tolist()),
    }


def own_games(policy: Any, env: Any, episodes: int, max_steps: int, seed: int) -> dict[str, Any]:
    """The clone's probabilities of the scripted player's action in the clone's own games."""
    from demokit.recorder.scripted import PinballDemonstrator

    last: dict[str, np.ndarray] = {}
    probabilities = policy.probabilities

    def keep(x: np.ndarray) -> np.ndarray:
        last["p"] = p = probabilities(x)
        return p

    policy.probabilities = keep
    flips: list[float] = []
    meant_p: list[float] = []
    down_p: list[float] = []
    fire_p: list[float] = []
    scores: list[float] = []
    launched, resting, frames = 0, 0, 0
    for i in range(episodes):
        obs, info = env.reset(seed=seed + i)
        policy.reset()
        policy.seed(seed + i)
        player = PinballDemonstrator(skill=1.0, seed=seed + i)
        player.reset(obs, info)
        score, left = 0.0, False
        for _t in range(max_steps):
            ch = info.get("channels", {})
            ball = (int(ch.get("ball_x", 149)), int(ch.get("ball_y", 132)))
            on_plunger = ball == PinballDemonstrator.PLUNGER_BALL
            meant = int(player.act(obs, info))
            last.pop("p", None)
            action = int(policy.act(obs))
            if "p" in last:  # the clone decided at this frame
                p = last["p"][0]
                if on_plunger:
                    meant_p.append(float(p[meant]))
                    down_p.append(float(p[DOWN]))
                    fire_p.append(float(p[FIRE]))
                elif meant in FLIPS:
                    flips.append(float(p[meant]))
            resting += on_plunger
            frames += 1
            obs, r, terminated, truncated, info = env.step(action)
            score += float(r)
            ch = info["channels"]
            left = left or (ch["ball_x"], ch["ball_y"]) != PinballDemonstrator.PLUNGER_BALL
            if terminated or truncated:
                break
        scores.append(score)
        launched += left
    policy.probabilities = probabilities
    return {
        "mean_score": round(float(np.mean(scores)), 1),
        "scores": scores,
        "games_launched": launched,
        "games": episodes,
        "frames_on_plunger": round(resting / max(1, frames), 3),
        "flip_decisions": len(flips),
        "p_flip": _mean(flips),
        "plunger_decisions": len(meant_p),
        "plunger_p_meant": _mean(meant_p),
        "plunger_p_down": _mean(down_p),
        "plunger_p_fire": _mean(fire_p),
    }


def scripted_scores(env: Any, episodes: int, max_steps: int, seed: int) -> dict[str, Any]:
    """The skill-1 scripted player's mean score on the games, with and without its flips."""
    from demokit.recorder.scripted import PinballDemonstrator

    out: dict[str, Any] = {}
    for name, flips in (("scripted", True), ("scripted_never_flips", False)):
        scores = []
        for i in range(episodes):
            obs, info = env.reset(seed=seed + i)
            player = PinballDemonstrator(skill=1.0, seed=seed + i)
            player.reset(obs, info)
            score = 0.0
            for _t in range(max_steps):
                action = int(player.act(obs, info))
                if not flips and action in FLIPS:
                    action = PinballDemonstrator.NOOP
                obs, r, terminated, truncated, info = env.step(action)
                score += float(r)
                if terminated or truncated:
                    break
            scores.append(score)
        out[name] = {"mean_score": round(float(np.mean(scores)), 1), "scores": scores}
    return out


def measure(path: Path, dataset: Path, args: argparse.Namespace) -> dict[str, Any]:
    import torch

    from demokit.envs import make_task
    from demokit.training.models import load_cloned_policy
    from demokit.training.policy import load_payload

    torch.set_num_threads(1)
    payload = load_payload(path)
    policy = load_cloned_policy(payload, act="sample")
    t0 = time.perf_counter()
    out = {"demonstrated": demonstrated(policy, dataset, args.data_episodes, args.top)}
    env = make_task(str(payload["task_id"]), **dict(payload.get("task_kwargs") or {}))
    try:
        out["own_games"] = own_games(policy, env, args.episodes, args.max_steps, args.seed)
    finally:
        env.close()
    out["seconds"] = round(time.perf_counter() - t0, 1)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", type=Path)
    parser.add_argument("policies", nargs="+", type=Path)
    parser.add_argument("--data-episodes", type=int, default=40)
    parser.add_argument(
        "--top",
        action="store_true",
        help="the demonstrated decisions of the --data-episodes games of the highest proxy "
        "return (a selection's), not of the first ones",
    )
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--max-steps", type=int, default=1500)
    parser.add_argument("--seed", type=int, default=100_000)
    args = parser.parse_args()
    before = machine()
    results = {str(p): measure(p, args.dataset, args) for p in args.policies}
    from demokit.envs import make_task
    from demokit.training.policy import load_payload

    payload = load_payload(args.policies[0])
    env = make_task(str(payload["task_id"]), **dict(payload.get("task_kwargs") or {}))
    try:
        scripted = scripted_scores(env, args.episodes, args.max_steps, args.seed)
    finally:
        env.close()
    print(
        json.dumps(
            {
                "benchmark": "pinball_flips",
                "dataset": str(args.dataset),
                "data_episodes": args.data_episodes,
                "top": args.top,
                "episodes": args.episodes,
                "max_steps": args.max_steps,
                "seed": args.seed,
                "policies": results,
                "scripted_same_games": scripted,
                "machine": before,
                "load_average_after": machine()["load_average"],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
