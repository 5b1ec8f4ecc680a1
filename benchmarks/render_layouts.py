"""A top-down picture of constrained-terrain layouts, drawn from the same analytic height
function the height scan uses (so it also shows what the robots' height scans read).

    python benchmarks/render_layouts.py [--out benchmarks/constrained_layouts.png]

Columns: difficulty 0, 0.5, 1; rows: seeds. Grey levels: ground height 0 (dark) .. 0.6 m
(white); green outline (inset): the safe zone; red / blue dots: the layout's first predator / prey spawns.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import jax.numpy as jnp
import numpy as np
from PIL import Image, ImageDraw

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))

from sim.geometry import quat_to_mat  # noqa: E402
from sim.terrain import boxes, generate_layout  # noqa: E402

PX_PER_M = 24
HALF_M = 5.0


def render(layout, px_per_m=PX_PER_M) -> Image.Image:
    n = int(2 * HALF_M * px_per_m)
    axis = (np.arange(n) + 0.5) / px_per_m - HALF_M
    gx, gy = np.meshgrid(axis, axis[::-1])  # image rows go down, y goes up
    xy = jnp.asarray(np.stack([gx.ravel(), gy.ravel()], -1), jnp.float32)
    h = boxes.top_height(xy, jnp.asarray(layout.centre), quat_to_mat(jnp.asarray(layout.quat)), jnp.asarray(layout.half))
    grey = np.clip(40 + 215 * np.asarray(h).reshape(n, n) / 0.6, 0, 255).astype(np.uint8)
    img = Image.fromarray(grey, "L").convert("RGB")
    draw = ImageDraw.Draw(img)
    to_px = lambda x, y: ((x + HALF_M) * px_per_m, (HALF_M - y) * px_per_m)  # noqa: E731
    x0, y0, x1, y1 = layout.zone
    (a, b), (c, d) = to_px(x0, y1), to_px(x1, y0)
    draw.rectangle([a + 4, b + 4, c - 4, d - 4], outline=(40, 200, 70), width=1)  # inset: fences stay visible
    for k, colour in ((0, (220, 50, 40)), (1, (50, 90, 230))):
        for x, y, _ in layout.spawns[:6, k]:
            px, py = to_px(x, y)
            draw.ellipse([px - 3, py - 3, px + 3, py + 3], fill=colour)
    return img


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="benchmarks/constrained_layouts.png")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--difficulties", type=float, nargs="+", default=[0.0, 0.5, 1.0])
    args = parser.parse_args(argv)
    tiles = [[render(generate_layout(s, d)) for d in args.difficulties] for s in args.seeds]
    size, gap = tiles[0][0].size[0], 8
    sheet = Image.new("RGB", (len(args.difficulties) * (size + gap) - gap, len(args.seeds) * (size + gap) - gap), "white")
    for r, row in enumerate(tiles):
        for c, tile in enumerate(row):
            sheet.paste(tile, (c * (size + gap), r * (size + gap)))
    sheet.save(args.out, optimize=True)
    print(f"wrote {args.out} ({sheet.size[0]}x{sheet.size[1]})")


if __name__ == "__main__":
    main()
