"""`spectralgrad` in a subprocess, as a user's shell runs it."""

from __future__ import annotations

import os
import pathlib
import signal
import socket
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]


def cli_command(*args) -> list[str]:
    """`spectralgrad ARGS` as this interpreter runs it."""
    return [sys.executable, "-m", "spectralgrad.cli.main", *map(str, args)]


def cli_env() -> dict:
    """The environment of the test run, on the CPU."""
    return dict(os.environ, JAX_PLATFORMS="cpu")


def process_env(devices: int = 1) -> dict:
    """`cli_env` for one of several processes (`--coordinator`): `devices`
    CPU devices, no compilation cache (each process compiles its own)."""
    return dict(cli_env(), SPECTRALGRAD_XLA_CACHE="off", SPECTRALGRAD_CPU_DEVICES=str(devices))


def free_port() -> int:
    """A TCP port free on 127.0.0.1 (for a coordinator)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_cli(*args, cwd=REPO, timeout=600, env=None, **kw) -> subprocess.CompletedProcess:
    """Run `spectralgrad ARGS` to the end, its text output captured. `env`:
    the child's environment (default `cli_env()`)."""
    return subprocess.run(
        cli_command(*args),
        cwd=cwd,
        capture_output=True,
        text=True,
        env=cli_env() if env is None else env,
        timeout=timeout,
        **kw,
    )


def spawn_cli(*args, env=None, **kw) -> subprocess.Popen:
    """Start `spectralgrad ARGS` with SIGINT at its default disposition.

    A shell without job control starts background jobs with SIGINT ignored,
    and an ignored disposition is inherited, so Python in the child would
    install no KeyboardInterrupt handler. A Python-level handler here is
    reset to the default by exec, which is what a terminal gives the child.
    (No preexec_fn: forking a process that runs JAX threads warns.) `env`:
    the child's environment (default `cli_env()`)."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        env = cli_env() if env is None else env
        return subprocess.Popen(cli_command(*args), env=env, text=True, **kw)
    finally:
        signal.signal(signal.SIGINT, old)


def interrupt_at_checkpoint(proc, path, what: str = "the fit") -> str:
    """Send SIGINT to `proc` once the JSON file at `path` says `"status":
    "running"` (a fit's checkpoint); return its standard error. The pipes are
    closed and the process is gone even when this fails."""
    import json
    import time

    import pytest

    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            if path.exists() and json.loads(path.read_text()).get("status") == "running":
                break
            assert proc.poll() is None, proc.communicate()
            time.sleep(0.2)
        else:
            pytest.fail(f"{what} never checkpointed")
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate()  # close the pipes even when the test fails
    return stderr


# The XLA flag of its CPU backend's optimisation level (the suite's is 0).
XLA_LEVEL_FLAG = "xla_backend_optimization_level"


def default_xla_level(env: dict) -> dict:
    """`env` with XLA's default optimisation of its CPU code, not the suite's
    level 0 (`tests/conftest.py`): for what must be measured as a user's
    process runs, such as its peak memory (compiling at level 0 takes less)."""
    flags = env.get("XLA_FLAGS", "").split()
    kept = " ".join(f for f in flags if XLA_LEVEL_FLAG not in f)
    return {**env, "XLA_FLAGS": kept}
