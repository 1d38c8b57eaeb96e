"""``--device``: auto, cpu and cuda, resolved where torch runs (tested on the CPU)."""

from __future__ import annotations

import pytest
import torch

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
