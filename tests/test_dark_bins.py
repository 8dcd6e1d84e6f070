"""Dark bins: a beam is traced only in the bins its spectrum can emit into.

A tabulated spectrum that is zero outside a band drops the other bins
(`render.drop_dark_bins`, on by default): the image is the same, the power the
beam deposits is the same, fewer ray-wavelengths are traced, parameter changes
do not recompile, and a value that would light a dropped bin is refused.
Analytic spectra (Gaussians, constants) are never dropped."""

import pathlib

import jax.numpy as jnp
import numpy as np
import pytest

import spectralgrad as sg
from spectralgrad.fit import solve
from spectralgrad.geometry.world import build_world
from spectralgrad.optics import dielectric
from spectralgrad.passes import beams
from spectralgrad.passes import compose as render_mod
from spectralgrad.scene.describe import describe
from spectralgrad.scene.describe import passes as scene_passes

from .test_dispersion import _beam_scene, _trace

CONFIGS = pathlib.Path(__file__).resolve().parents[1] / "configs"

# 6 bins of 50 nm from 400 to 700 nm; the band 510-590 nm lies in bins 2 and 3.
BAND = "wavelength_nm,power\n380,0\n510,0\n530,1\n560,2\n590,0\n720,0\n"
KEPT = (2, 3)


def _band_scene(tmp_path, drop=True, **over):
    csv = tmp_path / "band.csv"
    csv.write_text(BAND)
    cfg = _beam_scene(**over)
    cfg["beams"]["sun"]["spectrum"] = {"type": "csv", "file": str(csv), "scale": 1.0}
    cfg["render"]["drop_dark_bins"] = drop
    return sg.load_scene(cfg)


def _beam_line(scene):
    return dict((n, w) for n, _, w in scene_passes(scene.structure))["beam pass (dispersion)"]


def test_a_band_limited_csv_beam_is_traced_only_in_its_band(tmp_path):
    on, off = _band_scene(tmp_path), _band_scene(tmp_path, drop=False)
    assert on.structure.optics.beam_bins == (KEPT,)
    assert off.structure.optics.beam_bins == (tuple(range(6)),)
    # 6 rays x 2 wavelengths per bin x 2 bins, against x 6 bins.
    assert "24 ray-wavelengths" in _beam_line(on)
    assert "72 ray-wavelengths" in _beam_line(off)
    assert "beam sun: 2 of 6 bins (4 dark, dropped)" in describe(on)
    assert "beam sun: 6 of 6 bins (4 dark, traced anyway)" in describe(off)


def test_the_prism_laser_config_traces_one_bin():
    scene = sg.load_scene(CONFIGS / "prism_laser.toml")
    text = describe(scene)
    assert "beam laser: 1 of 34 bins (33 dark, dropped)" in text
    assert "384 ray-wavelengths" in text  # 96 rays x 4 samples x 1 bin


@pytest.mark.parametrize(
    "spectrum",
    [
        {"type": "gaussian", "center": 550.0, "width": 2.0, "peak": 1.0},
        1.0,
        {"type": "blackbody", "temperature": 3000.0},
    ],
)
def test_analytic_beam_spectra_are_never_dropped(spectrum):
    """A narrow Gaussian underflows to zero far from its centre, but a fit may move it."""
    cfg = _beam_scene()
    cfg["beams"]["sun"]["spectrum"] = spectrum
    scene = sg.load_scene(cfg)
    assert scene.structure.optics.beam_bins == (tuple(range(6)),)
    assert scene.structure.optics.beam_dark == (0,)
    assert "beam sun: 6 of 6 bins" in describe(scene)
    # Moving the Gaussian anywhere passes the check: nothing is dropped.
    if isinstance(spectrum, dict) and spectrum["type"] == "gaussian":
        moved = sg.replace(scene.params, "beams.sun.spectrum.center", 420.0)
        beams.check_dark_bins(scene.structure, moved)


@pytest.mark.slow
def test_dropping_dark_bins_renders_the_same_image(tmp_path):
    on, off = _band_scene(tmp_path), _band_scene(tmp_path, drop=False)
    a = np.asarray(sg.render(on))
    b = np.asarray(sg.render(off))
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-12)
    dark = np.asarray(sg.render(on, sg.replace(on.params, "beams.sun.power", 0.0)))
    assert np.abs(a - dark).max() > 1e-3 * np.abs(a).max()  # the beam shows


def test_the_kept_bins_carry_all_of_the_beam_power(tmp_path):
    """Without Fresnel every ray reaches the wall with its power (the energy test's set-up)."""
    scene = _band_scene(tmp_path, **{"materials.glass.fresnel": False})
    s, data, p = scene.structure, scene.data, scene.params
    world = build_world(s, data, p)
    traced = s.optics.traced_bins(0, s.grid.bins)
    wl, bins = beams.sample_wavelengths(data["edges"], 2, traced)
    assert set(np.asarray(bins).tolist()) == set(KEPT) and wl.shape == (4,)
    o, d, column, power = beams.beam_rays(s, data, p, 0, wl, bins)
    assert float(power.sum()) == pytest.approx(5.0, rel=1e-12)
    dep, _ = _trace(s, data, world, dielectric.index_table(s, p, wl), o, d, column, power, 8)
    assert np.all(np.asarray(dep.index) >= 0)
    np.testing.assert_allclose(float(dep.power.sum()), 5.0, rtol=1e-12)
    # Every bin traced: the dark ones add rows of zero power, the rest the same power.
    wl_all, bins_all = beams.sample_wavelengths(data["edges"], 2)
    *_, power_all = beams.beam_rays(s, data, p, 0, wl_all, bins_all)
    per_bin = np.bincount(np.tile(np.asarray(bins_all), 6), np.asarray(power_all), 6)
    assert np.all(per_bin[[0, 1, 4, 5]] == 0)
    kept = np.bincount(np.tile(np.asarray(bins), 6), np.asarray(power), 6)
    np.testing.assert_allclose(kept, per_bin, rtol=1e-12)


@pytest.mark.slow
def test_changing_power_and_scale_does_not_recompile(tmp_path):
    scene = _band_scene(tmp_path)
    base = np.asarray(sg.render(scene))
    sizes = render_mod.lightmap_jit._cache_size()
    p = sg.replace(scene.params, "beams.sun.power", 10.0)
    p = sg.replace(p, "beams.sun.spectrum.scale", 3.0)
    brighter = np.asarray(sg.render(scene, p))
    p = sg.replace(p, "beams.sun.spectrum.scale", 0.5)
    sg.render(scene, p).block_until_ready()
    assert render_mod.lightmap_jit._cache_size() == sizes
    assert not np.allclose(brighter, base)  # twice the power: a brighter spot


def test_a_value_that_lights_a_dropped_bin_is_refused(tmp_path):
    scene = _band_scene(tmp_path)
    values = np.asarray(scene.params["beams"]["sun"]["spectrum"]["values"]).copy()
    values[0] = 0.5 * values[KEPT[0]]
    lit = sg.replace(scene.params, "beams.sun.spectrum.values", values)
    with pytest.raises(sg.ConfigError, match=r"^beams\.sun\.spectrum\.values: beam 'sun' would"):
        sg.render(scene, lit)
    with pytest.raises(sg.ConfigError, match=r"drop_dark_bins = false"):
        render_mod.render_uncached(scene, lit)
    # A share below DARK_SHARE passes.
    values[0] = 1e-12 * values[KEPT[0]]
    beams.check_dark_bins(
        scene.structure, sg.replace(scene.params, "beams.sun.spectrum.values", values)
    )
    # A negative scale would clamp the band to zero and light nothing new here:
    # the data outside the band is exactly zero, so it stays dark.
    beams.check_dark_bins(
        scene.structure, sg.replace(scene.params, "beams.sun.spectrum.scale", -1.0)
    )
    # A scene that keeps every bin takes the new values.
    kept = scene.keep_dark_bins()
    assert kept.structure.optics.beam_bins == (tuple(range(6)),)
    beams.check_dark_bins(kept.structure, lit)
    assert scene.keep_dark_bins(["sun"]).structure == kept.structure
    assert kept.keep_dark_bins() is kept


def test_negative_data_is_dark_unless_the_scale_is_negative(tmp_path):
    csv = tmp_path / "band.csv"
    csv.write_text("wavelength_nm,power\n380,-0.1\n520,-0.1\n560,1\n600,-0.1\n720,-0.1\n")
    cfg = _beam_scene()
    cfg["beams"]["sun"]["spectrum"] = {"type": "csv", "file": str(csv)}
    scene = sg.load_scene(cfg)
    assert scene.structure.optics.beam_bins == (KEPT,)
    cfg["beams"]["sun"]["spectrum"]["scale"] = -1.0  # max(data * scale, 0) > 0 outside the band
    assert sg.load_scene(cfg).structure.optics.beam_bins == (tuple(range(6)),)
    cfg["beams"]["sun"]["spectrum"]["scale"] = 1.0
    scene = sg.load_scene(cfg)
    with pytest.raises(sg.ConfigError, match=r"^beams\.sun\.spectrum\.scale: "):
        beams.check_dark_bins(
            scene.structure, sg.replace(scene.params, "beams.sun.spectrum.scale", -1.0)
        )


def test_a_beam_dark_everywhere_traces_nothing(tmp_path):
    csv = tmp_path / "infrared.csv"
    csv.write_text("wavelength_nm,power\n800,1\n900,1\n")
    cfg = _beam_scene()
    cfg["beams"]["sun"]["spectrum"] = {"type": "csv", "file": str(csv)}
    from spectralgrad.scene.diagnostics import DarkSourceWarning

    with pytest.warns(DarkSourceWarning, match="beams.sun: its spectrum is zero"):
        scene = sg.load_scene(cfg)
    assert scene.structure.optics.beam_bins == ((),)
    assert "0 ray-wavelengths" in _beam_line(scene)
    assert "beam sun: 0 of 6 bins (6 dark, dropped)" in describe(scene)
    world, folded = render_mod.prepare(scene.structure, scene.data, scene.params)
    light = beams.beam_light(scene.structure, scene.data, scene.params, world, folded)
    assert light.shape == (scene.structure.texel_count, 3) and float(jnp.abs(light).max()) == 0


class _Stop(Exception):
    pass


@pytest.mark.parametrize(
    "path, traced",
    [
        ("beams.sun.spectrum.values", tuple(range(6))),
        # A free scale (non-negative in a fit) keeps the dark bins dark: still dropped.
        ("beams.sun.spectrum.scale", KEPT),
        ("beams.sun.power", KEPT),
    ],
)
def test_a_fit_of_beam_spectrum_data_traces_every_bin(tmp_path, monkeypatch, path, traced):
    scene = _band_scene(tmp_path)
    seen = []

    def groups(scenes, images, weights):  # stop before anything compiles
        seen.extend(s.structure.optics.beam_bins for s in scenes)
        raise _Stop

    monkeypatch.setattr(solve, "group_targets", groups)
    target = sg.Target(image=np.zeros((16, 24, 3)))
    with pytest.raises(_Stop):
        # A free value must start inside its bounds (0, inf): every bin lit.
        sg.fit(scene, [target], [sg.Free(path, initial=0.5)])
    assert seen == [(traced,)]
