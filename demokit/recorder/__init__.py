"""Recording demonstrations: keyboard play and scripted demonstrators.

- :func:`record` with a :class:`RecordConfig` is what ``demokit record`` runs;
  a :class:`SessionSummary` passed to it says what the session kept and
  discarded, however it ended.
- :mod:`demokit.views.keymaps`: key bindings, pure (no pygame loop).
- :mod:`demokit.recorder.session`: the pygame window and its fixed-rate loop.
- :mod:`demokit.recorder.scripted`: headless demonstrators, one per task.

pygame is imported only when a window is opened.
"""

from __future__ import annotations

from demokit.recorder.record import RecordConfig, SessionSummary, record
from demokit.recorder.scripted import make_demonstrator
from demokit.views.keymaps import KeyMap, default_keymap, load_keymap

__all__ = [
    "KeyMap",
    "RecordConfig",
    "SessionSummary",
    "default_keymap",
    "load_keymap",
    "make_demonstrator",
    "record",
]
