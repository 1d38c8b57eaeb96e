"""A bridge to Minari, the dataset format the Gymnasium ecosystem reads.

Export (:func:`export_minari`) writes a Minari dataset (its ``hdf5`` data
format, files only: ``metadata.json`` and ``data/main_data.hdf5``) that
``minari.load_dataset(ID)`` opens:

- ``observations`` (T + 1 rows), ``actions``, ``terminations``,
  ``truncations`` as stored; ``rewards`` is the **proxy** reward.
- ``infos`` (T + 1 rows, as Minari's data collector records them: row 0
  belongs to the reset and is zero): ``true_reward``, ``implicit_reward``,
  ``timestamp`` and ``channels/<name>``.
- each episode group's attributes: ``seed`` (Minari's), ``episode_id``,
  ``operator``, ``source``, ``status`` and ``demokit_metadata`` (the whole
  :class:`~demokit.datasets.schema.EpisodeMetadata` as JSON).
- ``metadata.json`` adds ``demokit_task_id``, ``demokit_fingerprint`` and
  ``demokit_version`` to Minari's own keys.

Frames are stored raw (``jpeg_encoding`` off), so nothing is lost. Nothing in
the export needs unpickling to read: Minari reads JSON and HDF5 datasets of
numbers.

Import (:func:`import_minari`) reads a Minari ``hdf5`` dataset's files
itself, with ``json`` and ``h5py`` only: object and variable-length arrays
are refused (nothing is ever unpickled), JPEG-encoded frames are decoded with
Pillow. Episodes exported by demokit come back exactly (same arrays, same
metadata, same checksums); other Minari datasets become episodes whose proxy
and true rewards are both Minari's ``rewards`` (they have one reward), with
no seed, source ``minari:<id>``.
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from demokit._optional import require_package
from demokit._paths import check_output
from demokit.datasets.schema import Episode, EpisodeMetadata
from demokit.errors import ConfigError, DatasetError, DemokitError

#: Minari's file names (its hdf5 storage).
METADATA_FILE = "metadata.json"
DATA_FILE = "main_data.hdf5"
_ID_RE = re.compile(r"^(?:[-_\w][-_\w/]*[-_\w]+/)?[-_\w]+?-v\d+$")


def _check_id(dataset_id: str) -> str:
    if not _ID_RE.fullmatch(dataset_id) or ".." in dataset_id:
        raise ConfigError(
            f"Expected a Minari dataset id NAMESPACE/NAME-vN (e.g. demokit/mountaincar-v0), "
            f"got {dataset_id!r}"
        )
    return dataset_id


def minari_root(root: Path | None = None) -> Path:
    """Where Minari keeps local datasets: ``root``, ``$MINARI_DATASETS_PATH`` or ``~/.minari``."""
    if root is not None:
        return Path(root)
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env) if env else Path.home() / ".minari" / "datasets"


@dataclass(frozen=True)
class MinariExportConfig:
    """What ``demokit export minari`` writes.

    Attributes:
        dataset: The demokit dataset to export.
        dataset_id: The Minari id, ``NAMESPACE/NAME-vN``.
        root: Minari's datasets folder (default: ``$MINARI_DATASETS_PATH`` or
            ``~/.minari/datasets``, where ``minari.load_dataset`` looks).
        force: Replace a Minari dataset of that id that demokit exported before.
        description: Minari's ``description`` (default: the task's rewards in words).
    """

    dataset: Path
    dataset_id: str
    root: Path | None = None
    force: bool = False
    description: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "dataset", Path(self.dataset))
        _check_id(self.dataset_id)

    @property
    def target(self) -> Path:
        return minari_root(self.root) / self.dataset_id


@dataclass(frozen=True)
class MinariImportConfig:
    """What ``demokit import minari`` reads and writes.

    Attributes:
        dataset_id: The Minari id (looked up under ``root``), or a path to the
            dataset's folder (the one holding ``data/``).
        out: The demokit dataset to write (.h5/.hdf5 for hdf5).
        root: Minari's datasets folder (default as for export).
        force: Replace ``out`` if it is a demokit dataset.
    """

    dataset_id: str
    out: Path
    root: Path | None = None
    force: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", Path(self.out))

    @property
    def source(self) -> Path:
        p = Path(self.dataset_id)
        if (p / "data" / METADATA_FILE).is_file():
            return p
        return minari_root(self.root) / _check_id(self.dataset_id)


@dataclass(frozen=True)
class MinariResult:
    """What an export or an import wrote."""

    path: Path
    dataset_id: str
    episodes: int
    steps: int
    fingerprint: str


# --- export ----------------------------------------------------------------------


def _spaces(reader: Any, first: Episode) -> tuple[Any, Any, Any]:
    """(observation space, action space, env spec or None) of the dataset's task."""
    import gymnasium as gym

    try:
        from demokit.envs import make_task

        env = make_task(reader.task_id, **dict(first.metadata.task_kwargs))
        try:
            return env.observation_space, env.action_space, env.spec
        finally:
            env.close()
    except (DemokitError, ImportError, gym.error.Error):  # not ours, or no simulator
        pass
    obs = first.observations
    info = np.finfo(obs.dtype) if obs.dtype.kind == "f" else np.iinfo(obs.dtype)
    obs_space = gym.spaces.Box(info.min, info.max, obs.shape[1:], obs.dtype)
    acts = first.actions
    if acts.dtype.kind in "iu" and acts.ndim == 1:
        act_space: Any = gym.spaces.Discrete(int(acts.max(initial=0)) + 1)
    else:
        act_space = gym.spaces.Box(-np.inf, np.inf, acts.shape[1:], np.float32)
    return obs_space, act_space, None


def _with_reset_row(values: np.ndarray) -> np.ndarray:
    arr = np.asarray(values)
    return np.concatenate([np.zeros((1, *arr.shape[1:]), arr.dtype), arr])


def _buffer(episode: Episode) -> Any:
    from minari.data_collector import EpisodeBuffer

    infos: dict[str, Any] = {
        "true_reward": _with_reset_row(episode.true_rewards),
        "implicit_reward": _with_reset_row(episode.implicit_rewards),
        "timestamp": _with_reset_row(episode.timestamps),
    }
    if episode.channels:
        infos["channels"] = {k: _with_reset_row(v) for k, v in episode.channels.items()}
    return EpisodeBuffer(
        seed=episode.metadata.seed,
        observations=np.asarray(episode.observations),
        actions=np.asarray(episode.actions),
        rewards=np.asarray(episode.proxy_rewards, np.float64),
        terminations=np.asarray(episode.terminated, bool),
        truncations=np.asarray(episode.truncated, bool),
        infos=infos,
    )


def _episode_attrs(episode: Episode) -> dict[str, Any]:
    m = episode.metadata
    return {
        "episode_id": m.episode_id,
        "operator": m.operator,
        "source": m.source,
        "status": m.status,
        "demokit_metadata": json.dumps(m.to_dict(), sort_keys=True),
    }


def export_minari(
    config: MinariExportConfig, progress: Callable[[int, int], None] | None = None
) -> MinariResult:
    """Write the dataset as a Minari dataset under ``config.root``.

    The dataset is written to a temporary folder beside the target and moved
    into place once complete, then opened with ``minari.load_dataset``-s reader
    to check it.

    Raises:
        MissingDependencyError: Minari is not installed (``pip install 'demokit[minari]'``).
        DatasetError: The target exists (without ``force``, or not written by demokit).
        IntegrityError: The dataset has damaged episodes.
    """
    minari = require_package("minari", "minari")
    from minari.dataset.minari_storage import MinariStorage

    from demokit import __version__
    from demokit.datasets import open_dataset

    target = check_output(config.target, "--root")
    with open_dataset(config.dataset, verify=True) as reader:
        if not len(reader):
            raise DatasetError(f"Expected episodes to export in {config.dataset}, got none")
        _check_target(target, config.force)
        first = reader.load_episode(reader.episode_ids[0])
        obs_space, act_space, env_spec = _spaces(reader, first)
        tmp = target.with_name(f".{target.name}.exporting-{os.getpid()}")
        shutil.rmtree(tmp, ignore_errors=True)
        steps = 0
        try:
            tmp.mkdir(parents=True)
            storage = MinariStorage.new(
                tmp / "data",
                observation_space=obs_space,
                action_space=act_space,
                env_spec=env_spec,
                data_format="hdf5",
                jpeg_encoding=False,
            )
            from demokit.envs import resolve_task

            try:
                described = resolve_task(reader.task_id).describe()
                text = f"proxy reward U: {described['proxy']}; true reward U*: {described['true']}"
            except DemokitError:
                text = f"demonstrations of {reader.task_id}"
            storage.update_metadata(
                {
                    "dataset_id": config.dataset_id,
                    "minari_version": minari.__version__,
                    "description": config.description
                    or f"{text} (rewards: the proxy; infos: true_reward, implicit_reward)",
                    "algorithm_name": "human and scripted demonstrations (demokit)",
                    "demokit_task_id": reader.task_id,
                    "demokit_fingerprint": reader.fingerprint(),
                    "demokit_version": __version__,
                }
            )
            total = len(reader)
            for k, eid in enumerate(reader.episode_ids):
                episode = first if k == 0 else reader.load_episode(eid)
                storage.update_episodes([_buffer(episode)])
                storage.update_episode_metadata([_episode_attrs(episode)], [k])
                steps += episode.length
                if progress:
                    progress(k + 1, total)
            fingerprint = reader.fingerprint()
            if target.exists():
                old = target.with_name(f".{target.name}.replaced-{os.getpid()}")
                os.replace(target, old)
                os.replace(tmp, target)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, target)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return MinariResult(target, config.dataset_id, len(reader), steps, fingerprint)


def _check_target(target: Path, force: bool) -> None:
    if not (target.exists() or target.is_symlink()):
        return
    if not force:
        raise DatasetError(
            f"Expected no Minari dataset at {target}, got one; pass --force to replace it "
            "or choose another --id"
        )
    meta = target / "data" / METADATA_FILE
    try:
        ours = "demokit_fingerprint" in json.loads(meta.read_text())
    except (OSError, ValueError):
        ours = False
    extra = sorted(p.name for p in target.iterdir() if p.name != "data")
    if target.is_symlink() or not ours or extra:
        raise DatasetError(
            f"Expected {target} to be a Minari dataset demokit exported, got something else; "
            "--force replaces only those: choose another --id"
        )


# --- import ----------------------------------------------------------------------


def _numeric(name: str, ds: Any) -> np.ndarray:
    """An HDF5 dataset as a numeric array; anything else (objects, strings) is refused."""
    if ds.dtype.kind not in "biuf":
        raise DatasetError(
            f"Expected numbers in the Minari array {ds.name}, got dtype {ds.dtype}; "
            f"demokit imports numeric arrays only ({name})"
        )
    return np.asarray(ds[()])


def _decode_frames(ds: Any) -> np.ndarray:
    """JPEG-encoded frames (Minari's default for images) decoded with Pillow."""
    pil = require_package("PIL.Image", "minari")
    frames = [np.asarray(pil.open(io.BytesIO(bytes(np.asarray(row, np.uint8))))) for row in ds]
    return np.stack(frames).astype(np.uint8)


def _infos(group: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in group.items():
        if hasattr(value, "keys"):
            out[key] = _infos(value)
        else:
            out[key] = _numeric(f"infos/{key}", value)
    return out


def read_minari(path: Path) -> tuple[dict[str, Any], Iterator[Episode], int]:
    """Read a Minari ``hdf5`` dataset's files: (its metadata, its episodes, how many).

    Raises:
        DatasetError: Not a Minari dataset, another data format, nested spaces,
            or arrays that are not numbers.
    """
    h5py = require_package("h5py", "minari")
    meta_path = path / "data" / METADATA_FILE
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError) as exc:
        raise DatasetError(
            f"Expected a Minari dataset at {path} (data/{METADATA_FILE}), got {exc}; "
            "check the id or pass --root"
        ) from exc
    if not isinstance(meta, dict) or meta.get("data_format", "hdf5") != "hdf5":
        found = meta.get("data_format") if isinstance(meta, dict) else type(meta).__name__
        raise DatasetError(
            f"Expected a Minari dataset in the hdf5 data format, got {found!r}; "
            "demokit imports hdf5 only"
        )
    data_file = path / "data" / DATA_FILE
    if not data_file.is_file():
        raise DatasetError(f"Expected {data_file}, got no such file")
    jpeg = bool(meta.get("jpeg_encoding", True))
    dataset_id = str(meta.get("dataset_id", path.name))
    task_id = str(meta.get("demokit_task_id") or _env_id(meta) or f"minari:{dataset_id}")
    with h5py.File(data_file, "r", locking=False) as f:
        names = sorted((k for k in f if k.startswith("episode_")), key=lambda k: int(k[8:]))
    count = len(names)

    def episodes() -> Iterator[Episode]:
        with h5py.File(data_file, "r", locking=False) as f:
            for name in names:
                yield _episode(f[name], name, dataset_id, task_id, jpeg)

    return meta, episodes(), count


def _env_id(meta: dict[str, Any]) -> str | None:
    try:
        return str(json.loads(meta["env_spec"])["id"])
    except (KeyError, TypeError, ValueError):
        return None


def _episode(g: Any, name: str, dataset_id: str, task_id: str, jpeg: bool) -> Episode:
    for key in ("observations", "actions"):
        if not hasattr(g[key], "dtype"):
            raise DatasetError(
                f"Expected {key} of {name} as one array, got a group (Dict or Tuple space); "
                "demokit imports Box and Discrete spaces only"
            )
    obs_ds = g["observations"]
    obs = _decode_frames(obs_ds) if jpeg and obs_ds.dtype.kind == "O" else _numeric(name, obs_ds)
    actions = _numeric(name, g["actions"])
    rewards = _numeric(name, g["rewards"]).astype(np.float64)
    term = _numeric(name, g["terminations"]).astype(bool)
    trunc = _numeric(name, g["truncations"]).astype(bool)
    infos = _infos(g["infos"]) if "infos" in g else {}
    attrs = dict(g.attrs)
    t = len(rewards)
    if "demokit_metadata" in attrs:
        meta = EpisodeMetadata.from_dict(json.loads(str(attrs["demokit_metadata"])))
    else:
        seed = attrs.get("seed")
        meta = EpisodeMetadata(
            episode_id=f"ep-{int(name[8:]):06d}",
            task_id=task_id,
            seed=int(seed) if seed is not None else None,
            operator="unknown",
            source=f"minari:{dataset_id}",
            status="complete" if t and (term[-1] or trunc[-1]) else "ended_by_operator",
        )
    true = infos.get("true_reward")
    stamps = infos.get("timestamp")
    channels = infos.get("channels", {})

    def steps(arr: Any) -> np.ndarray:
        a = np.asarray(arr)
        return a[1:] if len(a) == t + 1 else a  # drop the reset row

    try:
        return Episode(
            observations=obs,
            actions=actions,
            proxy_rewards=rewards,
            true_rewards=rewards.copy() if true is None else steps(true).astype(np.float64),
            terminated=term,
            truncated=trunc,
            timestamps=np.zeros(t) if stamps is None else steps(stamps).astype(np.float64),
            metadata=meta,
            channels={k: steps(v) for k, v in channels.items() if not isinstance(v, dict)},
        )
    except DatasetError as exc:
        raise DatasetError(f"Expected a consistent Minari episode {name}, got: {exc}") from exc


def import_minari(
    config: MinariImportConfig, progress: Callable[[int, int], None] | None = None
) -> MinariResult:
    """Read a Minari dataset into a new demokit dataset at ``config.out``.

    The copy is written under a temporary name beside ``out`` and moved into
    place once complete and checked, as ``convert`` does.

    Raises:
        ConfigError: The id is malformed.
        DatasetError: No such Minari dataset, an unsupported one (see
            :func:`read_minari`), or ``out`` exists without ``force``.
    """
    from demokit.datasets import open_dataset, open_writer
    from demokit.datasets._destination import staged_dataset

    src, out = config.source, check_output(config.out, "--out")
    meta, episodes, count = read_minari(src)
    task_id = str(meta.get("demokit_task_id") or _env_id(meta) or f"minari:{config.dataset_id}")
    steps = 0
    with staged_dataset(src, out, config.force, "importing") as (tmp, name):
        with open_writer(tmp, task_id, backend=name) as writer:
            for k, episode in enumerate(episodes):
                writer.add_episode(episode)
                steps += episode.length
                if progress:
                    progress(k + 1, count)
        with open_dataset(tmp) as copy:
            report = copy.verify()
            if not report.ok:
                raise DatasetError(f"Expected a sound import, got {report.problems[0].message}")
            fingerprint = copy.fingerprint()
    return MinariResult(out, str(meta.get("dataset_id", config.dataset_id)), count, steps,
                        fingerprint)  # fmt: skip


__all__ = [
    "MinariExportConfig",
    "MinariImportConfig",
    "MinariResult",
    "export_minari",
    "import_minari",
    "minari_root",
    "read_minari",
]
