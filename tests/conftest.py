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
    yield
