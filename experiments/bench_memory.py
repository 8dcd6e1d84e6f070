"""`info`'s estimated peak memory against the peak RSS a render really reaches.

    .venv/bin/python -m experiments.bench_memory
    .venv/bin/python -m experiments.bench_memory configs/room.toml --set render.texel_density=40
    SPECTRALGRAD_CPU_DEVICES=16 .venv/bin/python -m experiments.bench_memory configs/room.toml
    .venv/bin/python -m experiments.bench_memory --fit
    .venv/bin/python -m experiments.bench_memory --fit configs/fit_dispersion.toml --solver bfgs

Each case runs `spectralgrad info` for the estimate, then `spectralgrad render`
in a fresh subprocess with the persistent XLA cache off (as on a fresh
machine: the render compiles its programs, and compiling is part of the peak),
and prints the estimate, the child's peak RSS and their ratio. With no config,
every scene config in `configs/` at its own size, and the room at larger
images, supersampling and texel densities. The estimate is meant to be an
upper bound: a ratio below 1 is an estimate too low (the render could pass
the memory check and still run out). The renders show the CPU as the command
line does (one device per core, or `SPECTRALGRAD_CPU_DEVICES`), and each
device holds its own copy of the passes' replicated arrays: the first line
says how many. With `--fit`, the same for `spectralgrad fit` (two solver
steps: the gradient is compiled and run) and `scene.estimated_fit_bytes`, on
every fit config in `configs/` and on a fit of the room's lamp intensity from
one 640x480 image.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import re
import subprocess
import sys
import tempfile

from experiments.render_all import scene_configs

ROOT = pathlib.Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "spectralgrad"]
ROOM = "configs/room.toml"
# Runs the command in argv as its child and prints "EXIT_CODE MAXRSS_KIB". A
# process's peak RSS (`ru_maxrss`) includes the memory of the process it was
# forked from, up to its `exec`: Linux records the old address space's peak
# when `exec` replaces it, and with `vfork` that is the parent's own. Spawned
# from a large process (a pytest worker that has run hundreds of tests holds
# about 4 GiB), the render's peak would read as the parent's; spawned from
# this small interpreter, it reads as its own.
LAUNCHER = """
import os, subprocess, sys
child = subprocess.Popen(sys.argv[1:], stdout=subprocess.DEVNULL)
_, status, usage = os.wait4(child.pid, 0)
print(os.waitstatus_to_exitcode(status), usage.ru_maxrss)
"""
ROOM_CASES = (
    ("room 1920x1080", ["--set", "render.width=1920", "--set", "render.height=1080"]),
    ("room 3840x2160", ["--set", "render.width=3840", "--set", "render.height=2160"]),
    ("room supersampling 4", ["--set", "render.supersampling=4"]),
    ("room 40 texels per unit", ["--set", "render.texel_density=40"]),
)


def peak_rss(command: list[str], env: dict | None = None) -> tuple[int, float]:
    """`(exit code, peak RSS in MiB)` of `command`, run in `ROOT` through
    `LAUNCHER` (its standard output dropped)."""
    done = subprocess.run(
        [sys.executable, "-c", LAUNCHER, *command],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
    )
    code, _, maxrss = done.stdout.strip().rpartition(" ")
    if done.returncode or not maxrss.isdigit():
        raise SystemExit(f"could not measure {command}: {done.stderr.strip()[-2000:]}")
    return int(code), int(maxrss) / 1024  # KiB -> MiB


def measure(config: str, sets: list[str], env: dict | None = None) -> tuple[int, float, int]:
    """`(estimate MiB, peak RSS MiB, render's exit code)` of one case, with
    `env` added to this process's environment."""
    env = {**os.environ, **(env or {}), "SPECTRALGRAD_XLA_CACHE": "off"}
    info = subprocess.run(
        [*CLI, "info", config, *sets], capture_output=True, text=True, env=env, cwd=ROOT
    )
    found = re.search(r"estimated peak memory: ([\d.]+) (MiB|GiB)", info.stdout)
    if info.returncode or not found:
        raise SystemExit(f"{config}: info failed: {info.stderr.strip()}")
    estimate = float(found.group(1)) * (1024 if found.group(2) == "GiB" else 1)
    with tempfile.TemporaryDirectory() as tmp:
        code, peak = peak_rss([*CLI, "render", config, *sets, "-o", f"{tmp}/x.npy"], env)
    return round(estimate), peak, code


ROOM_FIT = f"""
scene = "{ROOT / ROOM}"

[[targets]]
name = "room"

[[free]]
path = "lights.lamp.intensity"
initial = 20.0
bounds = [1.0, 100.0]
"""


# Prints `estimated_fit_bytes` of the fit config in argv[1] (`--set`s after
# it), with the CPU shown as `spectralgrad fit` shows it, so that
# `render.devices = "auto"` resolves as in the fit itself, and with the
# devices a fit from one start runs on (`one_start_spec`).
FIT_ESTIMATE = """
import sys
from spectralgrad.cli.devices import show_cpu_devices
show_cpu_devices()
from spectralgrad.config.paths import parse_assignment
from spectralgrad.fit.config import load_fit_config
from spectralgrad.fit.starts import one_start_spec
from spectralgrad.scene.checks import estimated_fit_bytes
spec = load_fit_config(sys.argv[1], [parse_assignment(s) for s in sys.argv[2:]])
spec = one_start_spec(spec)  # the devices `spectralgrad fit` runs one start on
print(estimated_fit_bytes([t.scene.structure for t in spec.targets]))
"""


def measure_fit(
    config: str, env: dict | None = None, sets: list[str] = (), solver: str | None = None
) -> tuple[int, float, int]:
    """`(estimate MiB, peak RSS MiB, fit's exit code)` of a fit config's
    first two solver steps, with `--set`s on its scenes (["KEY=VALUE", ...])
    and another solver."""
    env = {**os.environ, **(env or {}), "SPECTRALGRAD_XLA_CACHE": "off"}
    done = subprocess.run(
        [sys.executable, "-c", FIT_ESTIMATE, config, *sets],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
    )
    if done.returncode or not done.stdout.strip().isdigit():
        raise SystemExit(f"{config}: could not estimate the fit: {done.stderr.strip()[-2000:]}")
    estimate = int(done.stdout) / 2**20
    with tempfile.TemporaryDirectory() as tmp:
        command = [*CLI, "fit", config, "-o", f"{tmp}/fit", "--max-steps", "2", "--quiet"]
        command += [a for s in sets for a in ("--set", s)]
        command += ["--solver", solver] if solver else []
        code, peak = peak_rss(command, env)
    return round(estimate), peak, 0 if code == 3 else code  # 3: not converged in 2 steps


def fit_cases(tmp: str) -> list[tuple[str, str]]:
    room = pathlib.Path(tmp) / "fit_room.toml"
    room.write_text(ROOM_FIT)
    configs = sorted((ROOT / "configs").glob("fit_*.toml"))
    return [(c.name, str(c)) for c in configs] + [("room lamp intensity", str(room))]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("config", nargs="?")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--fit", action="store_true", help="measure fits, not renders")
    p.add_argument("--solver", help="with --fit: the fits' solver (default: each config's)")
    args = p.parse_args(argv)
    if args.fit:
        with tempfile.TemporaryDirectory() as tmp:
            cases = fit_cases(tmp) if not args.config else [(args.config, args.config)]
            rows = [(n, *measure_fit(c, sets=args.set, solver=args.solver)) for n, c in cases]
            _table(rows, "fit")
        return
    if args.config:
        cases = [(args.config, args.config, [a for s in args.set for a in ("--set", s)])]
    else:
        cases = [(c.name, str(c.relative_to(ROOT)), []) for c in scene_configs()]
        cases += [(name, ROOM, sets) for name, sets in ROOM_CASES]
    _table([(name, *measure(config, sets)) for name, config, sets in cases], "render")


def _table(rows, command: str) -> None:
    from spectralgrad.cli.devices import cpu_devices

    print(f"CPU devices: {cpu_devices()}")
    print(f"{'case':<26} {'estimate MiB':>12} {'peak RSS MiB':>12} {'ratio':>6}")
    worst = None
    for name, estimate, peak, code in rows:
        if code:
            print(f"{name:<26} {estimate:>12} {command + ' exit ' + str(code):>12}")
            continue
        ratio = estimate / peak
        worst = ratio if worst is None else min(worst, ratio)
        print(f"{name:<26} {estimate:>12} {peak:>12.0f} {ratio:>6.2f}")
    if worst is not None:
        print(f"lowest ratio: {worst:.2f}" + ("  (below 1: the estimate is too low)" * (worst < 1)))


if __name__ == "__main__":
    main()
