"""render.pixel_shadows: shadow edges exact to the pixel at a coarse lightmap.

A cube above a floor under a point light, at 1 texel per unit: each floor
pixel's lit or shadowed state is checked against a slab test from that
pixel's own hit point (numpy, from the pinhole model written here), where
the texels' bilinear visibility (pixel_shadows = false) gets hundreds of
pixels wrong; away from shadow edges the image is bit for bit the one
without the rule; gradients match float64 central differences.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import spectralgrad as sg
from spectralgrad.passes import compose
from spectralgrad.scene.describe import passes as scene_passes

from .helpers import central_difference, plane_scene, sparse_camera

LIGHT = np.array([-2.5, 6.0, -2.0])
BOX_LO, BOX_HI = np.array([0.25, 1.25, -0.25]), np.array([1.75, 2.75, 1.25])
EYE = np.array([0.0, 8.0, 0.0])
SIZE = 64


def _config(**over):
    cfg = plane_scene(
        **{"render.width": SIZE, "render.height": SIZE, "render.texel_density": 1.0, **over}
    )
    cfg["lights"]["lamp"]["position"] = LIGHT.tolist()
    cfg["objects"]["box"] = {
        "type": "cube",
        "position": [1.0, 2.0, 0.5],
        "scale": 1.5,
        "material": "grey",
    }
    return cfg


@functools.cache
def _images(sparse: bool):
    """The scene with the rule; without sparse loops, also without it
    (`off`) and with no shadows (`free`)."""
    out = {}
    if sparse:  # the sparse loops, as for images of SPARSE_CAMERA_FROM pixels
        runs = (
            ("on", {"render.supersampling": 2}),
            ("off", {"render.supersampling": 2, "render.pixel_shadows": False}),
        )
    else:
        runs = (
            ("on", {}),
            ("off", {"render.pixel_shadows": False}),
            ("free", {"render.shadows": False}),
        )
    for name, extra in runs:
        scene = sg.load_scene(_config(**extra))
        if sparse:
            scene = sparse_camera(scene)
        assert scene.structure.sparse_camera == sparse
        out[name] = np.asarray(sg.render(scene))
    return out


def _slab(p, q, lo, hi):
    """Does the segment p -> q pass through the axis-aligned box [lo, hi]?"""
    d = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - p) / d, (hi - p) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    return (tmax >= np.maximum(tmin, 0)) & (tmin <= 1)


def _floor_pixels(size=SIZE, fov=60.0, ss=1):
    """Each ray's floor point on an `ss x ss` sub-pixel grid ((size ss, size
    ss, 3)), whether the box hides the floor there, and whether that is
    ambiguous (the ray grazes the box)."""
    forward = np.array([0.0, -1.0, 0.0])
    right = np.cross(forward, [0.0, 0.0, -1.0])
    up = np.cross(right, forward)
    half = np.tan(np.radians(fov) / 2)
    c = (np.arange(size * ss) + 0.5) / (size * ss)
    x, y = np.meshgrid((2 * c - 1) * half, (1 - 2 * c) * half)
    d = forward + x[..., None] * right + y[..., None] * up
    floor = EYE + d * (EYE[1] / -d[..., 1])[..., None]
    eye = np.broadcast_to(EYE, floor.shape)
    hidden = _slab(eye, floor, BOX_LO, BOX_HI)
    m = 0.02
    graze = _slab(eye, floor, BOX_LO - m, BOX_HI + m) != _slab(eye, floor, BOX_LO + m, BOX_HI - m)
    return floor, hidden, graze


def _shadowed(points, margin=0.0):
    light = np.broadcast_to(LIGHT, points.shape)
    if margin == 0:
        return _slab(points, light, BOX_LO, BOX_HI)
    a = _slab(points, light, BOX_LO - margin, BOX_HI + margin)
    return a, a != _slab(points, light, BOX_LO + margin, BOX_HI - margin)


def _state(image):
    """Per pixel, the luminance over the unshadowed one (1 lit, 0 shadowed).

    The unshadowed image is the single-ray one: where the adaptive camera
    pass shoots one ray per pixel, through its centre, it is the same."""
    free = _images(False)["free"].sum(-1)
    return image.sum(-1) / np.where(free > 0, free, 1)


def _subpixel_mean(a, ss):
    return a.reshape(SIZE, ss, SIZE, ss).mean(axis=(1, 3))


@pytest.mark.parametrize("sparse", [False, True])
def test_each_pixel_is_lit_as_a_slab_test_from_its_own_hit_point(sparse):
    """Single rays per pixel; with the sparse loops (adaptive supersampling
    at 2 x 2), shadow-edge pixels take the mean of their 4 sub-pixel rays'
    slab tests, and the others their centre ray's, which is the same."""
    ss = 2 if sparse else 1
    floor, hidden, graze = _floor_pixels(ss=ss)
    shadowed, ambiguous = _shadowed(floor, margin=1e-6)
    expected = _subpixel_mean(np.where(shadowed, 0.0, 1.0), ss)
    check = _subpixel_mean(hidden | graze | ambiguous, ss) == 0
    if sparse:  # pixels at the box's silhouette are supersampled for it
        near_box = np.zeros_like(check)
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                near_box |= np.roll(~check, (dy, dx), axis=(0, 1))
        check &= ~near_box
        assert np.sum(check & (expected > 0) & (expected < 1)) > 20  # edges inside pixels
    images = _images(sparse)
    assert np.sum(check & (expected == 0)) > 200 and np.sum(check & (expected == 1)) > 200
    # A supersampled pixel's 4 rays see slightly other cosines and distances
    # than its centre ray (the unshadowed reference): 1e-2 against steps of 1/4.
    atol = 1e-2 if sparse else 1e-9
    np.testing.assert_allclose(_state(images["on"])[check], expected[check], rtol=0, atol=atol)
    if not sparse:
        # The texels' bilinear visibility: a band of partly shadowed pixels
        # along the edges, staircased at the texel pitch.
        wrong = np.abs(_state(images["off"])[check] - expected[check]) > 0.05
        assert wrong.sum() > 200, wrong.sum()


def test_the_adaptive_pass_supersamples_only_the_pixels_a_shadow_edge_may_cross():
    """With adaptive supersampling, a shadow-edge pixel that no shadow edge
    crosses (its centre's lit state is its 8 neighbours') keeps the one-ray
    colour of the pass without the rule, bit for bit, when its texels agree
    with its own shadow ray; one that an edge crosses is supersampled."""
    images = _images(True)
    scene = sparse_camera(sg.load_scene(_config(**{"render.supersampling": 2})))
    flagged = compose.shadow_edge_pixels(scene)
    same = np.all(images["on"] == images["off"], axis=-1)
    floor, hidden, graze = _floor_pixels()
    shadowed, ambiguous = _shadowed(floor, margin=1e-6)
    clear = ~(hidden | graze | ambiguous)
    crossed = np.zeros_like(shadowed)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            crossed |= np.roll(shadowed, (dy, dx), axis=(0, 1)) != shadowed
    inside = np.zeros_like(clear)
    inside[1:-1, 1:-1] = True  # np.roll wraps at the border
    crossed &= clear & inside
    assert crossed.sum() > 40 and flagged.sum() > 2 * crossed.sum()
    # Most shadow-edge pixels are left alone (63 %; 26 % when every one is
    # supersampled); every crossed one is supersampled.
    assert np.sum(flagged & same) > 0.45 * flagged.sum(), (np.sum(flagged & same), flagged.sum())
    assert not np.any(crossed & same)


def test_bench_render_counts_the_pixels_the_adaptive_pass_supersamples():
    from experiments import bench_render

    scene = sparse_camera(sg.load_scene(_config(**{"render.supersampling": 2})))
    lit = sg.light_scene(scene)
    counts = bench_render.pixel_counts(scene.structure, scene.data, scene.params, lit)
    assert counts["shadow_edge_pixels"] == compose.shadow_edge_pixels(scene).sum()
    assert 0 < counts["supersampled_shadow_edge_pixels"] < counts["shadow_edge_pixels"]
    geometric, shadow = counts["geometric_edge_pixels"], counts["supersampled_shadow_edge_pixels"]
    assert geometric < counts["second_loop_pixels"] <= geometric + shadow


def test_image_is_bit_identical_away_from_shadow_edges():
    images = _images(False)
    floor, hidden, graze = _floor_pixels()
    # Pixels within 2.5 texels (units) of a change of the true shadow state
    # on the floor: sampled on a ring of points around each pixel's hit point.
    base = _shadowed(floor)
    near = np.zeros_like(base)
    for r in (0.5, 1.0, 1.5, 2.0, 2.5):
        for a in np.linspace(0, 2 * np.pi, 16, endpoint=False):
            near |= _shadowed(floor + r * np.array([np.cos(a), 0.0, np.sin(a)])) != base
    far = ~near & ~hidden & ~graze
    assert far.sum() > 1000 and near.sum() > 300
    np.testing.assert_array_equal(images["on"][far], images["off"][far])
    # And the rule changed the pixels at the edges.
    assert np.any(images["on"][near] != images["off"][near])


def test_shadow_edge_pixels_are_the_pixels_the_rule_changes():
    # One ray per pixel (no supersampling): a pixel whose colour the rule
    # changes traced its own shadow rays; the flagged band is wider than the
    # changed pixels (every ray whose texels are near an edge is flagged).
    images = _images(False)
    edges = compose.shadow_edge_pixels(sg.load_scene(_config()))
    assert edges.shape == (SIZE, SIZE) and edges.dtype == bool
    changed = np.any(images["on"] != images["off"], axis=-1)
    assert changed.sum() > 20
    assert not np.any(changed & ~edges)
    assert edges.sum() > changed.sum()
    with pytest.raises(ValueError, match="render.pixel_shadows"):
        compose.shadow_edge_pixels(sg.load_scene(_config(**{"render.pixel_shadows": False})))


def test_pixel_shadows_false_is_the_texel_rule_and_info_says_which():
    on = sg.load_scene(_config()).structure
    off = sg.load_scene(_config(**{"render.pixel_shadows": False})).structure
    assert on.pixel_shadows and not off.pixel_shadows
    line = dict((name, why) for name, _, why in scene_passes(on))["shadow rays"]
    assert "shadow-edge pixels" in line
    line = dict((name, why) for name, _, why in scene_passes(off))["shadow rays"]
    assert "shadow-edge" not in line


PATHS = (
    "lights.lamp.intensity",
    "lights.lamp.position",
    "materials.grey.diffuse.value",
    "materials.grey.specular.value",
)


def test_gradients_match_central_differences():
    """Materials, light intensity and light position, over the pixels away from
    the shadow's edges and the box's silhouette (by 0.05 units): the band of
    shadow-edge pixels, which trace their own shadow rays, is in."""
    cfg = _config(**{"render.width": 24, "render.height": 24, "wavelengths.bins": 6})
    cfg["materials"]["grey"] = {"diffuse": 0.5, "specular": 0.3, "shininess": 6.0}
    scene = sg.load_scene(cfg)
    render = jax.jit(functools.partial(sg.render_image, scene.structure, scene.data))
    size = scene.structure.width
    floor, hidden, graze = _floor_pixels(size)
    _, ambiguous = _shadowed(floor, margin=0.05)
    weights = (~hidden & ~graze & ~ambiguous) * np.linspace(0.5, 1.5, size * size).reshape(
        size, size
    )
    weights = jnp.asarray(weights)

    def loss(params):
        return jnp.sum(render(params).sum(-1) * weights)

    grads = jax.grad(loss)(scene.params)
    for path, h in zip(PATHS, (1e-4, 1e-5, 1e-5, 1e-5)):
        x0 = np.asarray(sg.get_by_path(scene.params, path), np.float64)
        fd = central_difference(lambda v, p=path: loss(sg.replace(scene.params, p, v)), x0, h)
        got = np.asarray(sg.get_by_path(grads, path))
        assert np.abs(fd).max() > 0, path
        np.testing.assert_allclose(got, fd, rtol=2e-6, atol=1e-9 * np.abs(fd).max(), err_msg=path)


def _near_edge_reference(data, vis):
    """`lightmap.near_edge` by its definition, grid by grid in numpy: a cell is
    flagged where one of its four corners (clamped into the grid) has a
    neighbour among its 3 x 3 in the grid with other visibility."""
    base = np.asarray(
        data["texel_base"] if "texel_base" in data else data["offset"][data["texel_tri"]]
    )
    tri = np.asarray(data["texel_tri"])
    res_s, res_t = np.asarray(data["res_s"]), np.asarray(data["res_t"])
    out = np.zeros(len(tri), bool)
    for b in np.unique(base):
        t = tri[b]
        rs, rt = int(res_s[t]), int(res_t[t])
        grid = vis[b : b + rs * rt].reshape(rt, rs, -1)
        differs = np.zeros((rt, rs), bool)
        for j in range(rt):
            for i in range(rs):
                block = grid[max(j - 1, 0) : j + 2, max(i - 1, 0) : i + 2]
                differs[j, i] = bool((block != grid[j, i]).any())
        cell = np.zeros((rt, rs), bool)
        for j in range(rt):
            for i in range(rs):
                cell[j, i] = any(
                    differs[min(j + dj, rt - 1), min(i + di, rs - 1)]
                    for di in (0, 1)
                    for dj in (0, 1)
                )
        out[b : b + rs * rt] = cell.ravel()
    return out


@pytest.mark.parametrize("two_sided", [False, True])
def test_near_edge_flags_the_cells_a_shadow_edge_may_cross(two_sided):
    """`lightmap.near_edge` against its definition in numpy, on a scene's own
    visibility (a cube's shadow from two lights) and on random visibility,
    for one-sided and two-sided floors (back-side texels on their own grids)."""
    from spectralgrad.passes import lightmap

    cfg = _config(**{"render.texel_density": 3.0, "objects.floor.two_sided": two_sided})
    cfg["lights"]["second"] = {"position": [-2.0, 5.0, 1.0], "spectrum": "D65", "intensity": 30.0}
    scene = sg.load_scene(cfg)
    st, data, params = scene.structure, scene.data, scene.params
    assert st.pixel_shadows and st.light_count == 2 and st.any_two_sided == two_sided
    vis = np.asarray(compose.lightmap_jit(st, data, params).visibility)
    assert 0 < vis.mean() < 1
    rng = np.random.default_rng(1)
    for v in (vis, (rng.random(vis.shape) < 0.8).astype(vis.dtype)):
        got = np.asarray(jax.jit(lightmap.near_edge)(data, jnp.asarray(v)))
        want = _near_edge_reference(data, v)
        assert 0 < want.mean() < 1
        np.testing.assert_array_equal(got.astype(bool), want)
