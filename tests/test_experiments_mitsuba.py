"""experiments/vs_mitsuba.py: the scene export Mitsuba sees, and a smoke run.

The export tests need only spectralgrad: the PLY files must hold exactly the
triangles spectralgrad renders (winding included, since Mitsuba's diffuse BSDF
is one-sided), and the 1-nm spectra handed to Mitsuba must bin-average to the
values spectralgrad uses. The smoke run needs Mitsuba and is skipped without it.
"""

from __future__ import annotations

import importlib.util
import json
import math
import pathlib

import numpy as np
import pytest

import experiments.vs_mitsuba as vm
import spectralgrad as sg
from experiments import export, metrics
from spectralgrad.errors import ConfigError
from spectralgrad.geometry.world import build_world
from spectralgrad.spectra import observer, spectrum

ROOT = pathlib.Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def scene():
    return sg.load_scene(
        ROOT / "configs" / "room_direct.toml",
        [("render.width", 16), ("render.height", 12), ("render.texel_density", 2.0)],
    )


def test_ply_round_trip_keeps_every_triangle_and_its_winding(scene, tmp_path):
    desc = vm.export_scene(scene, tmp_path)
    world = build_world(scene.structure, scene.data, scene.params)
    tri = np.asarray(world.tri, np.float64)
    material = np.asarray(scene.data["tri_material"])
    total = 0
    for index, name in enumerate(scene.structure.material_names):
        mine = tri[material == index]
        if not len(mine):
            assert name not in desc["materials"]
            continue
        back = export.read_ply(desc["materials"][name]["ply"]).astype(np.float64)
        # Same triangles, same vertex order (so the same normals), float32 precision.
        np.testing.assert_allclose(back, mine, rtol=0, atol=1e-6 * np.abs(mine).max())
        n_back = np.cross(back[:, 1] - back[:, 0], back[:, 2] - back[:, 0])
        n_back /= np.linalg.norm(n_back, axis=-1, keepdims=True)
        np.testing.assert_allclose(n_back, np.asarray(world.normal)[material == index], atol=1e-5)
        total += len(back)
    assert total == scene.structure.triangle_count


def test_room_faces_the_inside_and_solids_face_out(scene):
    # Mitsuba's diffuse BSDF reflects on the side its (counter-clockwise) normal faces.
    world = build_world(scene.structure, scene.data, scene.params)
    tri, normal = np.asarray(world.tri), np.asarray(world.normal)
    centroid = tri.mean(axis=1)
    for name, (lo, hi) in zip(scene.structure.object_names, scene.structure.object_slices):
        centre = np.asarray(scene.params["objects"][name]["position"])
        outward = np.einsum("tc,tc->t", normal[lo:hi], centroid[lo:hi] - centre)
        assert np.all(outward < 0) if name == "room" else np.all(outward > 0), name


def test_scene_spectra_at_1nm_bin_to_spectralgrads_values(scene):
    grid = scene.structure.grid
    cfg = scene.config
    cases = [(f"lights.{n}.spectrum", cfg["lights"][n]["spectrum"]) for n in cfg["lights"]]
    cases += [(f"materials.{n}.diffuse", cfg["materials"][n]["diffuse"]) for n in cfg["materials"]]
    for path, value in cases:
        lo, hi, vals = vm.spectrum_samples(value, scene.base_dir)
        wl = np.arange(lo, hi + 0.5, 1.0)
        assert wl.shape == vals.shape
        binned = spectrum.bin_tabulated(wl, vals, grid)
        # What spectralgrad bins (in float64; the scene itself is float32).
        spec, node = spectrum.parse_spectrum(value, path, scene.base_dir, grid)
        expect = np.asarray(spectrum.evaluate_spectrum(spec, node, grid.edges), np.float64)
        np.testing.assert_allclose(
            expect, np.asarray(sg.get_by_path(scene.params, path).get("values", expect)), rtol=1e-6
        )
        # Tabulated data on a 5-nm grid is reproduced exactly by 1-nm samples; analytic
        # spectra (Gaussians, Planck) differ from their exact bin averages by the
        # linear interpolation between samples, far below the errors compared.
        tol = 1e-12 if value.get("type") == "colorchecker" else 2e-4
        np.testing.assert_allclose(binned, expect, rtol=tol, atol=tol * expect.max(), err_msg=path)


@pytest.mark.parametrize(
    "value",
    [
        "D65",
        0.4,
        {"type": "constant", "value": 0.25, "scale": 2.0},
        {"type": "illuminant", "name": "A", "scale": 0.5},
        {
            "type": "gaussian",
            "center": [450.0, 600.0],
            "width": 12.0,
            "peak": [1.0, 0.5],
            "offset": 0.1,
        },
        {"type": "blackbody", "temperature": 2700.0},
        {"type": "colorchecker", "name": "dark skin"},
    ],
)
def test_every_spectrum_form_bins_like_spectralgrad(value):
    grid = spectrum.WavelengthGrid(360.0, 780.0, 42)
    spec, node = spectrum.parse_spectrum(value, "s", ROOT, grid)
    expect = np.asarray(spectrum.evaluate_spectrum(spec, node, grid.edges), np.float64)
    lo, hi, vals = vm.spectrum_samples(value)
    binned = spectrum.bin_tabulated(np.arange(lo, hi + 0.5, 1.0), vals, grid)
    # Linear interpolation between 1-nm samples of a Gaussian of width w errs by
    # about 1 / (16 w^2) of its peak: 4e-4 for this 12-nm one, 1e-4 for the scene's.
    np.testing.assert_allclose(binned, expect, rtol=6e-4, atol=6e-4 * np.abs(expect).max())


def test_lights_carry_intensity_times_spectrum(scene, tmp_path):
    desc = vm.export_scene(scene, tmp_path)
    for name, light in desc["lights"].items():
        lo, hi, vals = light["spectrum"]
        _, _, unit = vm.spectrum_samples(scene.config["lights"][name]["spectrum"])
        scale = float(scene.params["lights"][name]["intensity"])
        np.testing.assert_allclose(vals, unit * scale)
        np.testing.assert_allclose(light["position"], scene.params["lights"][name]["position"])
    json.dumps(desc)  # plain data


def test_specfilm_xyz_maps_to_spectralgrads_value():
    # A white Lambertian surface under irradiance E of an equal-energy spectrum has
    # radiance E/pi per nm; the film integrates it against the CMFs (unnormalised).
    e = 0.37
    raw = np.full((1, 1, 3), e / math.pi) * np.trapezoid(
        observer._CMF_VALUES, observer._CMF_WAVELENGTHS, axis=0
    )
    got = vm.mitsuba_to_srgb(raw, "specfilm")[0, 0]
    cmf = observer.cmf_matrix(spectrum.WavelengthGrid(360.0, 830.0, 470))
    want = observer.XYZ_TO_LINEAR_SRGB @ (cmf @ np.full(470, e))
    np.testing.assert_allclose(got, want, rtol=1e-6)
    # hdrfilm is linear sRGB already: only the factor pi.
    np.testing.assert_allclose(vm.mitsuba_to_srgb(np.ones((1, 1, 3)), "hdrfilm"), math.pi)


def test_refuses_physics_mitsuba_would_not_render():
    room = sg.load_scene(ROOT / "configs" / "room.toml", [("render.texel_density", 1.0)])
    with pytest.raises(ConfigError):
        vm.check_direct_only(room)  # ambient 0.08 and specular terms


def test_time_at_error_interpolates_in_log_log():
    front = metrics.pareto([(1.0, 0.1), (0.5, 0.3), (4.0, 0.01), (2.0, 0.2)])
    assert [p[0] for p in front] == [0.5, 1.0, 4.0]
    seconds, how = metrics.time_at_error(front, math.sqrt(0.1 * 0.01))
    assert how == "interpolated" and seconds == pytest.approx(2.0)
    assert metrics.time_at_error(front, 0.5) == (0.5, "at most")
    assert metrics.time_at_error(front, 0.001) == (None, "not reached")
    jobs = [{"spp": s, "rel_rmse": 1 / math.sqrt(s), "time_s": 0.01 * s} for s in (4, 16, 64)]
    assert vm._extrapolate(jobs, 1 / 32) == pytest.approx(0.01 * 1024)


def test_relative_rmse():
    ref = np.ones((2, 2, 3))
    assert metrics.relative_rmse(ref * 1.1, ref) == pytest.approx(0.1)
    assert metrics.mean_delta_e(ref, ref) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.slow
def test_quick_run(tmp_path):
    # Not importorskip: importing mitsuba before `vs_mitsuba` has pointed
    # DRJIT_LIBLLVM_PATH at libLLVM 19 loads the system's default libLLVM,
    # which aborts the process.
    if importlib.util.find_spec("mitsuba") is None:
        pytest.skip("mitsuba is not installed")
    results = vm.main(["--quick", "--out", str(tmp_path)])
    assert {"vs_mitsuba.json", "vs_mitsuba_plot.png", "vs_mitsuba_images.png"} <= {
        p.name for p in tmp_path.iterdir()
    }
    best = results["best_spectralgrad_vs_reference"]
    assert best < 0.2  # the two renderers draw the same picture
    for run in results["runs"]:
        assert run["time_s"] > 0 and math.isfinite(run["rel_rmse"])
