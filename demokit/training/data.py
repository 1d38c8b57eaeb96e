"""Training data: episodes from the store turned into weighted (input, target) steps.

Every step of a selected episode carries its episode's weight from the
selection, so a step sampled with probability proportional to its weight
follows the state-action distribution of the quantilizer (longer episodes
contribute more steps, as they do in play). :class:`InMemorySampler` draws
weighted batches from examples held in memory; :class:`StreamingSampler`
holds only a chunk of episodes at a time (Video Pinball datasets do not fit
in memory), visiting the episodes in a seeded random order and drawing from
each chunk a number of batches proportional to its share of the weight.

The inputs and targets per model family (:mod:`demokit.training.models`,
chosen by the task's spaces):

- ``discrete_mlp`` (Mountain Car-RR): the observation before each step; the
  action index.
- ``joint_mlp`` (Hopper-RR): the observation before each step; per joint the
  class ``action + 1`` in {0, 1, 2} of the stored -1/0/+1 action vector.
- ``atari_cnn`` (Video Pinball-RR): the stacked 84×84 frames of
  :func:`~demokit.training.preprocess.preprocess_episode` at each decision;
  the minimal action index taken there (the ``expert_action`` channel of a
  perturbed, DART, recording: the action its demonstrator meant).
"""

from __future__ import annotations

import hashlib
import math
import zlib
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from demokit._progress import Bar
from demokit.datasets.core.api import DatasetReader, EpisodeInfo, FlatArrays
from demokit.envs import TaskSpec, resolve_task
from demokit.envs.pinball import FULL_TO_MINIMAL
from demokit.errors import DatasetError
from demokit.recorder.scripted import EXPERT_CHANNEL
from demokit.training.fit_plan import FitPlan
from demokit.training.frame_cache import CachedFrames, _preprocess, default_cache, default_cache_dir
from demokit.training.models import ModelFamily, family_of
from demokit.training.preprocess import (
    FRAME_SIZE,
    decision_interval,
    decision_steps,
    preprocess_episode,
    stack_indices,
)
from demokit.training.select import Selection, Selections


@dataclass(frozen=True)
class Examples:
    """Steps of some episodes as network inputs and targets.

    Attributes:
        inputs: ``(n, d)`` float32 vectors, or for Pinball ``(m, 84, 84)`` uint8 frames
            that ``stack_index`` gathers into inputs.
        targets: ``(n,)`` int64 classes, or ``(n, joints)`` for Hopper.
        episode: ``(n,)`` index of each step's episode in ``episode_ids``.
        episode_ids: The episodes, in the order their steps appear.
        stack_index: Pinball only: ``(n, 4)`` indices into ``inputs``.
        rare: ``(n,)`` bool: the steps the task marks rare
            (:attr:`~demokit.envs.registry.TaskSpec.rare_steps`), which cloning
            weighs more; ``None`` when it marks none.
    """

    inputs: np.ndarray
    targets: np.ndarray
    episode: np.ndarray
    episode_ids: tuple[str, ...]
    stack_index: np.ndarray | None = None
    rare: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.targets)

    @property
    def nbytes(self) -> int:
        extra = 0 if self.stack_index is None else self.stack_index.nbytes
        return int(self.inputs.nbytes + self.targets.nbytes + self.episode.nbytes + extra)

    def batch(self, idx: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Inputs and targets of steps ``idx`` as tensors."""
        x = self.inputs[self.stack_index[idx]] if self.stack_index is not None else self.inputs[idx]
        return torch.from_numpy(np.ascontiguousarray(x)), torch.from_numpy(self.targets[idx])

    def emphasis(self, rare_weight: float = 1.0) -> np.ndarray:
        """``(n,)`` each step's weight relative to its episode's other steps.

        ``rare_weight`` for a rare step, 1 for the others.
        """
        if self.rare is None or rare_weight == 1.0:
            return np.ones(len(self.targets))
        return np.where(self.rare, float(rare_weight), 1.0)

    def step_weights(self, weights: Mapping[str, float], rare_weight: float = 1.0) -> np.ndarray:
        """``(n,)``: each step gets its episode's weight (0 for an episode not in ``weights``).

        With ``rare_weight``, a rare step weighs ``rare_weight`` times as much as
        another step of its episode, and each episode's steps still sum to its
        weight times their number: the selection weights its episodes as before.
        """
        per_episode = np.array([weights.get(e, 0.0) for e in self.episode_ids], np.float64)
        if not len(self.episode):
            return np.zeros(0)
        out = per_episode[self.episode]
        if self.rare is not None and rare_weight != 1.0:
            ep = np.asarray(self.episode, np.int64)
            emph = self.emphasis(rare_weight)
            n = np.bincount(ep, minlength=len(self.episode_ids)).astype(np.float64)
            e = np.bincount(ep, emph, minlength=len(self.episode_ids))
            out = out * emph * np.divide(n, e, out=np.zeros_like(n), where=e > 0)[ep]
        return out

    def subset(self, idx: np.ndarray) -> Examples:
        """The steps ``idx`` only (frames stay shared)."""
        si = None if self.stack_index is None else self.stack_index[idx]
        return Examples(
            self.inputs if si is not None else self.inputs[idx],
            self.targets[idx],
            self.episode[idx],
            self.episode_ids,
            si,
            None if self.rare is None else self.rare[idx],
        )


def concat_examples(parts: Sequence[Examples]) -> Examples:
    """Join examples of disjoint episode sets."""
    if len(parts) == 1:
        return parts[0]

    ids: list[str] = []
    inputs: list[Any] = []
    targets, episode, stacks = [], [], []
    frame_offset = 0
    for p in parts:
        inputs.append(p.inputs)
        targets.append(p.targets)
        episode.append(p.episode + len(ids))
        if p.stack_index is not None:
            stacks.append(p.stack_index + frame_offset)
        frame_offset += len(p.inputs)
        ids.extend(p.episode_ids)
    joined: Any
    if all(isinstance(x, CachedFrames) for x in inputs):
        joined = CachedFrames.concat(inputs)
    else:
        joined = np.concatenate(
            [x[np.arange(len(x))] if isinstance(x, CachedFrames) else x for x in inputs]
        )
    return Examples(
        joined,
        np.concatenate(targets),
        np.concatenate(episode),
        tuple(ids),
        np.concatenate(stacks) if stacks else None,
        _joined_rare([p.rare for p in parts], [p.targets for p in parts]),
    )


# --- per-family conversion -------------------------------------------------------


def vector_examples(family: ModelFamily, flat: FlatArrays) -> Examples:
    """Examples of a vector family from flat arrays with observations and actions."""
    obs = np.asarray(flat["observations"], np.float32)
    actions = np.asarray(flat["actions"])
    offsets = np.asarray(flat.step_offsets, np.int64)
    n_ep = len(flat.episode_ids)
    lengths = np.diff(offsets)
    # Drop each episode's last observation: observation t goes with action t.
    last_obs = offsets[1:] + np.arange(n_ep)
    keep = np.ones(len(obs), bool)
    keep[last_obs] = False
    inputs = obs[keep].reshape(len(actions), -1)
    episode = np.repeat(np.arange(n_ep, dtype=np.int32), lengths)
    family.check_inputs(inputs, "the dataset")
    targets, bad = family.targets(actions)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DatasetError(
            f"Expected {family.name} actions from the task's discrete action set, got "
            f"{actions[i]!r} in episode {flat.episode_ids[int(episode[i])]}; "
            "clone only datasets recorded with the task's discrete actions"
        )
    return Examples(inputs, targets, episode, tuple(flat.episode_ids))


def pinball_actions(actions: np.ndarray, n_actions: int) -> np.ndarray:
    """Stored Pinball actions as indices of the task's ``Discrete(n_actions)`` action space.

    Indices ``0..n_actions - 1`` are kept; full ALE ids (up to 17, as the Atari
    Grand Challenge stores them) are mapped to the minimal set when any occurs.

    Raises:
        DatasetError: For an action that is neither.
    """
    a = np.asarray(actions, np.int64).reshape(-1)
    if a.size and (a.min() < 0 or a.max() >= n_actions):
        if a.min() < 0 or a.max() >= len(FULL_TO_MINIMAL):
            raise DatasetError(
                f"Expected Video Pinball actions 0..{n_actions - 1} (minimal) or "
                f"0..{len(FULL_TO_MINIMAL) - 1} (full ALE), got {int(a.min())}..{int(a.max())}"
            )
        a = np.asarray(FULL_TO_MINIMAL, np.int64)[a]
    return a


def pinball_examples(
    observations: np.ndarray,
    actions: np.ndarray,
    episode_id: str,
    frames_per_step: int,
    n_actions: int,
) -> Examples:
    """Examples of one Pinball episode: decisions every 4 frames, 4-frame stacks."""
    d = preprocess_episode(observations, frames_per_step, num_steps=len(actions))
    a = pinball_actions(actions, n_actions)
    return Examples(
        d.frames,
        a[d.steps],
        np.zeros(len(d.steps), np.int32),
        (episode_id,),
        d.stack_index,
    )


def frames_per_step_of(task_kwargs: Mapping[str, Any]) -> int:
    """The emulator frameskip of a Pinball episode (1 unless its task kwargs say otherwise)."""
    return int(task_kwargs.get("frameskip", 1) or 1)


def load_examples(
    reader: DatasetReader,
    family: ModelFamily,
    episode_ids: Sequence[str],
    on_episode: Callable[[int], None] | None = None,
    verify: bool | None = None,
) -> Examples:
    """Load the examples of some episodes (Pinball frames: through the frame cache).

    Args:
        reader: An open dataset.
        family: The task's model family.
        episode_ids: Which episodes.
        on_episode: Called with the number of episodes just loaded (for progress bars).
        verify: Check what is read against the stored checksums (``None``: the
            reader's :attr:`~demokit.datasets.core.api.DatasetReader.verify_reads`).
    """
    check = reader.verify_reads if verify is None else bool(verify)
    ids = list(episode_ids)
    if not ids:
        raise DatasetError("Expected at least one episode to load examples from, got none")
    if not family.frames:
        parts = []
        for i in range(0, len(ids), 1000):
            chunk = ids[i : i + 1000]
            names = ("observations", "actions")
            flat = (
                reader.load_arrays(names, chunk)
                if verify is None
                else reader.load_arrays(names, chunk, verify=check)
            )
            parts.append(vector_examples(family, flat))
            if on_episode:
                on_episode(len(chunk))
        return concat_examples(parts)
    return pinball_cached_examples(
        reader, ids, on_episode, verify=check, n_actions=_n_actions(family)
    )


def pinball_cached_examples(
    reader: DatasetReader,
    episode_ids: Sequence[str],
    on_episode: Callable[[int], None] | None = None,
    cache: Any = "default",
    verify: bool = False,
    workers: int | None = None,
    n_actions: int | None = None,
) -> Examples:
    """Pinball examples of some episodes, through the on-disk frame cache.

    Each episode is preprocessed once into
    :class:`~demokit.training.frame_cache.FrameCache` (its screens read a block
    at a time, never whole; the missing episodes built side by side, one worker
    process per CPU). The examples' inputs are then a
    :class:`~demokit.training.frame_cache.CachedFrames` that reads the frames
    of each batch from the cache: memory holds only the targets and indices,
    whatever the number of episodes. With no cache, or one that cannot be
    written, the frames are preprocessed into memory.

    Args:
        reader: An open Pinball dataset.
        episode_ids: Which episodes.
        on_episode: Called with 1 after each episode (for progress bars).
        cache: A :class:`~demokit.training.frame_cache.FrameCache`, ``None`` (no
            cache: preprocess at every load), or ``"default"`` (the user cache,
            :func:`~demokit.training.frame_cache.default_cache`).
        verify: Use only entries built from episodes checked against their stored
            checksums (others are built again, checked;
            :class:`~demokit.errors.IntegrityError` for a damaged episode).
        workers: Processes that build missing entries (default: one per CPU).
        n_actions: Actions of the task's action space (default: from the task).
    """
    if isinstance(cache, str):
        cache = default_cache()
    info = {e.episode_id: e for e in reader.episodes}
    ids = list(episode_ids)
    fps = [frames_per_step_of(info[e].metadata.task_kwargs) for e in ids]
    steps = [decision_steps(info[e].length, f) for e, f in zip(ids, fps, strict=True)]
    if n_actions is None:
        n_actions = _n_actions(family_of(reader.task_id))
    task = resolve_task(reader.task_id)
    reported: set[str] = set()

    def built(eid: str) -> None:
        reported.add(eid)
        if on_episode:
            on_episode(1)

    entries: list[Any] = [None] * len(ids)
    if cache is not None:
        cache.build(reader, list(zip(ids, fps, strict=True)), workers, built, verify)
        entries = [cache.entry(reader, e, f, verify=verify) for e, f in zip(ids, fps, strict=True)]
    offsets = np.cumsum([0] + [len(s) for s in steps])
    cached = cache is not None and all(
        e is not None or len(s) == 0 for e, s in zip(entries, steps, strict=True)
    )
    inputs: Any
    if cached:
        inputs = CachedFrames([e for e in entries if e is not None])
    else:
        inputs = np.empty((int(offsets[-1]), FRAME_SIZE, FRAME_SIZE), np.uint8)
    targets, episode, stacks, rare = [], [], [], []
    for i, (eid, f, s) in enumerate(zip(ids, fps, steps, strict=True)):
        entry = entries[i]
        kept = None if entry is None else entry.actions
        raw = np.asarray(reader.load_range(eid, "actions")) if kept is None else kept
        names = reader.array_names(eid)
        if f"channel:{EXPERT_CHANNEL}" in names:  # DART: what it meant
            raw = np.asarray(reader.load_range(eid, f"channel:{EXPERT_CHANNEL}"))
        if not cached:
            frames = entry.memmap() if entry is not None else None
            if frames is None:
                frames = _preprocess(reader, eid, f, None, verify)
            inputs[offsets[i] : offsets[i + 1]] = frames
            del frames  # unmap the cache entry
        targets.append(pinball_actions(raw, n_actions)[s])
        episode.append(np.full(len(s), i, np.int32))
        stacks.append(stack_indices(len(s)) + offsets[i])
        rare.append(_rare_decisions(reader, task, info[eid], names, s))
        if on_episode and eid not in reported:
            on_episode(1)
    return Examples(
        inputs,
        np.concatenate(targets),
        np.concatenate(episode),
        tuple(ids),
        np.concatenate(stacks),
        _joined_rare(rare, steps),
    )


def _joined_rare(
    parts: Sequence[np.ndarray | None], steps: Sequence[np.ndarray]
) -> np.ndarray | None:
    """The episodes' rare marks as one array (an episode without them: none rare)."""
    if all(p is None for p in parts):
        return None
    return np.concatenate(
        [np.zeros(len(s), bool) if p is None else p for p, s in zip(parts, steps, strict=True)]
    )


def _rare_decisions(
    reader: DatasetReader,
    task: TaskSpec,
    info: EpisodeInfo,
    names: Collection[str],
    decisions: np.ndarray,
) -> np.ndarray | None:
    """Which ``decisions`` of an episode (its arrays: ``names``) its task marks rare;
    ``None`` without the channels.

    Raises:
        DatasetError: For a channel whose length is not the episode's.
    """
    if task.rare_steps is None:
        return None
    if not all(f"channel:{c}" in names for c in task.rare_channels):
        return None  # imported games (the Atari Grand Challenge) store no ball position
    chans = {
        c: np.asarray(reader.load_range(info.episode_id, f"channel:{c}"))
        for c in task.rare_channels
    }
    for c, v in chans.items():
        if v.ndim != 1 or len(v) != info.length:
            raise DatasetError(
                f"Expected channel {c!r} of episode {info.episode_id} to hold {info.length} "
                f"values (one a step), got shape {v.shape}; run demokit verify on the dataset"
            )
    return np.asarray(task.rare_steps(chans), bool)[decisions]


def _n_actions(family: ModelFamily) -> int:
    """The size of a frame family's ``Discrete`` action space (the task's)."""
    n = getattr(family, "n_actions", None)
    if n is None:
        raise DatasetError(f"Expected a task with discrete actions, got model family {family.name}")
    return int(n)


#: Bytes per step of vector examples, bounded for every vector task here: up
#: to 11 float32 inputs, 3 int64 targets and the int32 episode index.
VECTOR_STEP_BYTES = 11 * 4 + 3 * 8 + 4

#: Bytes per decision of frame examples held in memory: one 84×84 frame, its
#: stack indices, its target and its episode index.
FRAME_DECISION_BYTES = FRAME_SIZE * FRAME_SIZE + 8 * 6

#: Bytes per decision of frame examples read from the frame cache: the frame
#: stays on disk (:class:`~demokit.training.frame_cache.CachedFrames`).
CACHED_DECISION_BYTES = 8 * 6


def estimate_bytes(
    family: ModelFamily,
    lengths: Sequence[int],
    frames_per_step: int = 1,
    cached: bool | None = None,
) -> int:
    """About how many bytes :func:`load_examples` would hold for episodes of these lengths.

    Args:
        family: The task's model family.
        lengths: Steps of each episode.
        frames_per_step: The emulator frameskip of frame episodes.
        cached: Frames are read from the frame cache rather than held (``None``:
            when the cache is on, :func:`~demokit.training.frame_cache.default_cache_dir`).
    """
    total = int(np.sum(lengths))
    if family.frames:
        if cached is None:
            cached = default_cache_dir() is not None
        decisions = total // decision_interval(frames_per_step) + len(lengths)
        return decisions * (CACHED_DECISION_BYTES if cached else FRAME_DECISION_BYTES)
    return total * VECTOR_STEP_BYTES


# --- validation on held-out steps ---------------------------------------------------

#: Validation holds out whole blocks of this many consecutive steps (decisions,
#: for Pinball) of an episode: neighbouring steps are near copies of each other.
VAL_BLOCK = 10


def step_positions(examples: Examples) -> np.ndarray:
    """``(n,)``: each step's position within its episode (steps of an episode are contiguous)."""
    ep = np.asarray(examples.episode, np.int64)
    if len(ep) == 0:
        return np.zeros(0, np.int64)
    starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
    run = np.diff(np.r_[starts, len(ep)])
    return np.arange(len(ep)) - np.repeat(starts, run)


#: Steps whose content is hashed at a time (frames are read from the cache).
_DIGEST_CHUNK = 4096


def step_digests(examples: Examples) -> np.ndarray:
    """``(n,)`` 64-bit digests of each step's content: its input and its target.

    A frame step's input is its newest frame (the stack's last; the older ones
    are the steps before it). Two steps with the same digest are the same
    training example, whichever episode holds them.
    """
    n = len(examples)
    out = np.empty(n, np.uint64)
    targets = np.ascontiguousarray(examples.targets)
    for lo in range(0, n, _DIGEST_CHUNK):
        hi = min(n, lo + _DIGEST_CHUNK)
        if examples.stack_index is not None:
            x = np.asarray(examples.inputs[examples.stack_index[lo:hi, -1]])
        else:
            x = np.asarray(examples.inputs[lo:hi])
        x = np.ascontiguousarray(x).reshape(hi - lo, -1)
        for j in range(hi - lo):
            h = hashlib.blake2b(x[j].tobytes(), digest_size=8)
            h.update(targets[lo + j].tobytes())
            out[lo + j] = int.from_bytes(h.digest(), "little")
    return out


def _digest(values: np.ndarray) -> bytes:
    return hashlib.blake2b(np.ascontiguousarray(values).tobytes(), digest_size=8).digest()


def holdout_mask(
    examples: Examples, seed: int, fraction: float, block: int = VAL_BLOCK
) -> np.ndarray:
    """``(n,)`` booleans: the validation steps, a ``fraction`` of each episode's blocks.

    Each episode's steps are cut into blocks of ``block`` steps, and about
    ``fraction`` of its full blocks (at least one, never all its blocks) are
    held out, chosen by a generator seeded by ``seed`` and the episode's
    *content* (:func:`step_digests`), not its id: copies of one episode hold
    out the same blocks. A block whose content is that of a held-out block
    anywhere in ``examples`` (the same steps at the same place of another
    episode: copies, or games that begin alike) is held out too, so no content
    is on both sides of the split. (A lone step alike to one elsewhere, not
    a whole block, can still be on both sides: the ball waiting on the
    plunger looks the same in every game.) An episode shorter than two blocks
    keeps every step for training unless its blocks are copies of held-out
    ones. The
    choice depends on the episodes' content alone, so it is the same in every
    selection that holds them and in every chunk of a streamed fit (where
    copies in two chunks are still caught when whole episodes are alike).
    When every block is alike, only the chosen ones are held out.
    """
    mask = np.zeros(len(examples), bool)
    if fraction <= 0 or len(examples) == 0:
        return mask
    blocks = step_positions(examples) // block
    ep = np.asarray(examples.episode, np.int64)
    digests = step_digests(examples)
    block_keys: list[tuple[np.ndarray, list[bytes]]] = []
    held_keys: set[bytes] = set()
    for i in np.unique(ep):
        rows = np.flatnonzero(ep == i)
        keys = [_digest(digests[rows[b : b + block]]) for b in range(0, len(rows), block)]
        block_keys.append((rows, keys))
        chosen = held_blocks(_digest(digests[rows]).hex(), len(rows), seed, fraction, block)
        if len(chosen):
            mask[rows[np.isin(blocks[rows], chosen)]] = True
            held_keys.update(keys[int(c)] for c in chosen)
    chosen_only = mask.copy()
    for rows, keys in block_keys:  # the same content elsewhere: held out as well
        for b, key in enumerate(keys):
            if key in held_keys:
                mask[rows[b * block : (b + 1) * block]] = True
    return chosen_only if mask.all() else mask  # all alike: something must train


def held_blocks(
    key: str, rows: int, seed: int, fraction: float, block: int = VAL_BLOCK
) -> np.ndarray:
    """The blocks an episode of ``rows`` steps chooses to hold out, from its ``key``.

    :func:`holdout_mask` passes the digest of the episode's content. Only full
    blocks are chosen, so how many steps are held out depends on ``rows``
    alone (:func:`training_rows`).
    """
    n_blocks = -(-int(rows) // block)
    n_full = int(rows) // block
    if fraction <= 0 or n_blocks < 2:
        return np.zeros(0, np.int64)
    n_val = min(n_blocks - 1, n_full, max(1, round(fraction * n_blocks)))
    crc = zlib.crc32(key.encode())
    return np.random.default_rng([seed, 3, crc]).choice(n_full, n_val, replace=False)


def training_rows(
    episode_id: str, rows: int, seed: int, fraction: float, block: int = VAL_BLOCK
) -> int:
    """Steps of an episode of ``rows`` steps that :func:`holdout_mask` chooses to train on.

    Blocks held out because another episode holds out the same content are
    not counted (a streamed fit's count of training steps is an upper bound).
    """
    return int(rows) - block * len(held_blocks(episode_id, rows, seed, fraction, block))


def mass_preserving_weights(
    examples: Examples, weights: Mapping[str, float], keep: np.ndarray, rare_weight: float = 1.0
) -> np.ndarray:
    """Step weights over the steps ``keep`` that give each episode its whole weight.

    A step of episode ``e`` gets ``w_e * n_e / k_e``, where ``n_e`` are the
    episode's steps here and ``k_e`` those of them kept, so the kept steps of
    ``e`` carry the mass ``w_e * n_e`` of all its steps: holding steps out for
    validation takes no weight away from any episode of the selection. (With
    ``rare_weight``, :meth:`Examples.step_weights`, ``n_e`` and ``k_e`` count
    a rare step ``rare_weight`` times.)
    """
    ep = np.asarray(examples.episode, np.int64)
    n_ep = len(examples.episode_ids)
    emph = examples.emphasis(rare_weight)
    n = np.bincount(ep, emph, minlength=n_ep)
    k = np.bincount(ep[keep], emph[keep], minlength=n_ep)
    scale = np.divide(n, k, out=np.zeros(n_ep), where=k > 0)
    out = examples.step_weights(weights, rare_weight) * scale[ep] if len(ep) else np.zeros(0)
    out[~keep] = 0.0
    return out


# --- weighted sampling -----------------------------------------------------------


class WeightedIndex:
    """Draw step indices with probability proportional to nonnegative weights."""

    def __init__(self, weights: np.ndarray) -> None:
        w = np.asarray(weights, np.float64)
        if len(w) == 0 or not np.all(np.isfinite(w)) or w.min() < 0 or w.sum() <= 0:
            raise DatasetError("Expected nonnegative step weights with a positive sum")
        self._cdf = np.cumsum(w / w.sum())
        self._cdf[-1] = 1.0
        self.total = float(w.sum())

    def draw(self, rng: np.random.Generator, size: int) -> np.ndarray:
        idx = np.searchsorted(self._cdf, rng.random(size), side="right")
        return np.minimum(idx, len(self._cdf) - 1)


class InMemorySampler:
    """Weighted batches from examples held in memory."""

    def __init__(self, examples: Examples, weights: Mapping[str, float] | np.ndarray) -> None:
        """Args: examples; episode id to weight, or one weight per step."""
        self.examples = examples
        self.weights = (
            examples.step_weights(weights)
            if isinstance(weights, Mapping)
            else np.asarray(weights, np.float64)
        )
        self._index = WeightedIndex(self.weights)

    @property
    def num_steps(self) -> int:
        return int(np.count_nonzero(self.weights))

    def batches(
        self, rng: np.random.Generator, batch_size: int
    ) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        """An endless stream of weighted batches."""
        while True:
            yield self.examples.batch(self._index.draw(rng, batch_size))


@dataclass
class StreamingSampler:
    """Weighted batches from a dataset too large to hold: one chunk of episodes at a time.

    Each pass visits every episode of ``weights`` once, in a random order,
    ``max_bytes`` worth of episodes per chunk; a chunk yields a number of
    batches proportional to its share of ``sum(weight * steps)``, so over a
    pass every step is drawn as often as :class:`InMemorySampler` would draw it.

    Attributes:
        reader: The open dataset.
        family: The task's model family.
        weights: Episode id to weight (the training episodes).
        lengths: Episode id to its number of steps.
        max_bytes: Memory for one chunk of examples.
        steps_per_pass: Batches drawn in one pass over all the episodes.
        val_fraction: Share of each episode's step blocks held out for
            validation (:func:`holdout_mask`); they are never drawn.
        seed: Seed of that hold-out.
        frames_per_step: The emulator frameskip of frame episodes (their examples
            are decisions, one every ``4 / frames_per_step`` steps).
        rare_weight: A rare step's weight relative to its episode's other steps
            (:meth:`Examples.step_weights`).
    """

    reader: DatasetReader
    family: ModelFamily
    weights: Mapping[str, float]
    lengths: Mapping[str, int]
    max_bytes: int
    steps_per_pass: int
    val_fraction: float = 0.0
    seed: int = 0
    frames_per_step: int = 1
    rare_weight: float = 1.0
    loaded_chunks: int = field(default=0, init=False)

    @property
    def num_steps(self) -> int:
        """Training examples (steps, or decisions of frames), the held-out ones excluded."""
        every = decision_interval(self.frames_per_step) if self.family.frames else 1
        return sum(
            training_rows(e, -(-self.lengths[e] // every), self.seed, self.val_fraction)
            for e, w in self.weights.items()
            if w > 0
        )

    def _chunks(self, rng: np.random.Generator) -> list[list[str]]:
        ids = [e for e, w in self.weights.items() if w > 0]
        order = [ids[i] for i in rng.permutation(len(ids))]
        chunks: list[list[str]] = [[]]
        used = 0
        for eid in order:
            b = estimate_bytes(self.family, [self.lengths[eid]])
            if chunks[-1] and used + b > self.max_bytes:
                chunks.append([])
                used = 0
            chunks[-1].append(eid)
            used += b
        return chunks

    def batches(
        self, rng: np.random.Generator, batch_size: int
    ) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        """An endless stream of weighted batches, loading chunks as it goes."""
        mass = {e: w * self.lengths[e] for e, w in self.weights.items()}
        total = sum(mass.values())
        carry = 0.0
        while True:
            for chunk in self._chunks(rng):
                share = sum(mass[e] for e in chunk) / total * self.steps_per_pass + carry
                n = int(share)
                carry = share - n
                if n == 0:
                    continue
                ex = load_examples(self.reader, self.family, chunk)
                held = holdout_mask(ex, self.seed, self.val_fraction)
                sampler = InMemorySampler(
                    ex, mass_preserving_weights(ex, self.weights, ~held, self.rare_weight)
                )
                self.loaded_chunks += 1
                it = sampler.batches(rng, batch_size)
                for _ in range(n):
                    yield next(it)
                del sampler, it


# --- a fit's loading step -------------------------------------------------------------

#: Bytes in a MiB (``max_memory_mb`` is in MiB).
MIB = 2**20

#: Share of ``max_memory_mb`` a streamed fit holds as one chunk of training steps.
STREAM_CHUNK_SHARE = 1 / 2

#: Share of ``max_memory_mb`` a streamed fit holds for standardisation and validation.
STREAM_HELD_SHARE = 1 / 4


@dataclass(frozen=True)
class SharedSteps:
    """The steps of every selected episode, held in memory for all q.

    Attributes:
        examples: The steps.
        held: Which of them validation holds out (the same in every q).
    """

    examples: Examples
    held: np.ndarray


@dataclass(frozen=True)
class FitSteps:
    """What a fit's loading step read, or will stream, for all its q.

    Attributes:
        selections: The episodes that take part and the selection of every q.
        lengths: Steps of each episode that takes part, by episode id.
        order: Each episode's rank in the seeded permutation that orders the steps.
        union: The episodes of all selections, in ``order``.
        frames_per_step: The emulator frameskip of frame episodes (else 1).
        in_memory: The steps of every selection fit in ``max_memory_mb``.
        shared: Those steps, read once for every q (``None`` when streamed).
    """

    selections: Selections
    lengths: dict[str, int]
    order: dict[str, int]
    union: tuple[str, ...]
    frames_per_step: int
    in_memory: bool
    shared: SharedSteps | None


@dataclass
class TrainingData:
    """One q's steps: a sampler of weighted training batches, and validation steps.

    Attributes:
        q: The leniency.
        selection: Its selection.
        episode_ids: The selected episodes, in the loading order.
        sampler: Draws the weighted training batches.
        validation: Held-out steps and their weights, or ``None``.
        norm_inputs: Training inputs to standardise vector inputs with (``None`` for frames).
        train_steps: Steps (decisions) it trains on.
        val_steps: Steps held out.
        per_epoch: Batches in one pass over its steps.
        frames_per_step: The emulator frameskip of frame episodes (else 1).
        streamed: The sampler streams from the store.
        refit: Draws batches of every selected step, held-out ones included, for
            the refit (:func:`~demokit.training.bc.train`); ``None`` when the
            family does not refit, or nothing is held out, or the steps are streamed.
        refit_norm_inputs: The inputs the refit standardises with.
    """

    q: float
    selection: Selection
    episode_ids: list[str]
    sampler: InMemorySampler | StreamingSampler
    validation: tuple[Examples, np.ndarray] | None
    norm_inputs: np.ndarray | None
    train_steps: int
    val_steps: int
    per_epoch: int
    frames_per_step: int
    streamed: bool
    refit: InMemorySampler | None = None
    refit_norm_inputs: np.ndarray | None = None


def load_steps(plan: FitPlan, selections: Selections) -> FitSteps:
    """The steps of every selected episode, read once for all q, or planned for streaming.

    The steps are ordered by a permutation seeded by the fit's seed; when those
    of all selections fit in ``max_memory_mb`` they are read here (Pinball frames
    through the frame cache, :func:`load_examples`) and validation holds out
    blocks of steps of every selected episode (:func:`holdout_mask`), the same
    blocks in every q; else each q streams them while it trains.
    """
    config, family = plan.config, plan.family
    infos = selections.episodes
    lengths = {e.episode_id: e.length for e in infos}
    order = _split_order(infos, config.seed)
    union = sorted(
        {e for s in selections.by_q.values() for e in s.episode_ids}, key=order.__getitem__
    )
    fps = frames_per_step_of(selections.task_kwargs)
    need = estimate_bytes(family, [lengths[e] for e in union], fps)
    in_memory = need <= config.max_memory_mb * MIB
    shared = None
    if in_memory:
        with Bar("load episodes", len(union), enabled=config.progress, stage="load") as bar:
            ex = load_examples(plan.reader, family, union, on_episode=bar.advance)
        shared = SharedSteps(ex, holdout_mask(ex, config.seed, config.val_fraction))
    return FitSteps(selections, lengths, order, tuple(union), fps, in_memory, shared)


def select_steps(plan: FitPlan, steps: FitSteps, q: float) -> TrainingData:
    """One q's training and validation steps, from the shared steps or streamed from the store.

    Every selected episode trains with its whole weight; validation holds out
    blocks of steps of the same episodes (:func:`holdout_mask`).
    """
    config, family, shared = plan.config, plan.family, steps.shared
    rare_weight = plan.rare_weight
    sel = steps.selections.by_q[q]
    weights = sel.as_dict()
    ids = sorted(sel.episode_ids, key=steps.order.__getitem__)
    n_sel_steps = sum(steps.lengths[e] for e in ids)
    per_epoch = max(
        1, math.ceil(_decisions(family, n_sel_steps, steps.frames_per_step) / plan.batch_size)
    )
    validation = None
    refit: InMemorySampler | None = None
    refit_norm: np.ndarray | None = None
    if shared is not None:
        in_sel = shared.examples.step_weights(weights) > 0
        train_ex = shared.examples.subset(np.flatnonzero(in_sel))
        sel_held = shared.held[in_sel]
        sampler: InMemorySampler | StreamingSampler = InMemorySampler(
            train_ex, mass_preserving_weights(train_ex, weights, ~sel_held, rare_weight)
        )
        norm_inputs = None if family.frames else train_ex.inputs[~sel_held]
        if sel_held.any():
            val_w = mass_preserving_weights(train_ex, weights, sel_held, rare_weight)
            validation = (train_ex.subset(np.flatnonzero(sel_held)), val_w[sel_held])
            if plan.refit:
                refit = InMemorySampler(train_ex, train_ex.step_weights(weights, rare_weight))
                refit_norm = None if family.frames else train_ex.inputs
    else:
        budget = config.max_memory_mb * MIB
        sampler = StreamingSampler(
            plan.reader,
            family,
            weights,
            steps.lengths,
            int(budget * STREAM_CHUNK_SHARE),
            per_epoch,
            val_fraction=config.val_fraction,
            seed=config.seed,
            frames_per_step=steps.frames_per_step,
            rare_weight=rare_weight,
        )
        # Standardisation and validation use the selected episodes, in the loading
        # order, whose steps fit in STREAM_HELD_SHARE of the budget.
        held_ids = _fitting(ids, family, steps, budget * STREAM_HELD_SHARE)
        capped = load_examples(plan.reader, family, held_ids)
        cap_held = holdout_mask(capped, config.seed, config.val_fraction)
        norm_inputs = None if family.frames else capped.inputs[~cap_held]
        if cap_held.any():
            val_w = mass_preserving_weights(capped, weights, cap_held, rare_weight)
            validation = (capped.subset(np.flatnonzero(cap_held)), val_w[cap_held])
    return TrainingData(
        q=q,
        selection=sel,
        episode_ids=ids,
        sampler=sampler,
        validation=validation,
        norm_inputs=norm_inputs,
        train_steps=sampler.num_steps,
        val_steps=0 if validation is None else len(validation[0]),
        per_epoch=per_epoch,
        frames_per_step=steps.frames_per_step,
        streamed=shared is None,
        refit=refit,
        refit_norm_inputs=refit_norm,
    )


def _split_order(infos: Sequence[EpisodeInfo], seed: int) -> dict[str, int]:
    """Rank of each episode in a seeded permutation (of sorted ids: input order is moot)."""
    ids = sorted(e.episode_id for e in infos)
    perm = np.random.default_rng([seed, 0]).permutation(len(ids))
    return {ids[i]: r for r, i in enumerate(perm)}


def _decisions(family: ModelFamily, steps: int, fps: int) -> int:
    """Training examples in ``steps`` env steps: one per step, or one per decision of frames."""
    if family.frames:
        return max(1, steps // decision_interval(fps))
    return steps


def _fitting(ids: list[str], family: ModelFamily, steps: FitSteps, max_bytes: float) -> list[str]:
    """The first episodes of ``ids`` whose steps fit in ``max_bytes`` (at least one)."""
    out: list[str] = []
    used = 0
    for e in ids:
        b = estimate_bytes(family, [steps.lengths[e]], steps.frames_per_step)
        if out and used + b > max_bytes:
            break
        out.append(e)
        used += b
    return out


__all__ = [
    "CACHED_DECISION_BYTES",
    "FRAME_DECISION_BYTES",
    "MIB",
    "STREAM_CHUNK_SHARE",
    "STREAM_HELD_SHARE",
    "VAL_BLOCK",
    "VECTOR_STEP_BYTES",
    "Examples",
    "FitSteps",
    "InMemorySampler",
    "SharedSteps",
    "StreamingSampler",
    "TrainingData",
    "WeightedIndex",
    "concat_examples",
    "estimate_bytes",
    "frames_per_step_of",
    "held_blocks",
    "holdout_mask",
    "load_examples",
    "load_steps",
    "mass_preserving_weights",
    "pinball_actions",
    "pinball_cached_examples",
    "pinball_examples",
    "select_steps",
    "step_digests",
    "step_positions",
    "training_rows",
    "vector_examples",
]
