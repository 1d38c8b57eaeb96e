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
  :class:`~demokit.datasets.core.schema.EpisodeMetadata` as JSON).
- ``metadata.json`` adds ``demokit_task_id``, ``demokit_fingerprint`` and
  ``demokit_version`` to Minari's own keys.

Frames are stored raw (``jpeg_encoding`` off), so nothing is lost. Nothing in
the export needs unpickling to read: Minari reads JSON and HDF5 datasets of
numbers.

Import (:func:`import_minari`) reads a Minari ``hdf5`` dataset's files
itself, with ``json`` and ``h5py`` only: object and variable-length arrays
are refused (nothing is ever unpickled), every field is checked for its type
and size as it is read, nothing is read from another file (external links,
external storage), and JPEG-encoded frames are decoded through
:mod:`demokit.datasets.core._images` (JPEG only, of the observation space's size,
checked before decoding). Episodes exported by demokit come back exactly (same arrays, same
metadata, same checksums); other Minari datasets become episodes whose proxy
and true rewards are both Minari's ``rewards`` (they have one reward), with
no seed, source ``minari:<id>``.
"""

from __future__ import annotations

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
from demokit._options import setting
from demokit._paths import check_output
from demokit._safe import MAX_JSON_BYTES, parse_json, parse_json_object
from demokit._version import __version__
from demokit.datasets import open_dataset, open_writer
from demokit.datasets.core._images import MAX_IMAGE_PIXELS, ImageError, decode_image
from demokit.datasets.core.schema import Episode, EpisodeMetadata
from demokit.datasets.tools._destination import staged_dataset
from demokit.envs import make_task, resolve_task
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

    dataset: Path = setting(help="The dataset to export.")
    dataset_id: str = setting(help="The Minari id, NAMESPACE/NAME-vN.")
    root: Path | None = setting(
        None, help="Minari's datasets folder.", shown="$MINARI_DATASETS_PATH or ~/.minari"
    )
    force: bool = setting(False, help="Replace a Minari dataset demokit exported before.")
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

    dataset_id: str = setting(help="A Minari id (NAMESPACE/NAME-vN) or a Minari dataset folder.")
    out: Path = setting(help="The dataset to write (.h5 = hdf5).")
    root: Path | None = setting(
        None, help="Minari's datasets folder.", shown="$MINARI_DATASETS_PATH or ~/.minari"
    )
    force: bool = setting(False, help="Replace OUT if it is a dataset.")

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
    from minari.data_collector import EpisodeBuffer  # late: minari is optional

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
    from minari.dataset.minari_storage import MinariStorage  # late: minari is optional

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
        ours = "demokit_fingerprint" in parse_json_object(meta.read_bytes(), str(meta))
    except (OSError, DatasetError):
        ours = False
    extra = sorted(p.name for p in target.iterdir() if p.name != "data")
    if target.is_symlink() or not ours or extra:
        raise DatasetError(
            f"Expected {target} to be a Minari dataset demokit exported, got something else; "
            "--force replaces only those: choose another --id"
        )


# --- import ----------------------------------------------------------------------
#
# Everything below reads a file someone else wrote: every field is checked for its
# type and size when it is read, before anything is allocated from it, and every
# refusal is one DatasetError line naming the field and the file.

#: Groups of one episode each in Minari's data file: ``episode_0``, ``episode_1``, ...
_EPISODE_RE = re.compile(r"episode_(0|[1-9][0-9]{0,8})")
#: How deep ``infos`` groups may nest (Minari writes one level, demokit two).
_MAX_INFO_DEPTH = 8
#: The longest text field (a dataset or task id) read from Minari's metadata.
_MAX_TEXT = 256


def _refuse(what: str, expected: str, got: object) -> DatasetError:
    return DatasetError(
        f"Expected {expected} in {what}, got {got}; the Minari dataset is damaged or was "
        "not written by Minari"
    )


def _max_array_bytes() -> int:
    """The largest array read from a Minari file: half the machine's memory."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")) // 2
    except (AttributeError, OSError, ValueError):
        return 8 << 30


def _text(meta: dict[str, Any], key: str, what: str) -> str | None:
    """A short printable string field of Minari's metadata, or ``None`` when absent."""
    value = meta.get(key)
    if value is None:
        return None
    if not isinstance(value, str) or not value or len(value) > _MAX_TEXT or not value.isprintable():
        shown = repr(value) if isinstance(value, str) else type(value).__name__
        raise _refuse(
            f"{what} ({key})", f"printable text of 1 to {_MAX_TEXT} characters", shown[:80]
        )
    return value


@dataclass(frozen=True)
class _Metadata:
    """What the import takes from Minari's ``metadata.json``, checked."""

    raw: dict[str, Any]
    dataset_id: str
    task_id: str
    jpeg: bool
    frame_shape: tuple[int, ...] | None


def _read_metadata(path: Path) -> _Metadata:
    meta_path = path / "data" / METADATA_FILE
    try:
        with open(meta_path, "rb") as fh:
            data = fh.read(MAX_JSON_BYTES + 1)
    except OSError as exc:
        raise DatasetError(
            f"Expected a Minari dataset at {path} (data/{METADATA_FILE}), got "
            f"{exc.strerror or exc}; check the id or pass --root"
        ) from None
    what = str(meta_path)
    meta = parse_json_object(data, what)
    data_format = meta.get("data_format", "hdf5")
    if data_format != "hdf5":
        raise DatasetError(
            f"Expected a Minari dataset in the hdf5 data format, got {data_format!r}; "
            "demokit imports hdf5 only"
        )
    jpeg = meta.get("jpeg_encoding", True)
    if not isinstance(jpeg, bool):
        raise _refuse(f"{what} (jpeg_encoding)", "true or false", repr(jpeg)[:80])
    dataset_id = _text(meta, "dataset_id", what) or path.name
    env_id = None
    if meta.get("env_spec") is not None:
        spec = meta["env_spec"]
        spec = parse_json(spec, f"{what} (env_spec)") if isinstance(spec, str) else spec
        if isinstance(spec, dict):
            env_id = _text(spec, "id", f"{what} (env_spec)")
    task_id = _text(meta, "demokit_task_id", what) or env_id or f"minari:{dataset_id}"
    return _Metadata(meta, dataset_id, task_id, jpeg, _frame_shape(meta, what))


def _frame_shape(meta: dict[str, Any], what: str) -> tuple[int, ...] | None:
    """The frame shape Minari's observation space declares (a uint8 image Box), if any."""
    space = meta.get("observation_space")
    if isinstance(space, str):
        space = parse_json(space, f"{what} (observation_space)")
    if not isinstance(space, dict) or space.get("type") != "Box" or space.get("dtype") != "uint8":
        return None
    shape = space.get("shape")
    if (
        not isinstance(shape, list)
        or not all(isinstance(n, int) and not isinstance(n, bool) for n in shape)
        or not (len(shape) == 2 or (len(shape) == 3 and shape[2] == 3))
    ):
        return None  # not an image space: its observations are numbers
    h, w = shape[0], shape[1]
    if not (h > 0 and w > 0 and h * w <= MAX_IMAGE_PIXELS):
        raise _refuse(
            f"{what} (observation_space)", f"a frame of 1 to {MAX_IMAGE_PIXELS} pixels", shape
        )
    return tuple(shape)


def _member(g: Any, key: str, where: str, *, group: bool | None = False) -> Any:
    """``g[key]`` of this file: missing members, links to other files and, with ``group``
    ``False`` / ``True``, the wrong kind of member are refused."""
    h5py = require_package("h5py", "minari")
    link = g.get(key, getlink=True)
    if link is None:
        raise _refuse(where, f"a member {key!r}", "none")
    if isinstance(link, h5py.ExternalLink):
        raise _refuse(where, f"{key!r} stored in this file", f"a link to {link.filename!r}")
    obj = g[key]
    if group is not None and isinstance(obj, h5py.Group) != group:
        kind = "a group" if isinstance(obj, h5py.Group) else "an array"
        raise _refuse(where, f"{key!r} as {'a group' if group else 'an array'}", kind)
    return obj


def _check_storage(ds: Any, where: str) -> None:
    """Arrays whose data lies in other files (external storage, virtual datasets) are refused:
    reading them would read those files."""
    if ds.external or ds.is_virtual:
        raise _refuse(where, f"the data of {ds.name} in this file", "data stored in other files")


def _numeric(name: str, ds: Any, rows: int | None = None) -> np.ndarray:
    """An HDF5 dataset as a numeric array; anything else (objects, strings) is refused, and
    so is one too large to hold, before it is read."""
    if ds.dtype.kind not in "biuf":
        raise DatasetError(
            f"Expected numbers in the Minari array {ds.name}, got dtype {ds.dtype}; "
            f"demokit imports numeric arrays only ({name})"
        )
    _check_storage(ds, name)
    if rows is not None and (not ds.shape or ds.shape[0] != rows):
        raise _refuse(name, f"{rows} rows in {ds.name}", f"shape {ds.shape}")
    nbytes = int(np.prod(ds.shape, dtype=np.float64) * ds.dtype.itemsize)
    limit = _max_array_bytes()
    if nbytes > limit:
        raise _refuse(name, f"{ds.name} of at most {limit} bytes", f"{nbytes} (shape {ds.shape})")
    return np.asarray(ds[()])


def _decode_frames(ds: Any, where: str, shape: tuple[int, ...] | None) -> np.ndarray:
    """Minari's JPEG-encoded frames (its default for images), each checked before decoding:
    a JPEG, of the observation space's size (or the first frame's), nothing else."""
    h5py = require_package("h5py", "minari")
    if h5py.check_vlen_dtype(ds.dtype) != np.dtype(np.uint8) or len(ds.shape) != 1:
        raise _refuse(where, "JPEG frames (variable-length bytes)", f"dtype {ds.dtype}")
    _check_storage(ds, where)
    frames: np.ndarray | None = None
    for i, row in enumerate(ds):
        data = np.asarray(row, np.uint8).tobytes()
        try:
            frame = decode_image(data, ["JPEG"], shape, extra="minari")
        except ImageError as exc:
            raise DatasetError(exc.message(f"row {i} of {where}")) from None
        if frames is None:
            shape = frame.shape
            nbytes = len(ds) * frame.nbytes
            if nbytes > _max_array_bytes():
                raise _refuse(where, f"frames of at most {_max_array_bytes()} bytes", nbytes)
            frames = np.empty((len(ds), *shape), np.uint8)
        frames[i] = frame
    if frames is None:
        raise _refuse(where, "at least one frame", "none")
    return frames


def _infos(group: Any, where: str, rows: tuple[int, int], depth: int = 1) -> dict[str, Any]:
    h5py = require_package("h5py", "minari")
    if depth > _MAX_INFO_DEPTH:
        raise _refuse(where, f"infos nested at most {_MAX_INFO_DEPTH} deep", "deeper")
    out: dict[str, Any] = {}
    for key in group:
        value = _member(group, key, where, group=None)
        if isinstance(value, h5py.Group):
            out[key] = _infos(value, where, rows, depth + 1)
        else:
            arr = _numeric(f"{where} infos/{key}", value)
            if not arr.shape or arr.shape[0] not in rows:
                raise _refuse(where, f"{rows[1]} or {rows[0]} rows in {value.name}", arr.shape)
            out[key] = arr
    return out


def _seed(value: Any, where: str) -> int | None:
    if value is None:
        return None
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, int):
        raise _refuse(f"{where} (seed)", "an integer seed", repr(value)[:80])
    if not 0 <= int(value) < 2**64:
        raise _refuse(f"{where} (seed)", "a seed in 0..2**64-1", int(value))
    return int(value)


def _demokit_metadata(value: Any, where: str) -> EpisodeMetadata:
    what = f"{where} (demokit_metadata)"
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    if not isinstance(value, str | bytes):
        raise _refuse(what, "JSON text", type(value).__name__)
    fields = parse_json_object(value, what)
    try:
        return EpisodeMetadata.from_dict(fields)
    except DemokitError as exc:
        raise DatasetError(f"Expected demokit's episode metadata in {what}, got: {exc}") from None
    except (TypeError, ValueError, AttributeError) as exc:  # a field of the wrong type
        raise _refuse(
            what, "demokit's episode metadata", f"fields it cannot hold ({exc})"
        ) from None


def read_minari(path: Path) -> tuple[dict[str, Any], Iterator[Episode], int]:
    """Read a Minari ``hdf5`` dataset's files: (its metadata, its episodes, how many).

    Every field is checked as it is read (see the import's notes in
    ``docs/reuse.md``); the task id the episodes carry is ``meta["demokit_task_id"]``
    when given, else the environment spec's id, else ``minari:<dataset id>``.

    Raises:
        DatasetError: Not a Minari dataset, another data format, nested spaces,
            arrays that are not numbers, frames that are not JPEG images of one size,
            or any field of the wrong type or size.
    """
    h5py = require_package("h5py", "minari")
    info = _read_metadata(path)
    data_file = path / "data" / DATA_FILE
    if not data_file.is_file():
        raise DatasetError(f"Expected {data_file}, got no such file")
    try:
        with h5py.File(data_file, "r", locking=False) as f:
            keys = list(f)
    except OSError as exc:
        raise _refuse(str(data_file), "an HDF5 file", f"one it cannot open ({exc})") from None
    names: list[tuple[int, str]] = []
    for key in keys:
        m = _EPISODE_RE.fullmatch(key)
        if m is None:
            if key.startswith("episode_"):
                raise _refuse(str(data_file), "episode groups named episode_N", repr(key)[:80])
            continue
        names.append((int(m.group(1)), key))
    names.sort()
    count = len(names)

    def episodes() -> Iterator[Episode]:
        with h5py.File(data_file, "r", locking=False) as f:
            for number, name in names:
                where = f"{name} of {data_file}"
                try:
                    episode = _episode(f, name, number, data_file, info)
                except DemokitError:
                    raise
                except (OSError, KeyError, ValueError, TypeError) as exc:  # h5py on damage
                    raise _refuse(
                        where, "a readable episode", f"{type(exc).__name__}: {exc}"
                    ) from None
                yield episode

    return (
        {**info.raw, "dataset_id": info.dataset_id, "demokit_task_id": info.task_id},
        episodes(),
        count,
    )


def _episode(f: Any, name: str, number: int, data_file: Path, info: _Metadata) -> Episode:
    where = f"{name} of {data_file}"
    g = _member(f, name, where, group=True)
    for key in ("observations", "actions"):
        if isinstance(_member(g, key, where, group=None), require_package("h5py", "minari").Group):
            raise DatasetError(
                f"Expected {key} of {name} as one array, got a group (Dict or Tuple space); "
                "demokit imports Box and Discrete spaces only"
            )
    rewards_ds = _member(g, "rewards", where)
    if len(rewards_ds.shape) != 1:
        raise _refuse(where, "rewards as one row per step", f"shape {rewards_ds.shape}")
    t = rewards_ds.shape[0]
    obs_ds = g["observations"]
    if info.jpeg and obs_ds.dtype.kind == "O":
        if obs_ds.shape != (t + 1,):
            raise _refuse(where, f"{t + 1} observations for {t} rewards", obs_ds.shape)
        obs = _decode_frames(obs_ds, f"{name}/observations of {data_file}", info.frame_shape)
    else:
        obs = _numeric(where, obs_ds, t + 1)
    actions = _numeric(where, g["actions"], t)
    rewards = _numeric(where, rewards_ds, t).astype(np.float64)
    term = _numeric(where, _member(g, "terminations", where), t).astype(bool)
    trunc = _numeric(where, _member(g, "truncations", where), t).astype(bool)
    infos = (
        _infos(_member(g, "infos", where, group=True), where, (t + 1, t)) if "infos" in g else {}
    )
    try:
        attrs = {k: g.attrs[k] for k in ("seed", "demokit_metadata") if k in g.attrs}
    except (OSError, TypeError, ValueError) as exc:  # attributes of types h5py cannot read
        raise _refuse(where, "readable attributes", str(exc)) from None
    if "demokit_metadata" in attrs:
        meta = _demokit_metadata(attrs["demokit_metadata"], where)
    else:
        meta = EpisodeMetadata(
            episode_id=f"ep-{number:06d}",
            task_id=info.task_id,
            seed=_seed(attrs.get("seed"), where),
            operator="unknown",
            source=f"minari:{info.dataset_id}",
            status="complete" if t and (term[-1] or trunc[-1]) else "ended_by_operator",
        )
    true = infos.get("true_reward")
    stamps = infos.get("timestamp")
    channels = infos.get("channels", {})
    for key, value in (("true_reward", true), ("timestamp", stamps), ("channels", channels)):
        if value is not None and isinstance(value, dict) != (key == "channels"):
            kind = "a group" if isinstance(value, dict) else "an array"
            raise _refuse(
                where, f"infos/{key} as {'a group' if key == 'channels' else 'an array'}", kind
            )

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

    src, out = config.source, check_output(config.out, "--out")
    if not src.exists():
        folder = minari_root(config.root)
        raise DatasetError(
            f"Expected a Minari dataset at {src}, got no such folder (Minari's data folder "
            f"is {folder}: --root, else $MINARI_DATASETS_PATH, else ~/.minari/datasets); "
            f"download it first with 'minari download {config.dataset_id}', or pass --root "
            "or the dataset's folder"
        )
    meta, episodes, count = read_minari(src)
    task_id = meta["demokit_task_id"]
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
    return MinariResult(out, meta["dataset_id"], count, steps, fingerprint)


__all__ = [
    "MinariExportConfig",
    "MinariImportConfig",
    "MinariResult",
    "export_minari",
    "import_minari",
    "minari_root",
    "read_minari",
]
