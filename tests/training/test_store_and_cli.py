"""Fit and eval on real datasets of both backends, through the library and the CLI."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from demokit.cli import main
from demokit.datasets import open_dataset, open_writer
from demokit.training.evaluate import eval_path, evaluate
from demokit.training.fit import FitConfig, fit
from demokit.training.policy import load_payload
from tests.training.synthetic_data import MC_TASK, mc_energy, mc_episodes, mc_lazy


@pytest.fixture(scope="module")
def episodes():  # type: ignore[no-untyped-def]
    return mc_episodes([mc_energy, mc_lazy], 6, seed=300)


@pytest.fixture(scope="module", params=["mcap", "hdf5"])
def dataset(request, tmp_path_factory, episodes) -> Path:  # type: ignore[no-untyped-def]
    root = tmp_path_factory.mktemp(request.param)
    path = root / ("demos.h5" if request.param == "hdf5" else "demos")
    with open_writer(path, MC_TASK, backend=request.param) as w:
        for e in episodes:
            w.add_episode(e)
    return path


def test_fit_and_evaluate_on_either_backend(dataset: Path, tmp_path: Path) -> None:
    [out] = fit(FitConfig(dataset, qs=[0.5], out=tmp_path, steps=150, progress=False))
    path = out.path
    assert path.name == "demos-q0.5.pt"
    p = load_payload(path)
    with open_dataset(dataset) as reader:
        assert p["dataset"]["fingerprint"] == reader.fingerprint()
        assert p["dataset"]["backend"] == reader.backend
        best = sorted(reader.episodes, key=lambda e: -e.proxy_return)[:6]
    assert p["selection"]["episode_ids"] == [e.episode_id for e in best]
    result = evaluate(path, episodes=1, seed=0, save=False)
    assert result.rows[0].length > 0 and result.task_id == MC_TASK


def test_backends_agree(tmp_path: Path, episodes) -> None:  # type: ignore[no-untyped-def]
    payloads = []
    for backend, name in (("mcap", "d"), ("hdf5", "d.h5")):
        path = tmp_path / name
        with open_writer(path, MC_TASK, backend=backend) as w:
            for e in episodes:
                w.add_episode(e)
        [o] = fit(FitConfig(path, qs=[0.5], out=tmp_path / backend, steps=100, progress=False))
        payloads.append(load_payload(o.path))
    a, b = payloads
    assert a["selection"] == b["selection"]
    assert a["training"]["validation"] == b["training"]["validation"]
    assert all((a["state"][k] == b["state"][k]).all() for k in a["state"])


def test_cli_fit_and_eval(
    dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "policies"
    rc = main(
        [
            "fit",
            str(dataset),
            "--q",
            "1",
            "--q",
            "0.25",
            "--steps",
            "100",
            "--out",
            str(out),
            "--seed",
            "3",
        ]
    )
    assert rc == 0
    files = sorted(p.name for p in out.glob("*.pt"))
    assert files == ["demos-q0.25.pt", "demos-q1.pt"]
    assert "demokit eval" in capsys.readouterr().out
    rc = main(["eval", str(out / "demos-q1.pt"), "--episodes", "2", "--seed", "7", "--json"])
    assert rc == 0
    [result] = json.loads(capsys.readouterr().out)
    assert result["episodes"] == 2 and [r["seed"] for r in result["rows"]] == [7, 8]
    assert set(result["aggregates"]) >= {"proxy_return", "true_return", "implicit_return"}
    assert eval_path(out / "demos-q1.pt").is_file()


def test_cli_errors_are_one_line(dataset: Path, tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["fit", str(dataset), "--q", "1.5", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "0 < q <= 1" in err and "Traceback" not in err and err.count("\n") == 1
    assert main(["eval", str(tmp_path / "missing.pt")]) == 1
    assert "does not exist" in capsys.readouterr().err
    junk = tmp_path / "junk.pt"
    junk.write_bytes(bytes(range(256)) * 8)
    assert main(["eval", str(junk)]) == 1
    err = capsys.readouterr().err
    assert "not a zip archive" in err and "Traceback" not in err and err.count("\n") == 1
    assert main(["fit", str(tmp_path / "nothing-here"), "--out", str(tmp_path)]) == 1
    assert "Traceback" not in capsys.readouterr().err


def test_salvaged_episodes_stay_out_of_the_ranking_unless_asked(tmp_path: Path, episodes) -> None:  # type: ignore[no-untyped-def]
    # A crash fragment: the best episode's first steps, salvaged, with the top proxy return.
    best = max(episodes, key=lambda e: e.proxy_return)
    k = 5
    fragment = dataclasses.replace(
        best,
        observations=best.observations[: k + 1],
        actions=best.actions[:k],
        proxy_rewards=np.full(k, 10.0),
        true_rewards=best.true_rewards[:k],
        terminated=np.zeros(k, bool),
        truncated=np.zeros(k, bool),
        timestamps=best.timestamps[:k],
        channels={n: a[:k] for n, a in best.channels.items()},
        metadata=dataclasses.replace(best.metadata, episode_id="fragment", status="salvaged"),
    )
    path = tmp_path / "demos.h5"
    with open_writer(path, MC_TASK) as w:
        for e in [*episodes, fragment]:
            w.add_episode(e)
    common = {"dataset": path, "qs": (0.01,), "steps": 2, "progress": False}
    (default,) = fit(FitConfig(**common, out=tmp_path / "a"))
    assert load_payload(default.path)["selection"]["episode_ids"] == [best.episode_id]
    (wide,) = fit(FitConfig(**common, out=tmp_path / "b", statuses=("complete", "salvaged")))
    assert load_payload(wide.path)["selection"]["episode_ids"] == ["fragment"]
    assert main(["fit", str(path), "--status", "salvaged", "--status", "bogus"]) == 1


def test_fit_refuses_damaged_data_unless_told(tmp_path: Path, episodes) -> None:  # type: ignore[no-untyped-def]
    import h5py

    from demokit.errors import IntegrityError

    path = tmp_path / "d.h5"
    with open_writer(path, MC_TASK) as w:
        for e in episodes:
            w.add_episode(e)
    with h5py.File(path, "r+") as f:
        f["data/observations"][5, 0] += 0.25
    cfg = FitConfig(path, qs=[1.0], out=tmp_path / "p", steps=20, progress=False)
    with pytest.raises(IntegrityError, match="stored checksum"):
        fit(cfg)
    assert not (tmp_path / "p").exists()
    assert fit(dataclasses.replace(cfg, verify=False))[0].path.exists()
    argv = ["fit", str(path), "--q", "1", "--steps", "20", "--out", str(tmp_path / "c")]
    assert main(argv) == 1
    assert main([*argv, "--no-verify"]) == 0
