"""The luck-free selection reference: the scripted demonstrator again, each style, fresh seeds."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest

from demokit.datasets import open_dataset
from demokit.recorder.record import RecordConfig, record
from demokit.recorder.scripted import SETTINGS_KEY, make_demonstrator
from demokit.training import reference as reference_module
from demokit.training.reference import (
    REFERENCE_SEED,
    Reference,
    luck_free_reference,
    replay_counts,
)
from demokit.training.select import quantilize
from tests.training.synthetic_data import MC_TASK, MemoryReader, mc_energy, mc_episodes


@pytest.fixture(scope="module")
def scripted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("ref") / "mc.h5"
    record(
        RecordConfig(
            task="mountaincar-rr", agent="scripted", episodes=8, seed=4, skill=0.7, out=path, fps=0
        )
    )
    return path


def test_recording_stores_what_the_demonstrator_drew(scripted: Path) -> None:
    with open_dataset(scripted) as reader:
        drawn = [e.metadata.extra[SETTINGS_KEY] for e in reader.episodes]
    assert all(d["style"] in ("finish", "linger", "clumsy") for d in drawn)
    assert len({d["hover_x"] for d in drawn}) == len(drawn)  # one draw per episode
    assert all("rng" not in d and not any(k.startswith("_") for k in d) for d in drawn)


def test_the_reference_plays_each_selected_style_on_fresh_seeds(
    scripted: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    played: list[tuple[dict[str, Any], int]] = []
    real = reference_module._play

    def spy(env: Any, demo: Any, task_id: str, seed: int, settings: Any, *rest: Any) -> Any:
        out = real(env, demo, task_id, seed, settings, *rest)
        played.append(({k: getattr(demo, k) for k in settings}, seed))
        return out

    monkeypatch.setattr(reference_module, "_play", spy)
    with open_dataset(scripted) as reader:
        infos = list(reader.episodes)
    sel = quantilize(infos, 0.5)
    ref = luck_free_reference(infos, sel, 8)
    assert ref.ok and ref.episodes == 8 and len(played) == 8
    recorded = {e.episode_id: dict(e.metadata.extra[SETTINGS_KEY]) for e in infos}
    counts = replay_counts(sel.weights, 8)
    wanted = [recorded[e] for e, n in zip(sel.episode_ids, counts, strict=True) for _ in range(n)]
    # the demonstrator played every replay with the style its episode recorded...
    assert [p for p, _s in played] == wanted
    # ...on seeds the dataset never used (neither reset nor demonstrator seeds)
    used = {e.metadata.seed for e in infos}
    assert all(s not in used and s >= REFERENCE_SEED for _p, s in played)
    assert list(ref.seeds) == [s for _p, s in played]
    assert ref.proxy_mean is not None and "luck-free reference" in ref.line


def test_the_recorded_settings_reproduce_a_scripted_episode(scripted: Path) -> None:
    # The first episode of a session starts from the demonstrator's fresh generator:
    # with its recorded seeds and settings, replaying it gives the recorded returns.
    from demokit.envs import make_task
    from demokit.recorder.scripted import choice_of, use_settings

    with open_dataset(scripted) as reader:
        first = min(reader.episodes, key=lambda e: e.metadata.seed or 0)
    meta = first.metadata
    env = make_task(meta.task_id, **dict(meta.task_kwargs))
    demo = make_demonstrator(meta.task_id, meta.extra["skill"], int(meta.seed or 0))
    settings = dict(meta.extra[SETTINGS_KEY])
    proxy, true = reference_module._play(
        env, demo, meta.task_id, int(meta.seed or 0), settings, use_settings, choice_of
    )
    env.close()
    assert proxy == pytest.approx(first.proxy_return) and true == first.true_return


def test_replays_follow_the_selection_weights() -> None:
    assert replay_counts([0.5, 0.25, 0.25], 8).tolist() == [4, 2, 2]
    assert replay_counts([0.7, 0.2, 0.1], 10).tolist() == [7, 2, 1]
    assert int(replay_counts([0.01] * 100, 7).sum()) == 7


def test_data_not_played_by_a_script_gets_a_line_not_a_number() -> None:
    people = MemoryReader(
        [
            dataclasses.replace(e, metadata=e.metadata.updated({"operator": "alice"}))
            for e in mc_episodes([mc_energy], 3)
        ],
        MC_TASK,
    )
    ref = luck_free_reference(people.episodes, quantilize(people.episodes, 1.0), 5)
    assert not ref.ok and ref.line == "no reference: not scripted" and ref.proxy_mean is None
    # scripted episodes recorded before their settings were stored say so, in one line
    old = MemoryReader(mc_episodes([mc_energy], 3), MC_TASK)  # operator scripted:test
    ref = luck_free_reference(old.episodes, quantilize(old.episodes, 1.0), 5)
    assert ref.status == "no settings" and "re-record" in ref.line and "\n" not in ref.line
    assert luck_free_reference(old.episodes, quantilize(old.episodes, 1.0), 0).status == "off"


def test_a_reference_survives_its_round_trip() -> None:
    ref = Reference("ok", "line", -30.0, -190.0, 1.5, 2.0, 4, (1, 2, 3, 4))
    assert Reference.from_dict(ref.to_dict()) == ref
    assert Reference.from_dict(None).line.startswith("no reference")


def test_fit_and_eval_show_the_reference_beside_the_selection(
    scripted: Path, tmp_path: Path
) -> None:
    from rich.console import Console

    from demokit.training.evaluate import evaluate, results_table
    from demokit.training.fit import FitConfig, fit, summary_table

    cfg = FitConfig(
        scripted, qs=(0.5,), steps=30, reference_episodes=4, out=tmp_path, progress=False
    )
    [o] = fit(cfg)
    ref = o.reference
    assert ref is not None and ref.ok and ref.episodes == 4 and ref.proxy_mean is not None
    assert o.info["reference"] == ref.to_dict()
    console = Console(record=True, width=200)
    console.print(summary_table([o]))
    assert f"{ref.proxy_mean:.4g}" in console.export_text()
    result = evaluate(o.path, 1, 100_000, save=False, progress=False)
    assert result.reference == ref and result.to_dict()["reference"] == ref.to_dict()
    console = Console(record=True, width=200)
    console.print(results_table([result]))
    text = console.export_text()
    assert f"{o.selection.proxy_mean:.4g} / {ref.proxy_mean:.4g}" in text and "luck-free" in text


def test_sweep_rows_and_the_report_carry_the_reference() -> None:
    from rich.console import Console

    from demokit.report import (
        reference_markdown,
        reference_rows,
        reference_table,
        summarize,
    )
    from demokit.training.sweep.cells import COLUMNS, reference_columns

    ref = Reference("ok", "luck-free reference ...", -40.0, -190.0, 2.0, 1.0, 4, (1, 2, 3, 4))
    base = {k: None for k in COLUMNS}
    rows = []
    for seed in (0, 1):
        row = {
            **base,
            "method": "quantilizer",
            "label": "0.25-quantilizer",
            "q": 0.25,
            "seed": seed,
            "proxy_return_mean": -45.0 - seed,
            "true_return_mean": -185.0,
            "implicit_return_mean": -140.0,
            "selection_proxy_mean": -30.0,
            "selection_true_mean": -195.0,
            **reference_columns(ref),
        }
        rows.append(row)
    [r] = reference_rows(summarize(rows), rows)
    assert r.reference == {"proxy_return": -40.0, "true_return": -190.0}
    assert r.selection == {"proxy_return": -30.0, "true_return": -195.0}
    md = reference_markdown([r])
    assert "| 0.25 | -30 | -40 | -45.5 | -195 | -190 | -185 |" in md
    console = Console(record=True, width=160)
    console.print(reference_table([r]))
    assert "-40" in console.export_text()
    # rows of data without a script: the line, not a number
    none = reference_columns(Reference("not scripted", "no reference: not scripted"))
    rows = [{**row, **none} for row in rows]
    [r] = reference_rows(summarize(rows), rows)
    assert r.reference is None and "no reference: not scripted" in reference_markdown([r])


def test_the_reference_plays_a_perturbed_recording_without_its_noise(tmp_path: Path) -> None:
    # DART noise is the recording's, not the demonstrator's skill: the episode records
    # the same settings as an unperturbed one of the same seeds, and the reference
    # replays them without noise (every action the demonstrator's own).
    refs, actions = [], []
    for noise in (0.0, 0.3):
        path = tmp_path / f"pb-{noise}"
        config = RecordConfig(
            task="pinball-rr", agent="scripted", episodes=1, seed=7, skill=0.6, out=path,
            fps=0, max_steps=300, dart_noise=noise,
        )  # fmt: skip
        record(config)
        with open_dataset(path) as reader:
            infos = list(reader.episodes)
            actions.append(reader.load_range(infos[0].episode_id, "actions").tolist())
        refs.append(
            (
                infos[0].metadata.extra[SETTINGS_KEY],
                luck_free_reference(infos, quantilize(infos, 1.0), 2),
            )
        )
    assert actions[0] != actions[1]  # the noise changed the play...
    (plain_settings, plain), (dart_settings, dart) = refs
    assert dart_settings == plain_settings  # ...not the style
    assert dart.ok and (dart.proxy_mean, dart.seeds) == (plain.proxy_mean, plain.seeds)
