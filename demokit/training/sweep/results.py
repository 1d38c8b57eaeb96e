"""A sweep's results table: ``results.csv`` and ``results.json``, one row per cell."""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from demokit._atomic import to_jsonable, write_atomic
from demokit._safe import parse_json_object
from demokit.errors import ConfigError, DatasetError
from demokit.training.sweep.cells import COLUMNS, unfinite

if TYPE_CHECKING:
    from demokit.training.sweep.config import SweepConfig


@dataclass(frozen=True)
class SweepResult:
    """The outcome of a sweep.

    Attributes:
        rows: One row per cell (see :data:`~demokit.training.sweep.cells.COLUMNS`),
            in grid order.
        csv_path: The results table as CSV.
        json_path: The results table and the sweep settings as JSON.
        computed: Ids of the cells computed in this run.
        reused: Ids of the cells read back from an earlier run.
        seconds: Wall-clock time of this run.
        task_id: The dataset's task.
    """

    rows: tuple[dict[str, Any], ...]
    csv_path: Path
    json_path: Path
    computed: tuple[str, ...]
    reused: tuple[str, ...]
    seconds: float
    task_id: str = ""


def write_results(
    config: SweepConfig,
    task_id: str,
    fingerprint: str,
    rows: Sequence[Mapping[str, Any]],
    device: str | None = None,
) -> tuple[Path, Path]:
    """Write ``results.csv`` and ``results.json`` into ``config.out`` (atomically).

    ``device`` is the device ``config.device`` resolved to (``auto``: the GPU or the
    CPU); ``None`` when not known.
    """
    csv_path = config.out / "results.csv"
    json_path = config.out / "results.json"
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(COLUMNS), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: "" if r.get(k) is None else r.get(k) for k in COLUMNS})
    write_atomic(csv_path, buf.getvalue())
    data = {
        "task_id": task_id,
        "dataset": str(config.dataset.resolve()),
        "dataset_fingerprint": fingerprint,
        "config": config.to_dict(),
        "device": device,
        "columns": list(COLUMNS),
        "rows": [dict(r) for r in rows],
    }
    write_atomic(json_path, json.dumps(to_jsonable(data), indent=1, sort_keys=False) + "\n")
    return csv_path, json_path


def load_results(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a sweep's ``results.json`` (or the sweep folder holding it).

    Raises:
        ConfigError: When there is no readable results file there.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "results.json"
    if not p.is_file():
        raise ConfigError(
            f"Expected a sweep results file (results.json or its folder), got {str(path)!r}; "
            "run demokit sweep first"
        )
    try:
        data = parse_json_object(p.read_bytes(), str(p))
        data["rows"] = [unfinite(r) for r in data["rows"]]
    except (OSError, DatasetError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise ConfigError(
            f"Expected a sweep results.json, got unreadable {str(p)!r}: {exc}"
        ) from None
    data["path"] = str(p)
    return data


__all__ = ["SweepResult", "load_results", "write_results"]
