"""Against colour-science at 1 nm: ColorChecker patches under five illuminants.

The folded colour of every (patch, light) pair, and end to end an ambient-only
scene that shows each patch on a quad (the rendered linear sRGB of each patch's
centre pixel), are compared with `colour.sd_to_XYZ(..., method="Integration")`
at 1 nm. With `render.direct_light = "exact"` the bin count does not matter.
"""

import colour
import numpy as np
import pytest

import spectralgrad as sg
from spectralgrad.passes.camera import project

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


def _chart_scene(bins: int, mode: str = "exact"):
    names = list(colour.SDS_COLOURCHECKERS[CHART])
    materials, objects = {}, {}
    for i, name in enumerate(names):
        key = f"p{i}"
        materials[key] = {"diffuse": {"type": "colorchecker", "name": name}}
        x, z = (i % 6 - 2.5) * 1.2, (i // 6 - 1.5) * 1.2
        objects[key] = {"type": "quad", "position": [x, 0.0, z], "material": key}
    cfg = {
        "wavelengths": {"start": 360.0, "end": 780.0, "bins": bins},
        "render": {
            "width": 120,
            "height": 80,
            "texel_density": 4.0,
            "shadows": False,
            "direct_light": mode,
        },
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


def _delta_e(bins: int, mode: str = "exact") -> np.ndarray:
    cfg, names = _chart_scene(bins, mode)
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
    """A float32 render of the chart (measured: mean 0.0017, max 0.0035)."""
    de = _delta_e(42)
    assert de.mean() < 0.005 and de.max() < 0.01, (de.mean(), de.max())


@pytest.mark.slow
def test_colorchecker_error_falls_as_bins_grow_when_folded_on_bins():
    means = [_delta_e(b, "bins").mean() for b in (14, 42, 126)]
    assert means[0] > means[1] > means[2], means


ILLUMINANTS = ("D65", "A", "FL2", "FL11", "LED-B1")
CHARTS = ("BabelColor Average", "ColorChecker N Ohta")


def _pairs_scene(bins: int, mode: str) -> dict:
    """Every patch of both charts as a material, each illuminant as a light (unit Y white)."""
    materials = {
        f"c{c}p{i}": {"diffuse": {"type": "colorchecker", "name": name, "chart": chart}}
        for c, chart in enumerate(CHARTS)
        for i, name in enumerate(colour.SDS_COLOURCHECKERS[chart])
    }
    lights = {}
    for name in ILLUMINANTS:
        sd = colour.SDS_ILLUMINANTS[name].copy().align(SHAPE)
        values = sd.values / np.interp(560.0, sd.wavelengths, sd.values)
        lights[name.replace("-", "_")] = {
            "type": "directional",
            "direction": [0.0, -1.0, 0.0],
            "spectrum": name,
            "intensity": float(CMFS.values[:, 1].sum() / (values * CMFS.values[:, 1]).sum()),
        }
    return {
        "wavelengths": {"start": 360.0, "end": 780.0, "bins": bins},
        "render": {"width": 4, "height": 4, "precision": "float64", "direct_light": mode},
        "lights": lights,
        "materials": materials,
        "objects": {"card": {"type": "quad", "material": "c0p0"}},
    }


def _pairs_reference():
    """colour-science's XYZ (white Y = 1) per (chart patch, illuminant), and each white."""
    xyz, whites = [], []
    for name in ILLUMINANTS:
        light = colour.SDS_ILLUMINANTS[name].copy().align(SHAPE)
        white = colour.sd_to_XYZ(colour.sd_ones(SHAPE), CMFS, light, method="Integration")
        whites.append(white / 100)
        xyz.append(
            [
                colour.sd_to_XYZ(sd.copy().align(SHAPE), CMFS, light, method="Integration") / 100
                for chart in CHARTS
                for sd in colour.SDS_COLOURCHECKERS[chart].values()
            ]
        )
    return np.array(xyz), np.array(whites)  # (lights, patches, 3), (lights, 3)


def _pair_errors(bins: int, mode: str, reference) -> np.ndarray:
    """ΔE2000 per (illuminant, patch) of the folded diffuse colours."""
    from spectralgrad.passes import compose as renderer
    from spectralgrad.spectra.observer import delta_e_2000

    scene = sg.load_scene(_pairs_scene(bins, mode))
    _, folded = renderer.prepare(scene.structure, scene.data, scene.params)
    ours = np.asarray(folded.diffuse, np.float64).transpose(1, 0, 2)  # (lights, patches, 3)
    ref, whites = reference
    return np.stack([delta_e_2000(ours[k], ref[k], whites[k]) for k in range(len(ILLUMINANTS))])


@pytest.fixture(scope="module")
def pairs_reference():
    return _pairs_reference()


@pytest.mark.parametrize("bins", [7, 13, 27, 42, 126])
def test_colorchecker_under_five_illuminants_is_exact_at_any_bin_count(bins, pairs_reference):
    """docs/colour.md: 4.1e-07 mean, 4.7e-07 max, the same at every bin count."""
    de = _pair_errors(bins, "exact", pairs_reference)
    means = de.mean(axis=1)
    assert de.max() < 1e-6, (dict(zip(ILLUMINANTS, means)), de.max())


def test_colorchecker_folded_on_bins_is_not_exact(pairs_reference):
    """The reference can fail: on 42 bins FL2's lines are off by far more than 0.01."""
    de = _pair_errors(42, "bins", pairs_reference)
    assert de.mean(axis=1)[ILLUMINANTS.index("FL2")] > 0.1
