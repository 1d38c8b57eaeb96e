"""How a task looks: the floor that draws task states for everything that shows one.

The recorder's window, ``demokit replay``, ``demokit video``, ``demokit browse``,
``eval --video`` and an mcap file's ``/render`` topic all draw with the modules
here, so an episode looks the same wherever it is shown. Nothing here imports the
recorder, the viewer or training.

- :mod:`demokit.views.keymaps`: key bindings, from held keys to a task's action (pure);
- :mod:`demokit.views.hud`: a task's view (its frame) and the heads-up display;
- :mod:`demokit.views.frames`: the frames of a stored episode, drawn offscreen;
- :mod:`demokit.views.topic`: frames drawn while an episode is written (``/render``);
- :mod:`demokit.views.video`: MP4 and GIF files of frames and of stored episodes.

pygame is imported only when something is drawn.
"""
