"""Dispersion against analytic optics: Snell, the critical angle, prism deviation,
Fresnel and splat energy, NaN safety, and gradients through the beam pass."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import spectralgrad as sg
from spectralgrad.config.paths import set_by_path
from spectralgrad.geometry.world import build_world
from spectralgrad.optics import dielectric
from spectralgrad.passes import beams
from spectralgrad.passes import compose as render_mod
from spectralgrad.scene.describe import passes as scene_passes

from .helpers import central_difference

_trace = jax.jit(beams.trace, static_argnums=(0, 8))
_splat = jax.jit(beams.splat, static_argnums=(1, 6))
_lightmap = jax.jit(sg.lightmap_pass, static_argnums=0)

# Published indices (SCHOTT data sheets; Malitson 1965 for fused silica).
F, D, C = 486.1327, 587.5618, 656.2725


def _unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _sin_angle(a, b):
    return np.linalg.norm(np.cross(a, b), axis=-1)


# ------------------------------------------------------------------ index models


@pytest.mark.parametrize(
    "glass, wavelength, n",
    [
        ("N-BK7", F, 1.52238),
        ("N-BK7", D, 1.51680),
        ("N-BK7", C, 1.51432),
        ("fused silica", D, 1.45846),
        ("N-SF11", D, 1.78472),
    ],
)
def test_sellmeier_glasses_match_their_data_sheets(glass, wavelength, n):
    b, c = dielectric.GLASSES[glass]
    params = {"sellmeier_b": np.asarray(b), "sellmeier_c": np.asarray(c)}
    got = float(dielectric.index_of_refraction("sellmeier", params, np.float64(wavelength)))
    assert abs(got - n) < 1.5e-5


def test_linear_and_cauchy_models():
    lin = {"base_index": 1.6, "index_coefficient": 0.5, "reference_wavelength": 550.0}
    wl = np.array([450.0, 550.0, 650.0])
    np.testing.assert_allclose(
        dielectric.index_of_refraction("linear", lin, wl), [1.65, 1.6, 1.55], rtol=1e-14
    )
    cau = {"cauchy_a": 1.5, "cauchy_b": 0.01, "cauchy_c": 0.001}
    x = wl / 1000
    np.testing.assert_allclose(
        dielectric.index_of_refraction("cauchy", cau, wl),
        1.5 + 0.01 / x**2 + 0.001 / x**4,
        rtol=1e-14,
    )


# ------------------------------------------------------------------ Snell and TIR


@settings(max_examples=60, deadline=None)
@given(
    theta=st.floats(0.0, 1.55),
    phi=st.floats(0.0, 6.28),
    n=st.floats(1.0, 2.5),
    entering=st.booleans(),
)
def test_refraction_obeys_snell(theta, phi, n, entering):
    normal = _unit([0.3, 1.0, -0.2])
    t1 = np.cross(normal, [1.0, 0.0, 0.0])
    t1 = _unit(t1)
    t2 = np.cross(normal, t1)
    tangent = math.cos(phi) * t1 + math.sin(phi) * t2
    side = -1 if entering else 1  # entering: travelling against the outward normal
    d = side * math.cos(theta) * normal + math.sin(theta) * tangent
    act = dielectric.interact(jnp.asarray(d), jnp.asarray(normal), jnp.asarray(n))
    n1, n2 = (1.0, n) if entering else (n, 1.0)
    assert bool(act.entering) == entering
    assert float(act.n1) == pytest.approx(n1) and float(act.n2) == pytest.approx(n2)
    out = np.asarray(act.direction)
    sin2 = n1 * math.sin(theta) / n2
    if sin2 < 1 - 1e-9:
        assert not bool(act.tir)
        np.testing.assert_allclose(np.linalg.norm(out), 1, atol=1e-12)
        # n1 sin θ1 = n2 sin θ2, in the plane of incidence, on the far side.
        assert n1 * _sin_angle(d, normal) == pytest.approx(n2 * _sin_angle(out, normal), abs=1e-12)
        assert abs(np.dot(np.cross(d, normal), out)) < 1e-12
        assert np.sign(np.dot(out, normal)) == np.sign(np.dot(d, normal)) or theta == 0
        assert 0 <= float(act.transmittance) <= 1
    elif sin2 > 1 + 1e-9:
        assert bool(act.tir) and float(act.transmittance) == 1
        np.testing.assert_allclose(out, d - 2 * np.dot(d, normal) * normal, atol=1e-12)


@pytest.mark.parametrize("n", [1.3, 1.5168, 2.2])
def test_total_internal_reflection_sets_in_at_the_critical_angle(n):
    critical = math.asin(1 / n)
    normal = jnp.asarray([0.0, 0.0, 1.0])
    for delta, tir in [(-1e-6, False), (1e-6, True)]:
        theta = critical + delta
        d = jnp.asarray([math.sin(theta), 0.0, math.cos(theta)])  # inside, leaving
        act = dielectric.interact(d, normal, jnp.asarray(n))
        assert bool(act.tir) == tir
        if not tir:  # just below: refracted almost along the surface
            assert float(act.direction[2]) > 0 and float(act.direction[2]) < 1e-2


def test_fresnel_at_normal_incidence_and_brewster():
    n = 1.5
    r0 = dielectric.fresnel_reflectance(1.0, n, 1.0, 1.0)
    assert float(r0) == pytest.approx(((n - 1) / (n + 1)) ** 2, rel=1e-14)
    # At Brewster's angle p-polarised light is not reflected: R = R_s / 2.
    tb = math.atan(n)
    ct = math.cos(math.asin(math.sin(tb) / n))
    ci = math.cos(tb)
    rs = ((ci - n * ct) / (ci + n * ct)) ** 2
    assert float(dielectric.fresnel_reflectance(1.0, n, ci, ct)) == pytest.approx(rs / 2)
    # Energy: R + T = 1 on both sides of the surface.
    d = jnp.asarray(_unit([0.6, 0.0, -0.8]))
    for sign in (1, -1):
        act = dielectric.interact(sign * d, jnp.asarray([0.0, 0.0, 1.0]), jnp.asarray(1.4))
        assert float(act.transmittance + act.reflectance) == pytest.approx(1, abs=1e-14)


def test_no_nan_at_grazing_critical_and_parallel_rays():
    normal = jnp.asarray([0.0, 0.0, 1.0])

    def f(n, d):
        act = dielectric.interact(d, normal, n)
        return jnp.sum(act.direction) + act.transmittance + act.reflectance

    n = 1.5
    c = 1 / n
    cases = [
        [1.0, 0.0, 0.0],  # parallel to the face
        [1.0, 0.0, -1e-12],  # grazing, entering
        [1.0, 0.0, 1e-12],  # grazing, leaving
        [c, 0.0, math.sqrt(1 - c * c)],  # exactly critical, leaving
        [0.0, 0.0, -1.0],  # normal
        [0.0, 0.0, 1.0],
    ]
    for d in cases:
        d = jnp.asarray(d)
        value, grads = jax.value_and_grad(f, argnums=(0, 1))(jnp.asarray(n), d)
        assert np.isfinite(float(value))
        assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)


# ------------------------------------------------------------------ scenes


def prism_scene(precision="float64", **over) -> dict:
    """A 60° N-BK7 prism (axis along z) at the origin, a receiving room around it."""
    cfg = {
        "wavelengths": {"start": 400.0, "end": 700.0, "bins": 6},
        "render": {
            "width": 24,
            "height": 16,
            "texel_density": 1.5,
            "glass_bounces": 2,
            "precision": precision,
            "shadows": False,
        },
        "camera": {"position": [0.0, 1.0, 7.0], "look_at": [3.0, -1.0, 0.0], "fov": 70.0},
        "ambient": {"spectrum": 1.0, "intensity": 0.2},
        "materials": {
            "glass": {"type": "dielectric", "index_model": "sellmeier", "glass": "N-BK7"},
            "wall": {"diffuse": 0.7},
        },
        "objects": {
            "room": {"type": "room", "scale": 16.0, "material": "wall"},
            "prism": {"type": "prism", "material": "glass"},
        },
        "beams": {},
    }
    for key, value in over.items():
        cfg = set_by_path(cfg, key, value)
    return cfg


def _left_face(scene, world):
    names = np.asarray(scene.surface_names)
    i = int(np.nonzero(names == "prism.left_face")[0][0])
    tri = np.asarray(world.tri[i], np.float64)
    normal = np.asarray(world.normal[i], np.float64)
    return tri, normal


def _rays_at_incidence(scene, world, theta1):
    """Rays in the xy plane meeting the left face's middle at incidence θ1 (from the base side)."""
    tri, normal = _left_face(scene, world)
    mid = np.array([-0.25, (2 / 3 - 1 / 3) / 2 * math.cos(math.pi / 6), 0.0])
    tangent = np.array([-normal[1], normal[0], 0.0])  # -N turned 90° towards the apex
    if np.dot(tangent, [0.0, 1.0, 0.0]) < 0:
        tangent = -tangent
    theta1 = np.atleast_1d(theta1)
    d = np.cos(theta1)[:, None] * -normal + np.sin(theta1)[:, None] * tangent
    del tri
    return mid - 3 * d, d


def _trace_prism(precision, theta1, wavelengths):
    scene = sg.load_scene(prism_scene(precision))
    s, data, p = scene.structure, scene.data, scene.params
    world = build_world(s, data, p)
    o, d = _rays_at_incidence(scene, world, theta1)
    dtype = np.dtype(precision)
    wl = jnp.asarray(wavelengths, dtype)
    n_table = dielectric.index_table(s, p, wl)
    w, r = len(wavelengths), len(o)
    origins = jnp.asarray(np.repeat(o, w, 0), dtype)
    dirs = jnp.asarray(np.repeat(d, w, 0), dtype)
    column = jnp.tile(jnp.arange(w, dtype=jnp.int32), r)
    dep, ev = _trace(s, data, world, n_table, origins, dirs, column, jnp.ones(r * w, dtype), 4)
    return scene, dep, ev, np.repeat(d, w, 0)


def _deviation(n, theta1, apex):
    return theta1 + np.arcsin(n * np.sin(apex - np.arcsin(np.sin(theta1) / n))) - apex


def _nbk7(wl):
    b, c = dielectric.GLASSES["N-BK7"]
    p = {"sellmeier_b": np.asarray(b), "sellmeier_c": np.asarray(c)}
    return np.asarray(dielectric.index_of_refraction("sellmeier", p, np.asarray(wl, np.float64)))


def test_prism_deviation_matches_the_analytic_formula_in_float32():
    theta1 = np.radians([42.0, 48.0, 55.0, 65.0])
    wl = [F, D, C]
    scene, dep, ev, d_in = _trace_prism("float32", theta1, wl)
    kinds = np.asarray(ev.kind)
    # enter the left face, leave the right face, then reach the wall
    assert np.all(kinds[0] == 1) and np.all(kinds[1] == 1) and np.all(kinds[2] == 4)
    names = np.asarray(scene.surface_names)
    assert set(names[np.asarray(ev.index[1])]) == {"prism.right_face"}
    d_out = np.asarray(ev.outgoing[1], np.float64)
    measured = np.arctan2(_sin_angle(d_in, d_out), np.sum(d_in * d_out, -1))
    n = np.tile(_nbk7(wl), len(theta1))
    expected = _deviation(n, np.repeat(theta1, 3), math.radians(60.0))
    err = np.degrees(np.abs(measured - expected))
    assert err.max() < 1e-3, err
    assert np.all(expected[0::3] > expected[2::3])  # blue deviates more than red


def test_minimum_deviation_in_float32():
    theta1 = np.radians(np.arange(35.0, 70.0, 0.02))
    wl = [F, D, C]
    _, _, ev, d_in = _trace_prism("float32", theta1, wl)
    d_out = np.asarray(ev.outgoing[1], np.float64)
    measured = np.arctan2(_sin_angle(d_in, d_out), np.sum(d_in * d_out, -1)).reshape(-1, 3)
    apex = math.radians(60.0)
    n = _nbk7(wl)
    expected = 2 * np.arcsin(n * math.sin(apex / 2)) - apex
    err = np.degrees(np.abs(measured.min(axis=0) - expected))
    assert err.max() < 1e-3, err


# ------------------------------------------------------------------ splatting and energy


_SCENES = {}


def _plain_scene():
    if "plain" not in _SCENES:
        _SCENES["plain"] = sg.load_scene(prism_scene(**{"render.texel_density": 3.0}))
    return _SCENES["plain"]


@settings(max_examples=25, deadline=None)
@given(
    u=st.floats(0.0, 1.0),
    v=st.floats(0.0, 1.0),
    tri=st.integers(0, 11),
    sigma=st.sampled_from([0.5, 1.0, 2.5]),
)
def test_splat_kernel_neither_creates_nor_loses_energy(u, v, tri, sigma):
    scene = _plain_scene()
    if u + v > 1:
        u, v = 1 - v, 1 - u
    values = jnp.asarray([[1.0, 2.5]])
    out = _splat(
        scene.data,
        scene.structure.texel_count,
        jnp.asarray([tri]),
        jnp.asarray([u]),
        jnp.asarray([v]),
        values,
        sigma,
    )
    np.testing.assert_allclose(np.asarray(out.sum(0)), [1.0, 2.5], rtol=1e-12)
    texels = np.nonzero(np.asarray(out[:, 0]))[0]
    assert np.all(np.asarray(scene.data["texel_tri"])[texels] == tri)
    assert np.all(np.asarray(out) >= 0)


def test_splat_is_centred_on_the_hit_point():
    scene = _plain_scene()
    data = scene.data
    out = np.asarray(
        _splat(
            data,
            scene.structure.texel_count,
            jnp.asarray([0]),
            jnp.asarray([0.3]),
            jnp.asarray([0.4]),
            jnp.ones((1, 1)),
            1.0,
        )
    )[:, 0]
    st_ = np.asarray(data["texel_st"])
    centroid = (out[:, None] * st_).sum(0) / out.sum()
    np.testing.assert_allclose(centroid, [0.3, 0.4], atol=1e-3)


def _fresnel_t(n1, n2, d, normal):
    """Independent unpolarised Fresnel transmittance, from the angles alone."""
    ci = abs(np.dot(d, normal))
    s2 = (n1 / n2) ** 2 * (1 - ci * ci)
    ct = math.sqrt(1 - s2)
    rs = ((n1 * ci - n2 * ct) / (n1 * ci + n2 * ct)) ** 2
    rp = ((n2 * ci - n1 * ct) / (n2 * ci + n1 * ct)) ** 2
    return 1 - (rs + rp) / 2


def test_splatted_power_is_emitted_power_times_fresnel_transmittances():
    theta1 = np.radians([40.0, 50.0, 60.0])
    scene, dep, ev, _ = _trace_prism("float64", theta1, [450.0, 600.0])
    power = 1.0
    expected = []
    for r in range(len(dep.power)):
        t = power
        for b in range(ev.kind.shape[0]):
            if int(ev.kind[b, r]) == 1:
                t *= _fresnel_t(
                    float(ev.n1[b, r]),
                    float(ev.n2[b, r]),
                    np.asarray(ev.incoming[b, r]),
                    np.asarray(ev.normal[b, r]),
                )
        expected.append(t)
    np.testing.assert_allclose(np.asarray(dep.power), expected, rtol=1e-12)
    assert np.all(np.asarray(dep.power) < 0.95)  # two surfaces reflect a few percent each
    total = _splat(
        scene.data, scene.structure.texel_count, dep.index, dep.u, dep.v, dep.power[:, None], 1.0
    )
    assert float(total.sum()) == pytest.approx(float(np.sum(expected)), rel=1e-12)


def _beam_scene(precision="float64", **over):
    cfg = prism_scene(precision, **over)
    cfg["materials"]["glass"] = {
        "type": "dielectric",
        "index_model": "linear",
        "base_index": 1.52,
        "index_coefficient": 0.4,
    }
    cfg["beams"]["sun"] = {
        "position": [-2.6, -0.76, 0.0],
        "target": [-0.25, 0.14, 0.0],
        "spectrum": 1.0,
        "power": 5.0,
        "rays": 6,
        "spread": 6.0,
        "spread_direction": [0.0, 0.0, 1.0],
        "wavelength_samples": 2,
    }
    for key, value in over.items():
        cfg = set_by_path(cfg, key, value)
    return cfg


@pytest.mark.slow
def test_beam_light_conserves_energy_through_the_lightmap():
    cfg = _beam_scene(**{"materials.glass.fresnel": False})
    scene = sg.load_scene(cfg)
    s, data, p = scene.structure, scene.data, scene.params
    world = build_world(s, data, p)
    wl, bins = beams.sample_wavelengths(data["edges"], 2)
    o, d, column, power = beams.beam_rays(s, data, p, 0, wl, bins)
    assert float(power.sum()) == pytest.approx(5.0, rel=1e-12)
    n_table = dielectric.index_table(s, p, wl)
    dep, ev = _trace(s, data, world, n_table, o, d, column, power, 8)
    # Without Fresnel every ray reaches the wall with all its power.
    assert np.all(np.asarray(dep.index) >= 0)
    np.testing.assert_allclose(float(dep.power.sum()), 5.0, rtol=1e-12)


@pytest.mark.slow
def test_no_nan_in_the_beam_pass_for_edge_hits_and_tir():
    """A fan whose rays hit the prism's apex edge, graze faces and totally reflect."""
    cfg = _beam_scene(**{"beams.sun.spread": 60.0, "beams.sun.rays": 25})
    cfg["beams"]["sun"]["target"] = [0.0, 2 / 3 * math.cos(math.pi / 6), 0.0]  # the apex edge
    cfg["beams"]["sun"]["spread_direction"] = [0.0, 1.0, 0.0]
    scene = sg.load_scene(cfg)
    lm = _lightmap(scene.structure, scene.data, scene.params)
    assert np.all(np.isfinite(np.asarray(lm.xyz)))

    def loss(params):
        return jnp.sum(sg.lightmap_pass(scene.structure, scene.data, params).xyz ** 2)

    g = jax.jit(jax.grad(loss))(scene.params)
    for path in (
        "materials.glass.base_index",
        "materials.glass.index_coefficient",
        "beams.sun.position",
        "objects.prism.rotation",
    ):
        assert np.all(np.isfinite(np.asarray(sg.get_by_path(g, path)))), path


# ------------------------------------------------------------------ the renderer


@pytest.mark.slow
def test_image_gradient_wrt_index_parameters_matches_central_differences():
    scene = sg.load_scene(_beam_scene())
    target = jnp.linspace(0.0, 1.0, 16 * 24 * 3).reshape(16, 24, 3)

    def loss(params):
        return jnp.sum(sg.render(scene, params) * target)

    grad = jax.grad(loss)(scene.params)
    loss = jax.jit(loss)
    for path, h in [
        # Smaller steps drown in float64 rounding: the gradient is ~1e-5 of the loss.
        ("materials.glass.index_coefficient", 1e-5),
        ("materials.glass.base_index", 1e-7),
    ]:
        g = float(sg.get_by_path(grad, path))
        x0 = sg.get_by_path(scene.params, path)
        fd = central_difference(lambda x, path=path: loss(sg.replace(scene.params, path, x)), x0, h)
        assert abs(float(fd)) > 1e-6
        # At steps of 1e-5, 3e-5 and 1e-4 the central differences of the index
        # coefficient scatter by up to 2.3e-5 relative among themselves (float64
        # rounding of a loss ~1e5 times the gradient; measured 2026-12-17).
        assert g == pytest.approx(float(fd), rel=3e-5), path


def test_beam_pass_skips_without_dielectric_or_beam():
    plain = sg.load_scene(_beam_scene(**{"materials.glass": {"diffuse": 0.5}}))
    line = dict((n, (r, w)) for n, r, w in scene_passes(plain.structure))["beam pass (dispersion)"]
    assert line == (False, "no dielectric material")
    nobeam = prism_scene()
    line = dict((n, (r, w)) for n, r, w in scene_passes(sg.load_scene(nobeam).structure))
    assert line["beam pass (dispersion)"] == (False, "no beam source")
    runs = dict((n, r) for n, r, _ in scene_passes(sg.load_scene(_beam_scene()).structure))
    assert runs["beam pass (dispersion)"]


@pytest.mark.slow
def test_glass_of_index_one_without_fresnel_is_invisible():
    base = _beam_scene()
    del base["beams"]
    base["ambient"]["intensity"] = 0.0
    base["lights"] = {"lamp": {"position": [3.0, 5.0, 4.0], "intensity": 30.0}}
    clear = dict(base)
    clear["materials"] = dict(base["materials"])
    clear["materials"]["glass"] = {
        "type": "dielectric",
        "index_model": "linear",
        "base_index": 1.0,
        "index_coefficient": 0.0,
        "fresnel": False,
    }
    without = dict(base)
    without["objects"] = {"room": base["objects"]["room"]}
    a = np.asarray(sg.render(sg.load_scene(clear)))
    b = np.asarray(sg.render(sg.load_scene(without)))
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    glass = np.asarray(sg.render(sg.load_scene(base)))
    assert not np.allclose(glass, b)  # real glass bends what is seen through it
    assert glass.min() >= 0 and np.isfinite(glass).all()


@pytest.mark.slow
def test_changing_index_and_rotation_does_not_recompile():
    scene = sg.load_scene(_beam_scene("float32"))
    sg.render(scene).block_until_ready()
    sizes = render_mod.lightmap_jit._cache_size()
    for value in (0.2, 0.6):
        p = sg.replace(scene.params, "materials.glass.index_coefficient", value)
        p = sg.replace(p, "objects.prism.rotation", [0.0, 0.0, value * 10])
        p = sg.replace(p, "beams.sun.power", value)
        sg.render(scene, p).block_until_ready()
    assert render_mod.lightmap_jit._cache_size() == sizes


@pytest.mark.parametrize(
    "key, value, pattern",
    [
        ("materials.glass.cauchy_a", 1.5, r"materials\.glass\.cauchy_a: applies to index_model"),
        ("materials.glass.glass", "BK7", r"materials\.glass\.glass: expected one of"),
        ("materials.glass.index_model", "abbe", r"index_model: expected one of linear"),
        ("materials.wall.base_index", 1.5, r"materials\.wall\.base_index: does not apply"),
        ("beams.sun.target", [-2.6, -0.76, 0.0], r"beams\.sun\.target: must differ"),
        ("beams.sun.spread_direction", [2.35, 0.9, 0.0], r"spread_direction: must not be parallel"),
        ("beams.sun.rays", 0, r"beams\.sun\.rays: must be >= 1"),
    ],
)
def test_bad_dielectric_and_beam_keys_name_themselves(key, value, pattern):
    import re

    cfg = _beam_scene()
    cfg["materials"]["glass"] = {"type": "dielectric", "index_model": "linear"}
    node = cfg
    parts = key.split(".")
    for part in parts[:-1]:
        node = node[part]
    node[parts[-1]] = value
    with pytest.raises(sg.ConfigError) as info:
        sg.load_scene(cfg)
    assert re.search(pattern, str(info.value)), str(info.value)


def test_sellmeier_outside_its_range_is_rejected():
    cfg = _beam_scene(**{"wavelengths.start": 200.0})
    cfg["materials"]["glass"] = {"type": "dielectric", "glass": "N-SF11"}
    with pytest.raises(
        sg.ConfigError, match=r"materials\.glass\.index_model: has a resonance at 249\.6"
    ):
        sg.load_scene(cfg)


TRACE_SCENE = """
[wavelengths]
start = 400.0
end = 700.0
bins = 3
[render]
width = 8
height = 8
texel_density = 1.0
[materials.glass]
type = "dielectric"
glass = "N-BK7"
[materials.wall]
diffuse = 0.5
[objects.room]
type = "room"
scale = 16.0
material = "wall"
[objects.prism]
type = "prism"
material = "glass"
[beams.sun]
position = [-2.6, -0.76, 0.0]
target = [-0.25, 0.14, 0.0]
rays = 2
spread = 2.0
spread_direction = [0.0, 0.0, 1.0]
"""


@pytest.mark.slow
def test_trace_command_writes_every_path(tmp_path):
    import json

    from .subprocesses import run_cli

    cfg = tmp_path / "prism.toml"
    cfg.write_text(TRACE_SCENE)
    out = tmp_path / "paths.json"
    r = run_cli("trace", cfg, "-o", out, "--quiet", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    paths = json.loads(out.read_text())
    assert len(paths["paths"]) == 2 * 3
    first = paths["paths"][0]
    assert [e["kind"] for e in first["events"]] == ["refract", "refract", "absorb"]
    ev = first["events"][0]
    assert ev["surface"] == "prism.left_face" and ev["n1"] == 1.0
    assert ev["n2"] == pytest.approx(1.5253, abs=1e-4)  # N-BK7 at 450 nm
    assert set(ev) == {
        "kind",
        "point",
        "surface",
        "normal",
        "incoming",
        "outgoing",
        "n1",
        "n2",
        "power",
    }
    assert first["events"][-1]["surface"].startswith("room.")
    # No beam: one line, exit code 2.
    cfg.write_text(TRACE_SCENE.split("[beams.sun]")[0])
    r = run_cli("trace", cfg, "-o", out, cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no beam source" in r.stderr
    r = run_cli("trace", cfg, "-o", tmp_path / "paths.txt", cwd=tmp_path)
    assert r.returncode == 2 and "unknown output format" in r.stderr
