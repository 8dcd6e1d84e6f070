"""How many cores each pass keeps busy: wall time and CPU time per warm call.

    .venv/bin/python -m experiments.bench_cores
    .venv/bin/python -m experiments.bench_cores --rounds 3 --json experiments/out/cores.json

For each pass (the room's lightmap, camera-only and full render at 640×480, the
prism's lightmap with its beam pass, and the gradient of an image loss on the
room at 160×120) it times warm calls in a child process, once with every core
the process may use and once pinned to one core (`os.sched_setaffinity`), the
two alternated round by round so that a drift in the host's speed hits both.
Each row prints the median wall time, the CPU time per call over the wall time
("cores busy": 1.0 means one core's worth of work), and the speed-up that the
other cores give. The process's CPU time (`time.process_time`) counts every
thread of XLA's pool.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys

CASES = ("room lightmap", "room camera", "room full", "prism lightmap+beams", "room grad 160x120")


def _child(case: str, repeats: int) -> dict:
    """Run in a child process: warm wall and CPU time per call of one case."""
    import time

    import jax
    import jax.numpy as jnp

    import spectralgrad as sg

    if case.startswith("room grad"):
        scene = sg.load_scene("configs/room.toml", [("render.width", 160), ("render.height", 120)])
        render = sg.make_renderer(scene)
        target = render(scene.params)
        grad = jax.jit(jax.grad(lambda p: jnp.mean((render(p) - target) ** 2)))

        def fn():
            return grad(scene.params)
    else:
        config = "configs/prism.toml" if case.startswith("prism") else "configs/room.toml"
        scene = sg.load_scene(config, [("render.width", 640), ("render.height", 480)])
        lit = sg.light_scene(scene, scene.params)
        if case.endswith("camera"):

            def fn():
                return sg.render_camera(scene, scene.params, lit)
        elif case.endswith("full"):

            def fn():
                return sg.render_camera(scene, scene.params, sg.light_scene(scene, scene.params))
        else:

            def fn():
                return sg.light_scene(scene, scene.params)

    jax.block_until_ready(fn())  # compile
    walls, cpus = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn())
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return {"wall_s": statistics.median(walls), "cpu_s": statistics.median(cpus)}


def _run(case: str, repeats: int, one_core: bool) -> dict:
    code = (
        "import json, os, sys\n"
        + (f"os.sched_setaffinity(0, {{{min(os.sched_getaffinity(0))}}})\n" if one_core else "")
        + "from experiments.bench_cores import _child\n"
        + f"print(json.dumps(_child({case!r}, {repeats})))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=_ROOT
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


_ROOT = pathlib.Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=2, help="alternated rounds (default 2)")
    p.add_argument("--repeats", type=int, default=5, help="warm calls per measurement")
    p.add_argument("--cases", nargs="*", default=list(CASES), choices=CASES)
    p.add_argument("--json", help="also write the numbers to this file")
    args = p.parse_args(argv)
    cores = len(os.sched_getaffinity(0))
    print(f"{cores} cores available; median of {args.repeats} warm calls, {args.rounds} rounds")
    print(f"{'pass':<22} {'all cores':>10} {'busy':>6} {'1 core':>10} {'busy':>6} {'speed-up':>9}")
    rows = []
    for case in args.cases:
        results = {"all": [], "one": []}
        for _ in range(args.rounds):
            results["all"].append(_run(case, args.repeats, one_core=False))
            results["one"].append(_run(case, args.repeats, one_core=True))
        row = {"pass": case}
        for key, runs in results.items():
            row[f"{key}_wall_s"] = min(r["wall_s"] for r in runs)
            row[f"{key}_busy"] = statistics.median(r["cpu_s"] / r["wall_s"] for r in runs)
        row["speed_up"] = row["one_wall_s"] / row["all_wall_s"]
        rows.append(row)
        print(
            f"{case:<22} {row['all_wall_s'] * 1e3:>8.1f}ms {row['all_busy']:>6.2f}"
            f" {row['one_wall_s'] * 1e3:>8.1f}ms {row['one_busy']:>6.2f} {row['speed_up']:>8.2f}×"
        )
    if args.json:
        pathlib.Path(args.json).write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
