"""End to end against colour-science at 1 nm: the 24 ColorChecker patches under D65.

An ambient-only scene shows each patch on a quad; the rendered linear sRGB of
each patch's centre pixel is compared with `colour.sd_to_XYZ` computed at 1 nm.
"""

import colour
import numpy as np
import pytest

import spectralgrad as sg
from spectralgrad.camera import project

CHART = "ColorChecker N Ohta"
SHAPE = colour.SpectralShape(360, 830, 1)
CMFS = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(SHAPE)
D65 = colour.SDS_ILLUMINANTS["D65"].copy().align(SHAPE)
WHITE_XY = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]


def _ambient_scale():
    """The ambient intensity that makes a perfect white reflector Y = 1."""
    ybar = CMFS.values[:, 1]
    d65 = D65.values / D65[560]
    return float(ybar.sum() / (d65 * ybar).sum())


def _chart_scene(bins: int):
    names = list(colour.SDS_COLOURCHECKERS[CHART])
    materials, objects = {}, {}
    for i, name in enumerate(names):
        key = f"p{i}"
        materials[key] = {"diffuse": {"type": "colorchecker", "name": name}}
        x, z = (i % 6 - 2.5) * 1.2, (i // 6 - 1.5) * 1.2
        objects[key] = {"type": "quad", "position": [x, 0.0, z], "material": key}
    cfg = {
        "wavelengths": {"start": 360.0, "end": 780.0, "bins": bins},
        "render": {"width": 120, "height": 80, "texel_density": 4.0, "shadows": False},
        "camera": {
            "position": [0.0, 20.0, 0.0],
            "look_at": [0.0, 0.0, 0.0],
            "up": [0.0, 0.0, -1.0],
            "fov": 20.0,
        },
        "ambient": {"spectrum": "D65", "intensity": _ambient_scale()},
        "materials": materials,
        "objects": objects,
    }
    return cfg, names


def _delta_e(bins: int) -> np.ndarray:
    cfg, names = _chart_scene(bins)
    scene = sg.load_scene(cfg)
    image = np.asarray(sg.render(scene), np.float64)
    centres = np.array([o["position"] for o in cfg["objects"].values()])
    pix = np.asarray(project(centres, 120, 80, scene.params["camera"]))
    rgb = image[pix[:, 1].astype(int), pix[:, 0].astype(int)]
    ours = colour.RGB_to_XYZ(rgb, colour.RGB_COLOURSPACES["sRGB"], apply_cctf_decoding=False)
    ref = (
        np.array(
            [
                colour.sd_to_XYZ(
                    colour.SDS_COLOURCHECKERS[CHART][n].copy().align(SHAPE),
                    CMFS,
                    D65,
                    method="Integration",
                )
                for n in names
            ]
        )
        / 100
    )
    lab = colour.XYZ_to_Lab(ours, WHITE_XY)
    lab_ref = colour.XYZ_to_Lab(ref, WHITE_XY)
    return colour.delta_E(lab, lab_ref, method="CIE 2000")


def test_colorchecker_under_d65_matches_colour_science_at_default_bins():
    de = _delta_e(42)
    assert de.mean() < 0.2 and de.max() < 1.0, (de.mean(), de.max())


@pytest.mark.slow
def test_colorchecker_error_falls_as_bins_grow():
    means = [_delta_e(b).mean() for b in (14, 42, 126)]
    assert means[0] > means[1] > means[2], means
