"""``.ci/structure.py``: circles, late imports and task-name branches, on a made-up package."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / ".ci" / "structure.py"


def test_structure_of_a_small_package(tmp_path: Path) -> None:
    files = {
        "demokit/__init__.py": "",
        "demokit/a/__init__.py": "",
        "demokit/a/one.py": "from demokit.b import two\n",
        "demokit/b/__init__.py": "",
        "demokit/b/two.py": (
            "def f():\n"
            "    # late: one imports two at the top\n"
            "    from demokit.a import one\n"
            "    return one\n"
        ),
        "demokit/b/three.py": (
            "from typing import TYPE_CHECKING\n"
            "if TYPE_CHECKING:\n"
            "    from demokit.a import one\n"
            "def g(task):\n"
            "    from demokit.b import two\n"
            "    return task == 'hopper-rr'\n"
        ),
        "demokit/envs/__init__.py": "KNOWN = {'hopper-rr': 1}\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    out = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path)], capture_output=True, text=True, check=True
    )
    report = json.loads(out.stdout)
    assert report["file_circles"] == [["demokit.a.one", "demokit.b.two"]]
    assert report["folder_circles"] == [["a", "b"]]
    assert report["imports"] == {
        "internal": 4,
        "inside_functions": 2,
        "inside_functions_without_a_comment": 1,
    }
    assert report["task_name_modules"] == {"count": 1, "places": {"demokit/b/three.py": 1}}


def test_task_branches_hidden_behind_schemes_and_constants_are_counted(tmp_path: Path) -> None:
    files = {
        "demokit/__init__.py": "",
        "demokit/views.py": (
            "WORDS = {'mountaincar': 'flag', 'hopper': 'fell'}\n"
            "def view(scheme):\n"
            "    return 1 if scheme == 'hopper' else 2\n"
        ),
        "demokit/keys.py": "def f(keymap):\n    return keymap.scheme == 'pinball'\n",
        "demokit/algos.py": (
            "from demokit.envs import PINBALL\n"
            "TABLE = {PINBALL.id: 'rollout'}\n"
            "def g(spec):\n"
            "    return spec is PINBALL\n"
        ),
        "demokit/games.py": "def h(game):\n    return game == 'pinball'\n",  # not a scheme
        "demokit/paper.py": "EPISODES = {'hopper-rr': 3835}\n",
        "demokit/envs/__init__.py": "PINBALL = None\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    out = subprocess.run(
        [sys.executable, str(SCRIPT), str(tmp_path)], capture_output=True, text=True, check=True
    )
    assert json.loads(out.stdout)["task_name_modules"] == {
        "count": 3,
        "places": {"demokit/algos.py": 2, "demokit/keys.py": 1, "demokit/views.py": 2},
    }
