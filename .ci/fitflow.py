"""Files the fit flow visits, and how often it returns to a file it had left.

Runs one small real ``demokit.training.fit.fit`` (Mountain Car-RR, a synthetic
dataset of 8 scripted episodes written to a temporary folder, one q, 60
updates, no progress bars) under ``sys.setprofile`` and records the demokit
files the flow enters.

The rule:

- a *call* is the entry of a Python function defined in a file of the package
  (``demokit/**.py``), on the main thread, while ``fit`` runs;
- its *depth* is the number of such function frames on the stack from ``fit``'s
  frame (depth 0) down to it; frames of other code (numpy, torch, contextlib,
  dataclasses' generated methods) are transparent, so a demokit function that
  torch or contextlib calls counts at the depth of the demokit caller below it;
- left out: property getters (they read as attributes: ``plan.refit``); the
  package's shared helper modules (``demokit/_*.py``: progress bars,
  tables, paths, atomic writes), which every room uses as it uses the standard
  library; comprehensions, generator expressions and lambdas (``<...>`` frames),
  which belong to the function around them; a generator's resumptions (only its
  first entry is a call); and code run by an import (a ``<module>`` frame between
  the call and ``fit``);
- the calls of depth 0 to ``--depth`` (2 by default: ``fit``, what ``fit``
  calls, and what those call) are kept in the order they happen, each as its
  file, and consecutive calls in one file are one *visit*;
- a *return* is a visit to a file the flow had already visited and left.

With depth 2 a conductor that calls one function per step, each working in its
own module, shows as ``fit.py`` then one visit per step's module (and what that
module calls out to directly), with no return to ``fit.py``.

Prints a small table (or ``--json``); ``--trace`` adds the visits in order.

    python .ci/fitflow.py [--repo CHECKOUT] [--depth N] [--json] [--trace]

``--repo`` measures another checkout of the project (its folder is put first on
``sys.path``); by default this script's own checkout.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import tempfile
from pathlib import Path
from types import FrameType
from typing import Any

#: Code flags of generators, coroutines and async generators: resumed, not called again.
_RESUMABLE = 0x20 | 0x80 | 0x200

#: Episodes in the synthetic dataset, their reset seeds, and the fit's updates.
EPISODES = 8
SEED = 11
STEPS = 60


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repo", type=Path, default=Path(__file__).resolve().parents[1])
    p.add_argument("--depth", type=int, default=2, help="deepest call kept (fit is 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--trace", action="store_true", help="list the visits in order")
    return p.parse_args(argv)


def import_demokit(repo: Path) -> Any:
    """``demokit`` from ``repo``, refusing a copy found elsewhere on the path."""
    sys.path.insert(0, str(repo))
    sys.dont_write_bytecode = True  # leave the measured checkout as it is
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    import demokit  # after sys.path names the checkout to measure

    found = Path(demokit.__file__).resolve().parent
    if found != repo / "demokit":
        sys.exit(f"expected demokit from {repo / 'demokit'}, got {found}; pass --repo")
    return demokit


def episodes(demokit: Any) -> list[Any]:
    """Mountain Car-RR episodes of a noisy energy-pumping agent, each with its own seed."""
    import numpy as np

    env = demokit.make_task("mountaincar-rr")
    out = []
    for i in range(EPISODES):
        rng = np.random.default_rng(SEED + i)
        obs, _ = env.reset(seed=SEED + i)
        rows: dict[str, list[Any]] = {k: [] for k in ("a", "u", "t", "te", "tr")}
        observations = [obs]
        noise = 0.1 + 0.1 * i
        while True:
            a = int(rng.integers(3)) if rng.random() < noise else (2 if obs[1] >= 0 else 0)
            obs, _r, te, tr, info = env.step(a)
            observations.append(obs)
            for k, v in zip(
                rows, (a, info["proxy_reward"], info["true_reward"], te, tr), strict=True
            ):
                rows[k].append(v)
            if te or tr:
                break
        n = len(rows["a"])
        out.append(
            demokit.Episode(
                observations=np.asarray(observations),
                actions=np.asarray(rows["a"]),
                proxy_rewards=np.asarray(rows["u"], np.float64),
                true_rewards=np.asarray(rows["t"], np.float64),
                terminated=np.asarray(rows["te"], bool),
                truncated=np.asarray(rows["tr"], bool),
                timestamps=np.arange(n, dtype=np.float64) / 30,
                metadata=demokit.EpisodeMetadata(
                    episode_id=f"ep-{i:06d}",
                    task_id=env.spec.id,
                    task_kwargs={},
                    seed=SEED + i,
                    operator="scripted:fitflow",
                ),
            )
        )
    env.close()
    return out


class Recorder:
    """The profile hook: keeps the files of the calls the rule keeps, in order."""

    def __init__(self, package: Path, fit_code: Any, depth: int) -> None:
        self.package = str(package) + os.sep
        self.helpers = str(package / "_")
        self.fit_code = fit_code
        self.depth = depth
        self.fit_frame: FrameType | None = None
        self.calls: list[Any] = []  # the code objects of the calls kept
        self._resumable: dict[int, FrameType] = {}

    def _ours(self, frame: FrameType) -> bool:
        code = frame.f_code
        name = code.co_filename
        return (
            name.startswith(self.package)
            and not name.startswith(self.helpers)
            and not code.co_name.startswith("<")
        )

    def __call__(self, frame: FrameType, event: str, arg: Any) -> None:
        if event != "call":
            return
        code = frame.f_code
        if self.fit_frame is None:
            if code is self.fit_code:
                self.fit_frame = frame
                self.calls.append(code)
            return
        if not self._ours(frame):
            return
        if code.co_flags & _RESUMABLE:
            if id(frame) in self._resumable:
                return
            self._resumable[id(frame)] = frame  # held, so its id is not reused
        depth = 0
        f: FrameType | None = frame
        while f is not None and f is not self.fit_frame:
            if f.f_code.co_name == "<module>":
                return  # code an import runs
            depth += self._ours(f)
            f = f.f_back
        if f is None or depth > self.depth:
            return
        self.calls.append(code)


def property_getters() -> set[Any]:
    """The code of every property getter of the package's classes loaded so far."""
    getters = set()
    for name, module in list(sys.modules.items()):
        if name != "demokit" and not name.startswith("demokit."):
            continue
        for cls in vars(module).values():
            if not isinstance(cls, type) or cls.__module__ != name:
                continue
            for attr in vars(cls).values():
                fget = getattr(attr, "fget", None) or getattr(attr, "func", None)
                if isinstance(attr, (property, functools.cached_property)) and fget:
                    getters.add(getattr(fget, "__code__", None))
    return getters


def measure(demokit: Any, repo: Path, depth: int) -> dict[str, Any]:
    """Run the small fit under the recorder; count its visits and returns."""
    from demokit.training import fit as fit_module

    package = (repo / "demokit").resolve()
    cache_env = os.environ.get("DEMOKIT_CACHE_DIR")
    with tempfile.TemporaryDirectory(prefix="fitflow-") as tmp:
        os.environ["DEMOKIT_CACHE_DIR"] = str(Path(tmp) / "cache")
        path = Path(tmp) / "demos"
        with demokit.open_writer(path, "demokit/MountainCarRR-v0", backend="mcap") as w:
            for e in episodes(demokit):
                w.add_episode(e)
        config = fit_module.FitConfig(
            path, qs=(0.5,), out=Path(tmp) / "out", steps=STEPS, seed=0, progress=False
        )
        recorder = Recorder(package, fit_module.fit.__code__, depth)
        sys.setprofile(recorder)
        try:
            [outcome] = fit_module.fit(config)
        finally:
            sys.setprofile(None)
            if cache_env is None:
                os.environ.pop("DEMOKIT_CACHE_DIR", None)
            else:
                os.environ["DEMOKIT_CACHE_DIR"] = cache_env
        assert outcome.path.is_file()
    getters = property_getters()
    files = [
        str(Path(code.co_filename).resolve().relative_to(package.parent))
        for code in recorder.calls
        if code not in getters
    ]
    visits: list[str] = []
    for f in files:
        if not visits or visits[-1] != f:
            visits.append(f)
    seen: set[str] = set()
    returns = 0
    for f in visits:
        returns += f in seen
        seen.add(f)
    return {
        "repo": str(repo),
        "depth": depth,
        "calls": len(files),
        "visits": len(visits),
        "returns": returns,
        "files": len(seen),
        "trace": visits,
    }


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    repo = args.repo.resolve()
    result = measure(import_demokit(repo), repo, args.depth)
    if not args.trace:
        del result["trace"]
    if args.json:
        print(json.dumps(result, indent=2))
        return
    print(f"fit flow of {result['repo']} (calls down to depth {result['depth']})")
    for key in ("calls", "visits", "returns", "files"):
        print(f"  {key:<8} {result[key]:>5}")
    for i, f in enumerate(result.get("trace", []), 1):
        print(f"  {i:>3}  {f}")


if __name__ == "__main__":
    main()
