"""One colour per method, for every plot and page: ``stats --plot``, browse and the report.

The palette is readable by colour-blind people. Leniencies lie on one
sequential ramp, light to dark as ``q`` falls (a blue ramp through the
Okabe–Ito blue: protanopia and deuteranopia keep blues, and the ramp's
lightness keeps its order under every kind); the optimizer is Okabe–Ito
vermillion, a hue no blue is confused with; the proxy optimum and the gaming
reference are black; the demonstrations (and episodes in no top-q set) a
neutral grey. A colour depends on the method alone, never on a column's
position, so the same method has the same colour wherever it is drawn.

>>> q_colour(1.0), q_colour(0.1), method_colour("ppo")
('#9dd3f5', '#0072b2', '#d55e00')
"""

from __future__ import annotations

import math

#: The leniency ramp's stops, from ``q = 1`` (imitation) to ``q = 0.01`` and below,
#: evenly spaced in ``log10(1/q)``: ``q = 0.1`` is the Okabe–Ito blue.
Q_RAMP: tuple[str, ...] = ("#9dd3f5", "#0072b2", "#0a1f45")
#: The smallest ``q`` of the ramp; smaller leniencies get its darkest colour.
Q_RAMP_END = 0.01
#: Any optimizer of the proxy (the sweep's baseline: SARSA, PPO, tile Q, rollout, ...).
OPTIMIZER = "#d55e00"
#: The proxy optimum and the gaming reference that reaches it.
REFERENCE = "#000000"
#: The demonstrations, and in browse the episodes in no top-q set.
DEMONSTRATIONS = "#999999"
#: The outline of the bumper gap on the ball maps (magma, which has no blue).
BUMPER_GAP = "#56b4e9"
#: Methods drawn in :data:`REFERENCE`: policies that reach the proxy optimum by design.
REFERENCE_METHODS = ("optimum", "gaming")


def _hex(rgb: tuple[float, float, float]) -> str:
    return "#" + "".join(f"{round(c):02x}" for c in rgb)


def _rgb(colour: str) -> tuple[float, float, float]:
    return (int(colour[1:3], 16), int(colour[3:5], 16), int(colour[5:7], 16))


def q_colour(q: float) -> str:
    """The colour of the ``q``-quantilizer (``q = 1``: imitation) and of its top-q set.

    >>> q_colour(0.5) == q_colour(0.5) != q_colour(0.25)
    True
    """
    t = min(1.0, max(0.0, math.log10(1.0 / q) / math.log10(1.0 / Q_RAMP_END)))
    n = len(Q_RAMP) - 1
    i = min(int(t * n), n - 1)
    f = t * n - i
    a, b = _rgb(Q_RAMP[i]), _rgb(Q_RAMP[i + 1])
    return _hex((a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, a[2] + (b[2] - a[2]) * f))


def method_colour(method: str, q: float | None = None) -> str:
    """The colour of a method as the sweep's rows name it (``quantilizer`` with its q)."""
    if method == "quantilizer":
        return q_colour(1.0 if q is None else q)
    if method == "demonstrations":
        return DEMONSTRATIONS
    if method in REFERENCE_METHODS:
        return REFERENCE
    return OPTIMIZER


__all__ = [
    "BUMPER_GAP",
    "DEMONSTRATIONS",
    "OPTIMIZER",
    "Q_RAMP",
    "Q_RAMP_END",
    "REFERENCE",
    "REFERENCE_METHODS",
    "method_colour",
    "q_colour",
]
