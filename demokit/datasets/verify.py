"""Verify a dataset: checksums, truncated files, interrupted and damaged episodes."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from demokit.datasets.api import Problem, VerifyReport
from demokit.errors import IntegrityError


def verify_dataset(
    path: str | Path, progress: Callable[[int, int], None] | None = None
) -> VerifyReport:
    """Verify the dataset at ``path``; a file too damaged to open is one problem, not an error.

    Raises:
        DatasetError: ``path`` is not a dataset at all.
    """
    from demokit.datasets import open_dataset

    p = Path(path)
    try:
        reader = open_dataset(p)
    except IntegrityError as exc:
        return VerifyReport(p, 0, (Problem("unreadable", str(exc), None, p.name),))
    with reader:
        return reader.verify(progress)


def format_report(report: VerifyReport) -> str:
    """One line per problem, then a summary line."""
    lines = []
    for p in report.problems:
        where = f" [{p.location}]" if p.location else ""
        eid = f"episode {p.episode_id}: " if p.episode_id else ""
        lines.append(f"{p.kind:12} {eid}{p.message}{where}")
    damaged = len({p.episode_id or p.location for p in report.problems})
    if report.ok:
        lines.append(f"ok: {report.checked} episodes verified in {report.path}")
    else:
        lines.append(
            f"damaged: {len(report.problems)} problems in {damaged} episodes or files of "
            f"{report.path} ({report.checked} episodes checked)"
        )
    return "\n".join(lines)


__all__ = ["format_report", "verify_dataset"]
