"""How many devices the command line shows JAX a CPU as.

XLA:CPU runs the iterations of a pass's loop one after another on one device,
and spreads only some operations over the cores; split across one CPU device
per core (`passes.devices`), the room's camera and lightmap passes at 640x480
measured 1.2-1.6x faster on two cores than in a process showing one device,
and the room at 1920x1080 within 12 % of it (`experiments/bench_devices.py
--processes`, docs/devices.md). The count
is fixed when JAX starts its CPU backend, so the command line sets it first:
one device per core this process may run on, or `SPECTRALGRAD_CPU_DEVICES`.
The cores are those of the process's CPU affinity, capped by a cgroup's CPU
quota where one is set (a container given 2 CPUs of a 16-core host runs on 2:
16 devices there would each hold a copy of the passes' replicated arrays, and
time-share 2 cores). A
GPU's devices are its own; this sets only the CPU's. The library leaves JAX as
it is: a Python user calls `jax.config.update("jax_num_cpu_devices", N)` before
the first computation.
"""

from __future__ import annotations

import math
import os
import pathlib

from spectralgrad.errors import ConfigError

__all__ = ["cpu_cores", "cpu_devices", "cpu_quota", "show_cpu_devices"]

VARIABLE = "SPECTRALGRAD_CPU_DEVICES"


def cpu_quota(root: str = "/sys/fs/cgroup") -> int | None:
    """The CPUs a cgroup's quota allows this process (rounded up), or None
    where no quota is set: cgroup v2's `cpu.max` ("max 100000" or "200000
    100000"), else v1's `cpu.cfs_quota_us` over `cpu.cfs_period_us`."""
    base = pathlib.Path(root)
    try:
        quota, period = (base / "cpu.max").read_text().split()[:2]
    except (OSError, ValueError):
        try:
            quota = (base / "cpu" / "cpu.cfs_quota_us").read_text().strip()
            period = (base / "cpu" / "cpu.cfs_period_us").read_text().strip()
        except OSError:
            return None
    try:
        q, t = int(quota), int(period)
    except ValueError:  # "max": no quota
        return None
    if q <= 0 or t <= 0:  # v1's -1: no quota
        return None
    return max(1, math.ceil(q / t))


def cpu_cores() -> int:
    """The cores this process may run on: its CPU affinity, capped by a
    cgroup's CPU quota."""
    if hasattr(os, "sched_getaffinity"):
        cores = len(os.sched_getaffinity(0))
    else:
        cores = os.cpu_count() or 1
    quota = cpu_quota()
    return max(1, min(cores, quota) if quota else cores)


def cpu_devices() -> int:
    """The CPU device count: `$SPECTRALGRAD_CPU_DEVICES`, else `cpu_cores()`."""
    value = os.environ.get(VARIABLE, "").strip()
    if value:
        try:
            count = int(value)
        except ValueError:
            count = 0
        if count < 1:
            raise ConfigError(VARIABLE, "expected a positive integer", value)
        return count
    return cpu_cores()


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
