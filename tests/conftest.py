"""Test set-up: float64 available everywhere (float32 scenes stay float32), and
no persistent compilation cache: the command line turns one on, and tests that
call it in-process (or in a subprocess) must not write to the user's cache or
depend on what an earlier run left there."""

import os

os.environ["SPECTRALGRAD_XLA_CACHE"] = "off"

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True)
def _no_jax_cache_leak():
    """A test that turns the persistent cache on (the command line in-process)
    fails, and the cache is off again for the next test."""
    before = jax.config.jax_compilation_cache_dir
    yield
    after = jax.config.jax_compilation_cache_dir
    if after != before:
        jax.config.update("jax_compilation_cache_dir", before)
        pytest.fail(f"the test left JAX's persistent compilation cache at {after!r}")
