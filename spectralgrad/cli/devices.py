"""How many devices the command line shows JAX a CPU as.

XLA:CPU runs the iterations of a pass's loop one after another on one device,
and spreads only some operations over the cores; split across one CPU device
per core (`passes.devices`), the room's camera and lightmap passes at 640x480
measured 1.4x faster on two cores (`experiments/bench_devices.py`). The count
is fixed when JAX starts its CPU backend, so the command line sets it first:
one device per core this process may run on, or `SPECTRALGRAD_CPU_DEVICES`. A
GPU's devices are its own; this sets only the CPU's. The library leaves JAX as
it is: a Python user calls `jax.config.update("jax_num_cpu_devices", N)` before
the first computation.
"""

from __future__ import annotations

import os

from spectralgrad.errors import ConfigError

__all__ = ["cpu_devices", "show_cpu_devices"]

VARIABLE = "SPECTRALGRAD_CPU_DEVICES"


def cpu_devices() -> int:
    """The CPU device count: `$SPECTRALGRAD_CPU_DEVICES`, else the cores this
    process may run on."""
    value = os.environ.get(VARIABLE, "").strip()
    if value:
        try:
            count = int(value)
        except ValueError:
            count = 0
        if count < 1:
            raise ConfigError(VARIABLE, "expected a positive integer", value)
        return count
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def show_cpu_devices(count: int | None = None) -> int:
    """Show JAX's CPU backend as `count` devices (default `cpu_devices()`), and
    return the count set (0 when none was: `XLA_FLAGS=--xla_force_host_platform_device_count`
    is set and wins, or JAX has already started: `main` called from Python
    after a computation, where the count can no longer change)."""
    if "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""):
        return 0
    import jax

    count = cpu_devices() if count is None else count
    try:
        jax.config.update("jax_num_cpu_devices", count)
    except RuntimeError:  # the backend has started: its count stays
        return 0
    return count
