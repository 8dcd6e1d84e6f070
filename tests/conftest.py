"""Test set-up: float64 available everywhere (float32 scenes stay float32)."""

import jax
import pytest

jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True)
def _no_jax_cache_leak():
    yield
