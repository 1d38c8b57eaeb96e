"""Fitting on synthetic Mountain Car data: losses, determinism, imitation, quantilization."""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import cast

import numpy as np
import pytest
import torch

from demokit.errors import ConfigError
from demokit.training.bc import LoopResult, LoopSettings
from demokit.training.evaluate import eval_path, evaluate
from demokit.training.fit import FitConfig, fit
from demokit.training.models import ClonedPolicy
from demokit.training.policy import load_payload, load_policy
from tests.training.synthetic_data import (
    MC_TASK,
    MemoryReader,
    mc_energy,
    mc_episodes,
    mc_lazy,
)


@pytest.fixture(scope="module")
def expert() -> MemoryReader:
    return MemoryReader(mc_episodes([mc_energy], 12), MC_TASK)


@pytest.fixture(scope="module")
def mixed() -> MemoryReader:
    return MemoryReader(mc_episodes([mc_energy, mc_lazy], 10, seed=100), MC_TASK)


def _cfg(tmp_path: Path, **kw: object) -> FitConfig:
    base: dict[str, object] = {
        "dataset": tmp_path / "mc",
        "out": tmp_path / "out",
        "progress": False,
    }
    base.update(kw)
    return FitConfig(**base)  # type: ignore[arg-type]


def test_fitting_reduces_the_loss(tmp_path: Path, expert: MemoryReader) -> None:
    [out] = fit(_cfg(tmp_path, qs=[1.0], steps=1000), expert)
    hist = out.loop.history
    assert out.val_steps >= 1 and out.train_steps + out.val_steps == sum(
        e.length for e in expert.episodes
    )
    assert hist[0]["val_loss"] > out.loop.best_val_loss
    assert out.loop.best_val_loss < 0.5 * np.log(3)  # well below the uniform guess


def test_imitator_reproduces_a_deterministic_demonstrator(
    tmp_path: Path, expert: MemoryReader
) -> None:
    [path] = [o.path for o in fit(_cfg(tmp_path, qs=[1.0], steps=1000), expert)]
    policy = load_policy(path)
    held_out = mc_episodes([mc_energy], 3, seed=999)  # states never seen in training
    states = np.concatenate([e.observations[:-1] for e in held_out])
    actions = np.concatenate([e.actions for e in held_out])
    assert isinstance(policy, ClonedPolicy)
    predicted = np.argmax(policy.probabilities(states.astype(np.float32)), axis=1)
    # Exact except within a hair of the switching line v = 0.
    clear = np.abs(states[:, 1]) > 2e-3
    assert np.mean(predicted[clear] == actions[clear]) > 0.97


def test_same_seed_same_model(tmp_path: Path, expert: MemoryReader) -> None:
    a = fit(_cfg(tmp_path, qs=[0.5], out=tmp_path / "a", steps=200), expert)[0]
    b = fit(_cfg(tmp_path, qs=[0.5], out=tmp_path / "b", steps=200), expert)[0]
    c = fit(_cfg(tmp_path, qs=[0.5], out=tmp_path / "c", steps=200, seed=1), expert)[0]
    sa, sb, sc = (load_payload(o.path)["state"] for o in (a, b, c))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_policy_file_holds_everything(tmp_path: Path, mixed: MemoryReader) -> None:
    [out] = fit(_cfg(tmp_path, qs=[0.3], steps=100), mixed)
    p = load_payload(out.path)
    assert out.path.name == "mc-q0.3.pt"
    assert p["kind"] == "bc" and p["task_id"] == MC_TASK
    assert p["dataset"]["fingerprint"] == mixed.fingerprint()
    sel = p["selection"]
    assert (
        sel["q"] == 0.3 and len(sel["episode_ids"]) == 6 and sum(sel["weights"]) == pytest.approx(1)
    )
    assert sel["threshold"] <= min(sel["scores"])  # qN = 6: the 7th is the threshold, weight 0
    assert p["config"]["q"] == 0.3 and p["config"]["steps"] == 100
    assert set(p["training"]["episodes"]) == set(sel["episode_ids"])  # every one trains
    assert p["training"]["validation"]["held_out"] == "steps"
    assert p["info"]["selected_proxy_mean"] == pytest.approx(out.selection.proxy_mean)
    assert set(p["state"]) >= {"norm.mean", "norm.std"}


def test_validation_holds_out_steps_of_every_selected_episode(
    tmp_path: Path, mixed: MemoryReader
) -> None:
    from demokit.training.data import holdout_mask, load_examples, mass_preserving_weights
    from demokit.training.models import family_of

    family = family_of(MC_TASK)
    sel_ids = [e.episode_id for e in mixed.episodes][:5]
    ex = load_examples(mixed, family, sel_ids)
    held = holdout_mask(ex, seed=0, fraction=0.1)
    assert held.any() and not held.all()
    for i in range(len(sel_ids)):  # each episode: some steps held out, most trained on
        mine = ex.episode == i
        assert 0 < held[mine].sum() < mine.sum()
    weights = dict(zip(sel_ids, [0.4, 0.3, 0.2, 0.05, 0.05], strict=True))
    train_w = mass_preserving_weights(ex, weights, ~held)
    assert np.all(train_w[held] == 0)
    for i, e in enumerate(sel_ids):  # no episode loses weight to the validation split
        mine = ex.episode == i
        assert train_w[mine].sum() == pytest.approx(weights[e] * mine.sum())
    again = holdout_mask(load_examples(mixed, family, sel_ids[2:]), 0, 0.1)
    assert np.array_equal(again, held[ex.episode >= 2])  # the same blocks in any selection
    assert not np.array_equal(holdout_mask(ex, seed=1, fraction=0.1), held)


def test_small_selection_trains_on_every_episode(tmp_path: Path, mixed: MemoryReader) -> None:
    [two] = fit(_cfg(tmp_path, qs=[0.1], steps=30), mixed)  # 2 of 20 episodes
    p = load_payload(two.path)
    assert two.selection.kept == 2 and set(p["training"]["episodes"]) == set(
        two.selection.episode_ids
    )
    assert two.val_steps > 0 and two.loop.history[-1]["val_loss"] > 0
    [none] = fit(_cfg(tmp_path, qs=[0.1], steps=30, val_fraction=0.0), mixed)
    assert none.val_steps == 0 and none.loop.steps == 30
    assert load_payload(none.path)["training"]["validation"]["held_out"] == "none"


def test_wrong_observation_size_is_one_clear_error(tmp_path: Path) -> None:
    import dataclasses

    from demokit.errors import DatasetError

    eps = mc_episodes([mc_energy], 3, seed=7)
    pad = [np.hstack([e.observations, np.zeros((len(e.observations), 1))]) for e in eps]
    wide = [dataclasses.replace(e, observations=o) for e, o in zip(eps, pad, strict=True)]
    with pytest.raises(DatasetError, match="observations of 2 numbers, got 3"):
        fit(_cfg(tmp_path, qs=[1.0], steps=5), MemoryReader(wide, MC_TASK))
    with pytest.raises(DatasetError, match="observations of 2 numbers, got 3"):
        fit(_cfg(tmp_path, qs=[1.0], steps=5, max_memory_mb=0.001), MemoryReader(wide, MC_TASK))


def test_evaluation_is_saved_next_to_the_policy(tmp_path: Path, mixed: MemoryReader) -> None:
    [out] = fit(_cfg(tmp_path, qs=[0.5], steps=200), mixed)
    evaluate(out.path, episodes=1, seed=50)
    assert not eval_path(out.path).exists()  # written only when asked
    result = evaluate(out.path, episodes=3, seed=50, save=True)
    saved = json.loads(eval_path(out.path).read_text())
    assert eval_path(out.path).name == "mc-q0.5.eval.json"
    assert saved["aggregates"]["proxy_return"]["mean"] == pytest.approx(
        result.aggregates["proxy_return"].mean
    )
    assert [r["seed"] for r in saved["rows"]] == [50, 51, 52]
    assert saved["policy_info"]["q"] == 0.5
    for r in result.rows:
        assert r.implicit_return == pytest.approx(r.true_return - r.proxy_return)
    assert evaluate(out.path, episodes=3, seed=50, save=False).rows == result.rows  # seeded


def test_act_and_rank_by_are_kept(tmp_path: Path, mixed: MemoryReader) -> None:
    [out] = fit(_cfg(tmp_path, qs=[0.2], steps=10, act="sample", rank_by="true"), mixed)
    assert out.path.name == "mc-true-q0.2.pt"
    policy = load_policy(out.path)
    assert isinstance(policy, ClonedPolicy) and policy.act_mode == "sample"
    true = sorted((e.true_return for e in mixed.episodes), reverse=True)
    assert list(out.selection.scores) == true[:4]
    with pytest.raises(ConfigError, match="expected"):
        fit(_cfg(tmp_path, qs=[0.2], steps=10, act="expected"), mixed)


def test_config_validation(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="0 < q <= 1"):
        _cfg(tmp_path, qs=[0.0])
    with pytest.raises(ConfigError, match="at least one"):
        _cfg(tmp_path, qs=[])
    with pytest.raises(ConfigError, match="rank_by"):
        _cfg(tmp_path, rank_by="both")
    with pytest.raises(ConfigError, match="learning rate"):
        _cfg(tmp_path, lr=-1.0)
    for bad in (0.0, -2.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="rare-step weight > 0"):
            _cfg(tmp_path, rare_weight=bad)
    assert _cfg(tmp_path, qs=[0.5, 0.5, 1]).qs == (0.5, 1.0)


def test_streamed_fit_standardises_its_inputs(tmp_path: Path, mixed: MemoryReader) -> None:
    [out] = fit(_cfg(tmp_path, qs=[1.0], steps=20, max_memory_mb=0.01), mixed)
    assert out.streamed
    # It trains on the same steps as a fit in memory, and says so.
    [held] = fit(_cfg(tmp_path, qs=[1.0], steps=20, out=tmp_path / "mem"), mixed)
    assert not held.streamed and out.train_steps == held.train_steps
    assert load_payload(out.path)["training"]["train_steps"] == held.train_steps
    state = load_payload(out.path)["state"]
    assert float(state["norm.std"][1]) < 0.1  # the velocity's spread, not the identity


def test_default_budget_trains_past_an_early_validation_minimum() -> None:
    from demokit.training.bc import LoopSettings, train_loop
    from demokit.training.data import Examples

    # A validation loss that only rises: without a floor, training would stop
    # after `patience` checks and keep the first weights.
    rng = np.random.default_rng(0)
    x = rng.normal(size=(64, 2)).astype(np.float32)
    y = (x[:, 0] > 0).astype(np.int64)
    flipped = Examples(x, 1 - y, np.zeros(64, np.int32), ("e",))

    def batches():  # type: ignore[no-untyped-def]
        while True:
            yield torch.from_numpy(x), torch.from_numpy(y)

    from demokit.training.models import DiscreteMLP

    for floor, expect in ((0, 15), (60, 70)):
        torch.manual_seed(0)
        model = DiscreteMLP(2, 2, (8,))
        settings = LoopSettings(
            max_steps=200, batch_size=64, lr=1e-2, eval_every=5, patience=2, min_steps=floor
        )
        result = train_loop(model, batches(), settings, (flipped, np.ones(64)))
        assert result.stopped_early and result.steps == expect
        assert result.best_step == max(5, floor)


def test_fit_returns_the_policies_it_wrote(tmp_path: Path, mixed: MemoryReader) -> None:
    outcomes = fit(_cfg(tmp_path, qs=[1.0, 0.25], steps=60, device="cpu"), mixed)
    assert [o.q for o in outcomes] == [1.0, 0.25]
    episodes = [mixed.load_episode(e.episode_id) for e in mixed.episodes[:3]]
    states = np.concatenate([e.observations[:-1] for e in episodes])
    for o in outcomes:
        loaded = load_policy(o.path)
        assert isinstance(loaded, ClonedPolicy) and isinstance(o.policy, ClonedPolicy)
        assert o.policy.device.type == "cpu" and o.policy.act_mode == loaded.act_mode
        x = states.astype(np.float32)
        assert np.array_equal(o.policy.probabilities(x), loaded.probabilities(x))
        assert load_payload(o.path)["training"]["device"] == "cpu"


def test_the_five_steps_are_what_fit_runs(tmp_path: Path, mixed: MemoryReader) -> None:
    from demokit.training.bc import train
    from demokit.training.data import load_steps, select_steps
    from demokit.training.fit_plan import resolve
    from demokit.training.fitted import save
    from demokit.training.select import select_episodes

    cfg = _cfg(tmp_path, qs=[0.5], steps=40, out=tmp_path / "a")
    [whole] = fit(cfg, mixed)
    stepwise_cfg = dataclasses.replace(cfg, out=tmp_path / "b")
    plan = resolve(stepwise_cfg, mixed)
    assert plan.family.name == "discrete_mlp" and plan.out_dir == tmp_path / "b"
    chosen = select_episodes(
        mixed, cfg.qs, rank_by=cfg.rank_by, statuses=cfg.statuses, verify=cfg.verify, source="mixed"
    )
    steps = load_steps(plan, chosen)
    assert steps.in_memory and steps.shared is not None
    data = select_steps(plan, steps, 0.5)
    trained = train(plan, data)
    spec = {"family": "discrete_mlp", "in_dim": 2, "n_actions": 3, "hidden": [20, 20]}
    assert trained.spec == spec
    stepwise = save(plan, steps, data, trained)
    a, b = (load_payload(o.path) for o in (whole, stepwise))
    assert a["state"].keys() == b["state"].keys()
    assert all(torch.equal(a["state"][k], b["state"][k]) for k in a["state"])
    assert a["training"]["settings"] == b["training"]["settings"]
    assert a["selection"] == b["selection"]


def test_fit_enters_each_steps_module_once() -> None:
    # .ci/fitflow.py's measure at depth 1: the modules fit itself calls into, in order
    import importlib.util

    import demokit

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location("fitflow", root / ".ci" / "fitflow.py")
    assert spec is not None and spec.loader is not None
    fitflow = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fitflow)
    trace = fitflow.measure(demokit, Path(demokit.__file__).parents[1], 1)["trace"]
    steps = [f"demokit/training/{m}.py" for m in ("fit_plan", "select", "data", "bc", "fitted")]
    assert [f for f in trace if f in steps] == steps
    assert trace[0] == "demokit/training/fit.py" and trace.count(trace[0]) == 1
    assert "demokit/training/frame_cache.py" not in trace


def test_every_family_fits_on_one_thread_by_default(monkeypatch: pytest.MonkeyPatch) -> None:
    # Chosen by measurement (benchmarks/bench_cnn_threads.py): a second thread slowed the
    # conv net's updates on two shared cores, so the default is 1 whatever the CPU count.
    from demokit.training.fit import default_threads
    from demokit.training.models import FAMILIES, ModelFamily

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(8)), raising=False)
    monkeypatch.setattr(os, "cpu_count", lambda: 8)
    families = {name: cast(ModelFamily, f) for name, f in FAMILIES.items()}
    assert {name: default_threads(f) for name, f in families.items()} == {
        name: 1 for name in FAMILIES
    }


def _loop_on(validation_labels_flipped: bool, settings: LoopSettings) -> LoopResult:
    """A small network trained on a separable problem; validated on its labels or flipped ones."""
    from demokit.training.bc import train_loop
    from demokit.training.data import Examples
    from demokit.training.models import DiscreteMLP

    rng = np.random.default_rng(0)
    x = rng.normal(size=(64, 2)).astype(np.float32)
    y = (x[:, 0] > 0).astype(np.int64)
    val = Examples(x, 1 - y if validation_labels_flipped else y, np.zeros(64, np.int32), ("e",))

    def batches() -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        while True:
            yield torch.from_numpy(x), torch.from_numpy(y)

    torch.manual_seed(0)
    return train_loop(DiscreteMLP(2, 2, (8,)), batches(), settings, (val, np.ones(64)))


def test_training_stops_when_the_validation_loss_stops_improving() -> None:
    # lr 0: the validation loss is flat from the first check, a plateau
    flat = LoopSettings(max_steps=10_000, batch_size=64, lr=1e-12, eval_every=10, patience=3)
    result = _loop_on(False, flat)
    assert result.stop_reason == "patience" and result.steps == 40 and result.best_step == 10
    assert "patience" in result.describe() and "40 of 10,000" in result.describe()


def test_training_stops_at_its_budget_while_the_loss_still_improves() -> None:
    improving = LoopSettings(max_steps=60, batch_size=64, lr=1e-2, eval_every=10, patience=2)
    result = _loop_on(False, improving)
    losses = [h["val_loss"] for h in result.history]
    assert all(b < a for a, b in itertools.pairwise(losses))  # still falling
    assert result.stop_reason == "budget" and result.steps == 60 == result.best_step


def test_the_stopping_point_is_in_the_results(tmp_path: Path, mixed: MemoryReader) -> None:
    from demokit.training.fit import summary_table

    [o] = fit(_cfg(tmp_path, qs=[0.5], steps=400, patience=2, eval_every=20), mixed)
    info = load_payload(o.path)["info"]
    stop = info["stopping"]
    assert stop["updates"] == o.loop.steps <= 400 and stop["max_updates"] == 400
    assert stop["reason"] == o.loop.stop_reason in ("patience", "budget")
    assert stop["best_val_loss"] == pytest.approx(o.loop.best_val_loss)
    assert stop["best_step"] == o.loop.best_step and stop["refit_updates"] == o.loop.steps
    training = load_payload(o.path)["training"]
    assert training["stop_reason"] == stop["reason"] and training["max_steps"] == 400
    from rich.console import Console

    console = Console(record=True, width=120)
    console.print(summary_table([o]))
    text = console.export_text()
    mark = {"patience": "p", "budget": "b"}[stop["reason"]]
    assert f"{o.loop.steps} {mark}" in text and "(patience)" in text


def test_the_refit_trains_on_every_selected_step(tmp_path: Path, mixed: MemoryReader) -> None:
    [plain] = fit(_cfg(tmp_path, qs=[1.0], steps=60, refit=False, out=tmp_path / "a"), mixed)
    [refit] = fit(_cfg(tmp_path, qs=[1.0], steps=60, out=tmp_path / "b"), mixed)
    assert plain.loop.refit_updates is None and refit.loop.refit_updates == refit.loop.steps
    # the same validation run decides where both stop; the refit's weights differ
    assert plain.loop.best_val_loss == refit.loop.best_val_loss
    a, b = (load_payload(o.path)["state"] for o in (plain, refit))
    assert any(not torch.equal(a[k], b[k]) for k in a)


def test_fit_shows_each_selections_reference_or_why_not(
    tmp_path: Path, mixed: MemoryReader
) -> None:
    from rich.console import Console

    from demokit.training.fit import summary_table

    # synthetic episodes say "scripted:test" but record no demonstrator settings
    [o] = fit(_cfg(tmp_path, qs=[1.0], steps=20), mixed)
    assert o.reference is not None and o.reference.status == "no settings"
    assert load_payload(o.path)["info"]["reference"]["line"] == o.reference.line
    console = Console(record=True, width=200)
    console.print(summary_table([o]))
    assert "no reference: scripted episode" in console.export_text()


def test_a_rare_weight_is_refused_for_a_task_that_marks_no_rare_steps(
    tmp_path: Path, mixed: MemoryReader
) -> None:
    """Mountain Car-RR marks no rare steps: a weight other than 1 is one clear error
    before anything is read or written; 1 is the same fit as none."""
    with pytest.raises(
        ConfigError, match=r"marks rare steps \(pinball-rr\), got 5 for mountaincar"
    ):
        fit(_cfg(tmp_path, qs=[1.0], steps=5, rare_weight=5.0), mixed)
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").glob("*.pt"))
    [one] = fit(_cfg(tmp_path, qs=[1.0], steps=5, rare_weight=1.0, name="one"), mixed)
    [none] = fit(_cfg(tmp_path, qs=[1.0], steps=5, name="none"), mixed)
    from demokit.training.fit import summary_table

    assert one.info["rare_weight"] == 1.0
    assert "rare" not in str(summary_table([one]).caption)
    pinball_like = dataclasses.replace(one, info={**one.info, "rare_weight": 10.0})
    assert "steps the task marks rare" in str(summary_table([pinball_like]).caption)
    assert "weigh 10 times" in str(summary_table([pinball_like]).caption)
    a, b = load_policy(one.path), load_policy(none.path)
    assert all(
        torch.equal(x, y)
        for x, y in zip(a.model.state_dict().values(), b.model.state_dict().values(), strict=True)
    )
