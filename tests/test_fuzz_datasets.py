"""Malformed datasets through every command that reads one: one line, status 1, nothing changed.

Small valid datasets of both backends are recorded once (Mountain Car-RR, and a
Video Pinball-RR one imported from a tiny Atari Grand Challenge release for
``import-agc``); each case copies one, applies one malformation, and runs
commands through the CLI's ``main()`` in this process, with the output of the
process (file descriptors 1 and 2) captured. In-process runs are equivalent to
the console script for what is checked here: ``main()`` turns every error it
means to report into one line and status 1, so an exception that escapes it is
exactly what a user would see as a traceback. Each run must:

- end with status 1 (a crash or a success is a failure);
- leave no ``Traceback`` in the output, and end stderr with one ``error: ...``
  line (``verify`` may instead report its findings on stdout);
- change nothing on disk: the names and bytes of every file of the dataset's
  folder are the same before and after. ``verify --repair`` may rebuild what it
  finds damaged, so it must only end with status 0 or 1 and no traceback;
  ``record`` appending must refuse without writing.

The full cross product of cases and commands would take minutes, so each case
class runs a subset: the JSON and path cases (the ones that reached every
command in the issue) run every command; the metadata and index-row field
cases run the commands that read the index (``stats``, ``verify``, ``verify
--repair``, ``fit``, ``record``, ``browse``); the hdf5 structure cases run the
readers, ``record`` and ``verify --repair``; ``import-agc`` runs on the
Pinball datasets with the index cases. ``replay`` needs a window and is left
out (``video`` draws the same episodes headless).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import struct
import traceback
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from demokit.cli import main

h5py = pytest.importorskip("h5py")
PIL = pytest.importorskip("PIL.Image")

#: A nesting depth far past what the JSON parser can take.
DEEP = 100_000

# --- the valid datasets ------------------------------------------------------------


@dataclass(frozen=True)
class Bases:
    """The valid datasets and inputs every case starts from (made once per session)."""

    mc: dict[str, Path]  # backend -> Mountain Car-RR dataset
    pinball: dict[str, Path]  # backend -> Video Pinball-RR dataset imported from `release`
    release: Path  # a tiny AGC release (one trajectory)
    results: Path  # a sweep's results.json (for `report --dataset`)


def _agc_release(root: Path, frames: int = 12) -> Path:
    """An Atari Grand Challenge release of one Video Pinball trajectory of black frames."""
    release = root / "atari_v2_release"
    (release / "trajectories" / "pinball").mkdir(parents=True)
    lines = ["db traj id : 1000", "frame,reward,score,terminal,action"]
    lines += [f"{i},0,0,{int(i == frames - 1)},0" for i in range(frames)]
    (release / "trajectories" / "pinball" / "0.txt").write_text("\n".join(lines) + "\n")
    screens = release / "screens" / "pinball" / "0"
    screens.mkdir(parents=True)
    black = PIL.fromarray(np.zeros((210, 160, 3), np.uint8))
    for i in range(frames):
        black.save(screens / f"{i}.png")
    return release


def _ok(argv: list[str]) -> None:
    code = main(argv)
    assert code == 0, argv


@pytest.fixture(scope="module")
def bases(tmp_path_factory: pytest.TempPathFactory) -> Bases:
    root = tmp_path_factory.mktemp("fuzz-bases")
    mc = {"mcap": root / "mc", "hdf5": root / "mc.h5"}
    for out in mc.values():
        _ok(["record", "mountaincar-rr", "--agent", "scripted", "--episodes", "2",
             "--max-steps", "20", "--out", str(out)])  # fmt: skip
    release = _agc_release(root / "agc")
    pinball = {"mcap": root / "pb", "hdf5": root / "pb.h5"}
    for out in pinball.values():
        _ok(["import-agc", str(release), "--out", str(out), "--workers", "1"])
    sweep = root / "sweep"
    _ok(["sweep", str(mc["mcap"]), "--q", "1", "--seeds", "1", "--baseline", "none",
         "--episodes", "1", "--fit-steps", "1", "--workers", "1", "--out", str(sweep),
         "--device", "cpu"])  # fmt: skip
    return Bases(mc, pinball, release, sweep / "results.json")


# --- malformations ------------------------------------------------------------------

Malform = Callable[[Path], None]


def _deep_json() -> str:
    return "[" * DEEP + "]" * DEEP


def _mcap_rows(ds: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in (ds / "index.jsonl").read_text().splitlines()]


def _mcap_first_row(text: str | bytes) -> Malform:
    """Replace the first line of an mcap index with ``text``."""

    def apply(ds: Path) -> None:
        lines = (ds / "index.jsonl").read_bytes().split(b"\n")
        lines[0] = text if isinstance(text, bytes) else text.encode()
        (ds / "index.jsonl").write_bytes(b"\n".join(lines))

    return apply


def _hdf5_first_row(text: str) -> Malform:
    """Replace the first ``/index/info`` entry of an hdf5 dataset with ``text``."""

    def apply(ds: Path) -> None:
        with h5py.File(ds, "r+") as f:
            f["index/info"][0] = text.encode("utf-8", "surrogatepass")

    return apply


def _first_row(backend: str, change: Callable[[dict[str, Any]], str]) -> Malform:
    """The first index row of either backend, rewritten by ``change`` (returns its JSON)."""

    def apply(ds: Path) -> None:
        if backend == "mcap":
            row = _mcap_rows(ds)[0]
            _mcap_first_row(change(row))(ds)
        else:
            with h5py.File(ds, "r") as f:
                row = json.loads(f["index/info"].asstr()[0])
            _hdf5_first_row(change(row))(ds)

    return apply


def _field(where: str, key: str, value: Any, raw: str | None = None) -> Callable[[dict], str]:
    """Set ``row[key]`` (``where="row"``) or ``row["metadata"][key]``; ``raw`` is JSON text."""
    marker = "__FUZZ__"

    def change(row: dict[str, Any]) -> str:
        target = row if where == "row" else row["metadata"]
        target[key] = marker if raw is not None else value
        text = json.dumps(row)
        return text.replace(json.dumps(marker), raw) if raw is not None else text

    return change


def _manifest(text: str) -> Malform:
    def apply(ds: Path) -> None:
        (ds / "manifest.json").write_text(text)

    return apply


def _manifest_field(key: str, value: Any) -> Malform:
    def apply(ds: Path) -> None:
        data = json.loads((ds / "manifest.json").read_text())
        data[key] = value
        (ds / "manifest.json").write_text(json.dumps(data))

    return apply


def _h5_attr(name: str, value: Any) -> Malform:
    """Set (or, with ``None``, delete) a root attribute of an hdf5 dataset."""

    def apply(ds: Path) -> None:
        with h5py.File(ds, "r+") as f:
            if value is None:
                del f.attrs[name]
            else:
                f.attrs[name] = value

    return apply


def _h5_array(name: str, how: str) -> Malform:
    """Drop an ``/index`` array, cut it short, or store it with the wrong type."""

    def apply(ds: Path) -> None:
        with h5py.File(ds, "r+") as f:
            path = f"index/{name}"
            data = f[path][()]
            del f[path]
            if how == "short":
                f.create_dataset(path, data=data[:-1], maxshape=(None,), chunks=True)
            elif how == "type":
                f.create_dataset(path, data=np.full(len(data), 7.5), maxshape=(None,), chunks=True)

    return apply


def _journal_start(payload: bytes) -> Malform:
    """A journal segment whose first frame is a start frame (CRC right) holding ``payload``."""

    def apply(ds: Path) -> None:
        folder = ds.with_name(ds.name + ".journal")
        folder.mkdir(exist_ok=True)
        frame = struct.pack("<BII", 1, len(payload), zlib.crc32(payload)) + payload
        (folder / "000001.jrnl").write_bytes(b"DKJRNL2\n" + frame)

    return apply


def _traversal(backend: str) -> Malform:
    """An index row whose location leads out of the dataset, to a file beside it."""

    def apply(ds: Path) -> None:
        (ds.parent / "victim.txt").write_text("not demokit's")
        _first_row(backend, _field("row", "location", "../../victim.txt"))(ds)

    return apply


# --- commands -----------------------------------------------------------------------


def _argv(command: str, ds: Path, out: Path, bases: Bases) -> list[str]:
    d, o = str(ds), out
    other = o / ("conv" if ds.suffix == ".h5" else "conv.h5")
    same = o / ("rel.h5" if ds.suffix == ".h5" else "rel")
    return {
        "stats": ["stats", d],
        "verify": ["verify", d],
        "repair": ["verify", "--repair", d],
        "browse": ["browse", d, "--out", str(o / "site"), "--previews", "1"],
        "video": ["video", d, "--episode", "ep-000000", "--out", str(o / "v.gif"), "--scale",
                  "0.25"],
        "fit": ["fit", d, "--q", "1", "--steps", "1", "--out", str(o / "pol"), "--device", "cpu",
                "--threads", "1"],
        "convert": ["convert", d, str(other)],
        "relabel": ["relabel", d, "--out", str(same)],
        "record": ["record", "mountaincar-rr", "--agent", "scripted", "--episodes", "1",
                   "--max-steps", "5", "--seed", "7", "--out", d],
        "import-agc": ["import-agc", str(bases.release), "--out", d, "--workers", "1"],
        "sweep": ["sweep", d, "--q", "1", "--seeds", "1", "--baseline", "none", "--episodes",
                  "1", "--fit-steps", "1", "--workers", "1", "--out", str(o / "sw"),
                  "--device", "cpu"],
        "report": ["report", str(bases.results), "--dataset", d, "--out", str(o / "report")],
    }[command]  # fmt: skip


#: Every command that reads a Mountain Car dataset.
ALL = ("stats", "verify", "repair", "browse", "video", "fit", "convert", "relabel", "record",
       "sweep", "report")  # fmt: skip
#: The commands that read the index (the metadata and field cases).
INDEX = ("stats", "verify", "repair", "fit", "record", "browse")
#: The hdf5 structure cases.
STRUCTURE = ("stats", "verify", "repair", "fit", "record", "convert")
#: On the Pinball datasets.
AGC = ("import-agc", "stats")


@dataclass(frozen=True)
class Case:
    name: str
    backend: str
    malform: Malform
    commands: tuple[str, ...]
    pinball: bool = False
    #: A damaged journal segment holds no finished episode: readers read the dataset
    #: without it (status 0, nothing changed), verify reports it (status 1), and the
    #: next writer sets it aside as ``*.broken`` (its bytes kept) and goes on.
    leftover: bool = False


def _field_cases() -> list[tuple[str, str, str, Any, str | None]]:
    """(name, where, key, value, raw JSON): the metadata and index-row fields to break."""
    return [
        ("task_kwargs-7", "metadata", "task_kwargs", 7, None),
        ("keymap-7", "metadata", "keymap", 7, None),
        ("key_order-7", "metadata", "keymap", {"key_order": 7}, None),
        ("target_fps-fast", "metadata", "target_fps", "fast", None),
        ("achieved_fps-nan", "metadata", "achieved_fps", None, "NaN"),
        ("task_id-nul", "metadata", "task_id", "demokit/MountainCarRR-v0\x00", None),
        ("task_id-7", "metadata", "task_id", 7, None),
        ("episode_id-7", "metadata", "episode_id", 7, None),
        ("episode_id-nul", "metadata", "episode_id", "ep-000000\x00", None),
        ("episode_id-surrogate", "metadata", "episode_id", None, '"ep-\\ud800"'),
        ("seed-negative", "metadata", "seed", -1, None),
        ("seed-huge", "metadata", "seed", 10**30, None),
        ("seed-text", "metadata", "seed", "abc", None),
        ("start_time-text", "metadata", "start_time", "abc", None),
        ("start_time-inf", "metadata", "start_time", None, "Infinity"),
        ("operator-7", "metadata", "operator", 7, None),
        ("status-list", "metadata", "status", ["complete"], None),
        ("versions-7", "metadata", "versions", 7, None),
        ("versions-value-7", "metadata", "versions", {"demokit": 7}, None),
        ("extra-7", "metadata", "extra", 7, None),
        ("skill-text", "metadata", "extra", {"skill": "abc"}, None),
        ("metadata-7", "row", "metadata", 7, None),
        ("length-1e20", "row", "length", 1e20, None),
        ("length-int-1e20", "row", "length", 10**20, None),
        ("length-negative", "row", "length", -3, None),
        ("length-bool", "row", "length", True, None),
        ("proxy_return-text", "row", "proxy_return", "abc", None),
        ("true_return-huge-int", "row", "true_return", None, "1" + "0" * 400),
        ("checksum-7", "row", "checksum", 7, None),
        ("checksum-short", "row", "checksum", "ab", None),
        ("location-7", "row", "location", 7, None),
        ("location-nul", "row", "location", "ep-000000.mcap\x00", None),
    ]


def _cases() -> list[Any]:
    cases: list[Case] = []
    for backend in ("mcap", "hdf5"):
        b = backend
        first = _mcap_first_row if b == "mcap" else _hdf5_first_row
        if b == "mcap":  # (an hdf5 row's location names no file: nothing to lead out)
            cases += [
                Case(f"{b}-location-outside", b, _traversal(b), ALL),
                Case(f"{b}-agc-location-outside", b, _traversal(b), AGC, pinball=True),
            ]
        cases += [
            Case(f"{b}-index-deep", b, first('{"metadata": ' + _deep_json() + "}"), ALL),
            Case(f"{b}-agc-index-deep", b, first(_deep_json()), AGC, pinball=True),
            Case(
                f"{b}-agc-task_kwargs-7",
                b,
                _first_row(b, _field("metadata", "task_kwargs", 7)),
                AGC,
                pinball=True,
            ),
        ]
        for name, where, key, value, raw in _field_cases():
            cases.append(
                Case(f"{b}-{name}", b, _first_row(b, _field(where, key, value, raw)), INDEX)
            )
    cases += [
        Case("mcap-manifest-deep", "mcap", _manifest('{"format": ' + _deep_json() + "}"), ALL),
        Case("mcap-manifest-list", "mcap", _manifest("[]"), INDEX),
        Case("mcap-manifest-task_id-7", "mcap", _manifest_field("task_id", 7), INDEX),
        Case(
            "mcap-manifest-task_id-nul",
            "mcap",
            _manifest_field("task_id", "demokit/MountainCarRR-v0\x00"),
            INDEX,
        ),
        Case("mcap-manifest-schema-list", "mcap", _manifest_field("schema_version", []), INDEX),
        Case("mcap-manifest-created-text", "mcap", _manifest_field("created", "x"), INDEX),
        Case("mcap-index-not-utf8", "mcap", _mcap_first_row(b'{"metadata": "\xff"}'), ALL),
        Case(
            "mcap-index-not-utf8-agc", "mcap", _mcap_first_row(b'{"x": "\xff"}'), AGC, pinball=True
        ),
        Case("hdf5-layout-deep", "hdf5", _h5_attr("layout", _deep_json()), ALL),
        Case("hdf5-layout-list", "hdf5", _h5_attr("layout", "[]"), STRUCTURE),
        Case("hdf5-layout-obs-7", "hdf5", _h5_attr("layout", '{"observations": 7}'), STRUCTURE),
        Case("hdf5-layout-missing", "hdf5", _h5_attr("layout", None), STRUCTURE),
        Case("hdf5-attr-task_id-7", "hdf5", _h5_attr("task_id", 7), STRUCTURE),
        Case("hdf5-journal-start-object", "hdf5", _journal_start(b"{}"), STRUCTURE, leftover=True),
        Case("hdf5-journal-start-list", "hdf5", _journal_start(b"[]"), STRUCTURE, leftover=True),
        Case(
            "hdf5-journal-start-metadata-7",
            "hdf5",
            _journal_start(b'{"metadata": 7}'),
            STRUCTURE,
            leftover=True,
        ),
    ]
    for name in ("episode_id", "step_offset", "info"):
        for how in ("missing", "short", "type"):
            cases.append(Case(f"hdf5-{name}-{how}", "hdf5", _h5_array(name, how), STRUCTURE))
    return [
        pytest.param(case, command, id=f"{case.name}-{command}")
        for case in cases
        for command in case.commands
    ]


# --- the check ----------------------------------------------------------------------


def _tree(folder: Path) -> dict[str, str]:
    """Every file under ``folder``: its relative name and the SHA-256 of its bytes."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if p.is_file() and not p.is_symlink():
            out[p.relative_to(folder).as_posix()] = hashlib.sha256(p.read_bytes()).hexdigest()
        elif not p.is_dir():
            out[p.relative_to(folder).as_posix()] = "other"
    return out


def _run(argv: list[str], capfd: pytest.CaptureFixture[str]) -> tuple[Any, str, str]:
    """``main(argv)``: its status (or ``"crash"``), stdout and stderr (a traceback added)."""
    capfd.readouterr()
    try:
        code: Any = main(argv)
    except SystemExit as exc:
        code = exc.code
    except BaseException:
        code = "crash"
        tb = traceback.format_exc()
    else:
        tb = ""
    out, err = capfd.readouterr()
    return code, out, err + tb


@pytest.mark.slow
@pytest.mark.parametrize(("case", "command"), _cases())
def test_a_malformed_dataset_gives_one_line_and_changes_nothing(
    case: Case, command: str, bases: Bases, tmp_path: Path, capfd: pytest.CaptureFixture[str]
) -> None:
    base = (bases.pinball if case.pinball else bases.mc)[case.backend]
    work = tmp_path / "work"
    work.mkdir()
    ds = work / base.name
    if base.is_dir():
        shutil.copytree(base, ds)
    else:
        shutil.copy2(base, ds)
    case.malform(ds)
    out = tmp_path / "out"
    out.mkdir()
    before = _tree(work)
    code, stdout, stderr = _run(_argv(command, ds, out, bases), capfd)
    lines = [line for line in stderr.splitlines() if line.strip()]
    last = lines[-1] if lines else ""
    seen = (
        f"status {code}: {last[:300]}\n--- stdout\n{stdout[-2000:]}\n--- stderr\n{stderr[-4000:]}"
    )
    assert "Traceback" not in stdout + stderr, seen
    if command == "repair":
        assert code in (0, 1), seen
        if code == 1 and lines:
            assert lines[-1].startswith("error: "), seen
        return
    if case.leftover and command != "verify" and code == 0:
        after = _tree(work)
        if command == "record":  # it appended, and set the segment aside with its bytes
            segments = {v for k, v in before.items() if k.endswith(".jrnl")}
            assert segments <= set(after.values()), seen
        else:
            assert after == before, seen
        return
    assert code == 1, seen
    if command == "verify" and not lines:
        assert stdout.strip(), seen  # its report of what it found
    else:
        assert lines and lines[-1].startswith("error: "), seen
        assert sum(line.startswith("error: ") for line in lines) == 1, seen
    assert _tree(work) == before, seen
