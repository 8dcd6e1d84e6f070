"""`sg.render` checks concrete parameter values with the config's rules."""

import dataclasses
import math

import jax
import numpy as np
import pytest

import spectralgrad as sg
from spectralgrad.config import schema
from spectralgrad.passes import compose

from .helpers import plane_scene


@pytest.fixture(scope="module")
def scene():
    cfg = plane_scene(**{"render.width": 4, "render.height": 4, "wavelengths.bins": 4})
    cfg["materials"]["shiny"] = {"diffuse": 0.3, "specular": 0.2}
    return sg.load_scene(cfg)


@pytest.mark.parametrize(
    "path, value, message",
    [
        ("lights.lamp.intensity", math.nan, "lights.lamp.intensity: must be finite (got nan)"),
        ("lights.lamp.intensity", -5.0, "lights.lamp.intensity: must be >= 0 (got -5.0)"),
        ("camera.fov", 200.0, "camera.fov: must be < 180 (got 200.0)"),
        ("camera.exposure", -1.0, "camera.exposure: must be >= 0 (got -1.0)"),
        ("objects.floor.scale", 0.0, "objects.floor.scale: must be > 0 (got 0.0)"),
        (
            "lights.lamp.position",
            [0.0, math.inf, 0.0],
            "lights.lamp.position[1]: must be finite (got inf)",
        ),
        (
            "materials.grey.diffuse.value",
            2.0,
            "materials.grey.diffuse: a reflectance must lie in [0, 1] (got 2.0)",
        ),
        (
            "materials.shiny.specular.value",
            -0.5,
            "materials.shiny.specular: a reflectance must lie in [0, 1] (got -0.5)",
        ),
        ("lights.lamp.spectrum.value", math.nan, "lights.lamp.spectrum.value: expected a finite"),
    ],
)
def test_render_rejects_what_the_config_would(scene, path, value, message):
    params = sg.replace(scene.params, path, value)
    with pytest.raises(sg.ConfigError) as e:
        sg.render(scene, params)
    assert str(e.value).startswith(message), str(e.value)
    with pytest.raises(sg.ConfigError):
        compose.render_uncached(scene, params)


def test_gaussian_widths_and_float32_values_read_as_written():
    cfg = plane_scene(**{"render.width": 4, "render.height": 4, "wavelengths.bins": 4})
    cfg["render"]["precision"] = "float32"
    cfg["lights"]["lamp"]["spectrum"] = {
        "type": "gaussian",
        "center": 550.0,
        "width": 30.0,
        "peak": 1.0,
    }
    scene = sg.load_scene(cfg)
    with pytest.raises(sg.ConfigError, match=r"^lights\.lamp\.spectrum\.width: must be positive"):
        sg.render(scene, sg.replace(scene.params, "lights.lamp.spectrum.width", -3.0))
    with pytest.raises(sg.ConfigError) as e:
        sg.render(scene, sg.replace(scene.params, "materials.grey.diffuse.value", -0.1))
    assert str(e.value).endswith("(got -0.1)")  # not -0.10000000149011612


@pytest.mark.slow
def test_the_rules_are_the_schemas(scene, monkeypatch):
    """A bound changed in schema.py is the bound `render` applies."""
    params = sg.replace(scene.params, "camera.fov", 100.0)
    sg.render(scene, params)
    monkeypatch.setitem(schema.CAMERA, "fov", dataclasses.replace(schema.CAMERA["fov"], high=90))
    with pytest.raises(sg.ConfigError, match=r"^camera\.fov: must be < 90 \(got 100\.0\)"):
        sg.render(scene, params)


@pytest.mark.slow
def test_valid_values_render_and_transformations_are_not_checked(scene):
    image = sg.render(scene, sg.replace(scene.params, "lights.lamp.intensity", 20.0))
    assert np.isfinite(np.asarray(image)).all()

    # Under a transformation the values are tracers: nothing is checked, the
    # caller vouches for them (tracing shows it without compiling).
    bad = sg.replace(scene.params, "lights.lamp.intensity", math.nan)
    shape = jax.eval_shape(lambda p: sg.render(scene, p), bad)
    assert shape.shape == (4, 4, 3)


def test_glass_parameters_are_checked_too():
    from spectralgrad.config.checks import check_params

    scene = sg.load_scene(
        "configs/prism.toml", [("render.width", 8), ("render.height", 6), ("wavelengths.bins", 4)]
    )
    key = "base_index"  # configs/prism.toml's glass is the linear model
    check_params(scene, sg.replace(scene.params, f"materials.glass.{key}", 1.6))
    with pytest.raises(sg.ConfigError, match=rf"^materials\.glass\.{key}"):
        check_params(scene, sg.replace(scene.params, f"materials.glass.{key}", math.nan))
    with pytest.raises(sg.ConfigError, match=r"^materials\.glass\.index_model: gives no finite"):
        check_params(scene, sg.replace(scene.params, "materials.glass.index_coefficient", 1e3))
