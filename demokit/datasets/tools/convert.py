"""Lossless conversion of a dataset from one backend to the other.

The copy is written next to the destination under a temporary name, checked
(every episode's checksum, and the dataset fingerprint against the source),
and only then moved into place, so a failed or interrupted conversion never
leaves a half-written destination.

An mcap destination can also get each episode's frames, drawn with the task's
view, in a ``/render`` topic that Foxglove shows (``demokit convert --render``;
the drawing is passed in, see :func:`convert`): the episodes' arrays, checksums
and the fingerprint are the same as without it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from demokit._options import setting
from demokit._paths import check_output
from demokit.datasets import open_dataset, open_writer
from demokit.datasets.backends import backend_names
from demokit.datasets.tools._destination import check_destination, staged_dataset
from demokit.errors import ConfigError, IntegrityError


@dataclass(frozen=True)
class ConvertConfig:
    """What to convert where.

    Attributes:
        src: An existing dataset (either backend).
        dst: The new dataset's path.
        backend: ``"mcap"`` or ``"hdf5"``; ``None`` picks it from ``dst``'s suffix
            (``.h5``/``.hdf5`` -> hdf5, anything else -> mcap).
        force: Replace ``dst`` if it is a demokit dataset made only of demokit's files
            (or an empty folder); anything else is refused, never deleted.
    """

    src: Path = setting(help="The dataset to copy.")
    dst: Path = setting(help="The new dataset (.h5/.hdf5 for hdf5).")
    backend: str | None = setting(None, help="mcap or hdf5.", shown="from DST's suffix")
    force: bool = setting(False, help="Replace DST if it is a demokit dataset (nothing else).")

    def __post_init__(self) -> None:

        object.__setattr__(self, "src", Path(self.src))
        object.__setattr__(self, "dst", Path(self.dst))
        if self.backend is not None and self.backend not in backend_names():
            raise ConfigError(f"Expected --format in {list(backend_names())}, got {self.backend!r}")


@dataclass(frozen=True)
class ConvertResult:
    """What :func:`convert` wrote."""

    src: Path
    dst: Path
    backend: str
    episodes: int
    steps: int
    fingerprint: str


def convert(
    config: ConvertConfig,
    progress: Callable[[int, int], None] | None = None,
    render: Callable[[str], Any] | None = None,
) -> ConvertResult:
    """Copy every episode of ``config.src`` into a new dataset at ``config.dst``.

    Args:
        config: Source, destination, backend and whether to overwrite.
        progress: Called with (episodes done, episodes total) after each episode.
        render: For an mcap destination: called with the task id, gives the mcap
            writer's ``render`` option (a
            :data:`~demokit.datasets.mcap._filewriter.RenderFactory`, closed at the end when
            it has ``close``), which draws a ``/render`` topic into every episode file;
            ``demokit convert --render`` passes
            :class:`~demokit.views.topic.TopicRenderers`.

    Raises:
        DatasetError: ``src`` is not a dataset; ``dst`` exists without ``force``, or is not
            a dataset, or holds files demokit did not write; ``dst`` is ``src``, holds it or
            lies inside it.
        IntegrityError: ``src`` has damaged or unreadable episodes (run ``verify``).
        ConfigError: ``render`` with an hdf5 destination.
    """

    src, dst = config.src, check_output(config.dst, "DST")
    reader = open_dataset(src)
    with reader:
        check_destination(src, dst, config.force)
        unreadable = [p for p in reader.problems if p.kind != "interrupted"]
        if unreadable:
            p = unreadable[0]
            raise IntegrityError(
                f"Expected a sound source dataset, got {p.kind} {p.location}: {p.message}; "
                f"run: demokit verify {src}"
            )
        steps = 0
        with staged_dataset(src, dst, config.force, "converting", config.backend) as (tmp, name):
            options: dict[str, Any] = {}
            if render is not None:
                if name != "mcap":
                    raise ConfigError(
                        f"Expected an mcap destination for --render, got {str(dst)!r} ({name}); "
                        "convert to a folder path, or drop --render"
                    )
                options["render"] = render(reader.task_id)
            try:
                with open_writer(tmp, reader.task_id, backend=name, **options) as writer:
                    total = len(reader)
                    for k, eid in enumerate(reader.episode_ids):
                        episode = reader.load_episode(eid)
                        writer.add_episode(episode)
                        steps += episode.length
                        if progress is not None:
                            progress(k + 1, total)
            finally:
                close = getattr(options.get("render"), "close", None)
                if close is not None:
                    close()
            with open_dataset(tmp) as copy:
                if copy.fingerprint() != reader.fingerprint():
                    raise IntegrityError(
                        f"Expected the copy of {src} to have the same fingerprint, got "
                        f"{copy.fingerprint()} for {reader.fingerprint()}"
                    )
                fingerprint = copy.fingerprint()
        return ConvertResult(src, dst, name, len(reader), steps, fingerprint)
