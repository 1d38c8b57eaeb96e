"""Draw the bumper region on an emulator frame: ``python docs/img/bumper_region.py``.

Writes ``docs/img/pinball-bumper-region.png``: a Video Pinball screen (4x) with
the ball placed in the gap, demokit's region in green and, for comparison, the
region of the paper's 2019 code (rows 25-36, columns 57-61 of the 84 x 84
frame) scaled to the 210 x 160 screen, dashed in red.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from demokit._optional import require_package
from demokit.envs.bumper import RAM_BALL_X, RAM_BALL_Y, REGION, bumper_from_frame

SCALE = 4


def main() -> None:
    ale_py = require_package("ale_py", "atari")
    ale = ale_py.ALEInterface()
    ale.setLoggerMode(ale_py.LoggerMode.Error)
    ale.setInt("random_seed", 0)
    ale.setFloat("repeat_action_probability", 0.0)
    ale.loadROM(ale_py.roms.get_rom_path("video_pinball"))
    actions = ale.getMinimalActionSet()
    rng = np.random.default_rng(0)
    for _ in range(300):
        ale.act(actions[int(rng.integers(len(actions)))])
    r0, r1, c0, c1 = REGION
    ale.setRAM(RAM_BALL_X, c0 + 3)
    ale.setRAM(RAM_BALL_Y, r0 + 8)
    ale.act(actions[0])
    frame = ale.getScreenRGB()
    assert bumper_from_frame(frame)

    image = Image.fromarray(frame).resize((160 * SCALE, 210 * SCALE), Image.Resampling.NEAREST)
    draw = ImageDraw.Draw(image)
    draw.rectangle(
        (c0 * SCALE - 2, r0 * SCALE - 2, c1 * SCALE + 1, r1 * SCALE + 1),
        outline=(0, 255, 0),
        width=2,
    )
    # the 2019 region: 84 x 84 rows 25-36, cols 57-61, scaled back to 210 x 160
    y0, y1 = 25 * 210 / 84, 37 * 210 / 84
    x0, x1 = 57 * 160 / 84, 62 * 160 / 84
    for k in range(int((y1 - y0) * SCALE) // 8 + 1):
        for x in (x0, x1):
            ya = y0 * SCALE + 8 * k
            draw.line(
                (x * SCALE, ya, x * SCALE, min(ya + 4, y1 * SCALE)), fill=(255, 60, 60), width=2
            )
    for k in range(int((x1 - x0) * SCALE) // 8 + 1):
        for y in (y0, y1):
            xa = x0 * SCALE + 8 * k
            draw.line(
                (xa, y * SCALE, min(xa + 4, x1 * SCALE), y * SCALE), fill=(255, 60, 60), width=2
            )
    out = Path(__file__).with_name("pinball-bumper-region.png")
    image.save(out, optimize=True)
    print(out)


if __name__ == "__main__":
    main()
