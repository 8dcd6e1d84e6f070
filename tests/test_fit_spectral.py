"""Fits against spectral images (per-bin residuals) and raw camera images
(per-channel residuals in the camera's RGB), with clean failures."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

import spectralgrad as sg
from spectralgrad.cli.main import main
from spectralgrad.fit.config import load_fit_config
from spectralgrad.io import images as sgio
from spectralgrad.passes.compose import render_uncached

DATA = pathlib.Path(__file__).resolve().parent / "data"
SCENE = DATA / "tiny_scene.toml"
PAPER, CENTER = "materials.paper.diffuse.value", "lights.lamp.spectrum.center"
NIKON = "Nikon 5100 (NPL)"
# The free parameters of tests/test_fit.py's fits of the same scene, so that a
# raw-camera fit (same shapes, other values) reuses their compiled steps.
FREE_BOTH = f"""
[[free]]
path = "{CENTER}"
initial = 530.0
bounds = [480.0, 640.0]
tolerance = 0.01

[[free]]
path = "{PAPER}"
initial = 0.4
bounds = [0.0, 1.0]
tolerance = 1e-4
"""
FREE_CENTER = f"""
[[free]]
path = "{CENTER}"
initial = 540.0
bounds = [480.0, 640.0]
"""
SMALL = [("render.width", 8), ("render.height", 8)]


def _truth_render(overrides=(), paper=0.6):
    scene = sg.load_scene(SCENE, list(overrides))
    truth = sg.replace(sg.replace(scene.params, CENTER, [575.0]), PAPER, paper)
    # render_uncached: the function the fit's report renders with, compiled once
    return scene, np.asarray(render_uncached(scene, truth))


def _fit_config(tmp_path, target: str, free=FREE_CENTER, small=True) -> pathlib.Path:
    path = tmp_path / "fit.toml"
    head = "[set]\nrender = { width = 8, height = 8 }\n" if small else ""
    path.write_text(f'scene = "{SCENE}"\n{head}[[targets]]\n{target}\n{free}')
    return path


def _check_recovered(spec, paper=None):
    result = spec.run()
    assert result.converged
    assert result.values[CENTER][0] == pytest.approx(575.0, abs=1e-4)
    if paper is not None:
        assert result.values[PAPER] == pytest.approx(paper, abs=1e-6)
    return result


def test_fit_against_a_spectral_exr_recovers_the_truth(tmp_path):
    scene, image = _truth_render(SMALL + [("output.spectral", True)])
    assert image.shape == (8, 8, 8)
    sgio.write_spectral_image(tmp_path / "t.exr", image, scene.structure.grid.centres)
    spec = load_fit_config(_fit_config(tmp_path, 'image = "t.exr"'))
    assert spec.targets[0].scene.config["output"]["spectral"]  # compared bin by bin
    result = _check_recovered(spec)
    assert result.images["target 0"]["target"].shape == (8, 8, 3)  # shown in sRGB


def test_fit_against_a_raw_camera_image_recovers_the_truth(tmp_path):
    _, raw = _truth_render([("camera.response", NIKON)], paper=0.55)
    _, srgb = _truth_render(paper=0.55)
    assert np.abs(raw - srgb).max() > 0.05  # the camera's RGB is not sRGB
    np.save(tmp_path / "raw.npy", raw)
    target = f'image = "raw.npy"\nset = {{ camera = {{ response = "{NIKON}" }} }}'
    config = _fit_config(tmp_path, target, FREE_BOTH, small=False)
    _check_recovered(load_fit_config(config), paper=0.55)


def test_spectral_targets_on_other_bins_or_channels_fail_naming_the_file(tmp_path, capsys):
    scene, image = _truth_render(SMALL + [("output.spectral", True), ("wavelengths.bins", 6)])
    sgio.write_spectral_image(tmp_path / "six.npy", image, scene.structure.grid.centres)
    config = _fit_config(tmp_path, 'image = "six.npy"')
    out = tmp_path / "out"
    assert main(["fit", str(config), "-o", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "targets[0].image: six.npy has 6 wavelengths (425-675 nm)" in err
    assert "8 bins" in err
    assert not out.exists() or not any(out.iterdir())
    np.save(tmp_path / "five.npy", np.zeros((8, 8, 5)))
    with pytest.raises(sg.ConfigError, match="five.npy has 5 channels"):
        load_fit_config(_fit_config(tmp_path, 'image = "five.npy"'))
    np.save(tmp_path / "rgb.npy", np.zeros((8, 8, 3)))
    target = 'image = "rgb.npy"\nset = { output = { spectral = true } }'
    with pytest.raises(sg.ConfigError, match="rgb.npy is not a spectral image"):
        load_fit_config(_fit_config(tmp_path, target))
    target = 'image = "rgb.npy"\nset = { camera = { response = "Nikon" } }'
    with pytest.raises(sg.ConfigError, match="camera.response: unknown camera response"):
        load_fit_config(_fit_config(tmp_path, target))
