"""What `sg.render`'s value checks cost: `checks.check_params` against the render.

    .venv/bin/python -m experiments.bench_checks configs/room.toml --repeats 30

Times the check alone on a changed parameter pytree (median of `--repeats`),
and a camera-only render (the lit textures reused: the cheapest call that
runs the check) with and without it, alternating the two.
"""

from __future__ import annotations

import argparse
import statistics

import jax

from experiments.timing import warm_time


def main(argv=None):
    import spectralgrad as sg
    from spectralgrad.config import checks
    from spectralgrad.passes import compose as renderer

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("config", nargs="?", default="configs/room.toml")
    p.add_argument("--repeats", type=int, default=30)
    args = p.parse_args(argv)
    scene = sg.load_scene(args.config)
    moved = sg.replace(scene.params, "camera.fov", 50.0)  # camera only: textures reused
    sg.render(scene, moved)  # compile both passes
    check = warm_time(lambda: checks.check_params(scene, moved), args.repeats, warmup=False)
    with_check, without = [], []
    real = renderer.check_params
    for _ in range(args.repeats):
        with_check.append(warm_time(lambda: sg.render(scene, moved), 1, warmup=False))
        renderer.check_params = lambda *a: None
        try:
            without.append(warm_time(lambda: sg.render(scene, moved), 1, warmup=False))
        finally:
            renderer.check_params = real
    s = scene.structure
    leaves = len(jax.tree_util.tree_leaves(scene.params))
    print(f"{args.config}: {s.width}x{s.height}, {leaves} parameter arrays")
    print(f"check_params alone:            {check * 1e3:8.2f} ms (median of {args.repeats})")
    print(f"camera-only render with check: {statistics.median(with_check) * 1e3:8.2f} ms")
    print(f"camera-only render without:    {statistics.median(without) * 1e3:8.2f} ms")


if __name__ == "__main__":
    main()
