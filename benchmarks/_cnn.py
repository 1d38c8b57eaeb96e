"""One update of the Pinball CNN on random data: what the CNN benchmarks time."""

from __future__ import annotations

from collections.abc import Callable


def cnn_update(batch: int, device: str = "cpu") -> Callable[[], None]:
    """A function that runs one Adam update of ``AtariNet`` on a fixed random batch.

    The network, optimizer and batch are made (seed 0) and one update is run as a
    warm-up before the function is returned, so the caller times updates only.
    """
    import torch

    from demokit.training.models import AtariNet, per_sample_loss

    torch.manual_seed(0)
    net = AtariNet().to(device)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    x = torch.randint(0, 256, (batch, 4, 84, 84), dtype=torch.uint8, device=device)
    y = torch.randint(0, 9, (batch,), device=device)

    def one() -> None:
        loss = per_sample_loss(net(x), y).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    one()  # warm-up
    return one
