"""Test set-up: float64 available everywhere (float32 scenes stay float32), and
a persistent compilation cache of this run's own: the tests compile the same
programs in many processes (workers, the command line in subprocesses), which
load what another process compiled, as the command line does for a user; the
cache starts empty, so no test depends on what an earlier run left, and the
user's cache is never touched. And which tests are `slow`."""

import atexit
import os
import shutil
import tempfile

# The first process to import this (pytest's controller, before it starts the
# workers that inherit its environment) makes the folder and removes it at exit.
# `SPECTRALGRAD_TEST_XLA_CACHE` set beforehand names a folder to use instead
# (kept: a later run then loads what this one compiled).
if not os.environ.get("SPECTRALGRAD_TEST_XLA_CACHE"):
    _cache = tempfile.mkdtemp(prefix="spectralgrad-test-xla-")
    os.environ["SPECTRALGRAD_TEST_XLA_CACHE"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
os.environ["SPECTRALGRAD_XLA_CACHE"] = os.environ["SPECTRALGRAD_TEST_XLA_CACHE"]
# Without a bound (`xla_cache.trim`): the folder is deleted at exit, and a
# bound would list its thousands of entries at every process's start.
os.environ.setdefault("SPECTRALGRAD_XLA_CACHE_MAX", "unlimited")

# LLVM's optimisation off (XLA's CPU backend at level 0, the default being
# 3), in this process and the subprocesses that inherit it: the suite
# compiles thousands of programs and runs most of them a few times, so
# compiling is most of its time (docs/performance.md#the-test-suite). XLA's
# own passes (fusion, layout, buffer assignment) are unchanged, and results
# differ from the default level's by float rounding only; the shipped
# configs are also rendered at the default level
# (`test_devices.py::test_every_shipped_config_renders_the_one_device_image`).
# An `XLA_FLAGS` that sets the level already is left as it is.
from tests.subprocesses import XLA_LEVEL_FLAG  # noqa: E402

if XLA_LEVEL_FLAG not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --{XLA_LEVEL_FLAG}=0").strip()

import jax  # noqa: E402
import pytest  # noqa: E402

from spectralgrad.cli.xla_cache import enable_compilation_cache  # noqa: E402

jax.config.update("jax_enable_x64", True)
# In-process too: the command line called in-process turns on the same folder
# and so changes nothing (`_no_jax_cache_leak`).
enable_compilation_cache()
# JAX's backends start here, with one CPU device: the command line and the
# experiments that show a CPU as one device per core (`cli.devices`), called
# in-process, then find them started and change nothing, whichever test runs
# first in a worker. Tests of several devices run in child processes.
jax.devices()


@pytest.fixture(autouse=True)
def _no_jax_cache_leak():
    """A test that moves the persistent cache (the command line in-process
    under another `SPECTRALGRAD_XLA_CACHE`) fails, and the cache is put back
    for the next test."""
    before = jax.config.jax_compilation_cache_dir
    yield
    after = jax.config.jax_compilation_cache_dir
    if after != before:
        jax.config.update("jax_compilation_cache_dir", before)
        pytest.fail(f"the test left JAX's persistent compilation cache at {after!r}")


# Modules whose tests compile a render, a fit, a gradient or a subprocess of the
# command line: seconds of CPU each (2026-12-17, e.g. test_diagnostics 7.5 s,
# test_accel 4 s, test_direct 1.8 s, test_dark_bins 0.9 s a test on average;
# docs/performance.md, "The test suite"). Their tests are `slow`, as are those
# marked one by one elsewhere: `make test-fast` (-m "not slow") leaves them out,
# `make test` runs them.
SLOW_MODULES = frozenset(
    {
        "test_accel.py",
        "test_camera_response.py",
        "test_cli.py",
        "test_colour.py",
        "test_dark_bins.py",
        "test_diagnostics.py",
        "test_direct.py",
        "test_dispersion.py",
        "test_experiments.py",
        "test_experiments_luxcore.py",
        "test_experiments_mitsuba.py",
        "test_fit.py",
        "test_fit_dispersion.py",
        "test_fit_fluorescence.py",
        "test_fit_processes.py",
        "test_fit_spectral.py",
        "test_fit_starts.py",
        "test_fluorescence.py",
        "test_front_door.py",
        "test_fuzz.py",
        "test_gradients.py",
        "test_pixel_shadows.py",
        "test_render.py",
        "test_spectral_output.py",
        "test_two_sided.py",
        "test_view.py",
        "test_view_browser.py",
    }
)


def pytest_report_header(config):
    """The cores the suite sees: the tests of the command line run on one CPU
    device per core, and timings and memory depend on how many."""
    from spectralgrad.cli.devices import cpu_cores, cpu_quota

    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return (
        f"cores: {cpu_cores()} (CPU affinity {affinity}, cgroup CPU quota {cpu_quota()}, "
        f"os.cpu_count {os.cpu_count()})"
    )


def pytest_xdist_auto_num_workers(config):
    """`-n auto`: one worker per core this process may run on, as the command
    line counts them (`cli.devices.cpu_cores`: the CPU affinity capped by a
    cgroup's CPU quota), not every CPU the host has: in a container given 2 of
    16 cores, 16 workers would time-share 2 cores with 8 times the memory."""
    from spectralgrad.cli.devices import cpu_cores

    return cpu_cores()


@pytest.hookimpl(tryfirst=True)  # before `-m` selects by the markers
def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.path.name in SLOW_MODULES:
            item.add_marker(pytest.mark.slow)
