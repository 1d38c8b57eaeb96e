"""Record episodes into a dataset: a person at the keyboard or a scripted demonstrator.

:func:`record` is what ``demokit record`` calls. It opens (or creates) the
dataset with :func:`demokit.datasets.open_writer`, makes the task, and streams
every step into the store as it is played, so a crash or a kill loses no
completed episode.

>>> cfg = RecordConfig(task="mountaincar-rr", agent="scripted", episodes=2, out="mc-demos")
>>> cfg.resolved_fps() is None  # scripted runs uncapped unless fps is given
True
"""

from __future__ import annotations

import dataclasses
import getpass
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from demokit._options import setting
from demokit._paths import check_output
from demokit._text import counted
from demokit.datasets import open_dataset, open_writer
from demokit.datasets.backends import backend_for_new_path, existing_backend
from demokit.datasets.core.api import DatasetWriter, EpisodeInfo
from demokit.envs import make_task, resolve_task
from demokit.errors import ConfigError, DemokitError
from demokit.recorder.scripted import make_demonstrator, run_scripted
from demokit.recorder.session import DEFAULT_COUNTDOWN_S, HumanSession, blind_warning, check_display
from demokit.recorder.stream import EpisodeStream
from demokit.views.keymaps import KeyMap, default_keymap, load_keymap
from demokit.views.topic import TopicRenderers

if TYPE_CHECKING:
    from demokit.recorder.session import HumanSession
    from demokit.recorder.stream import EpisodeStream

AGENTS = ("human", "scripted")
FORMATS = ("mcap", "hdf5")


@dataclass
class RecordConfig:
    """Settings of one recording session (``demokit record``).

    Attributes:
        task: Task id or short name (e.g. ``"mountaincar-rr"``).
        out: Dataset path; ``None`` means ``<short name>-demos`` (mcap) or
            ``<short name>-demos.h5`` (hdf5) in the current directory. An
            existing dataset of the same task is appended to.
        episodes: Episodes to store (human: the session ends after this many).
        operator: Who plays; defaults to the login name (human) or
            ``scripted:<demonstrator>`` (scripted).
        agent: ``"human"`` (pygame window) or ``"scripted"`` (headless).
        fps: Target frame rate; ``None`` = the task's default for human play
            and uncapped for scripted; ``0`` = uncapped.
        seed: Episode ``i`` of the session is reset with seed ``seed + i``; the
            scripted demonstrator's noise is seeded with it too. ``None`` = one
            above the highest seed already in the dataset (0 for a new one), so
            an appended session never repeats an earlier episode's start state.
        format: ``"mcap"`` or ``"hdf5"``; ``None`` = from the path's suffix.
        keymap: A TOML or JSON file overriding the default key bindings.
        skill: Scripted demonstrator skill in ``[0, 1]``; 1 is the noise-free,
            deterministic variant.
        dart_noise: Scripted Video Pinball-RR: the probability that a step starts
            a random action, held for 4 steps, in place of the demonstrator's
            (DART); each step then stores the demonstrator's own action in the
            ``expert_action`` channel, which cloning takes as its target. 0 = play
            the demonstrator's actions (no channel).
        max_steps: Cap on steps per episode (the task truncates there, or at
            its own limit if that comes first);
            ``None`` = the task's own limit (scripted Pinball: 3000 steps).
        on_quit: Human play: what ending the session does to the episode being
            played: ``"discard"`` it (the default) or ``"keep"`` it with status
            ``ended_by_operator``.
        countdown: Human play: seconds each episode waits for a key before it
            starts by itself; ``0`` = it waits for a key only; ``None`` = 3 s.
            Scripted recording never waits.
        task_kwargs: Extra task keyword arguments (e.g. ``bumper_penalty``).
        progress: Show a progress bar (scripted).
        render: Store each episode's frames, drawn with the task's view, in a
            ``/render`` topic (``foxglove.CompressedImage``, PNG, one a step) that
            Foxglove shows; mcap only, and not for Video Pinball-RR, whose frames
            are stored already. The steps, checksums and arrays are the same
            without it.
    """

    task: str = setting(help="Task id or short name, e.g. mountaincar-rr.")
    out: str | Path | None = setting(
        None, help="Dataset to write or append to (.h5 = hdf5).", shown="<task>-demos"
    )
    episodes: int = setting(1, help="Episodes to store.")
    operator: str | None = setting(None, help="Who plays.", shown="login name, or scripted:<name>")
    agent: str = setting("human", help="human (pygame window) or scripted (headless).")
    fps: float | None = setting(
        None, help="Target frame rate (0 = uncapped).", shown="the task's; scripted: uncapped"
    )
    seed: int | None = setting(
        None,
        help="Seed of the first episode (then seed+1, ...).",
        shown="one above the dataset's highest; 0 for a new dataset",
    )
    format: str | None = setting(None, help="mcap or hdf5.", shown="from the path")
    keymap: str | Path | None = setting(None, help="TOML or JSON file rebinding keys (human only).")
    skill: float = setting(0.7, help="Scripted skill in [0, 1]; 1 = deterministic, no noise.")
    dart_noise: float = setting(
        0.0,
        help=(
            "Scripted pinball-rr: probability that a step plays a random action (held 4"
            " steps) instead of the demonstrator's, which is stored as the clones' target."
        ),
    )
    max_steps: int | None = setting(
        None, help="Cap steps per episode.", shown="the task's; scripted Pinball: 3000"
    )
    on_quit: str = setting(
        "discard", help="Ending mid-episode: discard it, or keep it (ended_by_operator)."
    )
    countdown: float | None = setting(
        None,
        help="Human: seconds each episode waits for a key before it starts (0 = wait for a key).",
        shown="3",
    )
    task_kwargs: Mapping[str, Any] = field(default_factory=dict)
    progress: bool = False
    render: bool = setting(
        False,
        help=(
            "mcap: also store each episode's frames, drawn with the task's view, as a"
            " /render topic (foxglove.CompressedImage, PNG) for Foxglove."
        ),
    )

    def first_seed(self) -> int:
        """The reset seed of the session's first episode (``seed``; 0 when unset).

        :func:`record` sets an unset ``seed`` from the dataset before it starts.
        """
        return 0 if self.seed is None else int(self.seed)

    def __post_init__(self) -> None:
        self.spec = resolve_task(self.task)
        if self.agent not in AGENTS:
            raise ConfigError(f"Expected agent in {AGENTS}, got {self.agent!r}")
        if int(self.episodes) < 1:
            raise ConfigError(f"Expected episodes >= 1, got {self.episodes}")
        if self.fps is not None and not (float(self.fps) >= 0):
            raise ConfigError(f"Expected fps >= 0 (0 = uncapped), got {self.fps}")
        if self.format is not None and self.format not in FORMATS:
            raise ConfigError(f"Expected format in {FORMATS}, got {self.format!r}")
        if not 0.0 <= float(self.skill) <= 1.0:
            raise ConfigError(f"Expected skill in [0, 1], got {self.skill}")
        if not 0.0 <= float(self.dart_noise) < 1.0:
            raise ConfigError(f"Expected --dart-noise in [0, 1), got {self.dart_noise}")
        if self.dart_noise and self.agent != "scripted":
            raise ConfigError(
                "Expected --agent scripted with --dart-noise (it perturbs the scripted "
                f"demonstrator's play), got --agent {self.agent}; add --agent scripted or drop "
                "--dart-noise"
            )
        if self.dart_noise and not getattr(make_demonstrator(self.spec), "dart", False):
            raise ConfigError(
                "Expected a task whose clones are fitted on the demonstrator's labels with "
                f"--dart-noise, got {self.spec.short_name}, whose clones copy the played "
                "actions; drop --dart-noise"
            )
        if self.max_steps is not None and int(self.max_steps) < 1:
            raise ConfigError(f"Expected max_steps >= 1, got {self.max_steps}")
        if self.on_quit not in ("keep", "discard"):
            raise ConfigError(f"Expected on_quit 'keep' or 'discard', got {self.on_quit!r}")
        if self.keymap is not None and self.agent != "human":
            raise ConfigError("--keymap applies to --agent human only; drop it for scripted")
        if self.countdown is not None:
            if self.agent != "human":
                raise ConfigError(
                    "--countdown applies to --agent human only (scripted recording never "
                    "waits); drop it for scripted"
                )
            if not float(self.countdown) >= 0:
                raise ConfigError(
                    f"Expected --countdown >= 0 seconds (0 = wait for a key), got {self.countdown}"
                )
        if self.render and self.backend() != "mcap":
            raise ConfigError(
                f"Expected an mcap dataset for --render, got {str(self.out_path())!r} (hdf5); "
                "record into a folder path, or convert to mcap later with "
                "demokit convert SRC DST --render"
            )
        if self.out is not None and self.format is not None:
            found = existing_backend(Path(self.out))
            if found is not None and found.name != self.format:
                raise ConfigError(
                    f"Expected a {self.format} dataset at {str(self.out)!r} for --format "
                    f"{self.format}, got a {found.name} dataset; drop --format to append to it"
                )
            if found is None and backend_for_new_path(Path(self.out)).name != self.format:
                raise ConfigError(
                    f"Expected an output path matching --format {self.format}, got "
                    f"{str(self.out)!r}; use a .h5 path for hdf5 and a directory path for mcap"
                )

    def out_path(self) -> Path:
        """The dataset path to write."""
        if self.out is not None:
            return Path(self.out)
        suffix = ".h5" if self.format == "hdf5" else ""
        return Path.cwd() / f"{self.spec.short_name}-demos{suffix}"

    def backend(self) -> str:
        """``"mcap"`` or ``"hdf5"``: ``format``, else the dataset's, else from the suffix."""
        if self.format is not None:
            return self.format
        path = self.out_path()
        return (existing_backend(path) or backend_for_new_path(path)).name

    def resolved_fps(self) -> float | None:
        """The target frame rate, ``None`` when uncapped."""
        if self.fps is None:
            return None if self.agent == "scripted" else float(self.spec.default_fps)
        return float(self.fps) or None

    def resolved_task_kwargs(self) -> dict[str, Any]:
        """Task keyword arguments: the task's play settings, ``task_kwargs``, then the step cap."""
        play = self.spec.play
        kwargs: dict[str, Any] = dict(play.play_kwargs) if play is not None else {}
        kwargs.update(self.task_kwargs)
        max_steps = self.max_steps
        if max_steps is None and self.agent == "scripted" and play is not None:
            max_steps = play.scripted_max_steps
        if max_steps is not None:
            if play is None:
                raise ConfigError(
                    f"Expected a task with a play profile to cap its steps, got {self.spec.id}; "
                    "drop --max-steps"
                )
            kwargs = play.capped(kwargs, max_steps)
        return kwargs

    def resolved_countdown(self) -> float:
        """Seconds before an episode starts by itself (human play); 0 = a key only."""
        return DEFAULT_COUNTDOWN_S if self.countdown is None else float(self.countdown)

    def resolved_keymap(self) -> KeyMap:
        """The default bindings, overridden by :attr:`keymap` when given."""
        if self.keymap is None:
            return default_keymap(self.spec.id)
        return load_keymap(self.spec.id, self.keymap)

    def resolved_operator(self, demonstrator_name: str | None = None) -> str:
        """The operator name stored with each episode."""
        if self.operator:
            return self.operator
        if self.agent == "scripted":
            return f"scripted:{demonstrator_name}"
        try:
            return getpass.getuser()
        except (KeyError, OSError):
            return os.environ.get("USER", "unknown")


def package_versions() -> dict[str, str]:
    """Versions of the packages that shape a recording."""
    from importlib import metadata

    out: dict[str, str] = {}
    for name in ("demokit", "gymnasium", "numpy", "mujoco", "ale-py", "pygame"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def episode_fields(
    config: RecordConfig, keymap: KeyMap | None, demonstrator_name: str | None
) -> dict[str, Any]:
    """The metadata fields shared by every episode of a session."""
    extra: dict[str, Any] = {"agent": config.agent}
    if demonstrator_name is not None:
        extra.update({"demonstrator": demonstrator_name, "skill": float(config.skill)})
        if config.dart_noise:
            extra["dart_noise"] = float(config.dart_noise)
    if keymap is not None:
        extra["on_quit"] = config.on_quit
    return {
        "task_id": config.spec.id,
        "task_kwargs": config.resolved_task_kwargs(),
        "reward_version": config.spec.reward_version,
        "operator": config.resolved_operator(demonstrator_name),
        "source": "record",
        "target_fps": config.resolved_fps(),
        "keymap": keymap.to_dict() if keymap is not None else {},
        "versions": package_versions(),
        "extra": extra,
    }


def human_session(
    config: RecordConfig, writer: DatasetWriter, env: Any, **options: Any
) -> HumanSession:
    """Open the keyboard session of ``config`` on an open writer and a made task.

    The window opens and the first episode waits for the player; call ``run()``
    (or ``tick()``). ``options`` go to :class:`~demokit.recorder.session.HumanSession`
    (e.g. ``now``, the clock of the countdowns).
    """
    keymap = config.resolved_keymap()
    stream = EpisodeStream(env, writer, episode_fields(config, keymap, None))
    return HumanSession(
        stream,
        keymap,
        task_name=config.spec.name,
        episodes=int(config.episodes),
        seed_of=lambda i: config.first_seed() + i,
        fps=config.resolved_fps(),
        on_quit=config.on_quit,
        countdown=config.resolved_countdown(),
        **options,
    )


@dataclass
class SessionSummary:
    """What a recording session did, filled in as it ends (normally, on Ctrl-C or SIGTERM).

    Attributes:
        path: The dataset.
        backend: ``"mcap"`` or ``"hdf5"``.
        kept: Index rows of the episodes stored in this session.
        discarded: Episodes played and dropped (discarded with backspace,
            ended mid-episode with ``on_quit="discard"``, interrupted).
        in_dataset: Episodes in the dataset after the session.
        interrupted: Whether the session was stopped by Ctrl-C or SIGTERM.
    """

    path: Path | None = None
    backend: str = ""
    kept: list[EpisodeInfo] = field(default_factory=list)
    discarded: int = 0
    in_dataset: int | None = None
    interrupted: bool = False

    def describe(self) -> str:
        """One line for the terminal.

        >>> SessionSummary(Path("mc-demos"), "mcap", discarded=1, in_dataset=4).describe()
        'session: 0 episodes kept (0 steps), 1 discarded; 4 episodes in mc-demos (mcap)'
        >>> SessionSummary(Path("mc-demos"), "mcap", in_dataset=1).describe()
        'session: 0 episodes kept (0 steps), 0 discarded; 1 episode in mc-demos (mcap)'
        """
        statuses: dict[str, int] = {}
        for info in self.kept:
            statuses[info.metadata.status] = statuses.get(info.metadata.status, 0) + 1
        detail = ", ".join(f"{n} {s}" for s, n in sorted(statuses.items()))
        steps = sum(i.length for i in self.kept)
        kept = (
            f"{counted(len(self.kept), 'episode')} kept ({detail + ', ' if detail else ''}"
            f"{steps} step{'' if steps == 1 else 's'})"
        )
        where = "? episodes" if self.in_dataset is None else counted(self.in_dataset, "episode")
        head = "session interrupted" if self.interrupted else "session"
        return (
            f"{head}: {kept}, {self.discarded} discarded; {where} in {self.path} ({self.backend})"
        )


def record(config: RecordConfig, summary: SessionSummary | None = None) -> list[EpisodeInfo]:
    """Record ``config.episodes`` episodes into the dataset at ``config.out_path()``.

    Args:
        config: The settings.
        summary: Filled in when the session ends, however it ends (also on
            Ctrl-C and SIGTERM, which arrive as ``KeyboardInterrupt``), so a
            caller can report what was kept and discarded.

    Returns:
        The index rows of the episodes stored in this session, in order.

    Raises:
        ConfigError: On bad settings (keymap file, task kwargs...).
        DatasetError: When the dataset belongs to another task or cannot be written.
    """
    check_output(config.out_path(), "--out")
    if config.seed is None:
        config = dataclasses.replace(config, seed=first_free_seed(config.out_path()))
    if config.agent == "human":  # a bad keymap or no display fails before anything is opened
        config.resolved_keymap()
        warning = blind_warning(check_display())
        if warning is not None:
            print(warning, file=sys.stderr, flush=True)

    options: dict[str, Any] = {}
    if config.render:
        options["render"] = TopicRenderers(config.spec.id)
    env = make_task(config.spec.id, **config.resolved_task_kwargs())
    stream: EpisodeStream | None = None
    opened = False
    try:
        with open_writer(
            config.out_path(), config.spec.id, backend=config.backend(), **options
        ) as writer:
            opened = True
            if config.agent == "scripted":
                demonstrator = make_demonstrator(config.spec, config.skill, config.first_seed())
                fields = episode_fields(config, None, demonstrator.name)
                stream = EpisodeStream(env, writer, fields)
                return run_scripted(stream, demonstrator, config, config.resolved_fps())
            session = human_session(config, writer, env)
            stream = session.stream
            return session.run()
    except KeyboardInterrupt:
        if summary is not None:
            summary.interrupted = True
        raise
    finally:
        env.close()
        if "render" in options:
            options["render"].close()
        if summary is not None and opened:
            _fill_summary(summary, config, stream)


def first_free_seed(path: Path) -> int:
    """One above the highest reset seed stored in the dataset at ``path``; 0 if none.

    A dataset that cannot be read here is left to the writer, which says why.
    """
    if not path.exists():
        return 0
    try:
        with open_dataset(path) as ds:
            seeds = [i.metadata.seed for i in ds.episodes if i.metadata.seed is not None]
    except (DemokitError, OSError):
        return 0
    return max(seeds) + 1 if seeds else 0


def _fill_summary(
    summary: SessionSummary, config: RecordConfig, stream: EpisodeStream | None
) -> None:
    """Fill ``summary`` from the dataset as it is after the writer closed (the truth on disk)."""
    summary.path, summary.backend = config.out_path(), config.backend()
    begun = set(stream.begun) if stream is not None else set()
    summary.discarded = stream.discarded if stream is not None else 0
    try:
        with open_dataset(summary.path) as ds:
            summary.kept = [e for e in ds.episodes if e.episode_id in begun]
            summary.in_dataset = len(ds)
    except (DemokitError, OSError):  # unreadable now: say what the session itself saw
        summary.kept = list(stream.kept) if stream is not None else []
        summary.in_dataset = None
