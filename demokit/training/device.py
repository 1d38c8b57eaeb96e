"""Where training and evaluation run: ``--device auto|cpu|cuda``.

``auto`` picks the GPU when torch sees one (``torch.cuda.is_available()``),
else the CPU; ``cuda`` insists on the GPU and is one clear error without it.

>>> check_device("cpu")
'cpu'
>>> resolve_device("cpu")
device(type='cpu')
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from demokit._options import setting
from demokit.errors import ConfigError

if TYPE_CHECKING:
    import torch

#: The device names a config accepts.
DEVICES: tuple[str, ...] = ("auto", "cpu", "cuda")


def device_setting() -> Any:
    """The ``device`` field of every config that trains or evaluates: its default and help."""
    return setting(
        "auto",
        help="Where torch runs: auto (CUDA when torch sees a GPU, else the CPU), cpu or cuda.",
    )


def check_device(name: str) -> str:
    """Validate a device name (without looking for a GPU).

    Raises:
        ConfigError: For a name not in :data:`DEVICES`.
    """
    if name not in DEVICES:
        raise ConfigError(f"Expected --device one of {list(DEVICES)}, got {name!r}")
    return name


def resolve_device(name: str) -> torch.device:
    """The torch device of a device name: ``auto`` is CUDA when torch sees a GPU, else the CPU.

    Raises:
        ConfigError: For an unknown name, or ``cuda`` when torch sees no GPU.
    """
    import torch  # late: torch is optional

    check_device(name)
    if name == "cpu":
        return torch.device("cpu")
    available = torch.cuda.is_available()
    if name == "cuda" and not available:
        build = "a CPU-only build" if torch.version.cuda is None else f"CUDA {torch.version.cuda}"
        raise ConfigError(
            f"Expected a CUDA GPU for --device cuda, got none (torch {torch.__version__}, "
            f"{build}, torch.cuda.is_available() is False); use --device cpu or --device auto, "
            "or run where torch sees a GPU"
        )
    return torch.device("cuda" if available else "cpu")


__all__ = ["DEVICES", "check_device", "resolve_device"]
