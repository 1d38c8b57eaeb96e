"""Every field read from a data file is checked when read: metadata, index rows, the manifest."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from demokit.datasets import EpisodeMetadata, open_dataset, open_writer
from demokit.datasets.core._index import MAX_LENGTH, info_from_dict, info_of_episode, info_to_dict
from demokit.datasets.core.schema import MAX_ID_CHARS, check_episode_id
from demokit.datasets.mcap.backend import read_manifest
from demokit.errors import DatasetError, IntegrityError
from tests.datasets.conftest import TASK, make_episode


def _row() -> dict[str, Any]:
    episode = make_episode("ep-1", length=5)
    return json.loads(json.dumps(info_to_dict(info_of_episode(episode, episode.checksum(), "x"))))


#: (field, a wrong value): each is refused with a line naming the field.
BAD_METADATA = [
    ("task_kwargs", 7),
    ("task_kwargs", [1, 2]),
    ("keymap", 7),
    ("keymap", {"key_order": 7}),
    ("keymap", {"key_order": ["LEFT", 3]}),
    ("target_fps", "fast"),
    ("target_fps", -1.0),
    ("target_fps", float("nan")),
    ("achieved_fps", float("inf")),
    ("achieved_fps", True),
    ("task_id", "demokit/MountainCarRR-v0\x00"),
    ("task_id", 7),
    ("task_id", ""),
    ("task_id", "t" * (MAX_ID_CHARS + 1)),
    ("episode_id", 7),
    ("episode_id", "ep\x00"),
    ("episode_id", "ep-\ud800"),
    ("episode_id", "../ep"),
    ("seed", -1),
    ("seed", 2**64),
    ("seed", "abc"),
    ("seed", 1.5),
    ("seed", True),
    ("start_time", "abc"),
    ("start_time", float("nan")),
    ("end_time", None),
    ("operator", 7),
    ("operator", "alice\nbob"),
    ("source", "s" * 5000),
    ("reward_version", None),
    ("status", ["complete"]),
    ("status", "done"),
    ("versions", 7),
    ("versions", {"demokit": 7}),
    ("extra", 7),
    ("extra", {"skill": "abc"}),
    ("extra", {"agent": 7}),
]


@pytest.mark.parametrize(("key", "value"), BAD_METADATA, ids=lambda v: repr(v)[:20])
def test_a_wrong_metadata_field_is_one_line_naming_it(key: str, value: Any) -> None:
    row = _row()
    row["metadata"][key] = value
    with pytest.raises(IntegrityError) as info:
        EpisodeMetadata.from_dict(row["metadata"])
    message = str(info.value)
    assert "\n" not in message and len(message) < 400, message
    assert key in message or (key == "episode_id" and "episode id" in message), message
    with pytest.raises(IntegrityError):  # and so is the index row that holds it
        info_from_dict(row)


def test_metadata_that_is_not_an_object_or_lacks_an_id_is_refused() -> None:
    data: Any
    for data in (7, [], "x", None):
        with pytest.raises(IntegrityError, match="metadata"):
            EpisodeMetadata.from_dict(data)
    with pytest.raises(IntegrityError, match="episode_id"):
        EpisodeMetadata.from_dict({"task_id": TASK})
    with pytest.raises(IntegrityError, match="task_id"):
        EpisodeMetadata.from_dict({"episode_id": "ep-1"})


def test_good_metadata_reads_back_and_numpy_values_are_accepted_when_made() -> None:
    meta = make_episode("ep-1").metadata
    assert EpisodeMetadata.from_dict(meta.to_dict()) == meta
    numpy: dict[str, Any] = {"seed": np.int64(3), "achieved_fps": np.float32(30)}
    made = EpisodeMetadata(
        "ep-2", TASK, start_time=np.float64(1.0), keymap={"key_order": ("LEFT", "RIGHT")}, **numpy
    )
    assert EpisodeMetadata.from_dict(made.to_dict()).seed == 3
    assert check_episode_id("ép-1") == "ép-1"


def test_the_value_in_a_message_is_shortened() -> None:
    with pytest.raises(IntegrityError) as info:
        EpisodeMetadata("ep-1", TASK, task_kwargs="k" * 10_000)  # type: ignore[arg-type]
    assert len(str(info.value)) < 300 and "..." in str(info.value)


#: (field, a wrong value) of an index row itself.
BAD_ROW = [
    ("length", 1e20),
    ("length", 10**20),
    ("length", MAX_LENGTH + 1),
    ("length", -1),
    ("length", True),
    ("proxy_return", "abc"),
    ("proxy_return", None),
    ("true_return", 10**400),
    ("true_return", False),
    ("checksum", 7),
    ("checksum", ""),
    ("checksum", "ab"),
    ("checksum", "Z" * 64),
    ("location", 7),
    ("location", "ep.mcap\x00"),
    ("location", "x" * 5000),
    ("metadata", 7),
    ("metadata", None),
]


@pytest.mark.parametrize(("key", "value"), BAD_ROW, ids=lambda v: repr(v)[:20])
def test_a_wrong_index_row_field_is_one_line_naming_it(key: str, value: Any) -> None:
    row = _row()
    row[key] = value
    with pytest.raises(IntegrityError, match=key) as info:
        info_from_dict(row)
    assert "\n" not in str(info.value)


def test_non_finite_returns_are_what_a_sum_of_such_rewards_gives() -> None:
    row = _row()
    row["proxy_return"], row["true_return"] = float("nan"), float("-inf")
    info = info_from_dict(row)
    assert math.isnan(info.proxy_return) and info.true_return == -math.inf
    row["proxy_return"] = 10**300  # an integer that is still a float
    assert info_from_dict(row).proxy_return == 1e300


@pytest.fixture
def mcap_dataset(tmp_path: Path) -> Path:
    path = tmp_path / "d"
    with open_writer(path, TASK, backend="mcap") as w:
        w.add_episode(make_episode("ep-1", length=5))
    return path


@pytest.mark.parametrize(
    ("text", "change", "match"),
    [
        ('{"format": ' + "[" * 10_000 + "]" * 10_000 + "}", None, "nested"),
        (b'{"format": "\xff"}', None, "UTF-8"),
        ("[]", None, "JSON object"),
        (None, {"task_id": 7}, "task_id.*7"),
        (None, {"task_id": TASK + "\x00"}, "task_id.*x00"),
        (None, {"created": "x"}, "created.*'x'"),
    ],
    ids=["deep", "not-utf8", "list", "task_id-7", "task_id-nul", "created-text"],
)
def test_a_damaged_manifest_is_one_line_that_says_how_to_repair(
    mcap_dataset: Path, text: str | bytes | None, change: dict[str, Any] | None, match: str
) -> None:
    file = mcap_dataset / "manifest.json"
    if change is not None:
        file.write_text(json.dumps({**json.loads(file.read_text()), **change}))
    else:
        assert text is not None
        file.write_bytes(text if isinstance(text, bytes) else text.encode())
    for read in (lambda: read_manifest(mcap_dataset), lambda: open_dataset(mcap_dataset)):
        with pytest.raises(DatasetError, match=match) as info:
            read()
        message = str(info.value)
        assert "\n" not in message and "verify --repair" in message, message


def test_a_writer_refuses_metadata_it_could_not_read_back(tmp_path: Path) -> None:
    episode = make_episode("ep-1", length=5)
    with pytest.raises(IntegrityError, match="operator"):
        episode.with_metadata(operator="alice\x00")
    with open_writer(tmp_path / "d", TASK, backend="mcap") as w:
        w.add_episode(episode)
    with open_dataset(tmp_path / "d") as ds:
        assert ds.episodes[0].metadata == episode.metadata
