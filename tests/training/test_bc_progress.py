"""The training loop reports progress often enough for a bar to move and estimate time left."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

torch = pytest.importorskip("torch")

from demokit.training import bc  # noqa: E402


def _batches() -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
    g = torch.Generator().manual_seed(0)
    while True:
        yield torch.randn(8, 3, generator=g), torch.randint(0, 2, (8,), generator=g)


def _reports(monkeypatch: pytest.MonkeyPatch, seconds: float, steps: int) -> list[int]:
    monkeypatch.setattr(bc, "REPORT_SECONDS", seconds)
    seen: list[int] = []
    settings = bc.LoopSettings(
        max_steps=steps, batch_size=8, lr=1e-2, eval_every=10_000, patience=5
    )
    bc.train_loop(torch.nn.Linear(3, 2), _batches(), settings, on_step=lambda s, _: seen.append(s))
    return seen


def test_slow_updates_are_reported_every_time(monkeypatch: pytest.MonkeyPatch) -> None:
    # an update slower than the reporting interval (Pinball's CNN on a CPU) reports itself
    assert _reports(monkeypatch, 0.0, 7) == [1, 2, 3, 4, 5, 6, 7]


def test_fast_updates_are_reported_every_fifty(monkeypatch: pytest.MonkeyPatch) -> None:
    assert _reports(monkeypatch, 1e9, 120) == [50, 100, 120]
