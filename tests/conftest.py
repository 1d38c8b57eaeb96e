"""Shared test set-up: headless pygame and MuJoCo, no network, small data."""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
# Two test workers share two cores; a BLAS thread pool each would oversubscribe them.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


import pytest


@pytest.fixture(autouse=True, scope="session")
def _frame_cache_in_tmp(tmp_path_factory: pytest.TempPathFactory) -> object:
    """Pinball fits cache decision frames: in a temporary folder, never the user's cache."""
    mp = pytest.MonkeyPatch()
    mp.setenv("DEMOKIT_CACHE_DIR", str(tmp_path_factory.mktemp("demokit-cache")))
    yield
    mp.undo()
