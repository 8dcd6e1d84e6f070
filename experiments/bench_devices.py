"""Each pass on one device against the same pass split across every device.

    .venv/bin/python -m experiments.bench_devices
    .venv/bin/python -m experiments.bench_devices --rounds 3 --json experiments/out/devices.json

The process shows its CPU as one device per core (`cli.devices.show_cpu_devices`,
as the command line does; `SPECTRALGRAD_CPU_DEVICES` overrides) and times warm
calls of each case with `render.devices = 1` and with `render.devices = "auto"`
(every device), the two alternated round by round so that a drift in the
host's speed hits both. Cases: the room's lightmap, camera-only and full render
at 640x480 and 1920x1080, the prism's lightmap with its beam pass and its
camera pass (glass: the general camera path) at 640x480, and the gradient of an
image loss on the room at 160x120. Each row prints the median wall time per
call on one device and on all, the speed-up, and the cores busy (CPU time over
wall time: 1.0 is one core's worth of work) of each.

    .venv/bin/python -m experiments.bench_devices --processes --rounds 3

compares processes instead, as the command line starts them: each round of a
case runs one process whose CPU shows as one device
(`SPECTRALGRAD_CPU_DEVICES=1`) and one whose CPU shows as one device per core
(`render.devices = "auto"`), in alternating order. Inside one process that
shows the CPU as several devices, a pass on one of them measured slower than
the same pass in a process that shows one device, which favours the split.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import time

from spectralgrad.cli.devices import show_cpu_devices

CASES = (
    ("room lightmap", "configs/room.toml", (640, 480), "lightmap"),
    ("room camera", "configs/room.toml", (640, 480), "camera"),
    ("room full", "configs/room.toml", (640, 480), "full"),
    ("room camera 1080p", "configs/room.toml", (1920, 1080), "camera"),
    ("room full 1080p", "configs/room.toml", (1920, 1080), "full"),
    ("prism lightmap+beams", "configs/prism.toml", (640, 480), "lightmap"),
    ("prism camera", "configs/prism.toml", (640, 480), "camera"),
    ("room grad 160x120", "configs/room.toml", (160, 120), "grad"),
)


def _call(config: str, size: tuple[int, int], what: str, devices):
    """A function of no arguments running one warm call of the case."""
    import jax
    import jax.numpy as jnp

    import spectralgrad as sg

    sets = [("render.width", size[0]), ("render.height", size[1]), ("render.devices", devices)]
    scene = sg.load_scene(config, sets)
    if what == "grad":
        render = sg.make_renderer(scene)
        target = render(scene.params)
        grad = jax.jit(jax.grad(lambda p: jnp.mean((render(p) - target) ** 2)))
        return lambda: grad(scene.params)
    lit = sg.light_scene(scene)
    if what == "lightmap":
        return lambda: sg.light_scene(scene)
    if what == "camera":
        return lambda: sg.render_camera(scene, scene.params, lit)
    return lambda: sg.render_camera(scene, scene.params, sg.light_scene(scene))


def _time(fn, repeats: int) -> tuple[float, float]:
    """Median wall seconds per call and CPU seconds over wall seconds."""
    import jax

    jax.block_until_ready(fn())
    walls = []
    cpu0, wall0 = time.process_time(), time.perf_counter()
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        walls.append(time.perf_counter() - t)
    busy = (time.process_time() - cpu0) / (time.perf_counter() - wall0)
    return statistics.median(walls), busy


def _child(name: str, devices: str, repeats: int) -> None:
    """One case in this process on `devices` (1 or auto): one JSON line."""
    show_cpu_devices()
    import jax

    (config, size, what) = next(c[1:] for c in CASES if c[0] == name)
    d = 1 if devices == "1" else "auto"
    wall, busy = _time(_call(config, size, what, d), repeats)
    print(json.dumps({"wall": wall, "busy": busy, "devices": jax.device_count()}))


def _in_process(config, size, what, rounds: int, repeats: int):
    """Both settings in this process, alternated: wall times and busy per
    setting, and this process's device count."""
    import jax

    calls = {d: _call(config, size, what, d) for d in (1, "auto")}
    times = {1: [], "auto": []}
    busy = {1: [], "auto": []}
    for _ in range(rounds):
        for d in (1, "auto"):
            wall, b = _time(calls[d], repeats)
            times[d].append(wall)
            busy[d].append(b)
    return times, busy, jax.device_count()


def _in_processes(name: str, rounds: int, repeats: int):
    """Each round, a one-device process and a one-device-per-core process,
    in alternating order: wall times and busy per setting, and the second
    kind's device count."""
    times = {1: [], "auto": []}
    busy = {1: [], "auto": []}
    count = None
    for r in range(rounds):
        for d in (1, "auto") if r % 2 == 0 else ("auto", 1):
            env = dict(os.environ)
            if d == 1:
                env["SPECTRALGRAD_CPU_DEVICES"] = "1"
            done = subprocess.run(
                [sys.executable, "-m", "experiments.bench_devices", "--child", name, str(d)]
                + ["--repeats", str(repeats)],
                env=env,
                capture_output=True,
                text=True,
            )
            if done.returncode:
                sys.stderr.write(done.stderr)
                raise SystemExit(f"{name} on devices={d}: exit {done.returncode}")
            row = json.loads(done.stdout.strip().splitlines()[-1])
            times[d].append(row["wall"])
            busy[d].append(row["busy"])
            if d == "auto":
                count = row["devices"]
    return times, busy, count


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=2, help="alternated rounds per case")
    parser.add_argument("--repeats", type=int, default=5, help="warm calls per round")
    parser.add_argument("--cases", nargs="*", help="names of cases to run (default: all)")
    parser.add_argument("--json", type=pathlib.Path, help="also write the numbers here")
    parser.add_argument(
        "--processes",
        action="store_true",
        help="one process per setting and round, as the command line starts them",
    )
    parser.add_argument("--child", nargs=2, metavar=("CASE", "DEVICES"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        _child(*args.child, args.repeats)
        return 0
    if args.processes:
        print("one process per setting and round: 1 device against one per core")
    else:
        count = show_cpu_devices()
        import jax

        asked = f"set to {count}" if count else "as JAX had them"
        print(f"{jax.device_count()} {jax.default_backend()} devices ({asked})")
    rows = []
    print(f"{'case':24s} {'1 device':>10s} {'all':>10s} {'speed-up':>9s}  cores busy (1 / all)")
    for name, config, size, what in CASES:
        if args.cases and name not in args.cases:
            continue
        if args.processes:
            times, busy, count = _in_processes(name, args.rounds, args.repeats)
        else:
            times, busy, count = _in_process(config, size, what, args.rounds, args.repeats)
        one, every = statistics.median(times[1]), statistics.median(times["auto"])
        row = {
            "case": name,
            "one_device_ms": 1000 * one,
            "all_devices_ms": 1000 * every,
            "speedup": one / every,
            "busy_one": statistics.median(busy[1]),
            "busy_all": statistics.median(busy["auto"]),
            # every round's time: across processes a pass can run at one of
            # two speeds, which a median of few rounds hides
            "one_device_rounds_ms": [1000 * t for t in times[1]],
            "all_devices_rounds_ms": [1000 * t for t in times["auto"]],
            "devices": count,
            "processes": args.processes,
        }
        rows.append(row)
        print(
            f"{name:24s} {row['one_device_ms']:8.1f}ms {row['all_devices_ms']:8.1f}ms"
            f" {row['speedup']:8.2f}x  {row['busy_one']:.2f} / {row['busy_all']:.2f}",
            flush=True,
        )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
