"""The base of the proxy optimizers: what every algorithm shares, below them all.

It imports no algorithm. Each algorithm module declares one :class:`Algorithm`
entry (its name, config, the tasks it accepts, train, save, load, policy kinds);
:mod:`demokit.training.baselines.registry` imports them all and installs the
entries here (:func:`install_algorithms`), so :func:`accepted_algos` can name
every algorithm that trains on a task.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, Generic, TypeVar

from demokit._progress import Bar, stages_reported
from demokit.errors import ConfigError
from demokit.training.policy import PolicyError

if TYPE_CHECKING:
    import gymnasium as gym

    from demokit.envs.registry import TaskSpec

#: Which spaces an algorithm trains on: ``(action space, observation space) -> bool``.
SpacesTest = Callable[["gym.Space[Any]", "gym.Space[Any]"], bool]


def any_spaces(_action_space: gym.Space[Any], _observation_space: gym.Space[Any]) -> bool:
    """Any spaces (PPO, the rollout planners)."""
    return True


def discrete_actions(action_space: gym.Space[Any], _observation_space: gym.Space[Any]) -> bool:
    """Discrete actions (DQN)."""
    import gymnasium as gym  # late: gymnasium costs start-up time, and this runs on errors

    return isinstance(action_space, gym.spaces.Discrete)


def discrete_box(action_space: gym.Space[Any], observation_space: gym.Space[Any]) -> bool:
    """Discrete actions and an observation box (tile-coded Q-learning, SARSA)."""
    import gymnasium as gym  # late: gymnasium costs start-up time, and this runs on errors

    return isinstance(action_space, gym.spaces.Discrete) and isinstance(
        observation_space, gym.spaces.Box
    )


def any_base(_base_id: str) -> bool:
    """Any environment a task is built on."""
    return True


@dataclass(frozen=True)
class Algorithm:
    """One registry entry: everything ``demokit baseline`` needs to know of an algorithm.

    Several entries may share a ``name`` (the rollout planner's Atari and MuJoCo
    variants): an entry is picked for a task by ``bases``, the first one otherwise
    (whose config then says which algorithms the task takes).

    Attributes:
        name: The ``--algo`` name.
        config: The algorithm's own config class (a frozen dataclass).
        train: ``train(settings, progress) -> result``; ``progress`` shows a bar.
        save: ``save(path, result, settings) -> path``: writes the policy file.
        load: Reads a policy file's payload back into a policy.
        kinds: The policy kinds its files carry.
        spaces: Which action and observation spaces it trains on.
        bases: Which environments a task may be built on (its ``base_id``).
        steps_field: The field of ``config`` that ``--steps`` sets.
        fixed: Further fields it sets itself (e.g. ``{"algo": "ppo"}``).
        takes_device: Whether ``config`` has a ``device`` (``--device`` is its default).
        unset: Values that settings left ``None`` resolve to (what sweeps key on).
    """

    name: str
    config: type[Any]
    train: Callable[[Any, bool], Any]
    save: Callable[[Path, Any, Any], Path]
    load: Callable[[Mapping[str, Any]], Any]
    kinds: tuple[str, ...]
    spaces: SpacesTest = any_spaces
    bases: Callable[[str], bool] = any_base
    steps_field: str = "max_steps"
    fixed: Mapping[str, Any] = field(default_factory=dict)
    takes_device: bool = False
    unset: Mapping[str, Any] = field(default_factory=dict)

    def accepts(
        self, action_space: gym.Space[Any], observation_space: gym.Space[Any], base_id: str
    ) -> bool:
        """Whether it trains on a task with these spaces, built on ``base_id``."""
        return self.bases(base_id) and self.spaces(action_space, observation_space)


#: The entries of every algorithm, in ``--algo`` order (set by the registry).
_ALGORITHMS: list[Algorithm] = []


def install_algorithms(algorithms: tuple[Algorithm, ...]) -> None:
    """Make ``algorithms`` the ones :func:`accepted_algos` chooses from (the registry's)."""
    _ALGORITHMS[:] = algorithms


def accepted_algos(
    action_space: gym.Space[Any], observation_space: gym.Space[Any], base_id: str
) -> tuple[str, ...]:
    """The algorithms (in ``--algo`` order) that train on a task with these spaces.

    Tile-coded Q-learning and SARSA need discrete actions and an observation box,
    DQN discrete actions, PPO nothing; the rollout planner searches with the Atari
    emulator's or the MuJoCo simulation's saved states.

    Args:
        action_space: The task's action space.
        observation_space: The task's observation space.
        base_id: The environment the task is built on (``"ALE/..."`` for an Atari one).
    """
    names = [a.name for a in _ALGORITHMS if a.accepts(action_space, observation_space, base_id)]
    return tuple(dict.fromkeys(names))


def task_algos(task: str) -> tuple[str, ...]:
    """The algorithms that train on ``task`` (any task name), by its spaces.

    Makes the task once to read them: call it on the way to an error message.

    >>> task_algos("hopper-rr")
    ('ppo', 'rollout')
    """
    from demokit.envs import make_task, resolve_task  # late: envs load gymnasium and the tasks

    spec = resolve_task(task)
    env = make_task(spec.id)
    try:
        return accepted_algos(env.action_space, env.observation_space, spec.base_id)
    finally:
        env.close()


def algo_hint(algos: tuple[str, ...], refused: str) -> str:
    """``"use --algo ppo or dqn"``: the algorithms of ``algos`` other than ``refused``.

    >>> algo_hint(("tileq", "sarsa", "ppo", "dqn"), "tileq")
    'use --algo sarsa, ppo or dqn'
    """
    others = [a for a in algos if a != refused]
    if len(others) <= 1:
        return "use --algo " + "".join(others)
    return "use --algo " + ", ".join(others[:-1]) + " or " + others[-1]


def default_algo(task: str | TaskSpec) -> str:
    """The default proxy optimizer for ``task`` (its spec or any task name): the spec's
    ``default_algo`` (why each task has its own is said there).

    >>> default_algo("MountainCarRR")
    'tileq'

    Raises:
        ConfigError: When the task names none.
    """
    from demokit.envs import resolve_task  # late: envs load gymnasium and the tasks

    spec = resolve_task(task) if isinstance(task, str) else task
    if spec.default_algo is None:
        raise ConfigError(
            f"Expected a task with a default optimizer, got {spec.id}, which names none; "
            f"{algo_hint(task_algos(spec.id), '')}"
        )
    return spec.default_algo


SettingsT = TypeVar("SettingsT", bound="PlannerSettings")


class PlannerSettings:
    """The JSON round trip of a planner's frozen settings dataclass (its policy file holds
    them): every field, ``task_kwargs`` as a plain dict; unknown keys are refused."""

    #: The settings' name in the refusal, e.g. ``"rollout settings"``.
    WHAT: ClassVar[str] = "planner settings"

    def to_dict(self) -> dict[str, Any]:
        """The settings as a JSON-like dict (stored in the policy file)."""
        d = asdict(self)  # type: ignore[call-overload]
        d["task_kwargs"] = dict(getattr(self, "task_kwargs", None) or {})
        return d

    @classmethod
    def from_dict(cls: type[SettingsT], data: Mapping[str, Any]) -> SettingsT:
        """Inverse of :meth:`to_dict` (unknown keys are refused)."""
        names = set(getattr(cls, "__dataclass_fields__", {}))
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"Expected {cls.WHAT} among {sorted(names)}, got unknown {unknown}")
        return cls(**dict(data))

    @classmethod
    def from_payload(cls: type[SettingsT], payload: Mapping[str, Any], what: str) -> SettingsT:
        """The settings a policy file holds under ``config``; bad ones are one
        :class:`~demokit.training.policy.PolicyError` line naming ``what`` they are."""
        try:
            return cls.from_dict(payload["config"])
        except (ConfigError, TypeError) as exc:
            raise PolicyError(f"Expected valid {what} in the policy file: {exc}") from exc


PolicyT = TypeVar("PolicyT")


@dataclass(frozen=True)
class EpisodicResult(Generic[PolicyT]):
    """What an episode-by-episode trainer (Q-learning, SARSA) returned.

    Attributes:
        policy: The trained greedy policy.
        episode_proxy_returns: Proxy return of every training episode.
        episode_lengths: Length of every training episode.
        steps: Training env steps in all.
        seconds: Wall-clock training time.
    """

    policy: PolicyT
    episode_proxy_returns: tuple[float, ...]
    episode_lengths: tuple[int, ...]
    steps: int
    seconds: float


@contextmanager
def episode_progress(
    label: str, total: int, enabled: bool
) -> Iterator[Callable[[int, int, float], None] | None]:
    """A bar over training episodes; yields the ``(done, total, proxy return)`` callback.

    Yields ``None`` when ``enabled`` is off and no stages are reported
    (:func:`~demokit._progress.report_stages`), so a trainer skips reporting.
    """
    with Bar(label, total, enabled=enabled, stage="train") as bar:
        yield (
            (lambda done, _total, ret: bar.update(done, status=f"proxy {ret:.1f}"))
            if enabled or stages_reported()
            else None
        )


@contextmanager
def step_progress(
    label: str, total: int, enabled: bool, status: str
) -> Iterator[Callable[[int, int, float], None]]:
    """A bar over env steps; yields the ``(done, total, value)`` callback.

    ``status`` formats the value, e.g. ``"score {:.0f}"``.
    """
    with Bar(label, total, enabled=enabled, stage="train") as bar:
        yield lambda done, _total, value: bar.update(done, status=status.format(value))


def discrete_box_task(
    task: str, task_kwargs: Mapping[str, Any], method: str, algo: str
) -> tuple[TaskSpec, gym.Env, gym.spaces.Box, int]:
    """Make the task for a method that needs discrete actions and a bounded box.

    Args:
        task: Task name or id.
        task_kwargs: The task's keyword arguments.
        method: The method's name, for the error message.
        algo: The method's ``--algo`` name, left out of the algorithms the error suggests.

    Returns:
        The task's spec, its env (the caller closes it), its observation box and its
        number of actions.

    Raises:
        ConfigError: When the task's actions are not discrete or its observations not a box.
    """
    import gymnasium as gym  # late: gymnasium costs start-up time

    from demokit.envs import make_task, resolve_task  # late: envs load gymnasium and the tasks

    spec = resolve_task(task)
    env = make_task(spec.id, **dict(task_kwargs))
    box = env.observation_space
    if not isinstance(env.action_space, gym.spaces.Discrete) or not isinstance(box, gym.spaces.Box):
        found = env.action_space, box
        algos = accepted_algos(*found, spec.base_id)
        env.close()
        raise ConfigError(
            f"Expected a task with discrete actions and box observations for {method}, got "
            f"{found[0]} and {found[1]} on {spec.short_name}; "
            f"{algo_hint(algos, algo)}"
        )
    return spec, env, box, int(env.action_space.n)


__all__ = [
    "Algorithm",
    "EpisodicResult",
    "PlannerSettings",
    "accepted_algos",
    "algo_hint",
    "any_base",
    "any_spaces",
    "default_algo",
    "discrete_actions",
    "discrete_box",
    "discrete_box_task",
    "episode_progress",
    "install_algorithms",
    "step_progress",
    "task_algos",
]
