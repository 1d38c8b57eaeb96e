"""A synthetic Atari Grand Challenge release tree, built from real emulator frames.

Both releases, ids with gaps, one damaged trajectory of every kind the
importer checks, and screens saved with a slightly shifted palette (as the
javatari captures differ from ALE). The fixture also returns what each
trajectory should import as: its emulator frames, rewards and actions.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from demokit.datasets.agc.palette import NTSC_PALETTE

PIL = pytest.importorskip("PIL.Image")
ale_py = pytest.importorskip("ale_py")

#: Largest per-channel shift of the fixture's "javatari" palette.
SHIFT = 5


def shifted_palette(seed: int = 7) -> np.ndarray:
    """Each ALE colour moved by a few levels per channel: (128, 3) uint8."""
    rng = np.random.default_rng(seed)
    moved = NTSC_PALETTE.astype(np.int64) + rng.integers(-SHIFT, SHIFT + 1, NTSC_PALETTE.shape)
    return np.clip(moved, 0, 255).astype(np.uint8)


def shift_frames(frames: np.ndarray, palette: np.ndarray) -> np.ndarray:
    """Repaint emulator frames with ``palette`` (colour by colour)."""
    keys = (
        (frames[..., 0].astype(np.int64) << 16)
        | (frames[..., 1].astype(np.int64) << 8)
        | frames[..., 2]
    )
    ale_keys = (
        (NTSC_PALETTE[:, 0].astype(np.int64) << 16)
        | (NTSC_PALETTE[:, 1].astype(np.int64) << 8)
        | NTSC_PALETTE[:, 2]
    )
    order = np.argsort(ale_keys)
    pos = np.searchsorted(ale_keys[order], keys)
    assert (ale_keys[order][pos] == keys).all(), "frame colours must come from ALE's palette"
    return palette[order][pos]


def play(rom: str, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``n`` emulator frames of random play: frames, full ALE action ids, score changes."""
    ale = ale_py.ALEInterface()
    ale.setLoggerMode(ale_py.LoggerMode.Error)
    ale.setInt("random_seed", seed)
    ale.setFloat("repeat_action_probability", 0.0)
    ale.loadROM(ale_py.roms.get_rom_path(rom))
    rng = np.random.default_rng(seed)
    frames = np.empty((n, 210, 160, 3), np.uint8)
    actions = np.empty(n, np.int64)
    rewards = np.zeros(n, np.int64)
    for i in range(n):
        a = int(rng.integers(18))  # the full set, as the dataset records it
        actions[i] = a
        ale.getScreenRGB(frames[i])
        rewards[i] = ale.act(ale_py.Action(a)) if i + 1 < n else 0
    # Row i's reward is the change shown by screen i: shift by one.
    rewards = np.concatenate([[0], rewards[:-1]])
    return frames, actions, rewards


@dataclass
class Expected:
    """What one trajectory holds, as the fixture wrote it."""

    game: str
    release: str
    traj_id: int
    db_traj_id: int
    frames: np.ndarray  # emulator frames (unshifted)
    actions: np.ndarray  # full ALE ids per row
    rewards: np.ndarray  # true score change per row (what the import must give)
    terminal_last: bool
    damage: str = ""  # problem kind expected, "" for a clean trajectory
    line: int | None = None  # line of the expected problem


@dataclass
class Tree:
    """The release tree and what each trajectory should import as."""

    root: Path
    v1: Path
    v2: Path
    palette: np.ndarray
    expected: dict[tuple[str, str, int], Expected] = field(default_factory=dict)

    def clean(self, release: str, game: str = "pinball") -> list[Expected]:
        return [
            e
            for (r, g, _), e in sorted(self.expected.items())
            if r == release and g == game and not e.damage
        ]


def write_text(
    path: Path,
    db_id: int,
    rewards: Sequence[int],
    scores: Sequence[int],
    terminal: Sequence[bool],
    actions: Sequence[int],
    release: str,
) -> None:
    lines = [f"db traj id : {db_id}"]
    if release == "v1":
        lines.append("frame,reward,score,terminal, action")
        for i, (r, s, t, a) in enumerate(zip(rewards, scores, terminal, actions, strict=True)):
            lines.append(f"{i}, {r}, {s}, {bool(t)}, {a}")
    else:
        lines.append("frame,reward,score,terminal,action")
        for i, (r, s, t, a) in enumerate(zip(rewards, scores, terminal, actions, strict=True)):
            lines.append(f"{i},{r},{s},{int(bool(t))},{a}")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n")


def write_screens(folder: Path, frames: np.ndarray, palette: np.ndarray) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i, frame in enumerate(shift_frames(frames, palette)):
        PIL.fromarray(frame).save(folder / f"{i}.png", compress_level=1)


def _pinball_frames(n: int, seed: int) -> np.ndarray:
    from demokit.envs.bumper import emulator_samples

    frames, _ = emulator_samples(n, seed=seed, planted_fraction=0.4)
    return frames


@pytest.fixture(scope="session")
def agc_tree(tmp_path_factory: pytest.TempPathFactory) -> Tree:
    """Two releases of Video Pinball (and a little of the other games), with damage."""
    base = tmp_path_factory.mktemp("agc")
    tree = Tree(base, base / "atari_v1", base / "atari_v2_release", shifted_palette())
    rng = np.random.default_rng(0)
    pool = _pinball_frames(400, seed=3)
    cursor = 0

    def add(
        release: str,
        traj_id: int,
        n: int,
        db_id: int,
        terminal_last: bool = True,
        damage: str = "",
        game: str = "pinball",
    ) -> tuple[Path, Path, Expected]:
        nonlocal cursor
        root = tree.v1 if release == "v1" else tree.v2
        if game == "pinball":
            frames = pool[cursor : cursor + n]
            cursor = (cursor + n) % (len(pool) - 64)
            full = rng.integers(0, 18, n)
            rewards = np.where(rng.random(n) < 0.2, rng.choice([100, 1000, 3], n), 0)
            rewards[:4] = 0
        else:
            rom = {"spaceinvaders": "space_invaders", "qbert": "qbert", "mspacman": "ms_pacman",
                   "revenge": "montezuma_revenge"}[game]  # fmt: skip
            frames, full, rewards = play(rom, n, seed=traj_id)
            rewards[:4] = 0
        exp = Expected(game, release, traj_id, db_id, frames, full, rewards, terminal_last, damage)
        tree.expected[(release, game, traj_id)] = exp
        txt = root / "trajectories" / game / f"{traj_id}.txt"
        scr = root / "screens" / game / str(traj_id)
        terminal = np.zeros(n, bool)
        terminal[-1] = terminal_last
        write_text(txt, db_id, rewards, np.cumsum(rewards), terminal, full, release)
        write_screens(scr, frames, tree.palette)
        return txt, scr, exp

    # --- second release: clean ones (ids 0, 2, 3: 1 and 4 are gaps) -----------------------
    add("v2", 0, 40, 1000)
    add("v2", 2, 33, 1002, terminal_last=False)  # the player quit
    add("v2", 3, 21, 1003)
    # rows more than screens (the collection bug)
    _, scr, exp = add("v2", 5, 20, 1005, damage="count")
    os.remove(scr / "19.png")
    # an unparsable line
    txt, _, exp = add("v2", 6, 20, 1006, damage="unparsable")
    lines = txt.read_text().splitlines()
    lines[9] = "7,0,0,0"
    txt.write_text("\n".join(lines) + "\n")
    exp.line = 10
    # frames not contiguous
    txt, _, exp = add("v2", 7, 20, 1007, damage="frames")
    lines = txt.read_text().splitlines()
    lines[12] = "11," + lines[12].split(",", 1)[1]
    txt.write_text("\n".join(lines) + "\n")
    exp.line = 13
    # reward not the score's change
    txt, _, exp = add("v2", 8, 20, 1008, damage="reward")
    lines = txt.read_text().splitlines()
    f = lines[14].split(",")
    f[1] = str(int(f[1]) + 50)
    lines[14] = ",".join(f)
    txt.write_text("\n".join(lines) + "\n")
    exp.line = 15
    # screens missing
    _, scr, exp = add("v2", 9, 20, 1009, damage="screens")
    for p in scr.iterdir():
        p.unlink()
    scr.rmdir()
    # a screen of the wrong size (an uncropped capture)
    _, scr, exp = add("v2", 10, 20, 1010, damage="png")
    PIL.fromarray(np.zeros((213, 160, 3), np.uint8)).save(scr / "17.png")
    # a duplicate db traj id (of trajectory 0)
    _, _, exp = add("v2", 11, 20, 1000, damage="duplicate")
    exp.line = 1
    # a bad header
    txt, _, exp = add("v2", 12, 20, 1012, damage="header")
    lines = txt.read_text().splitlines()
    lines[1] = "frame,reward,score,action"
    txt.write_text("\n".join(lines) + "\n")
    exp.line = 2
    # a damaged PNG (truncated file)
    _, scr, exp = add("v2", 13, 20, 1013, damage="png")
    data = (scr / "5.png").read_bytes()
    (scr / "5.png").write_bytes(data[: len(data) // 2])
    # screens numbered from 1 (early data)
    _, scr, exp = add("v2", 14, 20, 1014, damage="screens")
    for i in reversed(range(20)):
        (scr / f"{i}.png").rename(scr / f"{i + 1}.png")

    # a single row: no step to make an episode of
    _, _, exp = add("v2", 15, 1, 1015, damage="empty")
    exp.line = 3

    # --- first release: True/False, stray spaces, garbage in the reset rows ------------------
    txt, _, _ = add("v1", 0, 30, 1000)
    lines = txt.read_text().splitlines()
    garbage = [(4660, 4660), (17, 4677), (999, 5676)]  # (reward, score) of rows 0..2
    for i, (r, s) in enumerate(garbage):
        f = lines[2 + i].split(", ")
        f[1], f[2] = str(r), str(s)
        lines[2 + i] = ", ".join(f)
    # Row 3's score (0) after the garbage: unchecked, as it follows a reset row.
    txt.write_text("\n".join(lines) + "\n")
    add("v1", 4, 25, 1004, terminal_last=False)

    # --- other games ---------------------------------------------------------------------
    for k, game in enumerate(("spaceinvaders", "qbert", "mspacman", "revenge")):
        add("v2", 0, 12, 2000 + k, game=game)
    # Space Invaders' score counter wraps at 10000
    n = 24
    frames, full, _ = play("space_invaders", n, seed=5)
    true = np.zeros(n, np.int64)
    true[4], true[8], true[12], true[16] = 9970, 10, 10, 10
    score = np.cumsum(true) % 10_000  # 9970, 9980, 9990, 0 (wrapped)
    written = true.copy()
    written[16] = score[16] - score[15]  # reward computed from the wrapped score: -9990
    exp = Expected("spaceinvaders", "v2", 1, 2100, frames, full, true, True)
    tree.expected[("v2", "spaceinvaders", 1)] = exp
    terminal = np.zeros(n, bool)
    terminal[-1] = True
    write_text(
        tree.v2 / "trajectories/spaceinvaders/1.txt", 2100, written, score, terminal, full, "v2"
    )
    write_screens(tree.v2 / "screens/spaceinvaders/1", frames, tree.palette)
    return tree


#: ALE's #E8CC63 moved by (+4, -3, -9): nearer to ALE's #ECC860 than to itself.
QUIRK_SHIFTED = (0xEC, 0xC9, 0x5A)
QUIRK_TRUE = (0xE8, 0xCC, 0x63)
QUIRK_NEAREST = (0xEC, 0xC8, 0x60)


@dataclass
class Quirks:
    """A one-trajectory release whose actions and colours are the awkward ones."""

    root: Path
    frames: np.ndarray  # the screens as written
    actions: np.ndarray  # full ALE ids per row
    patch: tuple[slice, slice]  # where the shifted colour is painted


@pytest.fixture(scope="session")
def agc_quirks(tmp_path_factory: pytest.TempPathFactory) -> Quirks:
    """A Video Pinball trajectory with DOWNFIRE launches, diagonals and one shifted colour.

    Every full action occurs; DOWNFIRE (13) occurs after DOWN, as a player pulls
    the plunger and launches. Screens keep ALE's colours except a patch of
    #ECC95A (ALE's #E8CC63 under a (+4, -3, -9) shift) in the top-left corner.
    """
    root = tmp_path_factory.mktemp("quirks") / "atari_v2_release"
    n = 30
    frames = _pinball_frames(n, seed=11).copy()
    patch = (slice(0, 3), slice(0, 4))
    frames[:, patch[0], patch[1]] = QUIRK_SHIFTED
    actions = np.array([0, 5, 5, 5, 13, 13, *range(18), 13, 5, 13, 1, 9, 0], np.int64)
    assert len(actions) == n
    rewards = np.zeros(n, np.int64)
    rewards[10], rewards[20] = 100, 1000
    terminal = np.zeros(n, bool)
    terminal[-1] = True
    write_text(
        root / "trajectories/pinball/0.txt", 4242, rewards, np.cumsum(rewards), terminal,
        actions, "v2",
    )  # fmt: skip
    folder = root / "screens/pinball/0"
    folder.mkdir(parents=True)
    for i, frame in enumerate(frames):
        PIL.fromarray(frame).save(folder / f"{i}.png", compress_level=1)
    return Quirks(root, frames, actions, patch)
