"""A ``convert`` or ``relabel`` run to be killed at a chosen moment.

Run as ``python -m tests.datasets.kill_copy COMMAND SRC DST MOMENT`` with COMMAND
``convert`` or ``relabel`` and MOMENT ``copying`` (after the first episode is
written) or ``swapping`` (the old DST moved aside, the copy not yet in its place).
Prints ``ready`` (flushed) at that moment, then waits to be killed.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from demokit.datasets.tools.convert import ConvertConfig, convert
from demokit.datasets.tools.relabel import RelabelConfig, relabel
from tests.processes import kill_when_ready

ROOT = Path(__file__).resolve().parents[2]


def run_and_kill(command: str, src: Path, dst: Path, moment: str) -> None:
    """Start this script, wait for its ``ready`` and SIGKILL it."""
    kill_when_ready("tests.datasets.kill_copy", [command, str(src), str(dst), moment])


def _wait() -> None:
    print("ready", flush=True)
    while True:
        time.sleep(60)


def main() -> None:
    command, src, dst, moment = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3]), sys.argv[4]
    progress = (lambda done, total: _wait()) if moment == "copying" else None
    if moment == "swapping":
        replace = os.replace

        def stopping_replace(a: object, b: object) -> None:
            if Path(str(b)) == dst and Path(str(a)).parent == dst.parent:  # the copy in place
                _wait()
            replace(a, b)  # type: ignore[arg-type]

        os.replace = stopping_replace  # type: ignore[assignment]
    if command == "convert":
        convert(ConvertConfig(src, dst, force=True), progress=progress)
    else:
        relabel(RelabelConfig(src, dst, force=True), progress=progress)


if __name__ == "__main__":
    main()
