"""What an Atari Grand Challenge import is asked to do, and what it reports.

:class:`ImportConfig` is the import's settings, validated on construction;
:class:`ImportReport` is its outcome: one :class:`ReportRow` per trajectory
file found, how often each full ALE action occurs in what was imported, and
the screen colours whose mapping to ALE's palette is uncertain.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from demokit._options import setting
from demokit._tables import Table
from demokit.datasets.agc.games import FULL_ACTION_NAMES, game_info
from demokit.datasets.agc.palette import ColourMatch
from demokit.datasets.agc.parse import NUM_FULL_ACTIONS
from demokit.datasets.agc.screens import DEFAULT_BATCH, available_cores
from demokit.errors import ConfigError

#: Frame rate of the recordings (one row per emulator frame).
AGC_FPS = 60.0
#: Row statuses of an :class:`ImportReport`.
ROW_STATUSES: tuple[str, ...] = ("imported", "present", "filtered", "skipped")

#: Progress callback: (frames done, frames to do).
ProgressFn = Callable[[int, int], None]


@dataclass
class ImportConfig:
    """What :func:`import_agc` imports, and how.

    Attributes:
        root: A release folder (with ``trajectories/`` and ``screens/``), a
            folder holding release folders, a game's ``trajectories/<game>``
            folder, or a folder with ``trajectories/`` and ``screens/`` of one game.
        game: The game to import (folder name, e.g. ``pinball``).
        out: The dataset to write (default ``agc-<game>`` in the current folder);
            a ``.h5`` path selects the hdf5 backend.
        strict: Stop at the first problem instead of skipping the trajectory.
        max_frames: Keep at most this many rows (and screens) of each trajectory.
        min_score: Import only trajectories whose final score is at least this.
        only_terminal: Import only trajectories whose last row is terminal.
        palette: ``"ale"`` maps screen colours to the emulator's; ``"keep"``
            stores them unchanged. Default: ``ale`` for Video Pinball, else ``keep``.
        workers: Processes decoding screens (default: the cores available; 1 =
            decode in this process).
        bumper_penalty: λ of Video Pinball's true reward (default: the task's).
        backend: ``"mcap"`` or ``"hdf5"`` (default: from ``out``).
        batch_size: Screens per decoding batch.
        limit: Import only the first N trajectories (in release-folder and id order)
            that pass the checks and filters; those already present count too, so a
            re-run with a larger N imports the next ones.
    """

    root: Path = setting(help="A release folder (trajectories/, screens/) or folders of them.")
    game: str = setting(
        "pinball", help="Game folder: pinball, spaceinvaders, qbert, mspacman, revenge."
    )
    out: Path | None = setting(None, help="Dataset to write (.h5 = hdf5).", shown="agc-<game>")
    strict: bool = setting(False, help="Stop at the first problem instead of skipping.")
    max_frames: int | None = setting(None, help="Keep at most N rows of each trajectory.")
    min_score: float | None = setting(
        None, help="Import only trajectories with a final score >= S."
    )
    only_terminal: bool = setting(False, help="Import only trajectories that end the game.")
    palette: str | None = setting(
        None,
        help="ale: map colours to the emulator's; keep: as stored.",
        shown="ale for pinball, else keep",
    )
    workers: int | None = setting(
        None, help="Processes decoding screens.", shown="the cores available"
    )
    bumper_penalty: float | None = setting(
        None, help="λ of Video Pinball's true reward.", shown="the task's"
    )
    backend: str | None = None
    batch_size: int = DEFAULT_BATCH
    limit: int | None = setting(
        None, help="Import only the first N trajectories that pass the checks."
    )

    def __post_init__(self) -> None:
        self.root = Path(self.root)
        info = game_info(self.game)
        self.game = info.folder
        if self.out is None:
            self.out = Path(f"agc-{self.game}")
        self.out = Path(self.out)
        if self.palette is None:
            self.palette = "ale" if self.game == "pinball" else "keep"
        if self.palette not in ("ale", "keep"):
            raise ConfigError(f"Expected palette 'ale' or 'keep', got {self.palette!r}")
        if self.max_frames is not None and int(self.max_frames) < 2:
            raise ConfigError(
                f"Expected max_frames >= 2 (an episode needs two screens), got {self.max_frames!r}"
            )
        if self.min_score is not None and not np.isfinite(float(self.min_score)):
            raise ConfigError(f"Expected a finite min_score, got {self.min_score!r}")
        if self.workers is None:
            self.workers = available_cores()
        if int(self.workers) < 1:
            raise ConfigError(f"Expected workers >= 1, got {self.workers!r}")
        if self.bumper_penalty is not None:
            if self.game != "pinball":
                raise ConfigError(
                    f"Expected --bumper-penalty only for pinball, got it for {self.game!r}"
                )
            lam = float(self.bumper_penalty)
            if not (np.isfinite(lam) and lam >= 0):
                raise ConfigError(f"Expected bumper_penalty >= 0, got {self.bumper_penalty!r}")
        if int(self.batch_size) < 1:
            raise ConfigError(f"Expected batch_size >= 1, got {self.batch_size!r}")
        if self.limit is not None and int(self.limit) < 1:
            raise ConfigError(f"Expected --limit >= 1 (trajectories to import), got {self.limit!r}")


@dataclass(frozen=True)
class ReportRow:
    """What happened to one trajectory.

    Attributes:
        trajectory: ``<release folder>/<game>/<id>``.
        status: One of :data:`ROW_STATUSES`.
        reason: Why it was skipped or filtered ("" when imported).
        location: ``file:line`` or the file where the problem was found.
        frames: Rows imported (or that would have been).
        episode_id: The episode it is stored as, when imported or present.
        kind: The problem kind for skipped rows (see :class:`AGCProblemError`).
    """

    trajectory: str
    status: str
    reason: str = ""
    location: str = ""
    frames: int = 0
    episode_id: str | None = None
    kind: str = ""


@dataclass
class ImportReport:
    """The outcome of :func:`import_agc`: one row per trajectory file found.

    Attributes:
        out: The dataset written.
        game: The game's folder name.
        task_id: The task the episodes are stored under.
        rows: One :class:`ReportRow` per trajectory file.
        seconds: Wall-clock time of the import.
        action_counts: Steps imported in this run per full ALE action id (18 counts).
        action_table: The full-id -> minimal-index table the episodes were stored with.
        minimal_actions: The ALE ids of the game's minimal set, in index order.
        colours: Screen colours whose mapping to ALE's palette is uncertain or that
            matched nothing (kept), by colour, with the number of imported episodes
            that show them.
    """

    out: Path
    game: str
    task_id: str
    rows: list[ReportRow] = field(default_factory=list)
    seconds: float = 0.0
    action_counts: list[int] = field(default_factory=lambda: [0] * NUM_FULL_ACTIONS)
    action_table: list[int] = field(default_factory=list)
    minimal_actions: list[int] = field(default_factory=list)
    colours: dict[int, tuple[ColourMatch, int]] = field(default_factory=dict)

    def add_actions(self, full_ids: np.ndarray) -> None:
        """Count the full ALE ids of one imported episode's steps."""
        counts = np.bincount(np.asarray(full_ids, np.int64), minlength=NUM_FULL_ACTIONS)
        self.action_counts = [a + int(b) for a, b in zip(self.action_counts, counts, strict=True)]

    def add_colours(self, matches: list[ColourMatch]) -> None:
        """Record the flagged colours of one imported episode."""
        for m in matches:
            _, episodes = self.colours.get(m.screen, (m, 0))
            self.colours[m.screen] = (m, episodes + 1)

    def actions(self) -> list[dict[str, Any]]:
        """Per full ALE action: id, name, steps imported, share, and the minimal action it
        was stored as."""
        total = sum(self.action_counts)
        rows = []
        for ale_id, steps in enumerate(self.action_counts):
            row: dict[str, Any] = {
                "id": ale_id,
                "name": FULL_ACTION_NAMES[ale_id],
                "steps": steps,
                "fraction": round(steps / total, 6) if total else 0.0,
            }
            if self.action_table and self.minimal_actions:
                row["stored_as"] = FULL_ACTION_NAMES[
                    self.minimal_actions[self.action_table[ale_id]]
                ]
            rows.append(row)
        return rows

    def flagged_colours(self) -> list[tuple[ColourMatch, int]]:
        """The flagged colours, most widespread first."""
        return sorted(self.colours.values(), key=lambda me: (-me[1], me[0].screen))

    def by_status(self, status: str) -> list[ReportRow]:
        """The rows with one status."""
        return [r for r in self.rows if r.status == status]

    @property
    def imported(self) -> list[ReportRow]:
        return self.by_status("imported")

    @property
    def skipped(self) -> list[ReportRow]:
        return self.by_status("skipped")

    @property
    def replaced(self) -> list[ReportRow]:
        """Imported rows that replaced an incomplete or different copy of themselves."""
        return [r for r in self.imported if r.reason.startswith("replaced")]

    @property
    def ok(self) -> bool:
        """Whether the output holds any of the trajectories asked for (imported or present)."""
        return bool(self.imported or self.by_status("present"))

    def to_dict(self) -> dict[str, Any]:
        """The report as JSON-serialisable data: counts, frames, speed and every row."""
        return {
            "out": str(self.out),
            "game": self.game,
            "task_id": self.task_id,
            "ok": self.ok,
            "counts": {s: len(self.by_status(s)) for s in ROW_STATUSES},
            "replaced": len(self.replaced),
            "frames_imported": self.frames_imported,
            "seconds": round(self.seconds, 3),
            "frames_per_second": round(self.frames_per_second, 1),
            "actions": self.actions(),
            "colours": [{**m.to_dict(), "episodes": k} for m, k in self.flagged_colours()],
            "rows": [
                {
                    "trajectory": r.trajectory,
                    "status": r.status,
                    "reason": r.reason,
                    "location": r.location,
                    "frames": r.frames,
                    "episode_id": r.episode_id,
                    "kind": r.kind,
                }
                for r in self.rows
            ],
        }

    @property
    def frames_imported(self) -> int:
        return sum(r.frames for r in self.imported)

    @property
    def frames_per_second(self) -> float:
        return self.frames_imported / self.seconds if self.seconds > 0 else 0.0

    def summary(self) -> str:
        """One line: counts per status, frames and speed."""
        counts = ", ".join(f"{len(self.by_status(s))} {s}" for s in ROW_STATUSES)
        if self.replaced:
            counts += f" ({len(self.replaced)} replacing incomplete or different copies)"
        flagged = f"; {len(self.colours)} colours flagged" if self.colours else ""
        return (
            f"{self.game} -> {self.out} ({self.task_id}): {counts}; "
            f"{self.frames_imported} frames in {self.seconds:.1f} s "
            f"({self.frames_per_second:.0f} frames/s){flagged}"
        )

    def details(self) -> list[str]:
        """Lines on the imported steps' actions and on the flagged colours."""
        lines: list[str] = []
        total = sum(self.action_counts)
        if total:
            parts = []
            for row in self.actions():
                if not row["steps"]:
                    continue
                stored = row.get("stored_as")
                to = f" -> {stored}" if stored and stored != row["name"] else ""
                parts.append(f"{row['name']}{to} {100 * row['fraction']:.1f}%")
            lines.append(f"actions of the {total} steps imported: " + ", ".join(parts))
        for m, k in self.flagged_colours():
            what = "uncertain colour" if m.status == "uncertain" else "unmapped colour"
            lines.append(f"{what} {m.describe()} in {k} episode{'s' * (k != 1)}")
        return lines

    def table(self, all_rows: bool = False) -> Any:
        """A :class:`rich.table.Table` of the trajectories (by default: not imported ones,
        plus a count of the imported)."""

        table = Table(title=self.summary(), title_justify="left")
        for col in ("trajectory", "status", "frames", "why", "where"):
            table.add_column(col, overflow="fold")
        for row in self.rows:
            if row.status == "imported" and not all_rows:
                continue
            table.add_row(row.trajectory, row.status, str(row.frames), row.reason, row.location)
        if not all_rows and self.imported:
            table.add_row(
                f"({len(self.imported)} trajectories)",
                "imported",
                str(self.frames_imported),
                "",
                "",
            )
        details = self.details()
        if details:
            table.caption = "\n".join(details)
            table.caption_justify = "left"
        return table


__all__ = [
    "AGC_FPS",
    "ROW_STATUSES",
    "ImportConfig",
    "ImportReport",
    "ProgressFn",
    "ReportRow",
]
