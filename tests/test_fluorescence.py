"""Fluorescence: re-radiation physics, colour against colour-science at 1 nm, gradients.

The colour references below are computed here, independently of the renderer,
with numpy at 1 nm: colour-science supplies the CIE 1931 tables, D65, CIELAB and
CIEDE2000; the fluorescence is the continuous model (absorbed photons times the
yield, re-emitted with the emission band's distribution at longer wavelengths,
each photon's energy scaled by λ_in / λ_out) integrated by the trapezoidal rule,
or, for a monochromatic source, evaluated exactly at the line.
"""

from __future__ import annotations

import pathlib
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import spectralgrad as sg
from spectralgrad.passes.camera import project
from spectralgrad.scene.describe import passes as scene_passes
from spectralgrad.spectra import fluorescence, materials, observer
from spectralgrad.spectra.spectrum import WavelengthGrid

from .helpers import central_difference, plane_scene

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", module=r"colour(\.|$)")
    import colour

_CMFS = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
_CMF_WL = np.array(_CMFS.wavelengths)
_CMF_VALUES = np.array(_CMFS.values)
_Y_SUM = _CMF_VALUES[:, 1].sum()  # ∫ ȳ over the table at 1 nm
LAM = np.arange(300.0, 781.0)  # the reference's 1 nm samples
_CMF_1NM = np.zeros((LAM.size, 3))
_CMF_1NM[LAM >= 360] = _CMF_VALUES[_CMF_WL <= 780]  # the tables start at 360 nm
WHITE_XY = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]

# Three fluorophores: an optical brightener (UV to blue), a white-LED phosphor
# (blue to yellow) and one whose bands overlap (where the Stokes cut matters).
PATCHES = {
    "brightener": dict(
        diffuse=0.85,
        excitation_center=350.0,
        excitation_width=20.0,
        absorption=0.9,
        emission_center=440.0,
        emission_width=25.0,
        **{"yield": 0.8},
    ),
    "phosphor": dict(
        diffuse=0.7,
        excitation_center=450.0,
        excitation_width=25.0,
        absorption=0.8,
        emission_center=560.0,
        emission_width=45.0,
        **{"yield": 0.9},
    ),
    "overlap": dict(
        diffuse=0.6,
        excitation_center=480.0,
        excitation_width=30.0,
        absorption=0.7,
        emission_center=510.0,
        emission_width=25.0,
        **{"yield": 0.6},
    ),
}


def _gauss(x, c, w):
    return np.exp(-0.5 * ((x - c) / w) ** 2)


def _reference_xyz(p, source) -> np.ndarray:
    """XYZ (white Y = 1 for a flat unit spectrum) of a patch under a source, at 1 nm.

    `source` is either a wavelength (a monochromatic line of unit power) or a
    spectrum sampled at `LAM`.
    """
    absorbed = p["absorption"] * _gauss(LAM, p["excitation_center"], p["excitation_width"])
    w = p["emission_width"]
    emission = _gauss(LAM, p["emission_center"], w) / (w * np.sqrt(2 * np.pi))
    if isinstance(source, float):
        line = source
        a0 = p["absorption"] * _gauss(line, p["excitation_center"], p["excitation_width"])
        cmf0 = np.array([np.interp(line, _CMF_WL, _CMF_VALUES[:, k], 0, 0) for k in range(3)])
        reflected = p["diffuse"] * (1 - a0) * cmf0
        # Each absorbed photon at `line` becomes a photon at λ > line: energy × line/λ.
        emitted = (emission * (LAM > line) / LAM) @ _CMF_1NM * p["yield"] * a0 * line
        return (reflected + emitted) / _Y_SUM
    photons = p["yield"] * absorbed * LAM * source  # absorbed photon rate per nm (× h c)
    below = np.cumsum(photons) - 0.5 * photons  # trapezoid of ∫_{λ' < λ}
    out = p["diffuse"] * (1 - absorbed) * source + emission / LAM * below
    return out @ _CMF_1NM / _Y_SUM


def _patch_scene(ambient_spectrum, bins: int, start="auto"):
    materials_cfg, objects = {}, {}
    for i, (name, p) in enumerate(PATCHES.items()):
        fluo = {k: v for k, v in p.items() if k != "diffuse"}
        materials_cfg[name] = {"diffuse": p["diffuse"], "fluorescence": fluo}
        objects[name] = {"type": "quad", "position": [(i - 1) * 1.2, 0.0, 0.0], "material": name}
    return {
        "wavelengths": {"start": start, "bins": bins},
        "render": {
            "width": 60,
            "height": 20,
            "texel_density": 2.0,
            "shadows": False,
            "precision": "float64",
        },
        "camera": {
            "position": [0.0, 20.0, 0.0],
            "look_at": [0.0, 0.0, 0.0],
            "up": [0.0, 0.0, -1.0],
            "fov": 12.0,
        },
        "ambient": {"spectrum": ambient_spectrum, "intensity": 1.0},
        "materials": materials_cfg,
        "objects": objects,
    }


def _rendered_xyz(cfg) -> tuple[np.ndarray, sg.Scene]:
    scene = sg.load_scene(cfg)
    image = np.asarray(sg.render(scene), np.float64)
    centres = np.array([o["position"] for o in cfg["objects"].values()])
    pix = np.asarray(project(centres, 60, 20, scene.params["camera"])).astype(int)
    rgb = image[pix[:, 1], pix[:, 0]]
    xyz = colour.RGB_to_XYZ(rgb, colour.RGB_COLOURSPACES["sRGB"], apply_cctf_decoding=False)
    return xyz, scene


def _delta_e(ours, ref):
    # One exposure for all patches: the brightest reference patch at Y = 0.4.
    k = 0.4 / ref[:, 1].max()
    lab = colour.XYZ_to_Lab(k * ours, WHITE_XY)
    lab_ref = colour.XYZ_to_Lab(k * ref, WHITE_XY)
    return colour.delta_E(lab, lab_ref, method="CIE 2000")


# A monochromatic line is resolved only to its bin: even a plain reflector's
# colour under a line at 10 nm bins is off by about 0.2 (the CMFs' bin average
# against their value at the line), and mixtures of a saturated reflected line
# with its emission amplify that. So the lines are checked at 5 nm bins (96 from
# 300 nm: one structure, compiled once), each at the centre of its bin; the
# broadband source at the default grid.
@pytest.mark.parametrize("line", [357.5, 457.5])
def test_colour_under_a_monochromatic_line_matches_colour_science(line):
    width = 0.2  # nm: far below a bin; the reference is an exact line of the same power
    source = {"type": "gaussian", "center": line, "width": width, "peak": 1.0}
    ours, scene = _rendered_xyz(_patch_scene(source, 96, start=300.0))
    power = width * np.sqrt(2 * np.pi)
    ref = np.array([_reference_xyz(p, line) for p in PATCHES.values()]) * power
    de = _delta_e(ours, ref)
    assert de.max() < 0.5, de
    # The UV line shows nothing directly: every patch's colour is its emission.
    if line < 360:
        assert np.all(ours[:, 1] > 0)


def test_colour_under_d65_matches_colour_science_at_default_bins():
    ours, scene = _rendered_xyz(_patch_scene("D65", 42))
    assert (scene.structure.grid.start, scene.structure.grid.bins) == (300.0, 48)
    d65 = colour.SDS_ILLUMINANTS["D65"]
    source = np.interp(LAM, np.array(d65.wavelengths), np.array(d65.values)) / d65[560]
    ref = np.array([_reference_xyz(p, source) for p in PATCHES.values()])
    de = _delta_e(ours, ref)
    assert de.max() < 0.5, de
    # Fluorescence is visible at all: without it the colours differ by far more.
    plain_ref = np.array(
        [_reference_xyz({**p, "absorption": 0.0}, source) for p in PATCHES.values()]
    )
    assert _delta_e(plain_ref, ref).min() > 2.0


def test_measured_matrix_file_renders_like_the_gaussian_form(tmp_path):
    """A dense CSV sampled at 1 nm from the brightener's model, against the Gaussian form."""
    p = PATCHES["brightener"]
    wl = np.arange(300.0, 781.0, 2.0)
    absorbed = p["absorption"] * _gauss(wl, p["excitation_center"], p["excitation_width"])
    w = p["emission_width"]
    emission = _gauss(wl, p["emission_center"], w) / (w * np.sqrt(2 * np.pi))
    d = p["yield"] * absorbed[:, None] * (wl[:, None] / wl[None, :]) * emission[None, :]
    d = np.where(wl[None, :] > wl[:, None], d, 0.0)
    lines = ["excitation\\emission," + ",".join(f"{x:g}" for x in wl)]
    lines += [f"{x:g}," + ",".join(f"{v:.10e}" for v in row) for x, row in zip(wl, d)]
    (tmp_path / "brightener.csv").write_text("\n".join(lines) + "\n")

    cfg = _patch_scene("D65", 42)
    gaussian_xyz, _ = _rendered_xyz(cfg)
    cfg["materials"]["brightener"] = {
        "diffuse": {"type": "csv", "file": str(tmp_path / "reflect.csv")},
        "fluorescence": {"file": str(tmp_path / "brightener.csv")},
    }
    # The measured reflectance is the substrate's after absorption: Kd (1 - a).
    reflect = p["diffuse"] * (1 - absorbed)
    (tmp_path / "reflect.csv").write_text(
        "\n".join(f"{x:g},{v:.12g}" for x, v in zip(wl, reflect)) + "\n"
    )
    dense_xyz, scene = _rendered_xyz(cfg)
    assert scene.structure.material_fluorescence[0] == "dense"
    de = _delta_e(dense_xyz[:1], gaussian_xyz[:1])
    assert de.max() < 0.5, de
    assert np.allclose(dense_xyz[1:], gaussian_xyz[1:], rtol=1e-12)


# ------------------------------------------------------------------- properties

# Compiled once per grid and dtype (eager op-by-op dispatch costs seconds per shape).
_reradiation = jax.jit(fluorescence.gaussian_reradiation)
_dense = jax.jit(fluorescence.dense_matrix)
_full = jax.jit(fluorescence.reradiation_matrix)
_apply = jax.jit(fluorescence.apply)
_fold = jax.jit(fluorescence.fold_observer)

_GRIDS = [
    WavelengthGrid(300.0, 780.0, 48),
    WavelengthGrid(360.0, 780.0, 7),
    WavelengthGrid(250.0, 1000.0, 97),
]


@st.composite
def _parameters(draw):
    """Any values at all: out-of-range absorption, yield and widths included."""
    return {
        "excitation_center": draw(st.floats(0.0, 3000.0)),
        "excitation_width": draw(st.one_of(st.floats(-50.0, 500.0), st.floats(1e-9, 1e-3))),
        "absorption": draw(st.floats(-2.0, 3.0)),
        "emission_center": draw(st.floats(0.0, 3000.0)),
        "emission_width": draw(st.one_of(st.floats(-50.0, 500.0), st.floats(1e-9, 1e-3))),
        "yield": draw(st.floats(-2.0, 3.0)),
    }


@settings(max_examples=80, deadline=None)
@given(
    _parameters(),
    st.sampled_from(_GRIDS),
    st.floats(0.0, 1.0),
    st.integers(0, 2**31 - 1),
)
def test_reradiation_is_non_negative_stokes_and_conserves_energy(p, grid, kd, seed):
    params = {k: jnp.asarray(v, jnp.float64) for k, v in p.items()}
    rr = _reradiation(params, grid.edges)
    f = np.asarray(_dense(rr))
    remain = np.asarray(rr.remain)
    absorbed = 1 - remain
    lam, delta = grid.centres, grid.widths
    quantum_yield = min(max(p["yield"], 0.0), 1.0)

    assert np.all(np.isfinite(f)) and np.all(np.isfinite(remain))
    assert np.all(f >= 0)
    assert np.all((absorbed >= 0) & (absorbed <= 1))
    # Stokes: nothing is emitted in a bin shorter than the excitation bin.
    assert np.all(np.triu(f, 1) == 0)
    # Per excitation bin: photons out <= yield x photons absorbed ...
    photons = (delta * lam) @ f / (delta * lam)
    assert np.all(photons <= quantum_yield * absorbed * (1 + 1e-12) + 1e-300)
    # ... so each pair's energy is at most yield x absorbed x λ_in / λ_out ...
    pair_energy = f * delta[:, None] / delta[None, :]
    pair_photons = pair_energy * lam[:, None] / lam[None, :]
    assert np.all(pair_energy <= pair_photons * (1 + 1e-12))
    energy = pair_energy.sum(axis=0)
    assert np.all(energy <= quantum_yield * absorbed * (1 + 1e-12) + 1e-300)
    # ... and reflected plus emitted never exceeds incident.
    assert np.all(kd * remain + energy <= 1 + 1e-12)
    incident = np.random.default_rng(seed).random(grid.bins)
    out = np.asarray(_apply(rr, kd, incident))
    assert np.all(out >= 0)
    assert out @ delta <= incident @ delta * (1 + 1e-12)


@settings(max_examples=30, deadline=None)
@given(_parameters(), st.sampled_from(_GRIDS), st.integers(0, 2**31 - 1))
def test_low_rank_application_equals_the_dense_matrix(p, grid, seed):
    params = {k: jnp.asarray(v, jnp.float64) for k, v in p.items()}
    rr = _reradiation(params, grid.edges)
    m = np.asarray(_full(rr, 0.7))
    e = np.random.default_rng(seed).random((3, grid.bins))
    assert np.allclose(_apply(rr, 0.7, e), e @ m.T, rtol=1e-12, atol=1e-300)
    cmf = observer.cmf_matrix(grid)
    f = np.asarray(_dense(rr))
    assert np.allclose(_fold(cmf, rr), cmf @ f, rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("bins", [32, 128, 512])
def test_low_rank_and_dense_paths_agree_to_float32_precision(bins):
    grid = WavelengthGrid(300.0, 780.0, bins)
    p = {k: v for k, v in PATCHES["overlap"].items() if k != "diffuse"}
    rr64 = _reradiation({k: np.float64(v) for k, v in p.items()}, grid.edges)
    rr32 = _reradiation({k: np.float32(v) for k, v in p.items()}, grid.edges)
    assert rr32.excite.dtype == jnp.float32
    dense64 = np.asarray(_full(rr64, 0.6))
    cmf = observer.cmf_matrix(grid)
    e = np.random.default_rng(bins).random(bins)
    # Low rank (float32), dense (float32) and the float64 dense truth.
    dense32 = fluorescence.dense_reradiation(_dense(rr32))
    e32 = e.astype(np.float32)
    truth = dense64 @ e
    low_rank = np.asarray(_apply(rr32, np.float32(0.6), e32))
    dense = np.asarray(_apply(dense32, np.float32(0.6) * rr32.remain, e32))
    for out in (low_rank, dense):
        assert out.dtype == np.float32
        assert np.abs(out - truth).max() <= 16 * np.finfo(np.float32).eps * np.abs(truth).max()
    folded = np.asarray(_fold(cmf.astype(np.float32), rr32))
    truth = cmf @ np.asarray(_dense(rr64))
    assert np.abs(folded - truth).max() <= 16 * np.finfo(np.float32).eps * np.abs(truth).max()


# ------------------------------------------------------------------- in the renderer

FLUO = {
    "excitation_center": 420.0,
    "excitation_width": 25.0,
    "absorption": 0.6,
    "emission_center": 520.0,
    "emission_width": 30.0,
    "yield": 0.7,
}


def _fluorescent_plane(**over):
    return plane_scene(**{"materials.grey.fluorescence": dict(FLUO), **over})


SMALL = {"render.width": 16, "render.height": 16, "render.texel_density": 1.0}


@pytest.mark.slow
def test_image_gradients_match_float64_central_differences():
    """d(loss)/d(each Gaussian parameter and the yield), one compiled function for all."""
    scene = sg.load_scene(_fluorescent_plane(**SMALL))
    render = sg.make_renderer(scene)
    weights = jnp.asarray(np.random.default_rng(0).random((16, 16, 3)))
    keys = list(FLUO)

    def loss(values):
        params = scene.params
        for i, key in enumerate(keys):
            params = sg.replace(params, f"materials.grey.fluorescence.{key}", values[i])
        return jnp.sum(weights * render(params) ** 2)

    x = jnp.asarray([FLUO[k] for k in keys])
    grad = np.asarray(jax.jit(jax.grad(loss))(x))
    loss = jax.jit(loss)
    steps = np.array([1e-2 if key.endswith(("center", "width")) else 1e-4 for key in keys])
    numeric = central_difference(loss, x, steps)
    for i, key in enumerate(keys):
        assert grad[i] != 0, key
        assert abs(grad[i] - numeric[i]) <= 1e-5 * abs(numeric[i]), (key, grad[i], numeric[i])


def test_changing_a_fluorescence_parameter_does_not_recompile():
    scene = sg.load_scene(_fluorescent_plane(**SMALL))
    render = sg.make_renderer(scene)
    first = render(scene.params)
    params = sg.replace(scene.params, "materials.grey.fluorescence.emission_center", 600.0)
    second = render(params)
    assert render._cache_size() == 1
    assert not np.allclose(first, second)


def test_fluorescence_changes_the_image_and_yield_zero_leaves_only_absorption():
    plain = np.asarray(sg.render(sg.load_scene(plane_scene(**SMALL))))
    glowing = sg.load_scene(_fluorescent_plane(**SMALL))
    dark = glowing.replace("materials.grey.fluorescence.yield", 0.0)
    none = glowing.replace("materials.grey.fluorescence.absorption", 0.0)
    assert not np.allclose(np.asarray(sg.render(glowing)), plain)
    assert np.allclose(np.asarray(sg.render(none)), plain, rtol=1e-12, atol=1e-15)
    # Absorbing without re-emitting only takes light away: lower X, Y and Z.
    xyz = observer.linear_srgb_to_xyz(np.asarray(sg.render(dark)))
    assert np.all(xyz <= observer.linear_srgb_to_xyz(plain) + 1e-12)
    assert np.any(xyz < observer.linear_srgb_to_xyz(plain) - 1e-3)


def test_response_carries_the_reradiation_to_every_light_path():
    """Beams splat through `Folded.response`: it must be C @ M, as the lights see."""
    scene = sg.load_scene(_fluorescent_plane(**SMALL))
    st_, data, params = scene.structure, scene.data, scene.params

    @jax.jit
    def evaluate(data, params):
        spectra = materials.evaluate_spectra(st_, data, params)
        return spectra, materials.fold(data["cmf"], spectra)

    spectra, folded = evaluate(data, params)
    rr = spectra.reradiation[0]
    e = np.random.default_rng(1).random(st_.grid.bins)
    expected = np.asarray(data["cmf"]) @ np.asarray(fluorescence.apply(rr, spectra.kd[0], e))
    assert np.allclose(folded.response[0] @ e, expected, rtol=1e-12)
    assert np.allclose(folded.diffuse[0, 0], folded.response[0] @ spectra.lights[0], rtol=1e-12)
    # Specular stays plain reflection.
    assert np.allclose(folded.specular, 0)


def test_a_scene_without_fluorescent_material_does_no_fluorescence_work(monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("fluorescence work in a scene without a fluorescent material")

    for name in ("gaussian_reradiation", "dense_reradiation", "apply", "fold_observer"):
        monkeypatch.setattr(fluorescence, name, forbidden)
    scene = sg.load_scene(plane_scene(**{"lights.lamp.spectrum": "D65"}))
    spectra = materials.evaluate_spectra(scene.structure, scene.data, scene.params)
    assert spectra.reradiation == ()
    materials.fold(scene.data["cmf"], spectra)
    assert (scene.structure.grid.start, scene.structure.grid.bins) == (360.0, 16)
    assert ("fluorescence", False, "no fluorescent material") in scene_passes(scene.structure)
    with pytest.raises(AssertionError, match="fluorescence work"):
        materials.evaluate_spectra(*_parts(sg.load_scene(_fluorescent_plane())))


def _parts(scene):
    return scene.structure, scene.data, scene.params


# ------------------------------------------------------------------- the UV grid


@pytest.mark.parametrize(
    "light, fluorescent, start, bins",
    [
        ("D65", False, 360.0, 42),  # UV source, nothing fluoresces: no UV bins
        ("D65", True, 300.0, 48),  # D65 is tabulated from 300 nm
        ({"type": "gaussian", "center": 365.0, "width": 8.0, "peak": 1.0}, True, 300.0, 48),
        ({"type": "gaussian", "center": 450.0, "width": 20.0, "peak": 1.0}, True, 360.0, 42),
        ({"type": "blackbody", "temperature": 6500.0}, True, 300.0, 48),
        (1.0, True, 360.0, 42),  # a constant has no UV of its own
    ],
)
def test_automatic_grid_reaches_into_the_uv_only_when_it_can_matter(
    light, fluorescent, start, bins
):
    over = {"wavelengths": {}, "lights.lamp.spectrum": light}
    cfg = _fluorescent_plane(**over) if fluorescent else plane_scene(**over)
    scene = sg.load_scene(cfg)
    grid = scene.structure.grid
    assert (grid.start, grid.end, grid.bins) == (start, 780.0, bins)
    assert np.allclose(np.diff(grid.edges), 10.0)
    assert (grid.start < 360) == scene.structure.grid_note.startswith("extended to 300 nm")


def test_explicit_start_wins_and_a_dark_uv_source_does_not_count():
    cfg = _fluorescent_plane(**{"lights.lamp.spectrum": "D65", "wavelengths.start": 380.0})
    assert sg.load_scene(cfg).structure.grid.start == 380.0
    cfg = _fluorescent_plane(**{"lights.lamp.spectrum": "D65", "lights.lamp.intensity": 0.0})
    assert sg.load_scene(cfg).structure.grid.start == 360.0
    # Bins of 26.25 nm: three more reach 281.25 nm, the first edge at or below 300.
    cfg = _fluorescent_plane(**{"lights.lamp.spectrum": "D65"})
    grid = sg.load_scene(cfg).structure.grid
    assert (grid.start, grid.bins) == (281.25, 19)


@pytest.mark.slow
def test_uv_light_shows_nothing_directly():
    grid = WavelengthGrid(300.0, 780.0, 48)
    cmf = observer.cmf_matrix(grid)
    assert np.all(cmf[:, :6] == 0) and np.all(cmf[:, 6:].sum(axis=0) > 0)
    uv = {"type": "gaussian", "center": 320.0, "width": 5.0, "peak": 1.0}
    cfg = plane_scene(
        **{"lights.lamp.spectrum": uv, "wavelengths": {"start": 300.0, "bins": 48}, **SMALL}
    )
    # Only the Gaussian's tail beyond 8 widths reaches 360 nm.
    assert np.abs(np.asarray(sg.render(sg.load_scene(cfg)))).max() < 1e-15
    glow = np.asarray(
        sg.render(
            sg.load_scene(
                _fluorescent_plane(
                    **{
                        "lights.lamp.spectrum": uv,
                        "wavelengths": {},
                        "materials.grey.fluorescence.excitation_center": 330.0,
                        **SMALL,
                    }
                )
            )
        )
    )
    assert glow.max() > 1e-3


# ------------------------------------------------------------------- configuration


@pytest.mark.parametrize(
    "fluo, where",
    [
        ({**FLUO, "absorption": 1.5}, "materials.grey.fluorescence.absorption"),
        ({**FLUO, "yield": -0.1}, "materials.grey.fluorescence.yield"),
        ({**FLUO, "emission_width": 0.0}, "materials.grey.fluorescence.emission_width"),
        ({**FLUO, "emision_center": 500.0}, "materials.grey.fluorescence.emision_center"),
        ({"excitation_center": 400.0}, "materials.grey.fluorescence.emission_center"),
        ({"file": "m.csv", "yield": 0.5}, "materials.grey.fluorescence.yield"),
        ("yes", "materials.grey.fluorescence"),
    ],
)
def test_bad_fluorescence_config_names_the_key(fluo, where):
    with pytest.raises(sg.ConfigError) as info:
        sg.load_scene(plane_scene(**{"materials.grey.fluorescence": fluo}))
    assert info.value.where == where, str(info.value)


def test_defaults_and_overrides_of_a_fluorescent_material():
    cfg = plane_scene(
        **{"materials.grey.fluorescence": {"excitation_center": 400.0, "emission_center": 480.0}}
    )
    scene = sg.load_scene(cfg, [("materials.grey.fluorescence.yield", 0.25)])
    fluo = scene.params["materials"]["grey"]["fluorescence"]
    assert float(fluo["yield"]) == 0.25 and float(fluo["absorption"]) == 1.0
    assert float(fluo["excitation_width"]) == 20.0 == float(fluo["emission_width"])
    assert scene.structure.material_fluorescence == ("gaussian",)


def _write_matrix(path, excitation, emission, values):
    lines = ["ex\\em," + ",".join(f"{x:g}" for x in emission)]
    lines += [f"{x:g}," + ",".join(f"{v:g}" for v in row) for x, row in zip(excitation, values)]
    path.write_text("\n".join(lines) + "\n")


def test_measured_matrix_is_resampled_stokes_masked_and_checked(tmp_path):
    wl = np.array([360.0, 400.0, 500.0, 600.0])
    values = np.full((4, 4), 1e-3)  # includes anti-Stokes samples, which are dropped
    _write_matrix(tmp_path / "m.csv", wl, wl, values)
    cfg = plane_scene(
        **{
            "materials.grey.fluorescence": {"file": str(tmp_path / "m.csv")},
            "wavelengths": {"start": 360.0, "end": 600.0, "bins": 24},
        }
    )
    scene = sg.load_scene(cfg)
    f = np.asarray(scene.data["reradiation.grey"])
    assert f.shape == (24, 24) and np.all(f >= 0) and np.all(np.triu(f, 1) == 0)
    # Far below the diagonal the bilinear data is 1e-3 per nm; a 10 nm bin holds 1e-2.
    assert np.isclose(f[20, 5], 1e-2)
    assert (
        "measured matrix"
        in dict((p[0], p[2]) for p in scene_passes(scene.structure))["fluorescence"]
    )

    _write_matrix(tmp_path / "bright.csv", wl, wl, values * 10)
    cfg["materials"]["grey"]["fluorescence"]["file"] = str(tmp_path / "bright.csv")
    with pytest.raises(sg.ConfigError, match="more photons than it receives") as info:
        sg.load_scene(cfg)
    assert info.value.where == "materials.grey.fluorescence.file"
    _write_matrix(tmp_path / "neg.csv", wl, wl, -values)
    cfg["materials"]["grey"]["fluorescence"]["file"] = str(tmp_path / "neg.csv")
    with pytest.raises(sg.ConfigError, match="non-negative"):
        sg.load_scene(cfg)


def test_info_shows_the_fluorescence_pass_and_the_grid(capsys):
    from spectralgrad.cli.main import main

    config = pathlib.Path(__file__).parent.parent / "configs" / "uv_paper.toml"
    assert main(["info", str(config)]) == 0
    out = capsys.readouterr().out
    assert "run   fluorescence: brightened (low rank, O(N))" in out
    assert "(300-780 nm" in out and "lights.blacklight.spectrum emit below 360 nm" in out


@pytest.mark.slow
def test_a_uv_beam_through_a_prism_makes_a_fluorescent_wall_glow():
    """Beams splat through `Folded.response`: UV light a plain wall cannot show glows."""
    from spectralgrad.geometry.world import build_world
    from spectralgrad.passes import beams

    from .test_dispersion import _beam_scene

    uv = {"type": "gaussian", "center": 340.0, "width": 4.0, "peak": 1.0}
    glow = {**FLUO, "excitation_center": 340.0, "emission_center": 450.0}
    totals = {}
    for name, fluo in (("plain", {**glow, "absorption": 0.0}), ("fluorescent", glow)):
        cfg = _beam_scene(**{"wavelengths": {"bins": 21}, "beams.sun.spectrum": uv})
        cfg["materials"]["wall"]["fluorescence"] = fluo
        scene = sg.load_scene(cfg)
        st_, data, params = scene.structure, scene.data, scene.params
        assert (st_.grid.start, st_.grid.bins) == (300.0, 24)
        assert "beams.sun.spectrum" in st_.grid_note

        @jax.jit
        def light(data, params, st_=st_):
            world = build_world(st_, data, params)
            folded = materials.fold(data["cmf"], materials.evaluate_spectra(st_, data, params))
            return beams.beam_light(st_, data, params, world, folded)

        totals[name] = np.asarray(light(data, params)).sum(axis=0)
    # Only the beam's Gaussian tail beyond 5 widths reaches the visible.
    assert np.all(np.abs(totals["plain"]) < 1e-4 * totals["fluorescent"][2])
    assert totals["fluorescent"][2] > totals["fluorescent"][1] > 0  # blue: Z > Y
