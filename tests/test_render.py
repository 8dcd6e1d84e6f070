"""The forward renderer against analytic optics: Lambert, inverse square, shadows,
projection; and its contract: no recompiles, camera changes reuse the lightmap."""

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest

import spectralgrad as sg
from spectralgrad.geometry.world import build_world
from spectralgrad.passes import compose as render_mod
from spectralgrad.passes.film import Film
from spectralgrad.passes.lightmap import texel_positions
from spectralgrad.passes.tiles import DEFAULT_TILING, Tiles, Tiling
from spectralgrad.spectra import observer

from .helpers import central_difference, plane_scene, sparse_camera

# A directional light of irradiance 2, 26.6 degrees from the vertical.
SUN = {"type": "directional", "direction": [1.0, -2.0, 0.0], "spectrum": 1.0, "intensity": 2.0}


def _texel_luminance(scene):
    lm = sg.lightmap_pass(scene.structure, scene.data, scene.params)
    world = build_world(scene.structure, scene.data, scene.params)
    _, _, _, points = texel_positions(scene.data, world)
    return np.asarray(lm.xyz[:, 1]), np.asarray(points)


def _y_of_constant(scene, value=1.0):
    """Y of a constant spectrum under the scene's observer (of the 1 nm fold, or the bins')."""
    key = "fine.cmf" if scene.structure.direct_light == "exact" else "cmf"
    return float(np.asarray(scene.data[key])[1].sum() * value)


def _plane_pixel_points(n: int = 32) -> np.ndarray:
    """The floor point at the centre of each pixel of plane_scene's n x n image,
    (n, n, 3). Camera at (0, 8, 0) looking down, up = -z: image x is world +x,
    image up is world -z."""
    half = np.tan(np.radians(30.0))
    c = ((np.arange(n) + 0.5) / n * 2 - 1) * half
    px, py = np.meshgrid(c, -c)
    return np.stack([8 * px, np.zeros_like(px), -8 * py], axis=-1)


def _plane_lambert(points: np.ndarray, white: float) -> np.ndarray:
    """Kd I cos / d^2 of plane_scene's lamp at floor points (..., 3), in units of
    the luminance `white` of a constant spectrum of 1."""
    d = np.array([1.0, 3.0, -0.5]) - points
    dist = np.linalg.norm(d, axis=-1)
    cos = d[..., 1] / dist  # the floor's normal is +y
    return 0.5 * 10.0 * white * np.maximum(cos, 0) / dist**2


def test_lambert_and_inverse_square_on_a_plane():
    scene = sg.load_scene(
        plane_scene(**{"render.shadows": False, "objects.floor.two_sided": False})
    )
    y, points = _texel_luminance(scene)
    expected = _plane_lambert(points, _y_of_constant(scene))
    np.testing.assert_allclose(y, expected, rtol=1e-10, atol=1e-14)


def test_directional_light_is_lambert_without_falloff():
    cfg = plane_scene(**{"render.shadows": False, "objects.floor.two_sided": False})
    cfg["lights"] = {"sun": dict(SUN)}
    scene = sg.load_scene(cfg)
    y, _ = _texel_luminance(scene)
    cos = 2 / np.sqrt(5)
    np.testing.assert_allclose(y, 0.5 * 2.0 * _y_of_constant(scene) * cos, rtol=1e-10)


def _segment_hits_box(p, q, lo, hi):
    """Slab test: does the segment p->q pass through the axis-aligned box?"""
    d = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - p) / d
        t2 = (hi - p) / d
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    return (tmax >= np.maximum(tmin, 0)) & (tmin <= 1)


def test_shadow_of_a_cube_matches_the_geometric_shadow():
    cfg = plane_scene(**{"render.texel_density": 6.0})
    cfg["lights"]["lamp"]["position"] = [0.3, 6.0, 0.2]
    cfg["objects"]["box"] = {
        "type": "cube",
        "position": [1.0, 2.0, 0.5],
        "scale": 1.5,
        "material": "grey",
    }
    scene = sg.load_scene(cfg)
    lm = sg.lightmap_pass(scene.structure, scene.data, scene.params)
    world = build_world(scene.structure, scene.data, scene.params)
    idx, s, t, points = texel_positions(scene.data, world)
    on_floor = np.asarray(idx) < 2
    points = np.asarray(points)[on_floor]
    vis = np.asarray(lm.visibility[:, 0])[on_floor]
    light = np.array([0.3, 6.0, 0.2])
    lo, hi = np.array([0.25, 1.25, -0.25]), np.array([1.75, 2.75, 1.25])
    shadowed = _segment_hits_box(points, np.broadcast_to(light, points.shape), lo, hi)
    # Texels whose shadow ray grazes the box's silhouette are ambiguous.
    margin = np.linalg.norm(points - light, axis=1) * 1e-3
    near = _segment_hits_box(
        points, np.broadcast_to(light, points.shape), lo - margin[:, None], hi + margin[:, None]
    ) != _segment_hits_box(
        points, np.broadcast_to(light, points.shape), lo + margin[:, None], hi - margin[:, None]
    )
    assert shadowed.sum() > 100  # the shadow is really there
    np.testing.assert_array_equal(vis[~near], np.where(shadowed[~near], 0.0, 1.0))


def _bright_spot_centroid(image):
    y = np.asarray(image).sum(axis=-1)
    mask = y > 0.5 * y.max()
    rows, cols = np.nonzero(mask)
    w = y[rows, cols]
    return np.array([np.sum(cols * w) / w.sum() + 0.5, np.sum(rows * w) / w.sum() + 0.5])


@pytest.mark.parametrize("point", [(0.0, 0.0, -6.0), (1.5, -1.0, -5.0), (-2.0, 1.2, -7.0)])
def test_projection_of_known_points(point):
    """A small lit cube at a known point lands on the pinhole-projected pixel."""
    w = h = 121
    fov = 70.0
    cfg = {
        "render": {
            "width": w,
            "height": h,
            "supersampling": 3,
            "texel_density": 40.0,
            "shadows": False,
        },
        "wavelengths": {"bins": 8},
        "camera": {"position": [0.0, 0.0, 0.0], "look_at": [0.0, 0.0, -1.0], "fov": fov},
        "ambient": {"spectrum": 1.0, "intensity": 1.0},
        "materials": {"white": {"diffuse": 1.0}},
        "objects": {
            "dot": {"type": "cube", "position": list(point), "scale": 0.15, "material": "white"}
        },
    }
    image = sg.render(sg.load_scene(cfg))
    x, y, z = point
    f = 1 / np.tan(np.radians(fov) / 2)
    expected = np.array([(1 + f * x / -z) * w / 2, (1 - f * y / -z) * h / 2])
    np.testing.assert_allclose(_bright_spot_centroid(image), expected, atol=0.3)


def test_every_pixel_shows_the_analytic_irradiance_of_its_floor_point():
    """Camera rays, nearest hit and bilinear lookup reproduce Lambert per pixel."""
    scene = sg.load_scene(plane_scene(**{"render.texel_density": 16.0, "render.shadows": False}))
    image = np.asarray(sg.render(scene))
    y = np.asarray(observer.linear_srgb_to_xyz(image))[..., 1]
    expected = _plane_lambert(_plane_pixel_points(), _y_of_constant(scene))
    np.testing.assert_allclose(y, expected, rtol=2e-3)


def test_the_floors_own_density_gives_the_analytic_irradiance_under_a_coarse_render():
    """The per-pixel Lambert check above, with the fine texels on the floor alone."""
    over = {"render.texel_density": 1.0, "render.shadows": False}
    fine = sg.load_scene(plane_scene(**over, **{"objects.floor.texel_density": 16.0}))
    assert fine.object_texel_counts()["floor"] == 2 * 2 * 320 * 320  # two-sided quad
    coarse = sg.load_scene(plane_scene(**over))
    expected = _plane_lambert(_plane_pixel_points(), _y_of_constant(fine))
    errors = {}
    for name, scene in (("fine", fine), ("coarse", coarse)):
        y = np.asarray(observer.linear_srgb_to_xyz(np.asarray(sg.render(scene))))[..., 1]
        errors[name] = np.abs(y / expected - 1).max()
    assert errors["fine"] < 2e-3 < errors["coarse"], errors


def test_a_uniformly_lit_floor_is_exact_at_any_objects_density():
    """Under a directional light every texel holds Kd E cos, however coarse or fine."""
    box = {"type": "cube", "position": [0.0, 20.0, 0.0], "material": "grey"}
    for floor, cube in ((0.3, 12.0), (7.0, 0.5)):
        cfg = plane_scene(
            **{
                "render.shadows": False,
                "render.texel_density": 16.0,
                "objects.box": box | {"texel_density": cube},
                "objects.floor.texel_density": floor,
            }
        )
        cfg["lights"] = {"sun": dict(SUN)}
        scene = sg.load_scene(cfg)
        side = max(2, int(np.ceil(20 * floor)))
        assert scene.object_texel_counts() == {
            "floor": 2 * 2 * side**2,  # two-sided quad
            "box": 12 * max(2, int(np.ceil(cube))) ** 2,
        }
        expected = 0.5 * 2.0 * _y_of_constant(scene) * 2 / np.sqrt(5)
        y, _ = _texel_luminance(scene)
        lit = np.asarray(scene.data["texel_tri"]) < 2
        lit &= ~np.asarray(scene.data["texel_back"])  # the floor's upper side
        np.testing.assert_allclose(y[lit], expected, rtol=1e-12)
        image = np.asarray(sg.render(scene))  # the camera sees only the floor
        y = np.asarray(observer.linear_srgb_to_xyz(image))[..., 1]
        np.testing.assert_allclose(y, expected, rtol=1e-12)


def test_an_override_at_the_render_values_renders_the_same_image():
    cfg = plane_scene(**{"ambient.intensity": 0.1})
    cfg["objects"]["box"] = {
        "type": "cube",
        "position": [1.0, 1.0, 0.5],
        "scale": 1.5,
        "material": "grey",
    }
    plain = sg.load_scene(cfg)
    same = sg.load_scene(
        cfg,
        [
            ("objects.floor.texel_density", 4.0),
            ("objects.box.texel_density", 4.0),
            ("objects.box.max_texture_resolution", 512),
        ],
    )
    assert same.structure == plain.structure
    for key in ("res_s", "res_t", "offset", "texel_tri", "texel_st"):
        np.testing.assert_array_equal(np.asarray(same.data[key]), np.asarray(plain.data[key]))
    np.testing.assert_array_equal(np.asarray(sg.render(same)), np.asarray(sg.render(plain)))


def test_changing_a_parameter_value_does_not_recompile():
    scene = sg.load_scene(plane_scene(**{"render.precision": "float32"}))
    sg.render(scene).block_until_ready()
    sizes = (render_mod.lightmap_jit._cache_size(), render_mod.camera_jit._cache_size())
    for value in ([2.0, 4.0, 1.0], [-1.0, 2.0, 0.0]):
        p = sg.replace(scene.params, "lights.lamp.position", value)
        p = sg.replace(p, "camera.fov", 50.0)
        p = sg.replace(p, "materials.grey.diffuse.value", 0.3)
        out = sg.render(scene, p)
        assert out.dtype == jnp.float32
    assert (render_mod.lightmap_jit._cache_size(), render_mod.camera_jit._cache_size()) == sizes


def test_camera_change_reuses_the_lightmap_and_matches_a_full_render():
    scene = sg.load_scene(plane_scene())
    sg.render(scene)
    lightmap = scene._cache["lightmap"]
    moved = sg.replace(scene.params, "camera.position", [0.5, 7.0, 0.3])
    image = sg.render(scene, moved)
    assert scene._cache["lightmap"] is lightmap
    full = render_mod.render_uncached(scene, moved)
    np.testing.assert_allclose(np.asarray(image), np.asarray(full), rtol=1e-12, atol=1e-15)
    # A lighting change recomputes it.
    sg.render(scene, sg.replace(moved, "lights.lamp.intensity", 3.0))
    assert scene._cache["lightmap"] is not lightmap


def test_replace_does_not_mutate():
    scene = sg.load_scene(plane_scene())
    before = np.asarray(scene.params["lights"]["lamp"]["position"]).copy()
    new = sg.replace(scene.params, "lights.lamp.position", [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(np.asarray(scene.params["lights"]["lamp"]["position"]), before)
    np.testing.assert_array_equal(np.asarray(new["lights"]["lamp"]["position"]), [0, 1, 2])
    assert new["materials"] is scene.params["materials"]
    with pytest.raises(sg.ConfigError, match="lights.lamp.postion.*did you mean 'position'"):
        sg.replace(scene.params, "lights.lamp.postion", [0.0, 1.0, 2.0])
    with pytest.raises(sg.ConfigError, match=r"expected shape \(3,\)"):
        sg.replace(scene.params, "lights.lamp.position", [0.0, 1.0])


def test_jit_equals_eager():
    scene = sg.load_scene(plane_scene())
    eager = render_mod.render_image(scene.structure, scene.data, scene.params)
    np.testing.assert_allclose(
        np.asarray(sg.render(scene)), np.asarray(eager), rtol=1e-12, atol=1e-15
    )


def _loss_fn(scene):
    target = jnp.linspace(0.0, 1.0, 3)

    def loss(params):
        img = sg.render(scene, params)
        return jnp.mean((img * target) ** 2)

    return loss


@pytest.mark.parametrize(
    "path, h",
    [
        ("lights.lamp.position", 1e-5),
        ("lights.lamp.intensity", 1e-5),
        ("materials.grey.diffuse.value", 1e-6),
        ("camera.position", 1e-6),
        ("camera.fov", 1e-5),
        ("camera.exposure", 1e-6),
        ("ambient.intensity", 1e-6),
    ],
)
def test_gradients_match_float64_central_differences(path, h):
    cfg = plane_scene(
        **{
            "render.shadows": False,
            "ambient.intensity": 0.2,
            "render.width": 16,
            "render.height": 16,
        }
    )
    scene = sg.load_scene(cfg)
    loss = _loss_fn(scene)
    x0 = sg.get_by_path(scene.params, path)
    grad = jax.grad(loss)(scene.params)
    g = np.asarray(sg.get_by_path(grad, path))
    fd = central_difference(lambda x: loss(sg.replace(scene.params, path, x)), x0, h)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-9 * np.abs(fd).max())
    assert np.any(fd != 0)


def test_specular_follows_phong():
    """A mirror-like highlight sits where the reflected light ray reaches the eye."""
    cfg = plane_scene(**{"render.shadows": False, "render.width": 64, "render.height": 64})
    cfg["materials"]["grey"] = {"diffuse": 0.0, "specular": 1.0, "shininess": 200.0}
    cfg["lights"]["lamp"]["position"] = [2.0, 4.0, 0.0]
    cfg["camera"] = {
        "position": [-2.0, 4.0, 0.0],
        "look_at": [0.0, 0.0, 0.0],
        "up": [0.0, 1.0, 0.0],
        "fov": 60.0,
    }
    image = np.asarray(sg.render(sg.load_scene(cfg)))
    # Reflection of the light in the floor is seen towards the origin: the image centre.
    centroid = _bright_spot_centroid(image)
    np.testing.assert_allclose(centroid, [32.0, 32.0], atol=1.0)


def test_every_pixel_shows_the_analytic_phong_specular_of_its_floor_point():
    """Ks I (V.R)^n / d^2 per pixel, for a point and a directional light together."""
    cfg = plane_scene(**{"render.texel_density": 16.0, "render.shadows": False})
    cfg["materials"]["grey"] = {"diffuse": 0.0, "specular": 0.7, "shininess": 12.0}
    cfg["lights"]["sun"] = {
        "type": "directional",
        "direction": [0.3, -1.0, 0.2],
        "spectrum": 1.0,
        "intensity": 2.0,
    }
    scene = sg.load_scene(cfg)
    y = np.asarray(observer.linear_srgb_to_xyz(np.asarray(sg.render(scene))))[..., 1]
    points = _plane_pixel_points()
    view = np.array([0.0, 8.0, 0.0]) - points
    view /= np.linalg.norm(view, axis=-1, keepdims=True)
    normal = np.array([0.0, 1.0, 0.0])

    def phong(to_light):  # unit vectors to the light, (n, n, 3)
        ndotl = to_light @ normal
        refl = 2 * ndotl[..., None] * normal - to_light
        vdotr = np.sum(refl * view, axis=-1)
        return np.where((ndotl > 0) & (vdotr > 0), np.maximum(vdotr, 0) ** 12.0, 0.0)

    d = np.array([1.0, 3.0, -0.5]) - points
    dist = np.linalg.norm(d, axis=-1)
    sun = -np.array([0.3, -1.0, 0.2]) / np.linalg.norm([0.3, -1.0, 0.2])
    expected = (
        0.7
        * _y_of_constant(scene)
        * (10.0 * phong(d / dist[..., None]) / dist**2 + 2.0 * phong(np.broadcast_to(sun, d.shape)))
    )
    assert expected.max() > 10 * expected.min() > 0  # a highlight, not a flat field
    np.testing.assert_allclose(y, expected, rtol=1e-6, atol=1e-9 * expected.max())


def test_smooth_shading_approaches_the_analytic_sphere(tmp_path):
    """Interpolated vertex normals on a mesh sphere shade like the true sphere."""
    import trimesh

    trimesh.creation.icosphere(subdivisions=3, radius=1.0).export(tmp_path / "sphere.ply")
    errors = {}
    for smooth in (False, True):
        cfg = {
            "wavelengths": {"bins": 8},
            "render": {
                "width": 8,
                "height": 8,
                "texel_density": 20.0,
                "shadows": False,
                "precision": "float64",
            },
            "camera": {"position": [0.0, 0.0, 5.0]},
            "lights": {
                "sun": {
                    "type": "directional",
                    "direction": [-1.0, -1.0, -1.0],
                    "spectrum": 1.0,
                    "intensity": 1.0,
                }
            },
            "materials": {"m": {"diffuse": 1.0}},
            "objects": {
                "ball": {
                    "type": "mesh",
                    "file": str(tmp_path / "sphere.ply"),
                    "material": "m",
                    "smooth": smooth,
                }
            },
        }
        scene = sg.load_scene(cfg)
        y, points = _texel_luminance(scene)
        idx = np.asarray(scene.data["texel_tri"])
        st = np.asarray(scene.data["texel_st"])
        inside = st.sum(axis=1) <= 1  # texels within their triangle
        true_n = points / np.linalg.norm(points, axis=1, keepdims=True)
        expected = _y_of_constant(scene) * np.maximum(true_n @ (np.ones(3) / np.sqrt(3)), 0)
        errors[smooth] = np.abs(y - expected)[inside & (idx >= 0)].mean()
    assert errors[True] < 0.005 * _y_of_constant(scene)
    assert errors[True] < errors[False] / 3, errors


def test_the_pinhole_camera_pass_equals_the_general_ray_caster(tmp_path):
    """The camera pass of a glass-free brute-force scene (edge functions, tiles
    of rays culled per tile, channel-major texels) renders what the general path
    renders: Möller–Trumbore nearest hits and `shade`, with specular from a point
    and a directional light on the ball (evaluated only in the tiles that see
    it, since the floor has none), smooth and flat normals, full supersampling
    and a missed background (float64, rtol 1e-10). Its gradient with respect to
    the camera and a light agrees too, in tiles of 8 x 6 rays, some of which see
    the ball and some not."""
    from spectralgrad.passes import camera
    from spectralgrad.rays import raycast

    cfg = _ball_config(
        tmp_path,
        **{
            "render.width": 24,
            "render.height": 18,
            "render.adaptive_supersampling": False,
            "render.pixel_shadows": False,  # the general path has texel shadows only
        },
    )
    scene = sg.load_scene(cfg)
    st, data = scene.structure, scene.data
    assert data.get("clusters") is None and not st.optics.any_dielectric
    assert st.specular_split and not st.adaptive_supersampling

    lm = render_mod.lightmap_jit(st, data, scene.params)  # fixed: only the camera pass differs

    @jax.jit
    def general(params):
        world, folded = render_mod.prepare(st, data, params)
        o, d = camera.generate_rays(st.width, st.height, st.supersampling, params["camera"])
        xyz = camera.shade(st, data, params, world, lm, folded, o, d)
        img = camera.assemble_image(xyz, st.width, st.height, st.supersampling)
        return Film.of(data, params).develop(img)

    @jax.jit
    def fast(params):
        return render_mod.camera_only(st, data, params, lm)

    slow_img = np.asarray(general(scene.params))
    assert (slow_img == 0).all(axis=-1).any() and slow_img.max() > 0.05  # background, highlights
    np.testing.assert_allclose(np.asarray(fast(scene.params)), slow_img, rtol=1e-10, atol=1e-13)
    # The same in several blocks of chunks (what large images use).
    blocks = Tiling(chunks_per_block=2)
    blocked = jax.jit(lambda p: render_mod.camera_only(st, data, p, lm, blocks))(scene.params)
    np.testing.assert_allclose(np.asarray(blocked), slow_img, rtol=1e-10, atol=1e-13)
    # Small tiles: 36 of them over the 48 x 36 rays, specular skipped
    # in those that see no ball.
    small = Tiling(tile=(8, 6))
    tiles = Tiles(48, 36, small.tile)
    col, row = tiles.col_row(jnp.arange(tiles.n))
    x, y = camera.to_plane(
        (col + 0.5) / 2, (row + 0.5) / 2, st.width, st.height, scene.params["camera"]
    )
    basis = camera.camera_basis(scene.params["camera"])
    o, d = camera.rays_through(x, y, basis, scene.params["camera"]["position"])
    tri = render_mod.prepare(st, data, scene.params)[0].tri
    index = np.asarray(raycast.nearest_hit(o, d, tri, st.ray_eps).index).reshape(tiles.count, -1)
    ball = np.asarray(data["tri_material"])[np.maximum(index, 0)] == st.material_names.index(
        "shiny"
    )
    sees = (ball & (index >= 0)).any(axis=1)
    assert tiles.count == 36 and 0 < sees.sum() < 30, sees.sum()
    fast = jax.jit(lambda p: render_mod.camera_only(st, data, p, lm, small))
    np.testing.assert_allclose(np.asarray(fast(scene.params)), slow_img, rtol=1e-10, atol=1e-13)
    # Gradients of the camera pass (the specular term moves with the lights).
    g_fast = jax.jit(jax.grad(lambda p: jnp.sum(fast(p) ** 2)))(scene.params)
    g_slow = jax.jit(jax.grad(lambda p: jnp.sum(general(p) ** 2)))(scene.params)
    for a, b in ((g_fast["camera"], g_slow["camera"]), (g_fast["lights"], g_slow["lights"])):
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-8, atol=1e-12)
    assert np.abs(np.asarray(g_fast["lights"]["lamp"]["position"])).max() > 0


def _ball_config(tmp_path, **over):
    """A smooth shiny ball on the floor under a point lamp and the sun, seen
    obliquely (background at the top), 2 x 2 supersampling, brute force."""
    import trimesh

    trimesh.creation.icosphere(subdivisions=1, radius=1.0).export(tmp_path / "ball.ply")
    return plane_scene(
        **{
            "render.supersampling": 2,
            "render.chunk": 256,
            "render.acceleration": "none",
            "camera.position": [0.5, 6.0, 5.0],
            "lights.sun": {
                "type": "directional",
                "direction": [-0.3, -1.0, -0.2],
                "spectrum": 1.0,
                "intensity": 2.0,
            },
            "materials.shiny": {"diffuse": 0.3, "specular": 0.6, "shininess": 30.0},
            "objects.ball": {
                "type": "mesh",
                "file": str(tmp_path / "ball.ply"),
                "material": "shiny",
                "smooth": True,
                "position": [0.0, 1.0, 0.0],
            },
            "objects.floor.scale": 6.0,
            **over,
        }
    )


def _edge_scene(tmp_path, **over):
    box = {"type": "cube", "material": "grey", "scale": 0.8, "position": [-1.6, 0.4, 0.6]}
    cfg = _ball_config(
        tmp_path,
        **{
            "render.width": 20,
            "render.height": 16,
            "render.supersampling": 3,
            "objects.box": box,
            **over,
        },
    )
    return sg.load_scene(cfg)


def test_adaptive_supersampling_refines_exactly_the_edge_pixels(tmp_path):
    """With `render.adaptive_supersampling` each pixel at a geometric edge is the
    full 3 x 3 render's pixel, every other pixel the one-ray render's (float64,
    rtol 1e-10). Which pixels are refined depends on the geometry only, so the
    gradient with respect to lights, materials and the field of view matches
    float64 central differences. Small blocks make several of them run and the
    rest be skipped; small tiles (12 of them) make the edge pixels go in Z order
    of the tiles."""
    from spectralgrad.passes import camera
    from spectralgrad.rays import raycast

    grey = {"diffuse": 0.5}  # no specular: specular only in the tiles that see the ball
    # Texel shadows: shadow-edge pixels are refined too under render.pixel_shadows
    # (tests/test_pixel_shadows.py); here only geometric edges are.
    texel = {"materials.grey": grey, "render.pixel_shadows": False}
    # The sparse loop at this size too.
    adaptive = sparse_camera(_edge_scene(tmp_path, **texel))
    full = sparse_camera(_edge_scene(tmp_path, **texel, **{"render.adaptive_supersampling": False}))
    one = sparse_camera(_edge_scene(tmp_path, **texel, **{"render.supersampling": 1}))
    assert adaptive.structure.adaptive_supersampling and not full.structure.adaptive_supersampling
    assert adaptive.structure.specular_split and one.structure.specular_split
    lm = render_mod.lightmap_jit(full.structure, full.data, full.params)

    def image(scene, tiling=DEFAULT_TILING):
        return jax.jit(lambda p: render_mod.camera_only(scene.structure, scene.data, p, lm, tiling))

    # The flags, from one Möller–Trumbore hit per pixel centre (row-major).
    st, params = adaptive.structure, adaptive.params
    cam = params["camera"]
    world, _ = render_mod.prepare(st, adaptive.data, params)
    px, py = np.meshgrid(np.arange(st.width) + 0.5, np.arange(st.height) + 0.5)
    x, y = camera.to_plane(
        jnp.asarray(px.ravel()), jnp.asarray(py.ravel()), st.width, st.height, cam
    )
    o, d = camera.rays_through(x, y, camera.camera_basis(cam), cam["position"])
    hit = raycast.nearest_hit(o, d, world.tri, st.ray_eps)
    index = jnp.where(hit.valid, hit.index, -1).reshape(st.height, st.width)
    surface = jnp.where(index >= 0, adaptive.data["surface"][jnp.maximum(index, 0)], -1)
    flag = np.asarray(camera.edge_pixels(surface, world.tri, cam))
    assert 0.1 < flag.mean() < 0.7 and (np.asarray(index) == -1).any()

    # 10 pixels at 3 x 3 per block of the sparse loop, 90 at 1; 3 x 4 tiles of 7 x 4 rays.
    small = Tiling(sparse_block_rays=90, tile=(8, 4))
    assert Tiles(st.width, st.height, small.tile).count == 12
    f_adaptive = image(adaptive, small)
    got = np.asarray(f_adaptive(params))
    w = jnp.asarray(np.random.default_rng(0).uniform(0.5, 1.5, got.shape))
    g_adaptive = jax.jit(jax.grad(lambda p: jnp.sum(w * f_adaptive(p) ** 2)))(params)
    f_full, f_one = image(full), image(one)
    want = np.where(flag[..., None], np.asarray(f_full(params)), np.asarray(f_one(params)))
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-13)
    assert np.abs(np.asarray(f_full(params)) - np.asarray(f_one(params)))[flag].max() > 1e-2

    # The gradient against float64 central differences of the adaptive image,
    # along random directions in the lights and materials and along the fov.
    flat, unravel = jax.flatten_util.ravel_pytree(params)
    g_flat = jax.flatten_util.ravel_pytree(g_adaptive)[0]
    rng = np.random.default_rng(1)
    for key in ("lights", "materials", "fov"):
        v = jax.tree_util.tree_map(jnp.zeros_like, params)
        if key == "fov":
            v["camera"]["fov"] = jnp.ones_like(v["camera"]["fov"])
        else:
            v[key] = jax.tree_util.tree_map(lambda x: jnp.asarray(rng.normal(size=x.shape)), v[key])
        v = jax.flatten_util.ravel_pytree(v)[0]
        h = 1e-6

        def loss(x):
            return float(jnp.sum(w * f_adaptive(unravel(x)) ** 2))

        fd = (loss(flat + h * v) - loss(flat - h * v)) / (2 * h)
        assert float(g_flat @ v) == pytest.approx(fd, rel=1e-6, abs=1e-9), key
    assert np.abs(np.asarray(g_adaptive["lights"]["sun"]["direction"])).max() > 0


def test_edge_pixels_flags_both_sides_of_a_change_and_pixels_holding_a_vertex():
    """`camera.edge_pixels`: a pixel is flagged iff one of its 8 neighbours sees
    another triangle (or nothing), or a vertex in front of the camera projects
    into it; a vertex behind the camera flags nothing."""
    from spectralgrad.passes import camera

    index = np.full((6, 8), 3, np.int32)
    index[2:4, 3:6] = 7
    cam = {
        "position": jnp.zeros(3),
        "look_at": jnp.asarray([0.0, 0.0, -1.0]),
        "up": jnp.asarray([0.0, 1.0, 0.0]),
        "fov": jnp.asarray(90.0),
    }
    far = jnp.asarray([[[0.0, 0.0, 10.0]] * 3])  # behind the camera: nothing
    flag = np.asarray(camera.edge_pixels(jnp.asarray(index), far, cam))
    want = np.zeros((6, 8), bool)
    want[1:5, 2:7] = True
    np.testing.assert_array_equal(flag, want)
    # A triangle much smaller than a pixel at the image point (x, y) = (0.55, 0.2),
    # on the plane z = -1 of this 90-degree camera: pixel (6, 2).
    tiny = jnp.asarray(
        [[[0.55 * 4 / 3, 0.2, -1.0], [0.551 * 4 / 3, 0.2, -1.0], [0.55 * 4 / 3, 0.201, -1.0]]]
    )
    flag = np.asarray(camera.edge_pixels(jnp.asarray(np.full((6, 8), 3, np.int32)), tiny, cam))
    assert flag.sum() == 1
    col, row = np.floor(np.asarray(camera.project(tiny[0, :1], 8, 6, cam))[0]).astype(int)
    assert flag[row, col] and (col, row) == (int((0.55 + 1) * 4), int((1 - 0.2) * 3))


def test_z_order_visits_tiles_in_morton_order():
    """The edge loop's tile order: Morton's on a 4 x 4 grid (row-major tile
    numbers), and a permutation of the tiles on grids of any shape."""
    from spectralgrad.passes import tiles

    want = [0, 1, 4, 5, 2, 3, 6, 7, 8, 9, 12, 13, 10, 11, 14, 15]
    assert tiles.z_order(4, 4).tolist() == want
    for nx, ny in ((10, 15), (3, 2), (1, 7), (30, 34)):
        assert sorted(tiles.z_order(nx, ny).tolist()) == list(range(nx * ny))
