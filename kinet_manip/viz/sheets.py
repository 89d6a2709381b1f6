"""Picture sheets a user looks at first: frames side by side, enlarged, labelled, with push arrows.

    sheet([goal, start, final], ["goal", "start", "final"]).save("episode.png")
    sheet(frames, [f"push {k}" for k in ...], pushes=[None, (u0, v0, u1, v1), ...])

Pixels of a push are (u, v) of the frame it is drawn on, before enlarging.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from kinet_manip.runfolder import atomic_write

ARROW = (230, 40, 40)
LABEL_HEIGHT = 14


def draw_arrow(draw: ImageDraw.ImageDraw, push: Sequence[float], scale: int, offset: tuple[int, int] = (0, 0)) -> None:
    """A push (u0, v0, u1, v1) as a line from its start to its end with a head at the end."""
    (u0, v0, u1, v1) = ((np.asarray(push, dtype=float) + 0.5) * scale).tolist()
    ox, oy = offset
    draw.line([(u0 + ox, v0 + oy), (u1 + ox, v1 + oy)], fill=ARROW, width=max(1, scale // 2))
    d = np.array([u1 - u0, v1 - v0])
    n = float(np.linalg.norm(d))
    if n < 1e-6:
        return
    d /= n
    side = np.array([-d[1], d[0]])
    tip = np.array([u1 + ox, v1 + oy])
    size = 2.0 * scale
    head = [tuple(tip), tuple(tip - size * d + 0.6 * size * side), tuple(tip - size * d - 0.6 * size * side)]
    draw.polygon(head, fill=ARROW)


def sheet(
    frames: Sequence[np.ndarray],
    labels: Sequence[str],
    pushes: Sequence[Sequence[float] | None] | None = None,
    scale: int = 4,
) -> Image.Image:
    """(H, W, 3) uint8 frames in one row, each enlarged `scale` times under its label, each with its push arrow."""
    if len(frames) == 0 or len(labels) != len(frames) or (pushes is not None and len(pushes) != len(frames)):
        raise ValueError(f"{len(frames)} frames need as many labels ({len(labels)}) and pushes")
    h, w = frames[0].shape[:2]
    out = Image.new("RGB", (len(frames) * w * scale, h * scale + LABEL_HEIGHT), "white")
    draw = ImageDraw.Draw(out)
    for i, frame in enumerate(frames):
        x = i * w * scale
        out.paste(
            Image.fromarray(np.asarray(frame, dtype=np.uint8)).resize((w * scale, h * scale), Image.NEAREST),
            (x, LABEL_HEIGHT),
        )
        draw.text((x + 3, 1), labels[i], fill=(0, 0, 0))
        if pushes is not None and pushes[i] is not None:
            draw_arrow(draw, pushes[i], scale, (x, LABEL_HEIGHT))
    return out


def save_sheet(image: Image.Image, path: Path) -> Path:
    """Write a sheet as PNG atomically."""
    import io

    buffer = io.BytesIO()
    image.save(buffer, format="PNG")
    return atomic_write(Path(path), buffer.getvalue())
