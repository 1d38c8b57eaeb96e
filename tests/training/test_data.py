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
from tests.training.synthetic_data import (
    MC_TASK,
    PINBALL_TASK,
    MemoryReader,
    mc_energy,
    mc_episodes,
    mc_lazy,
    pinball_episode,
)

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
    from demokit.datasets import open_dataset
    from demokit.recorder.scripted import EXPERT_CHANNEL
    from demokit.training.data import pinball_cached_examples
    from demokit.training.frame_cache import FrameCache
    from demokit.training.preprocess import decision_steps

    steps = 23
    rng = np.random.default_rng(0)
    played = rng.integers(0, 9, steps).astype(np.int64)
    meant = (played + 1 + rng.integers(0, 8, steps)) % 9  # never what was played
    path = _pinball_dataset(tmp_path / "dart", [{EXPERT_CHANNEL: meant}, {}], played)
    at = decision_steps(steps, 1)
    with open_dataset(path) as ds:
        ids = [e.episode_id for e in ds.episodes]
        for cache in (None, FrameCache(tmp_path / "frames"), FrameCache(tmp_path / "frames")):
            got = pinball_cached_examples(ds, ids, cache=cache, workers=1)
            np.testing.assert_array_equal(got.targets, np.r_[meant[at], played[at]])


def _pinball_dataset(path, episodes, actions=None):
    """A small mcap Pinball dataset: one episode per dict of channels (random screens;
    random actions unless given, as many steps as the channels hold, else 23)."""
    from demokit.datasets import open_writer

    rng = np.random.default_rng(1)
    with open_writer(path, PINBALL_TASK, backend="mcap") as w:
        for i, channels in enumerate(episodes):
            steps = len(next(iter(channels.values()))) if channels else 23
            acts = rng.integers(0, 9, steps) if actions is None else actions
            screens = rng.integers(0, 256, (steps + 1, 210, 160, 3), dtype=np.uint8)
            w.add_episode(pinball_episode(i, screens, acts, channels))
    return path


def test_pinball_rare_steps_are_the_decisions_taken_with_the_ball_on_the_plunger(
    tmp_path,
) -> None:
    """A decision is rare when the ball rested on the plunger in the state it was taken in
    (the previous step's channels; the first decision always); an episode without the
    ball channels (an imported game) has none."""
    from demokit.datasets import open_dataset
    from demokit.envs.pinball import PLUNGER_BALL
    from demokit.training.data import concat_examples, pinball_cached_examples
    from demokit.training.frame_cache import FrameCache
    from demokit.training.preprocess import decision_steps

    steps = 41
    x = np.full(steps, 120, np.int64)
    y = np.full(steps, 80, np.int64)
    resting = np.zeros(steps, bool)
    resting[[0, 1, 2, 10, 11, 27, 39]] = True  # ball back on the plunger at these steps
    x[resting], y[resting] = PLUNGER_BALL
    y[5] = PLUNGER_BALL[1]  # the plunger's row, another column: in play
    path = _pinball_dataset(tmp_path / "rare", [{"ball_x": x, "ball_y": y}, {}])
    at = decision_steps(steps, 1)
    expect = np.r_[True, resting[:-1]][at]
    assert expect.any() and not expect.all()
    with open_dataset(path) as ds:
        ids = [e.episode_id for e in ds.episodes]
        for cache in (None, FrameCache(tmp_path / "frames"), FrameCache(tmp_path / "frames")):
            got = pinball_cached_examples(ds, ids, cache=cache, workers=1)
            assert got.rare is not None
            n0 = len(at)
            np.testing.assert_array_equal(got.rare[:n0], expect)
            assert not got.rare[n0:].any()  # the episode without ball channels
            assert pinball_cached_examples(ds, ids[1:], cache=cache, workers=1).rare is None
        one = pinball_cached_examples(ds, ids[:1], cache=None, workers=1)
        two = pinball_cached_examples(ds, ids[1:], cache=None, workers=1)
        np.testing.assert_array_equal(concat_examples([one, two]).rare, got.rare)
        np.testing.assert_array_equal(got.subset(np.arange(3, 9)).rare, got.rare[3:9])


def test_a_ball_channel_of_the_wrong_length_is_refused(tmp_path) -> None:
    """A crafted dataset whose ball channel does not hold one value a step: a one-line
    error naming the episode, not rare marks made up from the wrong steps."""
    from demokit.datasets import open_dataset
    from demokit.training.data import pinball_cached_examples

    x = np.full(23, 149, np.int64)
    path = _pinball_dataset(tmp_path / "bad", [{"ball_x": x, "ball_y": x}])

    class Short:
        def __init__(self, reader) -> None:
            self.reader = reader

        def __getattr__(self, name: str):
            return getattr(self.reader, name)

        def load_range(self, eid, name, start=0, stop=None):
            out = self.reader.load_range(eid, name, start, stop)
            return out[:-3] if name == "channel:ball_y" else out

    with (
        open_dataset(path) as ds,
        pytest.raises(DatasetError, match=r"'ball_y' of episode ep-000000 to hold 23"),
    ):
        pinball_cached_examples(Short(ds), ["ep-000000"], cache=None, workers=1)


def test_rare_steps_weigh_more_and_every_episode_keeps_its_weight() -> None:
    """``rare_weight`` k: a rare step is drawn k times as often as another step of its
    episode; each episode's steps still carry its selection weight times their number,
    over all its steps and over the steps kept for training."""
    from demokit.training.data import Examples, mass_preserving_weights

    episode = np.r_[np.zeros(10, np.int32), np.ones(30, np.int32), np.full(5, 2, np.int32)]
    rare = np.zeros(45, bool)
    rare[[0, 1, 12, 40]] = True
    ex = Examples(np.zeros((45, 2), np.float32), np.zeros(45, np.int64), episode, ("a", "b", "c"))
    ex_rare = Examples(ex.inputs, ex.targets, episode, ex.episode_ids, rare=rare)
    weights = {"a": 2.0, "b": 1.0, "c": 0.5}
    plain = ex.step_weights(weights)
    assert np.array_equal(ex_rare.step_weights(weights), plain)  # k = 1: as without marks
    w = ex_rare.step_weights(weights, 4.0)
    for e in range(3):
        assert w[episode == e].sum() == pytest.approx(plain[episode == e].sum())
    assert w[0] == pytest.approx(4 * w[2]) and w[12] == pytest.approx(4 * w[13])
    keep = np.ones(45, bool)
    keep[[1, 2, 20, 21, 41]] = False
    kept = mass_preserving_weights(ex_rare, weights, keep, 4.0)
    assert not kept[~keep].any()
    for e in range(3):
        assert kept[episode == e].sum() == pytest.approx(plain[episode == e].sum())
    assert kept[0] == pytest.approx(4 * kept[3])
    draws = InMemorySampler(ex_rare, w)._index.draw(np.random.default_rng(0), 200_000)
    share = np.bincount(draws, minlength=45) / len(draws)
    assert share[0] / share[2] == pytest.approx(4.0, rel=0.1)
