"""experiments/vs_luxcore.py: the scene export LuxCore sees, its metrics, and a smoke run.

The export tests need only spectralgrad: the PLY files must hold exactly the
triangles spectralgrad renders, LuxCore's properties must carry the same
camera, glass (Cauchy A and B) and spot light as the config, and the scene must
be one where light reaches the screen only through the prism. The smoke run
needs pyluxcore and is skipped without it.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

import experiments.vs_luxcore as vl
import spectralgrad as sg
from experiments import export, metrics
from spectralgrad.errors import ConfigError
from spectralgrad.io.beam_paths import trace_paths
from spectralgrad.passes import beams

ROOT = pathlib.Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def scene():
    return sg.load_scene(
        ROOT / "configs" / "prism_luxcore.toml",
        vl.knob_overrides((4, 1, 64, 4.0, 1.0, 1), 16, 16),
    )


def _props(text: str) -> dict[str, str]:
    out = {}
    for line in text.splitlines():
        key, _, value = line.partition(" = ")
        out[key.strip()] = value.strip()
    return out


def test_ply_files_hold_spectralgrads_triangles(scene, tmp_path):
    # export.material_triangles is checked against the world in test_experiments_mitsuba.
    desc = vl.export_scene(scene, tmp_path)
    triangles = export.material_triangles(scene)
    assert set(desc["materials"]) == set(triangles) == {"glass", "wall", "screen"}
    for name, tris in triangles.items():
        back = export.read_ply(desc["materials"][name]["ply"]).astype(np.float64)
        np.testing.assert_allclose(back, tris, atol=1e-5)
    assert sum(map(len, triangles.values())) == scene.structure.triangle_count
    json.dumps(desc)  # plain data


def test_luxcore_properties_match_the_config(scene, tmp_path):
    desc = vl.export_scene(scene, tmp_path)
    config_text, scene_text = vl.luxcore_properties(desc, seed=7, threads=2)
    cfg, sc = _props(config_text), _props(scene_text)
    assert cfg["renderengine.type"] == "LIGHTCPU"
    assert cfg["renderengine.seed"] == "7" and cfg["native.threads.count"] == "2"
    assert (int(cfg["film.width"]), int(cfg["film.height"])) == (16, 16)
    p = scene.params
    cam = p["camera"]
    for key, name in (("scene.camera.lookat.orig", "position"), ("scene.camera.up", "up")):
        np.testing.assert_allclose([float(x) for x in sc[key].split()], cam[name], rtol=1e-6)
    np.testing.assert_allclose(
        [float(x) for x in sc["scene.camera.lookat.target"].split()], cam["look_at"], rtol=1e-6
    )
    assert float(sc["scene.camera.fieldofview"]) == pytest.approx(float(cam["fov"]))
    glass = p["materials"]["glass"]
    assert sc["scene.materials.glass.type"] == "glass"
    assert float(sc["scene.materials.glass.interiorior"]) == pytest.approx(
        float(glass["cauchy_a"]), rel=1e-7
    )
    assert float(sc["scene.materials.glass.cauchyb"]) == pytest.approx(
        float(glass["cauchy_b"]), rel=1e-7
    )
    spot = p["beams"]["spot"]
    assert sc["scene.lights.spot.type"] == "spot"
    assert float(sc["scene.lights.spot.coneangle"]) == pytest.approx(float(spot["spread"]) / 2)
    np.testing.assert_allclose(
        [float(x) for x in sc["scene.lights.spot.position"].split()], spot["position"], rtol=1e-6
    )
    assert float(sc["scene.materials.screen.kd"].split()[0]) == pytest.approx(0.8)
    # Single-wavelength glass: fixed index n(λ), no dispersion.
    _, mono = vl.luxcore_properties(desc, mono_nm=550.0)
    mono = _props(mono)
    assert float(mono["scene.materials.glass.cauchyb"]) == 0.0
    n = float(glass["cauchy_a"]) + float(glass["cauchy_b"]) / 0.55**2
    assert float(mono["scene.materials.glass.interiorior"]) == pytest.approx(n, rel=1e-7)


def test_cauchy_index_is_spectralgrads():
    from spectralgrad.optics import dielectric

    wl = np.array([400.0, 550.0, 700.0])
    params = {"cauchy_a": 1.4299, "cauchy_b": 0.03, "cauchy_c": 0.0}
    n = np.asarray(dielectric.index_of_refraction("cauchy", params, wl))
    np.testing.assert_allclose(n, [vl.cauchy_index(1.4299, 0.03, x) for x in wl], rtol=1e-6)


def test_light_reaches_the_screen_only_through_the_prism(scene):
    # Every beam ray refracts twice at the prism and is absorbed on the screen.
    paths = trace_paths(scene)
    assert paths["paths"]
    for path in paths["paths"]:
        kinds = [e["kind"] for e in path["events"]]
        assert kinds == ["refract", "refract", "absorb"], kinds
        assert path["events"][0]["surface"].startswith("prism")
        assert path["events"][-1]["surface"].startswith("screen")


def test_the_density_knob_sets_the_screens_texels_only():
    config = ROOT / "configs" / "prism_luxcore.toml"
    counts = {
        density: sg.load_scene(
            config, vl.knob_overrides((4, 1, 64, density, 1.0, 1), 16, 16)
        ).object_texel_counts()
        for density in (50.0, 150.0)
    }
    # The 2 x 2 screen gets every texel the knob asks for: two triangles of (2 density)².
    assert counts[50.0]["screen"] == 2 * 100**2 and counts[150.0]["screen"] == 2 * 300**2
    # The room (10 x 10 faces, 12 triangles) stays at the config's 8 per unit.
    assert counts[50.0]["room"] == counts[150.0]["room"] == 12 * 80**2
    assert counts[50.0]["prism"] == counts[150.0]["prism"]


def test_refuses_what_luxcore_would_render_differently():
    base = ROOT / "configs" / "prism_luxcore.toml"
    with pytest.raises(ConfigError):
        vl.check_comparable(sg.load_scene(base, [("ambient.intensity", 0.1)]))
    with pytest.raises(ConfigError):
        vl.check_comparable(sg.load_scene(base, [("beams.spot.pattern", "fan")]))
    with pytest.raises(ConfigError):
        vl.check_comparable(sg.load_scene(ROOT / "configs" / "prism.toml"))  # linear, lamp


def test_metrics():
    img = np.zeros((8, 8, 3))
    img[2, 5] = 1.0
    assert vl.centroid(img) == pytest.approx((5.0, 2.0))
    ref = np.ones((4, 4, 3))
    mask = vl.rainbow_mask(ref)
    assert mask.all()
    assert math.sqrt(metrics.relative_sq_error(ref * 1.1, ref, mask)) == pytest.approx(0.1)
    ts = np.array([1.0, 4.0, 16.0])
    slope, intercept = metrics.power_law(ts, 0.3 * ts**-0.5)
    assert slope == pytest.approx(-0.5) and math.exp(intercept) == pytest.approx(0.3)
    line = np.zeros((1, 100, 3))
    line[0, 10:30] = 1.0
    lo, hi = vl.extent_along(line, (0.0, 0.0), (1.0, 0.0))
    assert 10 <= lo <= 11 and 28 <= hi <= 29


def test_luxcore_curve_removes_the_reference_noise():
    rng = np.random.default_rng(0)
    truth = np.ones((32, 32, 3))
    mask = np.ones((32, 32), bool)

    def film(t, seed):
        return truth + rng.normal(0, 0.2 / math.sqrt(t), truth.shape)

    runs = [[{"t": t, "image": film(t, s)} for t in (1.0, 4.0, 16.0, 64.0)] for s in (1, 2)]
    pts, nu2 = vl.luxcore_curve(runs[0], runs[1], mask)
    assert math.sqrt(nu2) == pytest.approx(0.2 / 8, rel=0.1)
    for t, e, _ in pts:
        assert e == pytest.approx(0.2 / math.sqrt(t), rel=0.15)
    assert beams  # the module under test builds on spectralgrad's beams


@pytest.mark.slow
def test_quick_run(tmp_path):
    """As a user runs it, in a process of its own: it ends with exit 0 (a
    process that loads pyluxcore's TBB malloc proxy after JAX has allocated
    aborts at exit, "free(): invalid pointer", unless LuxCore runs in a child)."""
    pytest.importorskip("pyluxcore")
    done = subprocess.run(
        [sys.executable, "-m", "experiments.vs_luxcore", "--quick", "--out", str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=dict(os.environ, SPECTRALGRAD_XLA_CACHE="off"),
        timeout=900,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((tmp_path / "vs_luxcore.json").read_text())
    assert {"vs_luxcore.json", "vs_luxcore_plot.png", "vs_luxcore_images.png"} <= {
        p.name for p in tmp_path.iterdir()
    }
    for spot in results["geometry"]["spots"]:
        assert spot["distance_px"] < 3.0  # the same rainbow, the same place
    for row in results["levels"]:
        assert row["spectralgrad"]["seconds"] is not None
