"""Looking at what was recorded: replay in a window, video files, a static dataset browser.

This package reads through the :mod:`demokit.datasets` reader API and draws
with the recorder's views (:mod:`demokit.views`), so a stored episode
looks exactly as it looked while it was played.

- :mod:`demokit.viewer.replay`: playback in the recorder's window (``demokit replay``);
- :mod:`demokit.viewer.browse`: a static HTML site of a dataset (``demokit browse``),
  with :mod:`demokit.viewer.timeline` for its episode pages;
- :mod:`demokit.viewer.stats`: the report of ``demokit stats`` (groups, top-q table, usage).
"""
