"""Training: select the top q of the demonstrations, clone them, evaluate, compare.

Reports of the comparison are a floor above, in :mod:`demokit.report`.

The public calls are exported from :mod:`demokit` (``demokit.fit``,
``demokit.evaluate``, ``demokit.train_baseline``, ``demokit.sweep`` and their
configs). The modules, in the order of the data flow:

- :mod:`~demokit.training.fit`: ``demokit fit``, five steps, each in its own module:
  resolve (:mod:`~demokit.training.fit_plan`), select, load (``data``), train
  (``bc``), save (:mod:`~demokit.training.fitted`).
- :mod:`~demokit.training.fit_plan`: a fit's settings resolved, the family's defaults applied.
- :mod:`~demokit.training.select`: rank episodes and keep the top q (Definition 3).
- :mod:`~demokit.training.models`: the model families, chosen by the task's
  spaces, their networks and the cloned policy.
- :mod:`~demokit.training.data`, :mod:`~demokit.training.preprocess`,
  :mod:`~demokit.training.frame_cache`: weighted training steps, frames
  preprocessed and cached.
- :mod:`~demokit.training.bc`: the cloning loop, and a fit's training step.
- :mod:`~demokit.training.fitted`: a fit's policy files and outcomes.
- :mod:`~demokit.training.policy`: policy files and the registry of policy kinds.
- :mod:`~demokit.training.evaluate`: rollouts and their returns.
- :mod:`~demokit.training.baselines`: the proxy optimizers.
- :mod:`~demokit.training.sweep`: grids of cells, their executors and results.
- :mod:`~demokit.training.device`: ``--device auto|cpu|cuda``.
"""
