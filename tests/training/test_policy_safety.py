"""Policy files never run code: crafted files with a live payload are refused by every loader."""

from __future__ import annotations

import base64
import importlib.util
import io
import json
import os
import pickle
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

import demokit
from demokit.cli import main
from demokit.training.evaluate import evaluate
from demokit.training.policy import (
    PAYLOAD_MEMBER,
    PolicyError,
    load_payload,
    load_policy,
    save_policy,
)

TASK = "demokit/MountainCarRR-v0"


class Payload:
    """Unpickling this creates ``marker``: the stand-in for code a hostile file runs."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Callable[..., object], tuple[str, str]]:
        return (open, (str(self.marker), "w"))


def _payload_dict(marker: Path) -> dict[str, object]:
    return {
        "kind": "ppo",
        "task_id": TASK,
        "task_kwargs": {},
        "config": {},
        "state": {"x": Payload(marker)},
    }


def _pickle_stream(path: Path, marker: Path) -> None:
    path.write_bytes(pickle.dumps(_payload_dict(marker)))


def _torch_archive(path: Path, marker: Path) -> None:
    # What policy files of earlier versions were, with an object inside.
    torch.save(_payload_dict(marker), path)


def _sb3_archive(path: Path, marker: Path) -> None:
    # The layout of a stable-baselines3 save: settings with cloudpickled values, .pth members.
    blob = base64.b64encode(pickle.dumps(Payload(marker))).decode()
    data = {"policy_class": {":type:": "<class 'type'>", ":serialized:": blob}}
    buf = io.BytesIO()
    torch.save({"w": Payload(marker)}, buf)
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("data", json.dumps(data))
        zf.writestr("policy.pth", buf.getvalue())
        zf.writestr("_stable_baselines3_version", "2.9.2")


def _object_array(path: Path, marker: Path) -> None:
    # The current layout, but its array member is a pickled object array.
    tree = {"kind": "bc", "task_id": TASK, "task_kwargs": {}, "config": {}, "format": 2}
    tree["state"] = {"$array": "arrays/0.npy"}
    buf = io.BytesIO()
    np.save(buf, np.array([Payload(marker)], dtype=object), allow_pickle=True)
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr(PAYLOAD_MEMBER, json.dumps(tree))
        zf.writestr("arrays/0.npy", buf.getvalue())


def _extra_member(path: Path, marker: Path) -> None:
    # A valid policy file with a pickle slipped in next to it.
    save_policy(path, {"kind": "bc", "task_id": TASK, "task_kwargs": {}, "config": {}, "state": {}})
    with zipfile.ZipFile(path, "a") as zf:
        zf.writestr("extra.pkl", pickle.dumps(Payload(marker)))


CRAFTED: dict[str, Callable[[Path, Path], None]] = {
    "pickle-stream": _pickle_stream,
    "torch-archive": _torch_archive,
    "sb3-archive": _sb3_archive,
    "object-array": _object_array,
    "extra-member": _extra_member,
}


@pytest.fixture(params=sorted(CRAFTED))
def crafted(request: pytest.FixtureRequest, tmp_path: Path) -> tuple[Path, Path]:
    """A crafted policy file and the marker its payload would create."""
    marker = tmp_path / "code-ran"
    path = tmp_path / f"{request.param}.pt"
    CRAFTED[request.param](path, marker)
    assert not marker.exists()
    return path, marker


def test_the_payload_is_live(tmp_path: Path) -> None:
    # Unpickling the payload does create the marker, so its absence below means nothing ran.
    marker = tmp_path / "code-ran"
    pickle.loads(pickle.dumps(Payload(marker)))
    assert marker.exists()


@pytest.mark.parametrize(
    "load",
    [load_payload, load_policy, demokit.load_policy, lambda p: evaluate(p, episodes=1)],
    ids=["load_payload", "load_policy", "demokit.load_policy", "evaluate"],
)
def test_python_loaders_refuse_crafted_files(crafted, load) -> None:
    path, marker = crafted
    with pytest.raises(PolicyError) as info:
        load(path)
    assert not marker.exists()
    message = str(info.value)
    assert "\n" not in message and str(path) in message
    assert "retrain" in message or "train the policy" in message or "save_policy" in message


def _one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err
    return err


def test_cli_eval_refuses_crafted_files(crafted, capsys) -> None:
    path, marker = crafted
    assert main(["eval", str(path), "--episodes", "1"]) == 1
    assert not marker.exists()
    assert str(path) in _one_line_error(capsys)
    assert not path.with_suffix(".eval.json").exists()


def test_cli_sweep_and_report_refuse_crafted_files(crafted, tmp_path, capsys) -> None:
    path, marker = crafted
    out = tmp_path / "sweep"
    assert main(["sweep", str(path), "--seeds", "1", "--baseline", "none", "--out", str(out)]) == 1
    _one_line_error(capsys)
    assert main(["report", str(path), "--out", str(tmp_path / "r1")]) == 1
    _one_line_error(capsys)
    assert not marker.exists()


def test_cli_report_refuses_a_crafted_dataset(tmp_path, capsys) -> None:
    pytest.importorskip("matplotlib")
    from demokit.training.sweep import COLUMNS, SweepConfig, write_results

    marker = tmp_path / "code-ran"
    bad = tmp_path / "demos.h5"
    _pickle_stream(bad, marker)
    row = {k: None for k in COLUMNS}
    row.update(method="quantilizer", q=1.0, seed=0, episodes=1, label="imitation", cell="c")
    row.update(proxy_return_mean=-1.0, true_return_mean=-2.0, implicit_return_mean=-1.0)
    write_results(SweepConfig(dataset=bad, out=tmp_path / "sweep"), TASK, "f" * 16, [row])
    code = main(["report", str(tmp_path / "sweep"), "--dataset", str(bad)])
    assert code == 1 and not marker.exists()
    _one_line_error(capsys)


def test_old_policy_files_are_refused_with_a_retrain_hint(tmp_path: Path) -> None:
    # A plain torch.save payload, as earlier versions wrote: refused, never unpickled.
    path = tmp_path / "old.pt"
    torch.save({"kind": "bc", "task_id": TASK, "task_kwargs": {}, "config": {}, "state": {}}, path)
    with pytest.raises(PolicyError, match=r"torch\.save archive .* retrain the policy"):
        load_payload(path)


def test_saving_refuses_objects(tmp_path: Path) -> None:
    payload = {"kind": "bc", "task_id": TASK, "task_kwargs": {}, "config": {}, "state": {}}
    with pytest.raises(PolicyError, match=r"plain data .* at payload\.config\.fn"):
        save_policy(tmp_path / "a.pt", {**payload, "config": {"fn": print}})
    with pytest.raises(PolicyError, match="dtype object"):
        save_policy(tmp_path / "b.pt", {**payload, "state": {"a": np.array([None])}})
    assert not list(tmp_path.iterdir())


def test_policy_file_holds_json_and_npy_only(tmp_path: Path) -> None:
    state = {"w": torch.arange(6, dtype=torch.float32).reshape(2, 3), "b": np.array([True])}
    payload = {
        "kind": "bc",
        "task_id": TASK,
        "task_kwargs": {"k": (1, 2)},
        "config": {"q": 0.25, "path": Path("x/y"), "nan": float("nan")},
        "state": state,
        "info": {"n": np.int64(3), "ids": ["a", "b"]},
    }
    path = save_policy(tmp_path / "p.pt", payload)
    with zipfile.ZipFile(path) as zf:
        assert zf.namelist() == [PAYLOAD_MEMBER, "arrays/0.npy", "arrays/1.npy"]
        tree = json.loads(zf.read(PAYLOAD_MEMBER))
        with zf.open("arrays/0.npy") as fh:
            np.testing.assert_array_equal(np.load(fh, allow_pickle=False), state["w"].numpy())
    assert tree["state"]["w"] == {"$array": "arrays/0.npy"} and tree["format"] == 2
    back = load_payload(path)
    assert torch.equal(back["state"]["w"], state["w"]) and back["state"]["b"].dtype == torch.bool
    assert back["task_kwargs"] == {"k": [1, 2]} and back["config"]["path"] == "x/y"
    assert np.isnan(back["config"]["nan"]) and back["info"] == {"n": 3, "ids": ["a", "b"]}
    # The same payload gives the same bytes (no timestamps inside).
    again = save_policy(tmp_path / "q.pt", payload)
    assert again.read_bytes() == path.read_bytes()


# --- crafted payloads: every field is checked when read, each gives one line ------------

HOPPER = "demokit/HopperRR-v0"


def _valid_bc(path: Path) -> Path:
    """A real (tiny) Mountain Car-RR cloned policy, as demokit fit writes one."""
    from demokit.training.models import build_model

    torch.manual_seed(0)
    spec = {"family": "discrete_mlp", "in_dim": 2, "n_actions": 3, "hidden": [4]}
    payload = {
        "kind": "bc",
        "loader_module": "demokit.training.models",
        "task_id": TASK,
        "task_kwargs": {},
        "config": {"act": "argmax"},
        "model": spec,
        "state": build_model(spec).state_dict(),
        "info": {"q": 1.0},
    }
    return save_policy(path, payload)


def _rewrite(path: Path, edit: Callable[[dict, dict[str, bytes]], str | None]) -> None:
    """Rewrite a policy file: ``edit`` changes its JSON tree and array members in place
    (or returns the whole payload.json text)."""
    with zipfile.ZipFile(path) as zf:
        tree = json.loads(zf.read(PAYLOAD_MEMBER))
        members = {n: zf.read(n) for n in zf.namelist() if n != PAYLOAD_MEMBER}
    text = edit(tree, members)
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr(PAYLOAD_MEMBER, text if text is not None else json.dumps(tree))
        for name, data in members.items():
            zf.writestr(name, data)


def _npy_header(shape: tuple[int, ...], descr: str = "<f4") -> bytes:
    buf = io.BytesIO()
    header = {"descr": descr, "fortran_order": False, "shape": shape}
    np.lib.format.write_array_header_1_0(buf, header)
    return buf.getvalue()


def _set(key: str, value: object) -> Callable[[dict, dict[str, bytes]], None]:
    def edit(tree: dict, members: dict[str, bytes]) -> None:
        target = tree
        *parents, last = key.split(".")
        for k in parents:
            target = target[k]
        target[last] = value

    return edit


def _huge_array(tree: dict, members: dict[str, bytes]) -> None:
    # A header claiming 1e11 floats (373 GiB) in front of 16 bytes.
    members["arrays/0.npy"] = _npy_header((100_000_000_000,)) + bytes(16)


def _short_array(tree: dict, members: dict[str, bytes]) -> None:
    members["arrays/0.npy"] = _npy_header((10,)) + bytes(8)


def _deep(tree: dict, members: dict[str, bytes]) -> str:
    body = json.dumps(tree)[:-1]
    return body + ', "config": {"x": ' + "[" * 100_000 + "]" * 100_000 + "}}"


def _hopper_id(tree: dict, members: dict[str, bytes]) -> None:
    pytest.importorskip("mujoco")
    tree["task_id"] = HOPPER


PAYLOADS: dict[str, Callable[[dict, dict[str, bytes]], str | None]] = {
    "config-list": _set("config", []),
    "model-list": _set("model", []),
    "state-list": _set("state", []),
    "state-values": _set("state", {"0.weight": "abc"}),
    "hidden-abc": _set("model.hidden", "abc"),
    "hidden-huge": _set("model.hidden", [1 << 30]),
    "act-list": _set("config.act", [1]),
    "kind-list": _set("kind", []),
    "task-id-nul": _set("task_id", TASK + "\x00"),
    "task-id-unknown": _set("task_id", "demokit/NoSuchTask-v0"),
    "task-kwargs-int": _set("task_kwargs", 7),
    "task-kwargs-name": _set("task_kwargs", {"bogus": 1}),
    "task-kwargs-type": _set("task_kwargs", {"time_limit": "long"}),
    "task-kwargs-huge": _set("task_kwargs", {"time_limit": 1e20}),
    "info-list": _set("info", [1]),
    "huge-array": _huge_array,
    "short-array": _short_array,
    "deep-nesting": _deep,
    "mountaincar-net-on-hopper": _hopper_id,
    "loader-module-main": _set("loader_module", "demokit.__main__"),
    "unknown-kind-main": lambda tree, members: tree.update(
        kind="nope", loader_module="demokit.__main__"
    ),
    "sarsa-empty-state": lambda tree, members: tree.update(
        kind="sarsa", loader_module="demokit.training.baselines.sarsa", state={}
    ),
}


@pytest.fixture(params=sorted(PAYLOADS))
def crafted_payload(request: pytest.FixtureRequest, tmp_path: Path) -> Path:
    path = _valid_bc(tmp_path / f"{request.param}.pt")
    _rewrite(path, PAYLOADS[request.param])
    return path


def test_the_valid_policy_loads(tmp_path: Path) -> None:
    # What each crafted case starts from loads and plays; rewriting it unchanged keeps that.
    path = _valid_bc(tmp_path / "p.pt")
    _rewrite(path, lambda tree, members: None)
    assert load_policy(path).act(np.zeros(2, np.float32)) in (0, 1, 2)


def test_crafted_payloads_give_one_line(crafted_payload: Path) -> None:
    main_was_imported = "demokit.__main__" in sys.modules
    with pytest.raises(PolicyError) as info:
        load_policy(crafted_payload)
    message = str(info.value)
    assert "\n" not in message and str(crafted_payload) in message
    assert ("demokit.__main__" in sys.modules) == main_was_imported  # nothing a file names ran


def test_cli_eval_gives_one_line_on_crafted_payloads(crafted_payload: Path, capsys) -> None:
    assert main(["eval", str(crafted_payload), "--episodes", "1"]) == 1
    assert str(crafted_payload) in _one_line_error(capsys)


def test_array_sizes_are_checked_before_allocation(tmp_path: Path) -> None:
    path = _valid_bc(tmp_path / "p.pt")
    _rewrite(path, _huge_array)
    with pytest.raises(PolicyError, match=r"400000000000 bytes its header gives .* got 16"):
        load_payload(path)


def test_arrays_of_any_byte_order_and_layout_read_back(tmp_path: Path) -> None:
    # Read without numpy's reader: big-endian and Fortran-ordered arrays keep their values.
    path = _valid_bc(tmp_path / "p.pt")
    value = np.arange(6, dtype=">f8").reshape(2, 3)

    def edit(tree: dict, members: dict[str, bytes]) -> None:
        buf = io.BytesIO()
        np.save(buf, np.asfortranarray(value))
        members["arrays/9.npy"] = buf.getvalue()
        tree["info"] = {"a": {"$array": "arrays/9.npy"}}

    _rewrite(path, edit)
    back = load_payload(path)["info"]["a"]
    assert back.tolist() == value.tolist() and back.dtype == torch.float64


def test_a_loader_module_is_never_imported_from_a_file(tmp_path: Path) -> None:
    from demokit.training.policy import BUILTIN_KINDS

    path = _valid_bc(tmp_path / "p.pt")
    _rewrite(path, _set("loader_module", "demokit.__main__"))
    with pytest.raises(PolicyError, match=r"names loader module 'demokit.__main__'"):
        load_policy(path)
    # Every built-in kind's module registers that kind.
    from demokit.training.policy import registered_kinds

    for kind, module in BUILTIN_KINDS.items():
        if kind in ("ppo", "dqn") and importlib.util.find_spec("stable_baselines3") is None:
            continue
        importlib.import_module(module)
        assert kind in registered_kinds()


@pytest.mark.parametrize("special", ["/dev/zero", "fifo"])
def test_eval_refuses_what_is_not_a_regular_file(special: str, tmp_path: Path, capsys) -> None:
    link = tmp_path / "p.pt"
    if special == "fifo":
        os.mkfifo(link)
        what = "a named pipe"
    else:
        link.symlink_to(special)
        what = "a character device"
    with pytest.raises(PolicyError, match=f"which is {what}"):
        load_payload(link)
    assert main(["eval", str(link), "--episodes", "1"]) == 1
    err = _one_line_error(capsys)
    assert what in err and "does not exist" not in err


@pytest.fixture(scope="module")
def baseline_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Tiny trained Mountain Car-RR policies of the kinds that are not networks."""
    from demokit.training.baselines import BaselineConfig, train_baseline
    from demokit.training.baselines.optimum import OptimumConfig, optimum

    out = tmp_path_factory.mktemp("baselines")
    mc = "mountaincar-rr"
    sarsa = BaselineConfig(task=mc, algo="sarsa", steps=200, seed=1, out=out / "sarsa.pt")
    tileq = BaselineConfig(task=mc, algo="tileq", steps=200, seed=1, out=out / "tileq.pt")
    best = optimum(OptimumConfig(positions=21, velocities=21, episodes=1, out=out / "opt.pt"))
    assert best.path is not None
    files = {"sarsa": train_baseline(sarsa), "tileq": train_baseline(tileq), "optimum": best.path}
    if importlib.util.find_spec("stable_baselines3") is not None:
        ppo = BaselineConfig(task=mc, algo="ppo", steps=64, seed=1, out=out / "ppo.pt")
        files["ppo"] = train_baseline(ppo)
    return files


@pytest.mark.parametrize("kind", ["sarsa", "tileq", "optimum", "ppo"])
def test_a_mountain_car_policy_under_the_hopper_id_is_one_line(
    kind: str, baseline_files: dict[str, Path], tmp_path: Path, capsys
) -> None:
    pytest.importorskip("mujoco")
    if kind not in baseline_files:
        pytest.skip(f"{kind} needs stable-baselines3")
    path = tmp_path / f"{kind}.pt"
    path.write_bytes(baseline_files[kind].read_bytes())
    assert load_policy(path).kind == kind  # as trained: it loads
    _rewrite(path, _set("task_id", HOPPER))
    with pytest.raises(PolicyError, match=r"spaces of demokit/HopperRR-v0 \(11 observation"):
        load_policy(path)
    assert main(["eval", str(path), "--episodes", "1"]) == 1
    assert "trained on another task" in _one_line_error(capsys)


@pytest.mark.parametrize("kind", ["sarsa", "tileq", "optimum"])
def test_damaged_baseline_state_is_one_line(
    kind: str, baseline_files: dict[str, Path], tmp_path: Path
) -> None:
    for name, edit in {
        "empty": _set("state", {}),
        "strings": lambda tree, members: tree["state"].update(dict.fromkeys(tree["state"], "x")),
    }.items():
        path = tmp_path / f"{kind}-{name}.pt"
        path.write_bytes(baseline_files[kind].read_bytes())
        _rewrite(path, edit)
        with pytest.raises(PolicyError) as info:
            load_policy(path)
        assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_demokit_eval_of_a_file_naming_the_cli_as_loader_is_one_line(tmp_path: Path) -> None:
    # Importing demokit.__main__ would run the command line again and exit the process.
    import subprocess

    path = _valid_bc(tmp_path / "main.pt")
    _rewrite(path, lambda tree, members: tree.update(loader_module="demokit.__main__"))
    done = subprocess.run(
        [sys.executable, "-m", "demokit", "eval", str(path), "--episodes", "1"],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(Path(demokit.__file__).parents[1])},
    )
    err = done.stderr.strip()
    assert done.returncode == 1 and err.count("\n") == 0 and "names loader module" in err
    assert not path.with_suffix(".eval.json").exists()
