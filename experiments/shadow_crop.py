"""Shadow edges of the demo room, magnified: texel shadows beside pixel shadows.

    .venv/bin/python -m experiments.shadow_crop            # writes docs/images/shadow_crop.png

Renders `configs/room.toml` (what `make demo` renders) with
`render.pixel_shadows = false` (the lightmap's bilinear visibility) and with
the default `true`, crops each around the floor shadows of the yellow and the
blue cube, magnifies the crops 4x (nearest neighbour, so every pixel is a
4 x 4 block) and writes them side by side: texel shadows left, pixel shadows
right. Prints how many pixels differ between the two renders, and how many
trace their own shadow rays (`compose.shadow_edge_pixels`).
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
# (left, top, width, height) in pixels of the 640 x 480 render: the yellow
# cube's shadow and the blue cube's, on the floor.
CROPS = ((340, 350, 110, 80), (120, 310, 110, 80))
ZOOM = 4


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default=str(ROOT / "configs" / "room.toml"))
    p.add_argument("--out", default=str(ROOT / "docs" / "images" / "shadow_crop.png"))
    args = p.parse_args(argv)
    from PIL import Image

    import spectralgrad as sg
    from spectralgrad.passes import compose
    from spectralgrad.spectra import observer

    images = {}
    for rule in (False, True):
        scene = sg.load_scene(args.config, [("render.pixel_shadows", rule)])
        images[rule] = observer.to_uint8(np.asarray(sg.render(scene)))
    moved = np.any(images[True] != images[False], axis=-1)
    print(f"pixels that differ in 8-bit sRGB: {int(moved.sum())} of {moved.size}")
    edges = compose.shadow_edge_pixels(scene)
    print(
        f"pixels that trace their own shadow rays: {int(edges.sum())} of {edges.size}"
        f" ({100 * edges.mean():.1f} %)"
    )
    gap = 8
    rows = []
    for left, top, w, h in CROPS:
        pair = [
            np.kron(images[r][top : top + h, left : left + w], np.ones((ZOOM, ZOOM, 1), np.uint8))
            for r in (False, True)
        ]
        white = np.full((h * ZOOM, gap, 3), 255, np.uint8)
        rows.append(np.concatenate([pair[0], white, pair[1]], axis=1))
    white = np.full((gap, rows[0].shape[1], 3), 255, np.uint8)
    out = np.concatenate([rows[0], white, rows[1]], axis=0)
    pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(out, "RGB").save(args.out)
    print(f"wrote {args.out} (left: render.pixel_shadows = false; right: true)")


if __name__ == "__main__":
    main()
