"""Shadow rays over their candidate occluders against every triangle.

    .venv/bin/python -m experiments.bench_shadow_candidates [CONFIG] [--runs 10]

On one CPU device, in one process: the lightmap pass and the camera-only
pass compiled twice, with `raycast.shadow_candidates` (as shipped) and with
every triangle tested (the candidates replaced by none while tracing), their
compile times, and then the warm passes alternated, `--runs` rounds of 3 calls
each; prints each pass's median and minimum wall and process CPU time, how
many triangles each light tests, and whether the images are equal.
"""

from __future__ import annotations

import argparse
import contextlib
import time

from spectralgrad.cli.devices import show_cpu_devices


@contextlib.contextmanager
def every_triangle(lights, enabled: bool):
    """While tracing: no candidates, so shadow rays test every triangle."""
    original = lights.shadow_candidates
    if enabled:
        lights.shadow_candidates = lambda structure, *a: [None] * structure.light_count
    try:
        yield
    finally:
        lights.shadow_candidates = original


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", default="configs/room.toml")
    parser.add_argument("--runs", type=int, default=10)
    args = parser.parse_args(argv)
    show_cpu_devices(1)
    import jax
    import numpy as np

    import spectralgrad as sg
    from spectralgrad.optics import lights
    from spectralgrad.passes import compose

    scene = sg.load_scene(args.config, [("render.devices", 1)])
    st, data, params = scene.structure, scene.data, scene.params
    passes, lit, compile_s = {}, {}, {}
    for name, every in (("candidates", False), ("every triangle", True)):
        with every_triangle(lights, every):
            t0 = time.perf_counter()
            lm = jax.jit(lambda d, p: compose.lightmap_pass(st, d, p)).lower(data, params).compile()
            t1 = time.perf_counter()
            lit[name] = lm(data, params)
            cam = jax.jit(lambda d, p, m: compose.camera_only(st, d, p, m))
            cam = cam.lower(data, params, lit[name]).compile()
            compile_s[name] = (t1 - t0, time.perf_counter() - t1)
        passes[name] = (lm, cam)
    images = {k: np.asarray(passes[k][1](data, params, lit[k])) for k in passes}
    occluders = lit["candidates"].occluders
    if occluders is not None:
        counts = [int(n) for _, n in occluders]
        print(f"triangles tested per light: {counts} of {st.triangle_count}")
    equal = np.array_equal(images["candidates"], images["every triangle"])
    print("images equal:", equal)
    times = {(k, p, c): [] for k in passes for p in ("lightmap", "camera") for c in ("wall", "cpu")}
    for _ in range(args.runs):
        for name, (lm, cam) in passes.items():
            for _ in range(3):
                for label, call, inputs in (
                    ("lightmap", lm, (data, params)),
                    ("camera", cam, (data, params, lit[name])),
                ):
                    w0, c0 = time.perf_counter(), time.process_time()
                    jax.block_until_ready(call(*inputs))
                    times[name, label, "wall"].append(time.perf_counter() - w0)
                    times[name, label, "cpu"].append(time.process_time() - c0)
    for name in passes:
        lm_c, cam_c = compile_s[name]
        print(f"{name}: compile lightmap {lm_c:.2f} s, camera {cam_c:.2f} s")
        for label in ("lightmap", "camera"):
            wall, cpu = times[name, label, "wall"], times[name, label, "cpu"]
            print(
                f"  warm {label:<8} wall median {1e3 * np.median(wall):6.1f} ms"
                f" min {1e3 * min(wall):6.1f} | CPU median {1e3 * np.median(cpu):6.1f} ms"
                f" min {1e3 * min(cpu):6.1f}"
            )


if __name__ == "__main__":
    main()
