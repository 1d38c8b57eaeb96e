"""Reading and checking Atari Grand Challenge trajectory text files.

A trajectory file holds a ``db traj id : N`` line, the header
``frame,reward,score,terminal,action`` and one row per emulator frame (60 Hz,
no frame skip). The two releases differ only in how they write the rows: the
first (``v1``) writes ``terminal`` as ``True``/``False`` and leaves stray spaces
after commas; the second (``v2``) writes plain integers with ``terminal`` as
``0``/``1``. The release of a file is recognised from its content, never from
its folder name.

Every problem is an :class:`AGCProblemError` (a
:class:`~demokit.errors.AGCFormatError`) that names the file and the line.

>>> text = "db traj id : 7\\nframe,reward,score,terminal,action\\n0,0,0,0,0\\n1,0,0,1,1\\n"
>>> t = parse_trajectory_text(text, source="7.txt", game="pinball")
>>> (t.release, t.db_traj_id, t.num_rows, t.ends_terminal)
('v2', 7, 2, True)
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from demokit.envs.pinball import SCORE_MODULUS as PINBALL_SCORE_MODULUS
from demokit.errors import AGCFormatError

#: The game folders of the dataset, in the order the dataset lists them.
GAMES: tuple[str, ...] = ("spaceinvaders", "qbert", "mspacman", "pinball", "revenge")
#: The expected header fields, in order.
HEADER: tuple[str, ...] = ("frame", "reward", "score", "terminal", "action")
#: Rows at the start whose score is RAM-reset garbage in raw data; the second
#: release overwrote them with zeros. Their rewards are set to zero on import
#: and the reward check starts after them.
RESET_ROWS = 3
#: Games whose score counter wraps, and the modulus (Space Invaders shows 4 digits,
#: Video Pinball 6: :data:`demokit.envs.pinball.SCORE_MODULUS`).
SCORE_MODULUS: dict[str, int] = {"spaceinvaders": 10_000, "pinball": PINBALL_SCORE_MODULUS}
#: Number of ALE actions in the full set; ids are 0..17.
NUM_FULL_ACTIONS = 18

_DB_LINE = re.compile(r"^\s*db traj id\s*:\s*(-?\d+)\s*$")
_TERMINAL_V1 = {"true": True, "false": False}
_TERMINAL_V2 = {"0": False, "1": True}


class AGCProblemError(AGCFormatError):
    """A problem found in one file, with its kind, file and line.

    Attributes:
        kind: A short word: ``header``, ``unparsable``, ``frames``, ``reward``,
            ``action``, ``empty``, ``screens``, ``count``, ``png``, ``duplicate``.
        file: The file in which the problem was found.
        line: The 1-based line number, or ``None`` when the problem is not on a line.
        detail: The message without the location.
    """

    def __init__(self, kind: str, file: str | Path, line: int | None, detail: str):
        self.kind = kind
        self.file = str(file)
        self.line = line
        self.detail = detail
        where = self.file if line is None else f"{self.file}:{line}"
        super().__init__(f"{where}: {detail}")

    def __reduce__(self) -> tuple[type[AGCProblemError], tuple[str, str, int | None, str]]:
        return (type(self), (self.kind, self.file, self.line, self.detail))

    @property
    def location(self) -> str:
        """``file:line`` (or just the file)."""
        return self.file if self.line is None else f"{self.file}:{self.line}"


@dataclass(frozen=True, repr=False)
class Trajectory:
    """One checked trajectory file: its rows as arrays and what was learnt from it.

    Attributes:
        game: The game folder name (one of :data:`GAMES`), or ``""`` when unknown.
        traj_id: The file's numeric stem (``12`` for ``12.txt``), or -1 when not numeric.
        db_traj_id: The ``db traj id`` of the first line.
        release: ``"v1"`` (terminal as True/False) or ``"v2"`` (terminal as 0/1).
        source: The file it was read from.
        sha256: SHA-256 of the file's bytes.
        frames: The ``frame`` column (equal to ``0..N-1`` once checked).
        rewards: The ``reward`` column, with reset rows zeroed and score wraps undone.
        scores: The ``score`` column as written.
        terminal: The ``terminal`` column as booleans.
        actions: The ``action`` column: full ALE ids 0..17.
        stray_spaces: Whether spaces were found around fields.
        score_wraps: How many times the score counter wrapped (Space Invaders).
        reset_rows_zeroed: How many of the first :data:`RESET_ROWS` rewards were not zero.
    """

    game: str
    traj_id: int
    db_traj_id: int
    release: str
    source: str
    sha256: str
    frames: np.ndarray
    rewards: np.ndarray
    scores: np.ndarray
    terminal: np.ndarray
    actions: np.ndarray
    stray_spaces: bool = False
    score_wraps: int = 0
    reset_rows_zeroed: int = 0
    extra: dict[str, object] = field(default_factory=dict)

    @property
    def num_rows(self) -> int:
        """Number of rows (frames, and screens once checked)."""
        return len(self.frames)

    @property
    def final_score(self) -> int:
        """The trajectory's score: the sum of its rewards."""
        return int(self.rewards.sum())

    @property
    def ends_terminal(self) -> bool:
        """Whether the last row is terminal (the game ended rather than the player quitting)."""
        return bool(self.num_rows and self.terminal[-1])

    def __repr__(self) -> str:
        return (
            f"Trajectory(game={self.game!r}, id={self.traj_id}, db={self.db_traj_id}, "
            f"release={self.release!r}, rows={self.num_rows}, score={self.final_score}, "
            f"terminal={self.ends_terminal})"
        )


def parse_trajectory_text(
    text: str,
    source: str | Path = "<text>",
    game: str = "",
    traj_id: int = -1,
    sha256: str = "",
) -> Trajectory:
    """Parse and check the text of one trajectory file.

    Checks, in order: the ``db traj id`` line, the header, that every row has
    five integer fields (``terminal`` may be ``True``/``False``), one terminal
    encoding per file, frames contiguous from 0, actions in 0..17, and rewards
    equal to the score's change (after the first :data:`RESET_ROWS` rows; a
    wrap of the score counter is undone for the games in :data:`SCORE_MODULUS`).

    Args:
        text: The file's text.
        source: The file name used in messages and metadata.
        game: The game folder name (enables the score-wrap rule).
        traj_id: The trajectory id (the file's stem).
        sha256: The file's checksum, when the caller computed it.

    Returns:
        The checked :class:`Trajectory`.

    Raises:
        AGCProblemError: At the first problem, naming the file and line.
    """
    src = str(source)
    if text.startswith("\ufeff"):
        text = text[1:]
    lines = text.split("\n")
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise AGCProblemError("header", src, 1, "empty file: expected a 'db traj id : N' line")
    match = _DB_LINE.match(lines[0].rstrip("\r"))
    if match is None:
        raise AGCProblemError(
            "header", src, 1, f"expected 'db traj id : N', got {_clip(lines[0])!r}"
        )
    try:
        db_traj_id = _int(match.group(1))
    except ValueError:
        db_traj_id = None
    if db_traj_id is None or not -(2**63) <= db_traj_id < 2**63:
        raise AGCProblemError(
            "header", src, 1, f"expected a 64-bit integer db traj id, got {_clip(lines[0])!r}"
        )
    if len(lines) < 2:
        raise AGCProblemError("header", src, 2, f"expected the header {','.join(HEADER)}, got EOF")
    header_line = lines[1].rstrip("\r")
    header = tuple(f.strip() for f in header_line.split(","))
    if header != HEADER:
        raise AGCProblemError(
            "header", src, 2, f"expected the header {','.join(HEADER)}, got {_clip(header_line)!r}"
        )
    stray = header_line != ",".join(HEADER)

    n = len(lines) - 2
    if n == 0:
        raise AGCProblemError(
            "empty", src, 3, "expected at least one row after the header, got none"
        )
    frames = np.empty(n, np.int64)
    rewards = np.empty(n, np.int64)
    scores = np.empty(n, np.int64)
    terminal = np.empty(n, bool)
    actions = np.empty(n, np.int64)
    encoding: dict[str, bool] | None = None
    encoding_line = 0
    for i in range(n):
        lineno = i + 3
        raw = lines[i + 2]
        if raw.endswith("\r"):
            raw = raw[:-1]
        parts = raw.split(",")
        if len(parts) != 5:
            raise AGCProblemError(
                "unparsable", src, lineno, f"expected 5 comma-separated fields, got {_clip(raw)!r}"
            )
        f0, f1, f2, f3, f4 = (p.strip() for p in parts)
        if not stray and (len(f0) + len(f1) + len(f2) + len(f3) + len(f4) + 4 != len(raw)):
            stray = True
        try:
            frames[i] = _int(f0)
            rewards[i] = _int(f1)
            scores[i] = _int(f2)
            actions[i] = _int(f4)
        except (ValueError, OverflowError):
            raise AGCProblemError(
                "unparsable", src, lineno, f"expected 64-bit integer fields, got {_clip(raw)!r}"
            ) from None
        key = f3.lower()
        if encoding is None:
            if key in _TERMINAL_V2:
                encoding, encoding_line = _TERMINAL_V2, lineno
            elif key in _TERMINAL_V1:
                encoding, encoding_line = _TERMINAL_V1, lineno
        if encoding is None or key not in encoding:
            other = "" if encoding is None else f" as on line {encoding_line}"
            kinds = "0/1 or True/False" if encoding is None else "/".join(encoding)
            raise AGCProblemError(
                "unparsable", src, lineno, f"expected terminal {kinds}{other}, got {_clip(f3)!r}"
            )
        terminal[i] = encoding[key]

    bad = np.nonzero(frames != np.arange(n))[0]
    if len(bad):
        i = int(bad[0])
        raise AGCProblemError(
            "frames",
            src,
            i + 3,
            f"expected frames contiguous from 0: expected frame {i}, got {int(frames[i])}",
        )
    bad = np.nonzero((actions < 0) | (actions >= NUM_FULL_ACTIONS))[0]
    if len(bad):
        i = int(bad[0])
        raise AGCProblemError(
            "action", src, i + 3, f"expected an ALE action id in 0..17, got {int(actions[i])}"
        )

    fixed = rewards.copy()
    reset = min(RESET_ROWS, n)
    reset_rows_zeroed = int(np.count_nonzero(fixed[:reset]))
    fixed[:reset] = 0
    wraps = 0
    if n > RESET_ROWS + 1:
        delta = np.diff(scores)[RESET_ROWS:]  # score[i] - score[i-1] for i > RESET_ROWS
        given = rewards[RESET_ROWS + 1 :]
        mismatch = np.nonzero(given != delta)[0]
        modulus = SCORE_MODULUS.get(game)
        if modulus is not None:
            # A counter wrap shows as a change of about -modulus: undo it in the reward.
            wrapped = (given == delta) & (delta <= -modulus // 2)
            # Or the reward was right and only the score wrapped.
            wrapped_score = (given == delta + modulus) & (delta <= -modulus // 2)
            fixed[RESET_ROWS + 1 :][wrapped] += modulus
            wraps = int(wrapped.sum() + wrapped_score.sum())
            mismatch = np.nonzero((given != delta) & ~wrapped_score)[0]
        if len(mismatch):
            j = int(mismatch[0])
            i = j + RESET_ROWS + 1
            raise AGCProblemError(
                "reward",
                src,
                i + 3,
                f"expected reward equal to the score's change {int(delta[j])} "
                f"(score {int(scores[i - 1])} -> {int(scores[i])}), got {int(rewards[i])}",
            )
    release = "v1" if encoding is _TERMINAL_V1 else "v2"
    for arr in (frames, fixed, scores, terminal, actions):
        arr.setflags(write=False)
    return Trajectory(
        game=game,
        traj_id=traj_id,
        db_traj_id=db_traj_id,
        release=release,
        source=src,
        sha256=sha256,
        frames=frames,
        rewards=fixed,
        scores=scores,
        terminal=terminal,
        actions=actions.astype(np.uint8),
        stray_spaces=stray,
        score_wraps=wraps,
        reset_rows_zeroed=reset_rows_zeroed,
    )


def read_trajectory(path: str | Path, game: str = "") -> Trajectory:
    """Read, checksum and check one trajectory file; see :func:`parse_trajectory_text`.

    Raises:
        AGCProblemError: When the file cannot be read or decoded, or fails a check.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise AGCProblemError("unparsable", p, None, f"cannot read the file: {exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise AGCProblemError(
            "unparsable", p, line, f"expected UTF-8 text, got byte 0x{data[exc.start]:02x}"
        ) from None
    stem = p.stem
    traj_id = int(stem) if stem.isdigit() else -1
    return parse_trajectory_text(
        text, source=p, game=game, traj_id=traj_id, sha256=hashlib.sha256(data).hexdigest()
    )


def _int(field_text: str) -> int:
    # int() accepts "1_000" and non-ASCII digits; the format has neither.
    if not field_text.isascii() or "_" in field_text:
        raise ValueError(field_text)
    return int(field_text)


def _clip(text: str, limit: int = 60) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


__all__ = [
    "GAMES",
    "HEADER",
    "NUM_FULL_ACTIONS",
    "RESET_ROWS",
    "SCORE_MODULUS",
    "AGCProblemError",
    "Trajectory",
    "parse_trajectory_text",
    "read_trajectory",
]
