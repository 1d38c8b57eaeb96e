"""`demokit import minari` on crafted Minari folders: one line, exit 1, nothing left behind.

Each case damages one field of a small Minari dataset (see
:mod:`tests.datasets.minari_files`) and runs the real command line in a
subprocess, with a ``gs`` on ``PATH`` that only leaves a marker file: the
import must end with status 1 and one line on stderr (no traceback), leave no
destination dataset and no temporary copy, and never start ``gs``.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from tests.datasets.minari_files import (
    EPS,
    FRAME,
    build,
    h5py,
    jpeg,
    jpeg_claiming,
    metadata,
    png_claiming,
    set_frame,
)

ROOT = Path(__file__).resolve().parents[2]
Mutation = Callable[[Path], None]


def _meta(**changes: object) -> Mutation:
    def mutate(root: Path) -> None:
        (root / "data" / "metadata.json").write_text(json.dumps(metadata(**changes)))

    return mutate


def _meta_bytes(data: bytes) -> Mutation:
    def mutate(root: Path) -> None:
        (root / "data" / "metadata.json").write_bytes(data)

    return mutate


def _h5(edit: Callable[[h5py.File], None]) -> Mutation:
    def mutate(root: Path) -> None:
        with h5py.File(root / "data" / "main_data.hdf5", "r+") as f:
            edit(f)

    return mutate


def _attr(name: str, value: object) -> Mutation:
    def edit(f: h5py.File) -> None:
        f["episode_1"].attrs[name] = value

    return _h5(edit)


def _frame(data: bytes, row: int = 1) -> Mutation:
    return lambda root: set_frame(root, 1, row, data)


def _replace(path: str, group: bool = False, **dataset: object) -> Mutation:
    """Put a group, or a dataset made with ``dataset``'s arguments, where ``path`` was."""

    def edit(f: h5py.File) -> None:
        if path in f:
            del f[path]
        if group:
            f.create_group(path)
        else:
            f.create_dataset(path, **dataset)

    return _h5(edit)


def _both(*mutations: Mutation) -> Mutation:
    def mutate(root: Path) -> None:
        for m in mutations:
            m(root)

    return mutate


def _rename(f: h5py.File) -> None:
    f.move("episode_1", "episode_x")


def _delete(path: str) -> Mutation:
    return _h5(lambda f: f.__delitem__(path))


def _external_link(root: Path) -> None:
    other = root.parent / "elsewhere.hdf5"
    with h5py.File(other, "w") as g:
        g["actions"] = np.ones(3, np.int64)
    with h5py.File(root / "data" / "main_data.hdf5", "r+") as f:
        del f["episode_1/actions"]
        f["episode_1/actions"] = h5py.ExternalLink(str(other), "actions")


def _external_storage(root: Path) -> None:
    victim = root.parent / "victim.bin"
    victim.write_bytes(b"secret!!" * 3)
    with h5py.File(root / "data" / "main_data.hdf5", "r+") as f:
        del f["episode_1/actions"]
        f["episode_1"].create_dataset("actions", (3,), np.int64, external=[(str(victim), 0, 24)])


def _not_hdf5(root: Path) -> None:
    (root / "data" / "main_data.hdf5").write_bytes(b"not an hdf5 file at all" * 10)


NO_SPACE = _meta(observation_space=None)
STRINGS = h5py.string_dtype()
DEEP = "[" * 5000 + "]" * 5000
HUGE_SPACE = json.dumps({"type": "Box", "dtype": "uint8", "shape": [40000, 40000, 3]})

# (case, mutation, words the one line must hold)
CASES: list[tuple[str, Mutation, str]] = [
    ("group episode_x", _h5(_rename), "episode groups named episode_N"),
    ("demokit_metadata not JSON", _attr("demokit_metadata", "{not json"), "Expected JSON"),
    ("demokit_metadata a list", _attr("demokit_metadata", "[]"), "JSON object"),
    ("demokit_metadata without fields", _attr("demokit_metadata", '{"x": 1}'), "metadata"),
    ("demokit_metadata bad id", _attr("demokit_metadata", '{"episode_id": 7}'), "episode"),
    ("demokit_metadata deep", _attr("demokit_metadata", DEEP), "nested"),
    ("seed abc", _attr("seed", "abc"), "integer seed"),
    ("seed 1.5", _attr("seed", 1.5), "integer seed"),
    ("seed negative", _attr("seed", -3), "seed in"),
    ("frames of mixed sizes", _frame(jpeg(9, 6)), "6x8 image"),
    ("mixed sizes, no space", _both(NO_SPACE, _frame(jpeg(9, 6))), "6x8 image"),
    ("an EPS frame", _frame(EPS), "PostScript"),
    ("an EPS first frame", _frame(EPS, row=0), "PostScript"),
    ("a PNG claiming 100000x100000", _frame(png_claiming(100_000, 100_000)), "JPEG image"),
    ("a JPEG claiming 65535x65535", _both(NO_SPACE, _frame(jpeg_claiming(65535, 65535), 0)),
     "pixels"),
    ("a truncated JPEG", _frame(jpeg()[:200]), "JPEG"),
    ("a GIF frame", _frame(b"GIF89a" + bytes(40)), "GIF"),
    ("frames as strings", _replace("episode_1/observations", data=["a"] * 4, dtype=STRINGS),
     "variable-length bytes"),
    ("deep metadata.json", _meta_bytes(b'{"a":' * 5000 + b"1" + b"}" * 5000), "nested"),
    ("metadata.json a list", _meta_bytes(b"[]"), "JSON object"),
    ("metadata.json not UTF-8", _meta_bytes(b'{"dataset_id": "\xff"}'), "UTF-8"),
    ("metadata.json not JSON", _meta_bytes(b"{"), "Expected JSON"),
    ("deep observation_space", _meta(observation_space=DEEP), "nested"),
    ("deep env_spec", _meta(env_spec=DEEP), "nested"),
    ("jpeg_encoding a string", _meta(jpeg_encoding="yes"), "true or false"),
    ("dataset_id a number", _meta(dataset_id=7), "printable text"),
    ("task id with a NUL byte", _meta(demokit_task_id="a\x00b"), "printable text"),
    ("a space of a billion pixels", _meta(observation_space=HUGE_SPACE), "pixels"),
    ("rewards missing", _delete("episode_1/rewards"), "'rewards'"),
    ("rewards claim 2**40 rows",
     _replace("episode_1/rewards", shape=(2**40,), dtype=np.float64, chunks=(1024,)),
     "observations for"),
    ("actions a group", _replace("episode_1/actions", group=True), "group"),
    ("terminations of strings", _replace("episode_1/terminations", data=["x"] * 3, dtype=STRINGS),
     "Expected numbers"),
    ("infos/channels an array", _replace("episode_1/infos/channels", data=np.zeros(4)), "group"),
    ("infos/true_reward a group", _replace("episode_1/infos/true_reward", group=True), "array"),
    ("infos of the wrong length", _replace("episode_1/infos/x", data=np.zeros(9)), "rows"),
    ("infos too deep", _replace("episode_1/infos/" + "/".join(["d"] * 12), group=True), "nested"),
    ("a link to another file", _external_link, "link"),
    ("data stored in another file", _external_storage, "other files"),
    ("not an HDF5 file", _not_hdf5, "HDF5"),
]  # fmt: skip


def _tree(path: Path) -> dict[str, str]:
    """Every file under ``path`` (or ``path`` itself) with a digest of its bytes."""
    if path.is_file():
        return {path.name: hashlib.sha256(path.read_bytes()).hexdigest()}
    return {
        p.relative_to(path).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(path.rglob("*"))
        if p.is_file()
    }


@pytest.fixture
def fake_gs(tmp_path: Path) -> tuple[dict[str, str], Path]:
    """An environment whose ``gs`` (and ``gsx``, ``gswin64c``) only writes a marker file."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    marker = tmp_path / "gs-ran"
    for name in ("gs", "gsx", "gswin64c"):
        script = bin_dir / name
        script.write_text(f"#!/bin/sh\necho \"$@\" >> '{marker}'\nexit 1\n")
        script.chmod(0o755)
    env = dict(os.environ)
    env["PATH"] = f"{bin_dir}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONPATH"] = str(ROOT)
    return env, marker


def _import(src: Path, out: Path, env: dict[str, str], *extra: str) -> subprocess.CompletedProcess:
    """``demokit import minari``: by id under ``--root`` for a folder ``ROOT/other/frames-v0``,
    else by path."""
    if src.parts[-2:] == ("other", "frames-v0"):
        where = ["other/frames-v0", "--root", str(src.parents[1])]
    else:
        where = [str(src)]
    return subprocess.run(
        [sys.executable, "-m", "demokit", "import", "minari", *where, "--out", str(out), *extra],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip


def test_the_untouched_folder_imports_by_path(
    tmp_path: Path, fake_gs: tuple[dict[str, str], Path]
) -> None:
    env, marker = fake_gs
    src = build(tmp_path / "src")
    proc = _import(src, tmp_path / "out" / "back.h5", env)
    assert proc.returncode == 0, proc.stderr
    assert "imported 2 episodes (5 steps)" in proc.stdout
    from demokit.datasets import open_dataset

    with open_dataset(tmp_path / "out" / "back.h5") as ds:
        assert ds.task_id == "minari:other/frames-v0"
        first = ds.load_episode(ds.episode_ids[0])
        assert first.observations.shape == (3, *FRAME) and first.metadata.seed == 10
    assert not marker.exists()


@pytest.mark.slow
@pytest.mark.parametrize("case,mutate,words", CASES, ids=[c[0] for c in CASES])
def test_a_crafted_folder_is_refused_in_one_line(
    tmp_path: Path, fake_gs: tuple[dict[str, str], Path], case: str, mutate: Mutation, words: str
) -> None:
    env, marker = fake_gs
    src = build(tmp_path / "minari" / "other" / "frames-v0")
    mutate(src)
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    proc = _import(src, out_dir / "back.h5", env)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1, proc.stderr
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith("error: ") and words in lines[0], lines[0]
    assert list(out_dir.iterdir()) == []  # no dataset, no temporary copy
    assert not marker.exists(), "gs was started"


@pytest.mark.parametrize("frame", [EPS, png_claiming(100_000, 100_000)], ids=["eps", "png"])
def test_a_failed_import_leaves_an_existing_destination_as_it_was(
    tmp_path: Path, fake_gs: tuple[dict[str, str], Path], frame: bytes
) -> None:
    env, marker = fake_gs
    good = build(tmp_path / "good" / "other" / "frames-v0")
    out = tmp_path / "out" / "back.h5"
    assert _import(good, out, env).returncode == 0
    before = {p.name for p in out.parent.iterdir()}, _tree(out)
    bad = build(tmp_path / "bad" / "other" / "frames-v0")
    set_frame(bad, 1, 2, frame)
    proc = _import(bad, out, env, "--force")
    assert proc.returncode == 1 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert ({p.name for p in out.parent.iterdir()}, _tree(out)) == before
    assert not marker.exists()
