"""What loading a scene costs in a fresh process, before any pass compiles.

    .venv/bin/python -m experiments.bench_load
    .venv/bin/python -m experiments.bench_load configs/room.toml --rounds 3

For each config (default: every shipped scene) a child process imports
spectralgrad, then times `load_scene` and counts the XLA programs compiled
while it runs (`jax.monitoring`'s backend-compile events), with the persistent
compilation cache off. A second row times `spectralgrad info CONFIG` from the
shell's point of view (the interpreter's start-up, imports, load and the
scene checks), with the cache off as on a first run. Rows are medians of
`--rounds` child processes.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

from experiments.bench_memory import CLI, ROOT
from experiments.render_all import scene_configs

CHILD = """
import json, sys, time
t0 = time.perf_counter()
import jax
import spectralgrad as sg
import spectralgrad.scene.load
compiles = []
jax.monitoring.register_event_duration_secs_listener(
    lambda event, secs, **kw: compiles.append(secs)
    if event == "/jax/core/compile/backend_compile_duration" else None
)
t1 = time.perf_counter()
sg.load_scene(sys.argv[1])
t2 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "load_s": t2 - t1,
                  "compiles": len(compiles), "compile_s": sum(compiles)}))
"""


def measure(config: str, info: bool = True) -> dict:
    """One fresh process: import, load and compile figures, then (with `info`)
    the wall time of `spectralgrad info`."""
    env = dict(os.environ, SPECTRALGRAD_XLA_CACHE="off")
    done = subprocess.run(
        [sys.executable, "-c", CHILD, config], capture_output=True, text=True, env=env, cwd=ROOT
    )
    if done.returncode:
        raise SystemExit(f"{config}: {done.stderr.strip()[-2000:]}")
    row = json.loads(done.stdout.strip().splitlines()[-1])
    if not info:
        return row
    start = time.perf_counter()
    shown = subprocess.run(
        [*CLI, "info", config],
        capture_output=True,
        text=True,
        env=env,
        cwd=ROOT,
    )
    row["info_s"] = time.perf_counter() - start
    if shown.returncode:
        raise SystemExit(f"{config}: info failed: {shown.stderr.strip()[-2000:]}")
    return row


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("configs", nargs="*", help="scene configs (default: every shipped scene)")
    p.add_argument("--rounds", type=int, default=1)
    args = p.parse_args(argv)
    configs = args.configs or [str(c.relative_to(ROOT)) for c in scene_configs()]
    heads = ("import", "load", "compiles", "in XLA", "info")
    print(f"{'config':32s} " + " ".join(f"{h:>8s}" for h in heads))
    for config in configs:
        rows = [measure(config) for _ in range(args.rounds)]
        med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
        print(
            f"{config:32s} {med['import_s']:7.2f}s {med['load_s']:7.2f}s "
            f"{med['compiles']:8.0f} {med['compile_s']:7.2f}s {med['info_s']:7.2f}s"
        )


if __name__ == "__main__":
    main()
