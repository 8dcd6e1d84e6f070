"""camera.response: a grey card through a real camera's curves against
colour-science's integration, CSV sensitivities, the default left as it was,
and clean failures."""

from __future__ import annotations

import numpy as np
import pytest

from spectralgrad.cli.main import main
from spectralgrad.errors import ConfigError
from spectralgrad.passes.compose import render
from spectralgrad.scene.describe import describe
from spectralgrad.scene.load import load_scene
from spectralgrad.spectra import observer
from tests.helpers import plane_scene, quiet_colour

colour = quiet_colour()

NIKON = "Nikon 5100 (NPL)"
SHAPE = colour.SpectralShape(380, 780, 1)


def _grey_card(**over):
    """A quad of reflectance 0.4 filling a 4 x 4 image, lit by D65 ambient light only."""
    cfg = plane_scene(
        **{
            "wavelengths.start": 380.0,
            "wavelengths.end": 780.0,
            "wavelengths.bins": 400,
            "render.width": 4,
            "render.height": 4,
            "materials.grey.diffuse": 0.4,
            "ambient.spectrum": "D65",
            "ambient.intensity": 1.0,
            **over,
        }
    )
    cfg["lights"] = {}
    return cfg


def _colour_science_raw(sensitivities, reflectance):
    """colour-science's integration of a camera's curves against the card under D65.

    The raw values are scaled as `camera.response` documents: a spectrum of 1
    everywhere gives G = 1 (the same integration of a perfect white under an
    equal-energy light); D65 is scaled to 1 at 560 nm, as the renderer's is."""
    sens = sensitivities.copy().align(SHAPE, interpolator=colour.LinearInterpolator)
    d65 = colour.SDS_ILLUMINANTS["D65"].copy().align(SHAPE)
    d65 = d65 / d65[560]
    ones = colour.SpectralDistribution(np.ones(SHAPE.wavelengths.size), SHAPE.wavelengths)
    card = ones * reflectance

    def integrate(sd, illuminant):
        return colour.sd_to_XYZ(sd, cmfs=sens, illuminant=illuminant, k=1.0, method="Integration")

    return integrate(card, d65) / integrate(ones, ones)[1]


def test_grey_card_under_d65_through_the_nikon_5100_matches_colour_science():
    scene = load_scene(_grey_card(**{"camera.response": NIKON}))
    image = np.asarray(render(scene))
    raw = image[1:3, 1:3].reshape(-1, 3)  # the card fills the middle of the image
    expected = _colour_science_raw(colour.MSDS_CAMERA_SENSITIVITIES[NIKON], 0.4)
    np.testing.assert_allclose(raw, np.broadcast_to(expected, raw.shape), rtol=2e-4)
    # raw RGB: the camera's channels, with no XYZ -> sRGB matrix
    np.testing.assert_array_equal(np.asarray(scene.data["xyz_to_rgb"]), np.eye(3))
    assert f"channels: raw linear RGB of camera response {NIKON}" in describe(scene)


def test_sensitivities_from_a_csv_file(tmp_path):
    wl = np.arange(380.0, 781.0, 10.0)
    curves = [np.exp(-0.5 * ((wl - c) / 20.0) ** 2) for c in (600.0, 540.0, 460.0)]
    values = np.stack(curves, axis=-1)
    rows = [f"{w:g},{r:.12g},{g:.12g},{b:.12g}" for w, (r, g, b) in zip(wl, values)]
    (tmp_path / "sens.csv").write_text("wavelength,r,g,b\n" + "\n".join(rows) + "\n")
    scene = load_scene(_grey_card(**{"camera.response": {"file": str(tmp_path / "sens.csv")}}))
    raw = np.asarray(render(scene))[1:3, 1:3].reshape(-1, 3)
    sens = colour.MultiSpectralDistributions(values, wl, labels=["r", "g", "b"])
    expected = _colour_science_raw(sens, 0.4)
    np.testing.assert_allclose(raw, np.broadcast_to(expected, raw.shape), rtol=2e-4)


def test_default_response_is_the_cie_observer_bit_for_bit():
    scene = load_scene(plane_scene())
    grid = scene.structure.grid
    np.testing.assert_array_equal(np.asarray(scene.data["cmf"]), observer.cmf_matrix(grid))
    np.testing.assert_array_equal(np.asarray(scene.data["xyz_to_rgb"]), observer.XYZ_TO_LINEAR_SRGB)
    named = load_scene(plane_scene(**{"camera.response": "cie 1931"}))
    np.testing.assert_array_equal(np.asarray(render(scene)), np.asarray(render(named)))


def test_a_spectrum_of_one_gives_green_one():
    grid = load_scene(plane_scene()).structure.grid  # 360-780 nm covers the Nikon's 380-780
    m = observer.load_response(NIKON).matrix(grid)
    assert m[1].sum() == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize(
    "value, message",
    [
        ("Nikon 5200", "unknown camera response; known: CIE 1931, Nikon 5100 (NPL)"),
        ({"file": "missing.csv"}, "no such sensitivity file"),
        ({"file": "bad.csv"}, "bad.csv:3: expected numbers"),
        ({"file": "three.csv"}, "expected 4 columns"),
        ({"file": "down.csv"}, "wavelengths must strictly increase"),
        ({"file": "negative.csv"}, "sensitivities must not be negative"),
        ({"name": "x"}, 'expected a camera name or { file = "sens.csv" }'),
    ],
)
def test_bad_responses_name_the_key_and_value(tmp_path, value, message):
    (tmp_path / "bad.csv").write_text("wavelength,r,g,b\n400,1,1,1\n500,1,x,1\n")
    (tmp_path / "three.csv").write_text("400,1,1\n500,1,1\n")
    (tmp_path / "down.csv").write_text("500,1,1,1\n400,1,1,1\n")
    (tmp_path / "negative.csv").write_text("400,1,1,1\n500,-1,1,1\n")
    with pytest.raises(ConfigError) as e:
        observer.load_response(value, tmp_path)
    assert message in str(e.value)
    assert "camera.response" in str(e.value) or "bad.csv" in str(e.value)


def test_cli_unknown_camera_is_one_line_and_no_output(tmp_path, capsys):
    (tmp_path / "scene.toml").write_text(
        '[camera]\nresponse = "Nikon 5200"\nposition = [0.0, 6.0, 0.1]\n'
        '[objects.floor]\ntype = "quad"\nmaterial = "grey"\n[materials.grey]\n'
    )
    out = tmp_path / "x.png"
    assert main(["render", str(tmp_path / "scene.toml"), "-o", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "camera.response" in err and "Nikon 5200" in err and NIKON in err
    assert not out.exists()
