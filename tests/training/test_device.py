"""``--device``: auto, cpu and cuda, resolved where torch runs (tested on the CPU)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from demokit.cli import main
from demokit.errors import ConfigError
from demokit.training.device import check_device, resolve_device


def test_auto_follows_what_torch_sees(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == torch.device("cuda")
    assert resolve_device("cuda") == torch.device("cuda")
    assert resolve_device("cpu") == torch.device("cpu")


def test_cuda_without_a_gpu_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match="use --device cpu or --device auto") as info:
        resolve_device("cuda")
    assert "\n" not in str(info.value)
    with pytest.raises(ConfigError, match="Expected --device one of"):
        check_device("gpu")


@pytest.mark.parametrize(
    "argv",
    [
        ["fit", "{tmp}/demos.h5"],
        ["eval", "{tmp}/p.pt"],
        ["baseline", "mountaincar-rr", "--out", "{tmp}/b.pt"],
        ["sweep", "{tmp}/demos.h5", "--out", "{tmp}/sw"],
        ["reproduce", "mountaincar-rr", "--out", "{tmp}/r"],
    ],
    ids=["fit", "eval", "baseline", "sweep", "reproduce"],
)
def test_every_command_refuses_cuda_without_a_gpu(
    argv: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    args = [a.format(tmp=tmp_path) for a in argv]
    assert main([*args, "--device", "cuda"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "use --device cpu or --device auto" in err
    assert not any(tmp_path.iterdir())  # nothing written, nothing recorded
    assert main([*args, "--device", "gpu"]) in (1, 2)


def test_fit_trains_on_the_resolved_device(tmp_path: Path) -> None:
    from demokit.training.fit import FitConfig, fit
    from tests.training.synthetic_data import MC_TASK, MemoryReader, mc_energy, mc_episodes

    reader = MemoryReader(mc_episodes([mc_energy], 4), MC_TASK)
    cfg = FitConfig(tmp_path / "mc", qs=[1.0], out=tmp_path, steps=5, progress=False)
    [out] = fit(cfg, reader)  # "auto" on a machine whose torch sees no GPU: the CPU
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert out.policy.device.type == expected
    assert all(p.device.type == expected for p in out.policy.model.parameters())


def test_sb3_trains_and_plays_on_the_device(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("stable_baselines3")
    from demokit.training.baselines.sb3 import SB3Config, save_sb3, train_sb3
    from demokit.training.evaluate import evaluate

    cfg = SB3Config(
        algo="ppo", task="mountaincar-rr", steps=32, n_steps=32, batch_size=16, device="cpu"
    )
    result = train_sb3(cfg)
    assert result.policy.network.device.type == "cpu"
    path = save_sb3(tmp_path / "ppo.pt", result)
    assert evaluate(path, episodes=1, device="cpu").rows[0].length > 0
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError, match="--device cuda"):
        train_sb3(SB3Config(algo="ppo", task="mountaincar-rr", steps=32, device="cuda"))
