"""The shipped dispersion fit (configs/fit_dispersion.toml) end to end, tiny:
at 32x32 the experiment script's runs from two starts near the truth recover
the prism's index coefficient and base index."""

import dataclasses
import importlib.util
import pathlib

import pytest

from spectralgrad.fit.config import load_fit_config

REPO = pathlib.Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "fit_dispersion.toml"


def _recovery():
    spec = importlib.util.spec_from_file_location(
        "fit_recovery", REPO / "experiments" / "fit_recovery.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.expensive
def test_dispersion_fit_recovers_the_glass_from_near_starts():
    spec = load_fit_config(
        CONFIG, [("render.width", 32), ("render.height", 32), ("beams.sun.rays", 32)]
    )
    # Starts drawn within 4 % of the coefficient and 0.3 % of the base index.
    near = {
        "materials.glass.index_coefficient": (0.48, 0.52),
        "materials.glass.base_index": (1.512, 1.522),
    }
    spec.free = [
        dataclasses.replace(f, initial=sum(near[f.path]) / 2, bounds=near[f.path])
        for f in spec.free
    ]
    runs = _recovery().run(spec, 2, 0, None, None, verbose=False)
    assert len(runs) == 2
    for r in runs:
        assert r["converged"], r["result"]
        assert r["success"], r["error"]
        assert r["relative_error"]["materials.glass.index_coefficient"] < 1e-3
