"""Draw the cubemap layout figures of docs/sky-files.md from a labelled test cubemap.

Each face is tinted by its texel directions (0.5 + 0.5 d, so colours run on across face edges
where the layout joins faces correctly), named in the middle, marked with the s and t axes from
texel (0, 0) (red), and each edge is labelled with the world axis it leans towards. The cubemap goes
through warpsky's own preview writer. Usage: python tools/make_sky_layout_figure.py [docs]
"""

from __future__ import annotations

import os
import sys

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from warpsky.skyio import FACES, face_st_to_direction, srgb_to_linear, texel_directions, write_preview_png

SIZE = 160
AXES = ("X", "Y", "Z")


def edge_label(face: int, s: float, t: float) -> str:
    """World axis (e.g. "-Z") that the face edge at (s, t) leans towards, besides the face's own."""
    d = face_st_to_direction(face, s, t)
    d[face // 2] = 0.0
    axis = int(np.argmax(np.abs(d)))
    return ("+" if d[axis] > 0 else "-") + AXES[axis]


def labelled_face(face: int, directions: np.ndarray) -> np.ndarray:
    """Face ``face`` as linear RGB ``[3, SIZE, SIZE]``: direction tint plus drawn labels."""
    tint = np.round((0.25 + 0.5 * (0.5 + 0.5 * directions)) * 255).astype(np.uint8)
    im = Image.fromarray(tint)
    draw = ImageDraw.Draw(im)
    big, small = ImageFont.load_default(size=SIZE // 4), ImageFont.load_default(size=SIZE // 11)
    draw.text((SIZE / 2, SIZE / 2), FACES[face], font=big, fill="black", anchor="mm")
    a, b, head = 10, SIZE // 4, 4  # s runs right along row 0, t runs down column 0
    draw.line((a, a, b, a), fill="black", width=2)
    draw.polygon(((b + head, a), (b - head, a - head), (b - head, a + head)), fill="black")
    draw.line((a, a, a, b), fill="black", width=2)
    draw.polygon(((a, b + head), (a - head, b - head), (a + head, b - head)), fill="black")
    draw.text((b + 2 * head, a), "s", font=small, fill="black", anchor="lm")
    draw.text((a, b + 2 * head), "t", font=small, fill="black", anchor="mt")
    draw.rectangle((0, 0, 3, 3), fill="red")  # texel (0, 0)
    for (s, t), anchor, xy in [
        ((0.5, 0.0), "mt", (SIZE / 2, 4)),
        ((0.5, 1.0), "mb", (SIZE / 2, SIZE - 4)),
        ((0.0, 0.5), "lm", (4, SIZE / 2)),
        ((1.0, 0.5), "rm", (SIZE - 4, SIZE / 2)),
    ]:
        draw.text(xy, edge_label(face, s, t), font=small, fill=(90, 0, 0), anchor=anchor)
    return srgb_to_linear(np.asarray(im, dtype=np.float32) / 255.0).transpose(2, 0, 1)


def main(folder: str) -> None:
    directions = texel_directions(SIZE)
    cube = np.stack([labelled_face(f, directions[f]) for f in range(6)])
    for layout in ("cross", "strip"):
        write_preview_png(os.path.join(folder, f"sky-layout-{layout}.png"), cube, layout=layout, operator="clip")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "docs")
