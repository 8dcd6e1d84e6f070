"""Direct light folded at 1 nm (`render.direct_light = "exact"`).

The fluorescence reference is written here from the documented physics, with
numpy at 1 nm (colour-science supplies only the CIE 1931 table): the substrate
reflects `Kd (1 - a(λ)) E(λ)`; the fluorophore absorbs `a(λ) E(λ)`, and each
absorbed photon becomes, with probability `yield`, a photon at a longer
wavelength distributed as the unit-area emission Gaussian `g`, its energy
scaled by `λ_in / λ_out`:

    out(λ) = Kd (1 - a(λ)) E(λ) + g(λ) / λ ∫_{λ' < λ} yield a(λ') λ' E(λ') dλ'

integrated by the trapezoidal rule, then `XYZ = ∫ out x̄ / ∫ ȳ`.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import spectralgrad as sg
from spectralgrad.config.paths import get_by_path
from spectralgrad.passes.camera import project
from spectralgrad.spectra.observer import linear_srgb_to_xyz

from .helpers import central_difference, plane_scene

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", module=r"colour(\.|$)")
    import colour

_CMFS = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
LAM = np.arange(200.0, 831.0)  # 1 nm
CMF = np.stack(
    [np.interp(LAM, _CMFS.wavelengths, _CMFS.values[:, k], left=0, right=0) for k in range(3)],
    axis=1,
)
Y_INTEGRAL = np.trapezoid(CMF[:, 1], LAM)

# A brightener (UV to blue) and a phosphor (blue to yellow).
PATCHES = {
    "brightener": dict(
        diffuse=0.85,
        excitation_center=345.0,
        excitation_width=18.0,
        absorption=0.9,
        emission_center=440.0,
        emission_width=22.0,
        **{"yield": 0.8},
    ),
    "phosphor": dict(
        diffuse=0.7,
        excitation_center=455.0,
        excitation_width=20.0,
        absorption=0.8,
        emission_center=565.0,
        emission_width=40.0,
        **{"yield": 0.9},
    ),
}
SOURCES = {
    "narrow UV": dict(center=335.0, width=2.5, peak=1.0),
    "blue band": dict(center=450.0, width=12.0, peak=1.0),
}


def _gauss(x, c, w):
    return np.exp(-0.5 * ((x - c) / w) ** 2)


def _reference_xyz(p, source) -> np.ndarray:
    e = _gauss(LAM, source["center"], source["width"]) * source["peak"]
    a = p["absorption"] * _gauss(LAM, p["excitation_center"], p["excitation_width"])
    g = _gauss(LAM, p["emission_center"], p["emission_width"])
    g = g / (p["emission_width"] * np.sqrt(2 * np.pi))
    photons = p["yield"] * a * LAM * e
    below = np.concatenate([[0.0], np.cumsum(0.5 * (photons[1:] + photons[:-1]))])
    out = p["diffuse"] * (1 - a) * e + g / LAM * below
    return np.trapezoid(out[:, None] * CMF, LAM, axis=0) / Y_INTEGRAL


def _patch_scene(source, mode="exact"):
    materials, objects = {}, {}
    for i, (name, p) in enumerate(PATCHES.items()):
        fluo = {k: v for k, v in p.items() if k != "diffuse"}
        materials[name] = {"diffuse": p["diffuse"], "fluorescence": fluo}
        objects[name] = {"type": "quad", "position": [(i - 0.5) * 1.2, 0.0, 0.0], "material": name}
    return {
        # What `start = "auto"` makes of 42 bins with a UV source, for every source
        # (one structure, compiled once).
        "wavelengths": {"start": 300.0, "bins": 48},
        "render": {
            "width": 40,
            "height": 20,
            "texel_density": 2.0,
            "shadows": False,
            "precision": "float64",
            "direct_light": mode,
        },
        "camera": {
            "position": [0.0, 20.0, 0.0],
            "look_at": [0.0, 0.0, 0.0],
            "up": [0.0, 0.0, -1.0],
            "fov": 8.0,
        },
        "ambient": {"spectrum": {"type": "gaussian", **source}, "intensity": 1.0},
        "materials": materials,
        "objects": objects,
    }


def _pixel_xyz(cfg) -> np.ndarray:
    scene = sg.load_scene(cfg)
    image = np.asarray(sg.render(scene), np.float64)
    centres = np.array([o["position"] for o in cfg["objects"].values()])
    w, h = cfg["render"]["width"], cfg["render"]["height"]
    pix = np.asarray(project(centres, w, h, scene.params["camera"])).astype(int)
    rgb = image[pix[:, 1], pix[:, 0]]
    return np.asarray(linear_srgb_to_xyz(rgb))


@pytest.mark.parametrize("source", list(SOURCES))
def test_fluorescent_patch_matches_an_independent_1nm_model(source):
    ours = _pixel_xyz(_patch_scene(SOURCES[source]))
    ref = np.array([_reference_xyz(p, SOURCES[source]) for p in PATCHES.values()])
    # Each source excites one patch; the other's colour is Gaussian tails (1e-10).
    assert ref.max() > 1e-3
    # docs/colour.md: within 5e-4 (measured 2e-4).
    np.testing.assert_allclose(ours, ref, rtol=5e-4, atol=1e-6 * ref.max())


def test_the_reference_can_fail_on_the_bins():
    """Folded on the 42 bins, the narrow UV line's emission is off by more than 0.2 %."""
    from spectralgrad.passes import compose as renderer

    scene = sg.load_scene(_patch_scene(SOURCES["narrow UV"], mode="bins"))
    prepare = jax.jit(renderer.prepare, static_argnums=0)
    _, folded = prepare(scene.structure, scene.data, scene.params)
    ours = np.asarray(folded.ambient)  # what an ambient-only texel shows
    ref = np.array([_reference_xyz(p, SOURCES["narrow UV"]) for p in PATCHES.values()])
    assert np.max(np.abs(ours[0] / ref[0] - 1)) > 2e-3


def test_a_source_below_the_grid_still_excites():
    """The fine grid starts at 201 nm: a 250 nm line fluoresces although the grid starts at 300."""
    p = dict(PATCHES["brightener"], excitation_center=260.0, excitation_width=15.0)
    cfg = _patch_scene(dict(center=250.0, width=3.0, peak=1.0))
    cfg["materials"]["brightener"]["fluorescence"].update(excitation_center=260.0)
    cfg["materials"]["brightener"]["fluorescence"].update(excitation_width=15.0)
    ours = _pixel_xyz(cfg)[0]
    ref = _reference_xyz(p, dict(center=250.0, width=3.0, peak=1.0))
    np.testing.assert_allclose(ours, ref, rtol=5e-4)


SMALL = {
    "render.width": 8,
    "render.height": 8,
    "render.texel_density": 1.0,
    "wavelengths.start": "auto",
    "materials.grey.diffuse": {"type": "colorchecker", "name": "moderate red"},
    "materials.grey.fluorescence": {k: v for k, v in PATCHES["phosphor"].items() if k != "diffuse"},
    "lights.lamp.spectrum": {"type": "gaussian", "center": 460.0, "width": 25.0, "peak": 1.0},
    "ambient.spectrum": {"type": "blackbody", "temperature": 4000.0},
    "ambient.intensity": 0.3,
}


def test_image_gradients_through_the_exact_fold_match_float64_central_differences():
    """d(loss)/d(fluorescence, light spectrum, black body and binned table values)."""
    cfg = plane_scene(**SMALL)
    scene = sg.load_scene(cfg)
    assert scene.structure.direct_light == "exact"
    render = sg.make_renderer(scene)
    weights = jnp.asarray(np.random.default_rng(1).random((8, 8, 3)))
    keys = [
        ("materials.grey.fluorescence.emission_center", 1e-2),
        ("materials.grey.fluorescence.yield", 1e-4),
        ("lights.lamp.spectrum.center", 1e-2),
        ("lights.lamp.spectrum.width", 1e-2),
        ("ambient.spectrum.temperature", 1.0),
    ]
    values_path = "materials.grey.diffuse.values"
    values0 = np.asarray(get_by_path(scene.params, values_path))
    bins = [6, 11]  # two of the 19 bins of the table's binned values, as a fit frees them

    def loss(x):
        params = scene.params
        for i, (key, _) in enumerate(keys):
            params = sg.replace(params, key, jnp.reshape(x[i], shapes[i]))
        tab = jnp.asarray(values0).at[jnp.asarray(bins)].add(x[len(keys) :])
        params = sg.replace(params, values_path, tab)
        return jnp.sum(weights * render(params) ** 2)

    shapes = [np.shape(get_by_path(scene.params, k)) for k, _ in keys]
    x0 = [float(np.asarray(get_by_path(scene.params, k)).reshape(-1)[0]) for k, _ in keys]
    x = jnp.asarray(x0 + [0.0] * len(bins))
    grad = np.asarray(jax.jit(jax.grad(loss))(x))
    loss = jax.jit(loss)
    steps = [h for _, h in keys] + [1e-4] * len(bins)
    numeric = central_difference(loss, x, np.array(steps))
    assert np.all(grad != 0), grad
    assert np.all(np.abs(grad - numeric) <= 1e-5 * np.abs(numeric)), (grad, numeric)


def test_bad_direct_light_names_the_key():
    with pytest.raises(sg.ConfigError, match="render.direct_light"):
        sg.load_scene(plane_scene(**{"render.direct_light": "fine"}))


def test_bins_mode_has_no_fine_grid_and_exact_mode_is_static():
    bins = sg.load_scene(plane_scene(**{"render.direct_light": "bins"}))
    assert bins.structure.fine_grid is None and "fine.cmf" not in bins.data
    exact = sg.load_scene(plane_scene())
    assert exact.structure.fine_grid.bins == 471  # 360-830 nm, no fluorescent material
    hash(exact.structure)
