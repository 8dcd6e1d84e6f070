"""The shipped fluorescence fit: from a start near the truth, the five Gaussian
parameters come back within their tolerances (configs/fit_fluorescence.toml)."""

from __future__ import annotations

import pathlib

import pytest

from spectralgrad.fit.config import load_fit_config

REPO = pathlib.Path(__file__).resolve().parents[1]
CONFIG = REPO / "configs" / "fit_fluorescence.toml"
P = "materials.patch.fluorescence."


def _spec():
    # Small images keep it quick: the patch's glow, not its pixels, carries the fit.
    return load_fit_config(CONFIG, [("render.width", 16), ("render.height", 16)])


def test_config_has_several_lamps_and_bounds_on_every_free_parameter():
    spec = _spec()
    assert len(spec.targets) >= 3
    assert {f.path for f in spec.free} == {
        P + k
        for k in ("excitation_center", "excitation_width", "emission_center", "emission_width")
    } | {P + "yield"}
    assert all(f.bounds is not None for f in spec.free)


@pytest.mark.slow
def test_fit_recovers_the_five_parameters_from_near_the_truth():
    spec = _spec().with_initial(
        {
            P + "excitation_center": 405.0,
            P + "excitation_width": 22.0,
            P + "emission_center": 515.0,
            P + "emission_width": 38.0,
            P + "yield": 0.65,
        }
    )
    res = spec.run(uncertainty=False)
    assert res.converged, res.message
    assert res.within_tolerance, res.error
