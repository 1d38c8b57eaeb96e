"""The public API: every name ``demokit`` exports resolves, lazily loaded ones included."""

from __future__ import annotations

import demokit


def test_every_exported_name_resolves() -> None:
    for name in demokit.__all__:
        assert getattr(demokit, name) is not None, name


def test_training_calls_are_exported() -> None:
    from demokit.training.baselines import train_baseline
    from demokit.training.fit import fit
    from demokit.training.sweep import sweep

    assert (demokit.fit, demokit.sweep, demokit.train_baseline) == (fit, sweep, train_baseline)
