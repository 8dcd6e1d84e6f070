"""A batch of fit starts on one process against the same batch dealt out over
several processes on this machine (`spectralgrad fit --starts N --coordinator`).

    .venv/bin/python -m experiments.bench_fit_processes
    .venv/bin/python -m experiments.bench_fit_processes configs/fit_fluorescence.toml \\
        --starts 4 --processes 2 --rounds 2 --json experiments/out/fit_processes.json

Each round runs the command once as one process and once as `--processes`
processes joined on 127.0.0.1 (alternated, so that a drift in the host's speed
hits both), every process with `SPECTRALGRAD_CPU_DEVICES=1` (one CPU device)
and the persistent compilation cache off (each process compiles the fit, as a
fresh run does). It prints per run the wall time of the whole command (start
of the processes to the last one's exit) and the batch's own (`starts.json`'s
`wall_time`: the starts, and across processes the wait for the last of them),
and checks that both wrote the same best loss.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import socket
import subprocess
import sys
import tempfile
import time

import jax


def _env() -> dict:
    return dict(
        os.environ, JAX_PLATFORMS="cpu", SPECTRALGRAD_XLA_CACHE="off", SPECTRALGRAD_CPU_DEVICES="1"
    )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(config: str, out: pathlib.Path, starts: int, seed: int, processes: int) -> dict:
    """One run of the batch; its wall times and best loss."""
    command = [sys.executable, "-m", "spectralgrad.cli.main", "fit", config, "-o", str(out)]
    command += ["--starts", str(starts), "--seed", str(seed), "--quiet"]
    if processes > 1:
        address = f"127.0.0.1:{_free_port()}"
        commands = [
            command
            + ["--coordinator", address, "--num-processes", str(processes), "--process-id", str(i)]
            for i in range(processes)
        ]
    else:
        commands = [command]
    begun = time.perf_counter()
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.PIPE, "text": True}
    procs = [subprocess.Popen(c, env=_env(), **quiet) for c in commands]
    try:
        errors = [p.communicate(timeout=1800)[1] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
    wall = time.perf_counter() - begun
    for p, err in zip(procs, errors):
        if p.returncode != 0:
            raise SystemExit(f"exit {p.returncode}: {err[-2000:]}")
    report = json.loads((out / "starts.json").read_text())
    best = report["runs"][report["best"]]
    return {
        "processes": processes,
        "command_s": wall,
        "batch_s": report["wall_time"],
        "best_loss": best["loss"],
        "devices": report["devices"],
    }


def _cpu() -> str:
    """The CPU's model name (Linux), else the machine's architecture."""
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("config", nargs="?", default="configs/fit_fluorescence.toml")
    p.add_argument("--starts", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--processes", type=int, default=2)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--json", help="also write the rows to this file")
    args = p.parse_args(argv)
    rows = []
    print(
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; {_cpu()}, {os.cpu_count()} "
        f"CPUs, jax {jax.__version__}; {args.config} --starts {args.starts} --seed {args.seed}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for processes in (1, args.processes):
                out = pathlib.Path(tmp) / f"round{r}_{processes}"
                row = {"round": r + 1, **_run(args.config, out, args.starts, args.seed, processes)}
                rows.append(row)
                row["load_average"] = os.getloadavg()[0]
                print(
                    f"round {row['round']}, {processes} process{'es' if processes > 1 else ''}: "
                    f"command {row['command_s']:.1f} s, batch {row['batch_s']:.1f} s, "
                    f"best loss {row['best_loss']:.6e}, load average {row['load_average']:.1f}",
                    flush=True,
                )
    losses = {row["best_loss"] for row in rows}
    print("same best loss in every run" if len(losses) == 1 else f"best losses differ: {losses}")
    if args.json:
        path = pathlib.Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(rows, indent=2) + "\n")
    return rows


if __name__ == "__main__":
    main()
