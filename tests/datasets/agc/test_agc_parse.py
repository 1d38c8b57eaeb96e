"""The trajectory text parser: both releases, every check, and fuzzing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from demokit.datasets.agc.parse import (
    RESET_ROWS,
    AGCProblemError,
    parse_trajectory_text,
    read_trajectory,
)
from demokit.errors import AGCFormatError, DemokitError


def v2_text(rows: list[tuple[int, int, int, int, int]], db: int = 5) -> str:
    body = "\n".join(",".join(str(v) for v in r) for r in rows)
    return f"db traj id : {db}\nframe,reward,score,terminal,action\n{body}\n"


def v1_text(rows: list[tuple[int, int, int, int, int]], db: int = 5) -> str:
    body = "\n".join(f"{f}, {r}, {s}, {bool(t)}, {a}" for f, r, s, t, a in rows)
    return f"db traj id : {db}\nframe,reward,score,terminal, action\n{body}\n"


def rows_from(rewards: list[int], actions: list[int] | None = None, end: int = 1) -> list[tuple]:
    scores = np.cumsum(rewards).tolist()
    actions = actions or [i % 18 for i in range(len(rewards))]
    return [
        (i, r, s, int(i == len(rewards) - 1 and end), a)
        for i, (r, s, a) in enumerate(zip(rewards, scores, actions, strict=True))
    ]


REWARDS = [0, 0, 0, 0, 10, 0, 0, 100, 0, 5]


@pytest.mark.parametrize("fmt,release", [(v2_text, "v2"), (v1_text, "v1")])
def test_both_releases_parse_to_the_same_rows(fmt, release) -> None:
    t = parse_trajectory_text(fmt(rows_from(REWARDS)), source="3.txt", game="pinball", traj_id=3)
    assert t.release == release
    assert t.stray_spaces is (release == "v1")
    assert t.db_traj_id == 5 and t.num_rows == len(REWARDS)
    assert t.rewards.tolist() == REWARDS and t.final_score == sum(REWARDS)
    assert t.actions.tolist() == [i % 18 for i in range(len(REWARDS))]
    assert t.terminal.tolist() == [False] * (len(REWARDS) - 1) + [True] and t.ends_terminal


def test_a_trajectory_that_ends_without_terminal() -> None:
    t = parse_trajectory_text(v2_text(rows_from(REWARDS, end=0)))
    assert not t.ends_terminal


def test_crlf_bom_and_trailing_blank_lines_are_accepted() -> None:
    text = "\ufeff" + v2_text(rows_from(REWARDS)).replace("\n", "\r\n") + "\r\n\r\n"
    assert parse_trajectory_text(text).num_rows == len(REWARDS)


def _damage(text: str, line: int, new: str) -> str:
    lines = text.split("\n")
    lines[line - 1] = new
    return "\n".join(lines)


GOOD = v2_text(rows_from(REWARDS))


@pytest.mark.parametrize(
    "text,kind,line,words",
    [
        ("", "header", 1, "empty file"),
        ("db traj : 3\n", "header", 1, "db traj id"),
        ("db traj id : 3\n", "header", 2, "EOF"),
        (_damage(GOOD, 2, "frame,reward,score,action"), "header", 2, "header"),
        ("db traj id : 3\nframe,reward,score,terminal,action\n", "empty", 3, "none"),
        (_damage(GOOD, 6, "3,0,0,0"), "unparsable", 6, "5 comma"),
        (_damage(GOOD, 6, "3,0,x,0,0"), "unparsable", 6, "integer"),
        (_damage(GOOD, 6, "3,0,0,2,0"), "unparsable", 6, "terminal"),
        (_damage(GOOD, 6, "3,0,0,True,0"), "unparsable", 6, "as on line 3"),
        (_damage(GOOD, 7, "5,0,0,0,0"), "frames", 7, "expected frame 4, got 5"),
        (_damage(GOOD, 8, "5,0,10,0,18"), "action", 8, "0..17"),
        (_damage(GOOD, 10, "7,99,110,0,7"), "reward", 10, "score's change 100"),
        (_damage(GOOD, 3, "0,0,0,0,0,0"), "unparsable", 3, "5 comma"),
    ],
)
def test_every_problem_names_file_line_and_what_was_seen(text, kind, line, words) -> None:
    with pytest.raises(AGCProblemError) as info:
        parse_trajectory_text(text, source="trajectories/pinball/9.txt", game="pinball")
    err = info.value
    assert err.kind == kind and err.line == line
    assert str(err).startswith(f"trajectories/pinball/9.txt:{line}: ")
    assert words in str(err)
    assert isinstance(err, AGCFormatError)


def test_reset_rows_are_zeroed_and_not_checked() -> None:
    rows = rows_from(REWARDS)
    rows[0], rows[1], rows[2] = (0, 4660, 4660, 0, 0), (1, 17, 4677, 0, 0), (2, 3, 4680, 0, 0)
    t = parse_trajectory_text(v1_text(rows))
    assert t.rewards[:RESET_ROWS].tolist() == [0, 0, 0]
    assert t.reset_rows_zeroed == 3
    assert t.rewards[RESET_ROWS:].tolist() == REWARDS[RESET_ROWS:]


@pytest.mark.parametrize(("game", "modulus"), [("spaceinvaders", 10_000), ("pinball", 1_000_000)])
def test_a_score_wrap_is_undone(game: str, modulus: int) -> None:
    """Space Invaders' 4-digit counter wraps at 10,000, Video Pinball's 6-digit one at
    1,000,000 (measured in the emulator: tests/envs/test_pinball.py)."""
    rewards = [0, 0, 0, 0, modulus - 10, 0, 10, 0, 10]
    scores = [s % modulus for s in np.cumsum(rewards).tolist()]  # modulus - 10, 0, 10
    written = list(rewards)
    written[6] = scores[6] - scores[5]  # 10 - modulus, computed from the wrapped score
    rows = [(i, written[i], scores[i], 0, 0) for i in range(len(rewards))]
    t = parse_trajectory_text(v2_text(rows), game=game)
    assert t.rewards.tolist() == rewards and t.score_wraps == 1
    # Another game with the same jump is a reward error, not a wrap.
    with pytest.raises(AGCProblemError, match="score's change"):
        parse_trajectory_text(v2_text([(i, rewards[i], scores[i], 0, 0) for i in range(9)]))


def test_read_trajectory_checksums_and_reports_binary(tmp_path: Path) -> None:
    p = tmp_path / "12.txt"
    p.write_text(GOOD)
    t = read_trajectory(p, game="pinball")
    import hashlib

    assert t.traj_id == 12 and t.sha256 == hashlib.sha256(p.read_bytes()).hexdigest()
    p.write_bytes(GOOD.encode()[:60] + b"\xff\xfe" + GOOD.encode()[60:])
    with pytest.raises(AGCProblemError, match="UTF-8") as info:
        read_trajectory(p)
    assert info.value.line is not None


def test_problems_survive_pickling() -> None:
    import pickle

    err = AGCProblemError("png", "a/1.png", None, "bad")
    back = pickle.loads(pickle.dumps(err))
    assert (back.kind, back.file, back.line, back.detail, str(back)) == (
        "png", "a/1.png", None, "bad", str(err)
    )  # fmt: skip


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.text(max_size=400))
def test_fuzz_arbitrary_text_raises_only_our_error(text: str) -> None:
    try:
        parse_trajectory_text(text, game="spaceinvaders")
    except DemokitError as exc:
        assert isinstance(exc, AGCFormatError)


_piece = st.sampled_from(
    ["", ",", " ", "\n", "\r", "True", "False", "0", "1", "-1", "9" * 30, "x", "1e3", "\x00", "٣"]
)


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_fuzz_damaged_valid_files_raise_only_our_error(data: st.DataObject) -> None:
    text = v1_text(rows_from(REWARDS)) if data.draw(st.booleans()) else GOOD
    for _ in range(data.draw(st.integers(1, 4))):
        pos = data.draw(st.integers(0, len(text)))
        cut = data.draw(st.integers(0, 3))
        text = text[:pos] + data.draw(_piece) + text[pos + cut :]
    game = data.draw(st.sampled_from(["pinball", "spaceinvaders", ""]))
    try:
        t = parse_trajectory_text(text, game=game)
    except AGCFormatError:
        return
    # Whatever parses obeys the checks.
    assert t.frames.tolist() == list(range(t.num_rows))
    assert ((t.actions >= 0) & (t.actions < 18)).all()


@pytest.mark.parametrize("db_id", ["9" * 5000, "99999999999999999999", "\u0663"])
def test_a_db_traj_id_that_is_no_64_bit_integer_is_a_header_problem(db_id: str) -> None:
    text = GOOD.replace(GOOD.split("\n", 1)[0], f"db traj id : {db_id}", 1)
    with pytest.raises(AGCProblemError, match="64-bit integer db traj id") as info:
        parse_trajectory_text(text)
    assert (info.value.kind, info.value.line) == ("header", 1)
