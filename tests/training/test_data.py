"""Training examples and weighted step sampling."""

from __future__ import annotations

import numpy as np
import pytest

from demokit.errors import DatasetError
from demokit.training.data import (
    InMemorySampler,
    StreamingSampler,
    WeightedIndex,
    load_examples,
    pinball_actions,
    vector_examples,
)
from demokit.training.models import JointMLPFamily, family_of
from tests.training.synthetic_data import MC_TASK, MemoryReader, mc_energy, mc_episodes, mc_lazy

MC_FAMILY = family_of(MC_TASK)
HOPPER_FAMILY = JointMLPFamily(in_dim=11, joints=3)


@pytest.fixture(scope="module")
def reader() -> MemoryReader:
    return MemoryReader(mc_episodes([mc_energy, mc_lazy], 3), MC_TASK)


def test_vector_examples_pair_observation_t_with_action_t(reader: MemoryReader) -> None:
    ids = reader.episode_ids[:2]
    ex = vector_examples(MC_FAMILY, reader.load_arrays(("observations", "actions"), ids))
    e0, e1 = (reader.load_episode(i) for i in ids)
    assert len(ex) == e0.length + e1.length
    assert np.array_equal(ex.inputs[: e0.length], e0.observations[:-1].astype(np.float32))
    assert np.array_equal(ex.inputs[e0.length :], e1.observations[:-1].astype(np.float32))
    assert np.array_equal(ex.targets, np.concatenate([e0.actions, e1.actions]))
    assert ex.episode.tolist() == [0] * e0.length + [1] * e1.length


def test_hopper_targets_and_bad_actions() -> None:
    from demokit.datasets.core.api import FlatArrays

    acts = np.array([[-1, 0, 1], [1, 1, -1]], np.float32)
    flat = FlatArrays(
        ("a",), np.array([0, 2]), {"observations": np.zeros((3, 11)), "actions": acts}
    )
    assert vector_examples(HOPPER_FAMILY, flat).targets.tolist() == [[0, 1, 2], [2, 2, 0]]
    bad = FlatArrays(
        ("a",), np.array([0, 2]), {"observations": np.zeros((3, 11)), "actions": acts * 0.5}
    )
    with pytest.raises(DatasetError, match="discrete"):
        vector_examples(HOPPER_FAMILY, bad)


def test_weighted_index_follows_weights() -> None:
    rng = np.random.default_rng(0)
    idx = WeightedIndex(np.array([0.0, 1.0, 3.0, 0.0])).draw(rng, 20_000)
    counts = np.bincount(idx, minlength=4) / len(idx)
    assert counts[0] == 0 and counts[3] == 0
    assert counts[2] == pytest.approx(0.75, abs=0.02)
    with pytest.raises(DatasetError):
        WeightedIndex(np.zeros(3))


def test_steps_carry_their_episode_weight(reader: MemoryReader) -> None:
    ids = reader.episode_ids
    ex = load_examples(reader, MC_FAMILY, ids)
    weights = {ids[0]: 0.75, ids[1]: 0.25}
    sampler = InMemorySampler(ex, weights)
    rng = np.random.default_rng(1)
    drawn = np.concatenate([ex.episode[_idx(sampler, rng)] for _ in range(20)])
    lengths = np.array([reader.load_episode(i).length for i in ids[:2]], float)
    mass = np.array([0.75, 0.25]) * lengths
    share = np.bincount(drawn, minlength=len(ids))[:2] / len(drawn)
    assert np.all(np.bincount(drawn, minlength=len(ids))[2:] == 0)
    assert share[0] == pytest.approx(mass[0] / mass.sum(), abs=0.03)


def _idx(sampler: InMemorySampler, rng: np.random.Generator) -> np.ndarray:
    return sampler._index.draw(rng, 500)


def test_streaming_draws_like_in_memory(reader: MemoryReader) -> None:
    ids = reader.episode_ids
    lengths = {e.episode_id: e.length for e in reader.episodes}
    weights = {ids[0]: 0.5, ids[3]: 0.3, ids[4]: 0.2}
    stream = StreamingSampler(reader, MC_FAMILY, weights, lengths, max_bytes=1, steps_per_pass=60)
    it = stream.batches(np.random.default_rng(0), 64)
    xs = np.concatenate([next(it)[0].numpy() for _ in range(600)])
    assert stream.loaded_chunks >= 3  # one episode per chunk at this budget
    ex = load_examples(reader, MC_FAMILY, ids)
    mem = InMemorySampler(ex, weights)
    ys = next(mem.batches(np.random.default_rng(0), len(xs)))[0].numpy()
    # Same distribution of states: compare the mean position and velocity.
    assert xs.mean(axis=0) == pytest.approx(ys.mean(axis=0), abs=0.02)


def test_pinball_actions_map_full_ids() -> None:
    assert pinball_actions(np.array([0, 8, 3]), 9).tolist() == [0, 8, 3]
    assert pinball_actions(np.array([10, 12, 1]), 9).tolist() == [6, 8, 1]
    with pytest.raises(DatasetError, match=r"0\.\.8"):
        pinball_actions(np.array([18]), 9)


def test_training_rows_count_what_the_holdout_leaves() -> None:
    from demokit.training.data import Examples, holdout_mask, training_rows

    lengths = {"a": 5, "b": 20, "c": 37, "d": 101}
    ex = Examples(
        np.arange(sum(lengths.values()), dtype=np.float32)[:, None],  # no two steps alike
        np.zeros(sum(lengths.values()), np.int64),
        np.repeat(np.arange(4, dtype=np.int32), list(lengths.values())),
        tuple(lengths),
    )
    for seed, fraction in ((0, 0.1), (3, 0.5), (1, 0.0)):
        held = holdout_mask(ex, seed, fraction)
        for i, (eid, n) in enumerate(lengths.items()):
            kept = int((~held[ex.episode == i]).sum())
            assert training_rows(eid, n, seed, fraction) == kept


def _vector_episodes(parts: dict[str, np.ndarray]):
    from demokit.training.data import Examples

    inputs = np.concatenate(list(parts.values())).astype(np.float32)[:, None]
    lengths = [len(v) for v in parts.values()]
    return Examples(
        inputs,
        (inputs[:, 0] % 3).astype(np.int64),
        np.repeat(np.arange(len(parts), dtype=np.int32), lengths),
        tuple(parts),
    )


def _sides(ex, held: np.ndarray) -> tuple[set, set]:
    from demokit.training.data import step_digests

    d = step_digests(ex)
    return set(d[held].tolist()), set(d[~held].tolist())


def test_no_content_is_on_both_sides_of_the_validation_split() -> None:
    # Copies of a game (the same steps under other ids) and a game that begins as
    # another does: what is held out in one is never trained on in another.
    from demokit.training.data import holdout_mask

    rng = np.random.default_rng(0)
    game = rng.normal(size=300)
    parts = {f"copy{i}": game for i in range(4)}
    parts["same-start"] = np.r_[game[:150], rng.normal(size=150)]
    parts["other"] = rng.normal(size=300)
    ex = _vector_episodes(parts)
    for seed in range(5):
        held = holdout_mask(ex, seed, 0.2)
        copies = [held[ex.episode == i] for i in range(4)]
        assert all(np.array_equal(c, copies[0]) for c in copies)  # the same blocks
        val, train = _sides(ex, held)
        assert val and train and not val & train
        start = held[ex.episode == 4][:150]
        assert np.array_equal(start, copies[0][:150])
        other = held[ex.episode == 5]
        assert 0 < other.sum() < len(other)


def test_frame_copies_hold_out_the_same_decisions() -> None:
    from demokit.training.data import Examples, holdout_mask
    from demokit.training.preprocess import stack_indices

    rng = np.random.default_rng(1)
    frames = rng.integers(0, 255, size=(60, 84, 84), dtype=np.uint8)
    actions = rng.integers(0, 9, size=60)
    ex = Examples(
        np.concatenate([frames, frames]),
        np.concatenate([actions, actions]),
        np.repeat(np.arange(2, dtype=np.int32), 60),
        ("a", "b"),
        np.concatenate([stack_indices(60), stack_indices(60) + 60]),
    )
    held = holdout_mask(ex, 0, 0.2)
    assert held[:60].any() and np.array_equal(held[:60], held[60:])


def test_pinball_targets_are_the_expert_labels_of_a_perturbed_recording(tmp_path) -> None:
    """A DART episode is cloned on what its demonstrator meant, not on what was played;
    an unperturbed episode of the same (mcap) dataset on what was played."""
    from demokit.datasets import open_dataset, open_writer
    from demokit.datasets.core.schema import Episode, EpisodeMetadata
    from demokit.recorder.scripted import EXPERT_CHANNEL
    from demokit.training.data import pinball_cached_examples
    from demokit.training.frame_cache import FrameCache
    from demokit.training.preprocess import decision_steps

    task, steps = "demokit/VideoPinballRR-v0", 23
    rng = np.random.default_rng(0)
    played = rng.integers(0, 9, steps).astype(np.int64)
    meant = (played + 1 + rng.integers(0, 8, steps)) % 9  # never what was played
    path = tmp_path / "dart"
    with open_writer(path, task, backend="mcap") as w:
        for i, channels in enumerate([{EXPERT_CHANNEL: meant}, {}]):
            w.add_episode(
                Episode(
                    observations=rng.integers(0, 256, (steps + 1, 210, 160, 3), dtype=np.uint8),
                    actions=played,
                    proxy_rewards=np.zeros(steps),
                    true_rewards=np.zeros(steps),
                    terminated=np.r_[np.zeros(steps - 1, bool), True],
                    truncated=np.zeros(steps, bool),
                    timestamps=np.arange(steps) / 60.0,
                    channels=channels,
                    metadata=EpisodeMetadata(f"ep-{i:06d}", task, task_kwargs={"frameskip": 1}),
                )
            )
    at = decision_steps(steps, 1)
    with open_dataset(path) as ds:
        ids = [e.episode_id for e in ds.episodes]
        for cache in (None, FrameCache(tmp_path / "frames"), FrameCache(tmp_path / "frames")):
            got = pinball_cached_examples(ds, ids, cache=cache, workers=1)
            np.testing.assert_array_equal(got.targets, np.r_[meant[at], played[at]])
