"""The frames of a stored episode, drawn offscreen with the recorder's views.

Frame ``t`` (``0 <= t <= T``) shows observation ``t``: the reset state, then
the state after each step. Each task is drawn from what the dataset stores:

- Video Pinball-RR: the stored emulator frames;
- Mountain Car-RR: the car position, ``obs[0]``;
- Hopper-RR: the observation leaves out the torso's x position, which the
  ``x_position`` channel holds (the x after each step). Frame ``t >= 1`` is
  ``qpos = (x_position[t - 1], obs[t][:5])``; the reset frame's x comes from
  resetting the task with the episode's seed (checked against the stored reset
  observation; 0, the model's initial x, when there is no seed or it does not
  match). An episode stored without ``x_position`` is re-simulated from its
  seed and actions, and every re-simulated observation must equal the stored
  one, else :class:`~demokit.errors.DatasetError` says where they part.

>>> frame_count(3)
4
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

from demokit._optional import require_package
from demokit.datasets.core.schema import Episode
from demokit.envs import make_task
from demokit.errors import DatasetError
from demokit.views.hud import make_view
from demokit.views.keymaps import default_keymap


def frame_count(length: int) -> int:
    """Frames of an episode of ``length`` steps (the reset frame and one per step)."""
    return int(length) + 1


class _State:
    """What a view needs to draw frame ``t``: ``(env, observation)``."""

    def at(self, t: int) -> tuple[Any, Any]:
        raise NotImplementedError

    def close(self) -> None:
        """Release what the state holds (a simulator)."""


class _StoredObservation(_State):
    """Mountain Car and Pinball: the view draws the stored observation alone."""

    def __init__(self, episode: Episode) -> None:
        self._obs = episode.observations

    def at(self, t: int) -> tuple[Any, Any]:
        return None, self._obs[t]


class _HopperState(_State):
    """Hopper: MuJoCo positions rebuilt from the stored state (or re-simulated)."""

    def __init__(self, episode: Episode, simulators: Simulators | None = None) -> None:
        self._mujoco = require_package("mujoco", "mujoco")
        meta = episode.metadata
        self._own = simulators is None
        self.env = (Simulators() if simulators is None else simulators).get(
            meta.task_id, meta.task_kwargs
        )
        base = self.env.unwrapped.base
        self._model, self._data = base.model, base.data
        obs = np.asarray(episode.observations, np.float64)
        n = len(obs)
        self.qpos = np.zeros((n, self._model.nq))
        reset_ok = False
        if meta.seed is not None:
            first, _ = self.env.reset(seed=int(meta.seed))
            reset_ok = _same(first, episode.observations[0])
        if "x_position" in episode.channels:
            self.method = "stored state"
            self.qpos[0] = self._data.qpos if reset_ok else (0.0, *obs[0][:5])
            x = np.asarray(episode.channels["x_position"], np.float64).reshape(-1)
            self.qpos[1:, 0] = x
            self.qpos[1:, 1:] = obs[1:, :5]
        else:
            self.method = "re-simulated"
            self._resimulate(episode, reset_ok)

    def _resimulate(self, episode: Episode, reset_ok: bool) -> None:
        eid = episode.episode_id
        if not reset_ok:
            raise DatasetError(
                f"Expected Hopper episode {eid} to store an x_position channel or a seed "
                f"that reproduces its reset observation, got neither (seed "
                f"{episode.metadata.seed}); it cannot be drawn"
            )
        self.qpos[0] = self._data.qpos
        for t, action in enumerate(np.asarray(episode.actions)):
            got, *_ = self.env.step(np.asarray(action, np.float32))
            if not _same(got, episode.observations[t + 1]):
                raise DatasetError(
                    f"Expected re-simulating Hopper episode {eid} from seed "
                    f"{episode.metadata.seed} to give its stored observations, got a different "
                    f"one at step {t + 1}; the simulator or the task settings changed"
                )
            self.qpos[t + 1] = self._data.qpos

    def at(self, t: int) -> tuple[Any, Any]:
        self._data.qpos[:] = self.qpos[t]
        self._mujoco.mj_kinematics(self._model, self._data)
        return self.env, None

    def close(self) -> None:
        if self._own:
            self.env.close()


class Simulators:
    """Tasks made once and lent to every episode drawn with the same settings.

    Making Hopper-RR compiles its MuJoCo model; drawing many episodes (the
    previews of ``demokit browse``) shares one per task and keyword arguments.
    Close it to close them.
    """

    def __init__(self) -> None:
        self._envs: dict[str, Any] = {}

    def get(self, task_id: str, task_kwargs: Any) -> Any:
        """The task made with ``task_kwargs`` (without ``render_mode``)."""
        import json

        kwargs = {k: v for k, v in dict(task_kwargs).items() if k != "render_mode"}
        key = json.dumps([task_id, kwargs], sort_keys=True, default=str)
        if key not in self._envs:
            self._envs[key] = make_task(task_id, **kwargs)
        return self._envs[key]

    def close(self) -> None:
        """Close every task made."""
        for env in self._envs.values():
            env.close()
        self._envs.clear()

    def __enter__(self) -> Simulators:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _same(simulated: Any, stored: Any) -> bool:
    """A simulated observation equals a stored one (after the store's dtype cast)."""
    s = np.asarray(stored)
    return bool(np.array_equal(np.asarray(simulated).astype(s.dtype), s))


class ViewCanvas:
    """The recorder's view of a task on an offscreen surface, read back as RGB arrays.

    Args:
        task_id: The task (any name :func:`demokit.envs.resolve_task` accepts).
        observation_shape: The shape of one observation (Pinball's frame size).
        scale: Size factor of the frames (1 = the recorder window's view size).
        caption: Add a strip under the view for a line of text.
    """

    CAPTION_HEIGHT = 28

    def __init__(
        self,
        task_id: str,
        observation_shape: tuple[int, ...],
        scale: float = 1.0,
        caption: bool = False,
    ) -> None:
        if not scale > 0:
            raise DatasetError(f"Expected a frame scale > 0, got {scale}")
        pg = require_package("pygame", "record")
        self._pg = pg
        self.play = default_keymap(task_id).play
        self.scheme = self.play.scheme
        self.view = make_view(self.play, tuple(observation_shape))
        self.caption = caption
        vw, vh = self.view.size
        self.surface = pg.Surface((vw, vh + (self.CAPTION_HEIGHT if caption else 0)))
        w, h = self.surface.get_size()
        self.size = (_even(w * scale), _even(h * scale))
        self._font: Any = None

    def rgb(self, env: Any, obs: Any, text: str = "") -> np.ndarray:
        """Draw the view of ``(env, obs)`` (and ``text`` in the caption) as ``(H, W, 3)`` uint8."""
        pg = self._pg
        canvas = self.surface
        self.view.draw(canvas, (0, 0), env, obs)
        if self.caption:
            if self._font is None:
                if not pg.font.get_init():
                    pg.font.init()
                self._font = pg.font.Font(None, 22)
            vw, vh = self.view.size
            pg.draw.rect(canvas, (24, 26, 32), (0, vh, vw, self.CAPTION_HEIGHT))
            canvas.blit(self._font.render(text, True, (225, 228, 235)), (8, vh + 6))
        if canvas.get_size() != self.size:
            canvas = pg.transform.smoothscale(canvas, self.size)
        w, h = self.size
        return np.frombuffer(pg.image.tobytes(canvas, "RGB"), np.uint8).reshape(h, w, 3)


class EpisodeFrames:
    """Draws one stored episode's frames with the recorder's view of its task.

    Args:
        episode: The stored episode.
        scale: Size factor of the frames (1 = the recorder window's view size).
        caption: Draw a strip under the view with the episode id, the step and
            the proxy and true return so far.
        simulators: Tasks to borrow (Hopper's simulator) instead of making one.

    Use :meth:`draw` to draw into a pygame surface (replay), :meth:`rgb` or
    :meth:`iter_rgb` for ``(H, W, 3)`` uint8 arrays (video, previews). Close it
    (or use it as a context manager) to release Hopper's simulator.
    """

    def __init__(
        self,
        episode: Episode,
        scale: float = 1.0,
        caption: bool = False,
        simulators: Simulators | None = None,
    ) -> None:
        self.episode = episode
        shape = tuple(np.asarray(episode.observations).shape[1:])
        self.canvas = ViewCanvas(episode.metadata.task_id, shape, scale, caption)
        self.view = self.canvas.view
        self.size = self.canvas.size
        self.state: _State = (
            _HopperState(episode, simulators)
            if self.canvas.play.frames == "simulator"
            else _StoredObservation(episode)
        )
        self._proxy = np.concatenate([[0.0], np.cumsum(episode.proxy_rewards, dtype=np.float64)])
        self._true = np.concatenate([[0.0], np.cumsum(episode.true_rewards, dtype=np.float64)])

    @property
    def count(self) -> int:
        """Number of frames, ``T + 1``."""
        return frame_count(self.episode.length)

    @property
    def method(self) -> str:
        """How the frames are drawn: stored frames, stored state, or re-simulated."""
        if isinstance(self.state, _HopperState):
            return self.state.method
        return "stored frames" if self.canvas.play.frames == "stored" else "stored state"

    def returns_at(self, t: int) -> tuple[float, float]:
        """Proxy and true return over the first ``t`` steps."""
        return float(self._proxy[t]), float(self._true[t])

    def draw(self, surface: Any, origin: tuple[int, int], t: int) -> None:
        """Draw frame ``t`` of the view (no caption, no scaling) into ``surface``."""
        env, obs = self.state.at(self._check(t))
        self.view.draw(surface, origin, env, obs)

    def rgb(self, t: int) -> np.ndarray:
        """Frame ``t`` as an ``(H, W, 3)`` uint8 array of :attr:`size`."""
        env, obs = self.state.at(self._check(t))
        proxy, true = self.returns_at(t)
        text = (
            f"{self.episode.episode_id}  step {t}/{self.episode.length}  "
            f"proxy {proxy:.4g}  true {true:.4g}"
        )
        return self.canvas.rgb(env, obs, text)

    def iter_rgb(self, every: int = 1) -> Iterator[np.ndarray]:
        """Frames ``0, every, 2 * every, ...`` (and always the last one)."""
        for t in frame_indices(self.episode.length, every):
            yield self.rgb(t)

    def _check(self, t: int) -> int:
        if not 0 <= t < self.count:
            raise IndexError(f"frame {t} of {self.count}")
        return int(t)

    def close(self) -> None:
        """Release the simulator (Hopper)."""
        self.state.close()

    def __enter__(self) -> EpisodeFrames:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def frame_indices(length: int, every: int = 1) -> list[int]:
    """The frames kept when drawing every ``every``-th one (the last is always kept).

    >>> frame_indices(5, 2)
    [0, 2, 4, 5]
    """
    if int(every) < 1:
        raise DatasetError(f"Expected a frame stride >= 1, got {every}")
    out = list(range(0, frame_count(length), int(every)))
    if out[-1] != length:
        out.append(int(length))
    return out


def _even(x: float) -> int:
    """The nearest even pixel count >= 2 (video encoders need even sizes)."""
    return max(2, round(x / 2) * 2)
