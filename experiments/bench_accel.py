"""Brute force against cluster culling: where does the acceleration structure win?

    .venv/bin/python -m experiments.bench_accel [--width 640 --height 480]

Renders a room holding a mesh sphere of growing triangle count (icospheres of
80 to 20,480 triangles) with a shadowing point light, with
`render.acceleration` "none" and "clusters", times the lightmap pass (shadow
rays) and the camera pass (primary rays) warm, checks that both give the same
image, and prints the table and the crossing point. `spectralgrad.rays.accel.
ACCELERATE_ABOVE` (what "auto" uses) should sit at that crossing point.
"""

from __future__ import annotations

import argparse
import functools
import pathlib
import tempfile

import numpy as np
import trimesh

from experiments.timing import warm_time


def scene_config(mesh: pathlib.Path, mode: str, width: int, height: int) -> dict:
    return {
        "wavelengths": {"bins": 16},
        "render": {
            "width": width,
            "height": height,
            "texel_density": 4.0,
            "acceleration": mode,
            # a rule of the pinhole pass only: both ray queries under texel shadows
            "pixel_shadows": False,
        },
        "camera": {"position": [0.0, 1.0, 4.5], "look_at": [0.0, 0.0, 0.0], "fov": 60.0},
        "ambient": {"intensity": 0.05},
        "lights": {"lamp": {"position": [1.5, 3.5, 2.0], "intensity": 10.0}},
        "materials": {"wall": {"diffuse": 0.7}, "ball": {"diffuse": 0.5, "specular": 0.3}},
        "objects": {
            "room": {
                "type": "room",
                "scale": 10.0,
                "position": [0.0, 4.0, 0.0],
                "material": "wall",
            },
            "ball": {"type": "mesh", "file": str(mesh), "material": "ball", "smooth": True},
        },
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--subdivisions", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    args = p.parse_args(argv)

    import spectralgrad as sg
    from spectralgrad.passes import compose as renderer

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for sub in args.subdivisions:
            mesh = pathlib.Path(tmp) / f"ball{sub}.ply"
            trimesh.creation.icosphere(subdivisions=sub, radius=1.0).export(mesh)
            result = {}
            images = {}
            for mode in ("none", "clusters"):
                scene = sg.load_scene(scene_config(mesh, mode, args.width, args.height))
                st, data, params = scene.structure, scene.data, scene.params
                lm = renderer.lightmap_jit(st, data, params)
                result[mode] = (
                    warm_time(
                        functools.partial(renderer.lightmap_jit, st, data, params), args.repeats
                    ),
                    warm_time(
                        functools.partial(renderer.camera_jit, st, data, params, lm), args.repeats
                    ),
                )
                images[mode] = np.asarray(renderer.camera_jit(st, data, params, lm))
            diff = float(np.abs(images["none"] - images["clusters"]).max())
            rows.append((scene.structure.triangle_count, result["none"], result["clusters"], diff))

    print(f"{args.width}x{args.height}, warm medians of {args.repeats} (seconds)")
    print(
        f"{'triangles':>9}  {'brute lightmap':>14} {'camera':>8}  {'clusters lightmap':>17} "
        f"{'camera':>8}  {'speed-up':>8}  {'max |diff|':>10}"
    )
    crossing = None
    for n, (bl, bc), (cl, cc), diff in rows:
        speed = (bl + bc) / (cl + cc)
        if crossing is None and speed > 1:
            crossing = n
        print(
            f"{n:>9}  {bl:>14.4f} {bc:>8.4f}  {cl:>17.4f} {cc:>8.4f}  {speed:>7.2f}x  {diff:>10.2e}"
        )
    print(
        f"cluster culling wins from about {crossing} triangles"
        if crossing
        else "cluster culling never won in this range"
    )


if __name__ == "__main__":
    main()
