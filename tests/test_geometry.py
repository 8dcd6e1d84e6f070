"""Tests for spectralgrad.geometry (meshes, transforms, texture layout), against trimesh,
scipy and analytic formulas."""

from __future__ import annotations

import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from spectralgrad.errors import ConfigError
from spectralgrad.geometry.mesh import PRIMITIVES, Mesh, load_mesh, primitive
from spectralgrad.geometry.texture import (
    canonical_vertex_order,
    surface_ids,
    texel_coordinates,
    texture_layout,
)
from spectralgrad.geometry.transforms import (
    face_areas,
    face_normals,
    rotation_matrix,
    transform,
    transform_normals,
    validate_scale,
)

DATA = pathlib.Path(__file__).parent / "data" / "meshes"
SOLIDS = {"room": -1.0, "cube": 1.0, "tetrahedron": 1 / (6 * math.sqrt(2)), "prism": 0.25 * 3**0.5}
FACES = {"room": 12, "cube": 12, "tetrahedron": 4, "prism": 8, "quad": 2}


def unit_normals(tri: np.ndarray) -> np.ndarray:
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def merged(mesh: Mesh) -> trimesh.Trimesh:
    t = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    t.merge_vertices()
    return t


def group_normal(mesh: Mesh, group: str) -> np.ndarray:
    rows = np.array(mesh.face_groups) == group
    n = unit_normals(mesh.triangles[rows])
    np.testing.assert_allclose(n, n[:1].repeat(len(n), 0), atol=1e-12)
    return n[0]


# --- primitives ---------------------------------------------------------------------


@pytest.mark.parametrize("kind", PRIMITIVES)
def test_primitive_structure(kind):
    mesh = primitive(kind, {}, "objects.a")
    assert len(mesh.faces) == FACES[kind] and len(mesh.face_groups) == FACES[kind]
    assert mesh.vertices.dtype == np.float64 and mesh.vertices.shape[1] == 3
    assert mesh.faces.dtype == np.int32 and mesh.vertex_normals.dtype == np.float64
    # Hard edges: no vertex shared between faces of different normal, so the smooth
    # normals equal the geometric ones at every corner.
    flat = unit_normals(mesh.triangles)
    for k in range(3):
        np.testing.assert_allclose(mesh.vertex_normals[mesh.faces[:, k]], flat, atol=1e-12)


@pytest.mark.parametrize("kind", list(SOLIDS))
def test_solids_are_closed_and_wound_as_documented(kind):
    t = merged(primitive(kind, {}, "objects.a"))
    assert t.is_watertight and t.is_winding_consistent
    # trimesh's signed volume is negative exactly when the normals point inward.
    assert t.volume == pytest.approx(SOLIDS[kind], rel=1e-12)


def test_room_groups_face_inward():
    room = primitive("room", {}, "room")
    assert sorted(set(room.face_groups)) == sorted(
        ["floor", "ceiling", "left", "right", "back", "front"]
    )
    for group, axis, side in [
        ("floor", 1, -0.5),
        ("ceiling", 1, 0.5),
        ("left", 0, -0.5),
        ("right", 0, 0.5),
        ("back", 2, -0.5),
        ("front", 2, 0.5),
    ]:
        rows = np.array(room.face_groups) == group
        assert rows.sum() == 2
        np.testing.assert_array_equal(room.triangles[rows][..., axis], side)
        np.testing.assert_allclose(group_normal(room, group), -2 * side * np.eye(3)[axis])


def test_cube_box():
    cube = primitive("cube", {}, "objects.a")
    np.testing.assert_array_equal(merged(cube).bounds, [[-0.5] * 3, [0.5] * 3])
    assert len(set(cube.face_groups)) == 6


def test_tetrahedron_is_regular_with_a_horizontal_bottom():
    tet = primitive("tetrahedron", {}, "objects.a")
    corners = np.unique(tet.vertices.round(12), axis=0)
    assert len(corners) == 4
    edges = [np.linalg.norm(corners[i] - corners[j]) for i in range(4) for j in range(i)]
    np.testing.assert_allclose(edges, 1.0, rtol=1e-12)
    np.testing.assert_allclose(corners.mean(axis=0), 0.0, atol=1e-12)
    bottom = np.isclose(tet.triangles[..., 1], tet.vertices[:, 1].min()).all(axis=1)
    assert bottom.sum() == 1
    np.testing.assert_allclose(unit_normals(tet.triangles[bottom])[0], [0, -1, 0], atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.floats(0.5, 179.5))
def test_prism_apex_angle_and_shape(angle):
    prism = primitive("prism", {"apex_angle": angle}, "objects.p")
    cap = prism.triangles[prism.face_groups.index("cap_front")]
    apex = cap[np.argmax(cap[:, 1])]
    legs = np.delete(cap, np.argmax(cap[:, 1]), axis=0) - apex
    np.testing.assert_allclose(np.linalg.norm(legs, axis=1), 1.0, rtol=1e-12)
    cosine = legs[0] @ legs[1] / np.prod(np.linalg.norm(legs, axis=1))
    assert math.degrees(math.acos(cosine)) == pytest.approx(angle, abs=1e-9)
    # Base horizontal below the apex, centroid of the cross-section at the origin.
    assert legs[0, 1] == pytest.approx(legs[1, 1]) and legs[0, 1] < 0
    np.testing.assert_allclose(cap[:, :2].mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(merged(prism).bounds[:, 2], [-0.5, 0.5])
    t = merged(prism)
    assert t.is_watertight and t.is_winding_consistent
    assert t.volume == pytest.approx(0.5 * math.sin(math.radians(angle)), rel=1e-9)
    np.testing.assert_allclose(group_normal(prism, "base"), [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(group_normal(prism, "cap_front"), [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(group_normal(prism, "cap_back"), [0, 0, -1], atol=1e-12)
    assert group_normal(prism, "left_face")[0] < 0 < group_normal(prism, "right_face")[0]


def test_prism_default_is_equilateral():
    cap = primitive("prism", {}, "p").triangles[6]
    sides = [np.linalg.norm(cap[i] - cap[i - 1]) for i in range(3)]
    np.testing.assert_allclose(sides, 1.0, rtol=1e-12)


def test_quad():
    quad = primitive("quad", {}, "objects.q")
    np.testing.assert_array_equal(quad.vertices[:, 1], 0.0)
    np.testing.assert_allclose(unit_normals(quad.triangles), [[0, 1, 0]] * 2)
    np.testing.assert_allclose(np.asarray(face_areas(quad.triangles)).sum(), 1.0)
    np.testing.assert_array_equal(np.abs(quad.vertices[:, [0, 2]]), 0.5)


@pytest.mark.parametrize("angle", [0, 180, -10, 200.0, math.nan, math.inf, "60", True, None])
def test_prism_rejects_bad_apex_angle(angle):
    with pytest.raises(ConfigError) as info:
        primitive("prism", {"apex_angle": angle}, "objects.p")
    assert info.value.where == "objects.p.apex_angle"


def test_unknown_kind_and_options():
    with pytest.raises(ConfigError, match="did you mean 'cube'") as info:
        primitive("cub", {}, "objects.a")
    assert info.value.where == "objects.a.type" and info.value.value == "cub"
    with pytest.raises(ConfigError, match="did you mean 'apex_angle'") as info:
        primitive("prism", {"apex_angel": 30}, "objects.a")
    assert info.value.where == "objects.a.apex_angel"
    with pytest.raises(ConfigError) as info:
        primitive("cube", {"apex_angle": 30}, "objects.a")
    assert info.value.where == "objects.a.apex_angle"


# --- transforms ---------------------------------------------------------------------


def test_rotation_matrix_matches_scipy():
    angles = np.random.default_rng(0).uniform(-360, 360, (20, 3))
    expected = Rotation.from_euler("xyz", angles, degrees=True).as_matrix()
    np.testing.assert_allclose(rotation_matrix(angles), expected, atol=1e-5)
    single = np.asarray(rotation_matrix(angles[3]))
    np.testing.assert_allclose(single @ single.T, np.eye(3), atol=1e-6)
    assert np.linalg.det(single) == pytest.approx(1.0, abs=1e-6)
    # Extrinsic xyz is Rz @ Ry @ Rx: 90° about x, then about z, sends y to x... via z.
    r = np.asarray(rotation_matrix([90.0, 0.0, 90.0]))
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-6)


def test_rotation_matrix_gradient():
    jac = jax.jit(jax.jacobian(rotation_matrix))(jnp.array([10.0, 20.0, 30.0]))
    assert jac.shape == (3, 3, 3) and np.isfinite(jac).all() and np.abs(jac).max() > 0


def test_transform_matches_formula():
    rng = np.random.default_rng(1)
    v, pos, scale, rot = rng.normal(size=(5, 3)), [1.0, 2.0, 3.0], [2.0, 0.5, 3.0], [30, 40, 50]
    expected = v * scale @ Rotation.from_euler("xyz", rot, degrees=True).as_matrix().T + pos
    np.testing.assert_allclose(transform(v, pos, scale, rot), expected, atol=1e-5)
    np.testing.assert_allclose(transform(v, pos, 2.0, rot), transform(v, pos, [2.0] * 3, rot))


@pytest.mark.parametrize("scale", [[2.0, 0.3, 5.0], [-1.0, 2.0, 1.0], 3.0, [1.0, 0.0, 2.0]])
def test_normals_follow_the_surface(scale):
    tet = primitive("tetrahedron", {}, "t")
    rot = [20.0, -35.0, 70.0]
    world = np.asarray(jax.jit(transform)(tet.vertices, [1.0, -2.0, 0.5], scale, rot))[tet.faces]
    normals = np.asarray(jax.jit(transform_normals)(tet.vertex_normals, scale, rot))[tet.faces]
    assert np.isfinite(normals).all()
    for k, edge in [(0, world[:, 1] - world[:, 0]), (2, world[:, 2] - world[:, 0])]:
        np.testing.assert_allclose(np.sum(normals[:, k] * edge, axis=1), 0.0, atol=1e-5)
    # Shading normals agree with the geometric normals of the transformed triangles.
    geometric = np.asarray(face_normals(world))
    np.testing.assert_allclose(normals[:, 0], geometric, atol=1e-5)


def test_validate_scale():
    np.testing.assert_array_equal(validate_scale(2, "o.scale"), [2.0] * 3)
    np.testing.assert_array_equal(validate_scale([1, 2, 3], "o.scale"), [1.0, 2.0, 3.0])
    for bad in [0, -1, [1, -2, 3], [1, 2], "big", True, [1, math.nan, 1], None]:
        with pytest.raises(ConfigError) as info:
            validate_scale(bad, "o.scale")
        assert info.value.where == "o.scale"


def test_face_normals_and_areas_match_trimesh():
    tri = np.random.default_rng(2).normal(size=(10, 3, 3))
    np.testing.assert_allclose(face_normals(tri), trimesh.triangles.normals(tri)[0], atol=1e-5)
    np.testing.assert_allclose(face_areas(tri), trimesh.triangles.area(tri), rtol=1e-5)


def test_zero_area_triangles_are_finite_with_finite_gradients():
    tri = jnp.array([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0]], [[1.0, 1, 1]] * 3, np.eye(3)])
    weight = jnp.arange(9.0).reshape(3, 3)

    @jax.jit
    def check(tri):
        normals = face_normals(tri)
        grads = [
            jax.grad(lambda x: jnp.sum(face_normals(x) * weight))(tri),
            jax.grad(lambda x: jnp.sum(face_areas(x)))(tri),
            jax.grad(lambda n: jnp.sum(transform_normals(n, 1.0, [0.0, 0, 0])))(0 * tri[0]),
        ]
        return normals, grads

    normals, (normal_grad, area_grad, zero_grad) = check(tri)
    np.testing.assert_array_equal(normals[:2], 0.0)
    for grad in (normal_grad, area_grad):
        assert np.isfinite(grad).all()
        np.testing.assert_array_equal(grad[:2], 0.0)
        assert np.abs(grad[2]).max() > 0
    assert np.isfinite(zero_grad).all()


def test_dtypes_are_kept_under_x64():
    tri = np.random.default_rng(3).normal(size=(4, 3, 3))
    arrays = texture_layout(tri, 4.0).lookup_arrays()

    def dtypes(tri, s):
        p = jnp.array([1.0, 2, 3])
        results = (
            face_normals(tri),
            face_areas(tri),
            rotation_matrix(tri[0, 0]),
            transform(tri[0], p, p, p),
            transform_normals(tri[0], 2.0, p),
            texel_coordinates(arrays, jnp.arange(4), s, s)[1],
        )
        return results

    with jax.enable_x64(True):
        narrow = jax.eval_shape(dtypes, jnp.asarray(tri, jnp.float32), jnp.zeros(4, jnp.float32))
        wide = jax.eval_shape(dtypes, jnp.asarray(tri), jnp.zeros(4))
    assert [r.dtype for r in narrow] == [jnp.float32] * 6
    assert [r.dtype for r in wide] == [jnp.float64] * 6


# --- texture layout -----------------------------------------------------------------


def test_canonical_vertex_order():
    tri = np.random.default_rng(4).normal(size=(50, 3, 3))
    order = canonical_vertex_order(tri)
    assert order.shape == (50, 3)
    assert all(tuple(o) in {(0, 1, 2), (1, 2, 0), (2, 0, 1)} for o in order)
    canon = np.take_along_axis(tri, order[..., None], axis=1)
    np.testing.assert_allclose(unit_normals(canon), unit_normals(tri), atol=1e-9)
    opposite = np.linalg.norm(canon[:, 2] - canon[:, 1], axis=1)
    others = np.linalg.norm(canon[:, 1:] - canon[:, :1], axis=2)
    assert (opposite[:, None] >= others).all()


def test_texture_layout_counts_and_centres():
    rng = np.random.default_rng(5)
    tri = rng.normal(size=(30, 3, 3)) * rng.uniform(0.01, 3, (30, 1, 1))
    tri[0] = [[0, 0, 0], [1, 0, 0], [2, 0, 0]]  # zero area, long edges
    tri[1] = [[0, 0, 0], [200, 0, 0], [0, 0, 0.05]]  # clipped at both ends
    density = 7.5
    layout = texture_layout(tri, density, max_res=64)
    for name in ("res_s", "res_t", "offset", "texel_tri"):
        assert getattr(layout, name).dtype == np.int32
    for k in range(2, 30):
        assert layout.res_s[k] == min(
            64, max(2, math.ceil(density * np.linalg.norm(tri[k, 1] - tri[k, 0])))
        )
        assert layout.res_t[k] == min(
            64, max(2, math.ceil(density * np.linalg.norm(tri[k, 2] - tri[k, 0])))
        )
    assert (layout.res_s[0], layout.res_t[0]) == (2, 2)
    assert (layout.res_s[1], layout.res_t[1]) == (64, 2)
    counts = layout.res_s * layout.res_t
    assert layout.count == counts.sum() == len(layout.texel_s) == len(layout.texel_t)
    np.testing.assert_array_equal(layout.offset, np.concatenate([[0], np.cumsum(counts)[:-1]]))
    np.testing.assert_array_equal(np.bincount(layout.texel_tri), counts)
    # Flat index offset + j * res_s + i holds the centre ((i + 0.5) / res_s, (j + 0.5) / res_t).
    k, i, j = 5, 3, 1
    x = layout.offset[k] + j * layout.res_s[k] + i
    assert layout.texel_tri[x] == k
    assert layout.texel_s[x] == pytest.approx((i + 0.5) / layout.res_s[k])
    assert layout.texel_t[x] == pytest.approx((j + 0.5) / layout.res_t[k])
    # Every centre lies inside its parallelogram: recover (s, t) from the world point.
    a, b, c = (tri[layout.texel_tri, n] for n in range(3))
    point = a + layout.texel_s[:, None] * (b - a) + layout.texel_t[:, None] * (c - a)
    good = layout.texel_tri > 0
    basis = np.stack([b - a, c - a], axis=-1)[good]
    gram = np.swapaxes(basis, 1, 2) @ basis
    rhs = np.swapaxes(basis, 1, 2) @ (point - a)[good][..., None]
    st_back = np.linalg.solve(gram, rhs)[..., 0]
    np.testing.assert_allclose(st_back[:, 0], layout.texel_s[good], atol=1e-8)
    np.testing.assert_allclose(st_back[:, 1], layout.texel_t[good], atol=1e-8)
    assert ((layout.texel_s > 0) & (layout.texel_s < 1) & (layout.texel_t > 0)).all()
    assert (layout.texel_t < 1).all()


def test_texture_layout_takes_a_density_and_cap_per_triangle():
    # Edges |b - a| and |c - a| (exact in binary): (3, 0.5), (1.25, 2), (0.25, 0.125), (10, 4).
    tri = np.array(
        [
            [[0, 0, 0], [3, 0, 0], [0, 0.5, 0]],
            [[1, 1, 1], [1, 2.25, 1], [1, 1, 3]],
            [[0, 0, 5], [0.25, 0, 5], [0, 0.125, 5]],
            [[0, 0, 0], [0, 10, 0], [0, 0, 4]],
        ]
    )
    density = np.array([2.0, 10.0, 100.0, 0.5])
    max_res = np.array([512, 16, 8, 3])
    layout = texture_layout(tri, density, max_res)
    # clip(ceil(len * density), 2, max_res) per triangle: 6 and 1 -> 2 (cap 512);
    # 12.5 -> 13 and 20 -> 16 (cap 16); 25 -> 8 and 12.5 -> 8 (cap 8); 5 -> 3 and 2 (cap 3).
    np.testing.assert_array_equal(layout.res_s, [6, 13, 8, 3])
    np.testing.assert_array_equal(layout.res_t, [2, 16, 8, 2])
    assert layout.count == 6 * 2 + 13 * 16 + 8 * 8 + 3 * 2
    np.testing.assert_array_equal(np.bincount(layout.texel_tri), layout.res_s * layout.res_t)
    # Arrays of one repeated value are the scalar call; a scalar may mix with an array.
    same = texture_layout(tri, np.full(4, 7.5), np.full(4, 64))
    scalar = texture_layout(tri, 7.5, 64)
    for name in ("res_s", "res_t", "offset", "texel_tri", "texel_s", "texel_t"):
        np.testing.assert_array_equal(getattr(same, name), getattr(scalar, name))
    mixed = texture_layout(tri, density, 8)
    np.testing.assert_array_equal(mixed.res_s, [6, 8, 8, 5])
    np.testing.assert_array_equal(mixed.res_t, [2, 8, 8, 2])


def test_texture_layout_rejects_bad_arguments():
    tri = np.eye(3)[None]
    for density in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="texel density must be positive and finite"):
            texture_layout(tri, density)
    with pytest.raises(ValueError):
        texture_layout(tri[0], 1.0)
    two = np.repeat(tri, 2, axis=0)
    with pytest.raises(ValueError, match="positive and finite, got -1"):
        texture_layout(two, [1.0, -1.0])
    with pytest.raises(ValueError, match=r"shape \(2,\), got \(3,\)"):
        texture_layout(two, [1.0, 2.0, 3.0])
    for max_res in (1, 0, 2.5, math.nan, [2, 1], [4, 3.5], 2.0**40):
        with pytest.raises(ValueError, match="max_res must be an integer from 2"):
            texture_layout(two, 1.0, max_res)
    with pytest.raises(ValueError, match=r"max_res must be a number or have shape \(2,\)"):
        texture_layout(two, 1.0, [[2, 2]])


def make_layout():
    tri = np.random.default_rng(6).normal(size=(6, 3, 3))
    return texture_layout(tri, 5.0)


def test_texel_coordinates_interpolate_linear_functions_exactly():
    layout = make_layout()
    arrays = layout.lookup_arrays()
    texels = 1.5 + 2.0 * layout.texel_s - 3.0 * layout.texel_t + 0.1 * layout.texel_tri
    rng = np.random.default_rng(7)
    tri = rng.integers(0, 6, 200)
    lo_s, lo_t = 0.5 / layout.res_s[tri], 0.5 / layout.res_t[tri]
    s, t = rng.uniform(lo_s, 1 - lo_s), rng.uniform(lo_t, 1 - lo_t)
    indices, weights = jax.jit(texel_coordinates)(arrays, jnp.asarray(tri), s, t)
    assert indices.shape == weights.shape == (200, 4) and indices.dtype == jnp.int32
    assert (layout.texel_tri[np.asarray(indices)] == tri[:, None]).all()
    np.testing.assert_allclose(weights.sum(axis=-1), 1.0, atol=1e-6)
    assert (weights >= 0).all()
    value = jnp.sum(jnp.asarray(texels, jnp.float32)[indices] * weights, axis=-1)
    np.testing.assert_allclose(value, 1.5 + 2 * s - 3 * t + 0.1 * tri, atol=1e-5)


def test_texel_coordinates_clamp_at_edges_and_differentiate():
    layout = make_layout()
    arrays = layout.lookup_arrays()
    points = np.array([[0.0, 0.0], [1.0, 1.0], [-0.3, 1.7], [1.0, 0.0], [np.nan, 0.5]])
    tri = np.repeat(np.arange(6), len(points))
    s, t = np.tile(points, (6, 1)).T
    indices, weights = map(np.asarray, jax.jit(texel_coordinates)(arrays, tri, s, t))
    assert (layout.texel_tri[indices] == tri[:, None]).all()
    np.testing.assert_allclose(weights.sum(axis=-1), 1.0, atol=1e-6)
    corner = tri[::5]
    np.testing.assert_array_equal(indices[::5, 0], layout.offset[corner])
    np.testing.assert_array_equal(weights[::5, 0], 1.0)
    texels = jnp.asarray(np.random.default_rng(8).normal(size=layout.count), jnp.float32)

    def lookup(st_):
        indices, weights = texel_coordinates(arrays, jnp.full(len(st_), 2), st_[:, 0], st_[:, 1])
        return jnp.sum(texels[indices] * weights)

    grad = jax.jit(jax.grad(lookup))(jnp.array([[0.37, 0.41], [0.0, 1.0], [0.5, 0.5], [np.nan, 0]]))
    assert np.isfinite(grad).all() and np.abs(grad[0]).min() > 0


# --- loading ------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".stl", ".glb"])
def test_load_round_trip(tmp_path, suffix):
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    box.apply_translation([0.5, 0.0, -1.0])
    path = tmp_path / f"box{suffix}"
    box.export(path)
    mesh = load_mesh(path, "objects.box.mesh")
    assert mesh.vertices.dtype == np.float64 and mesh.faces.dtype == np.int32
    assert mesh.face_groups == tuple(f"face{k}" for k in range(12))
    t = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    assert t.volume == pytest.approx(6.0) and t.is_watertight
    np.testing.assert_allclose(t.bounds, box.bounds, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(mesh.vertex_normals, axis=1), 1.0)


def test_load_glb_scene_applies_node_transforms(tmp_path):
    scene = trimesh.Scene()
    shift = trimesh.transformations.translation_matrix([3.0, 0.0, 0.0])
    flip = np.diag([-1.0, 1.0, 1.0, 1.0])  # a reflection must keep the normals outward
    scene.add_geometry(trimesh.creation.box(), node_name="crate", transform=shift)
    scene.add_geometry(trimesh.creation.icosphere(1), node_name="ball", transform=flip)
    path = tmp_path / "scene.glb"
    scene.export(path)
    mesh = load_mesh(path, "objects.s.mesh")
    groups = np.array(mesh.face_groups)
    assert sorted(set(mesh.face_groups)) == ["ball", "crate"] and (groups == "crate").sum() == 12
    np.testing.assert_allclose(mesh.triangles[groups == "crate"].mean(axis=(0, 1)), [3, 0, 0])
    for name in ("crate", "ball"):
        part = trimesh.Trimesh(mesh.vertices, mesh.faces[groups == name])
        assert part.volume > 0


def test_load_hand_written_obj():
    mesh = load_mesh(DATA / "two_tetrahedra.obj", "objects.t.mesh")
    assert len(mesh.faces) == 8 and len(mesh.face_groups) == 8
    t = trimesh.Trimesh(mesh.vertices, mesh.faces)
    assert t.volume == pytest.approx(1 / 3) and t.is_watertight


def check_error(path: pathlib.Path, match: str):
    with pytest.raises(ConfigError, match=match) as info:
        load_mesh(path, "objects.a.mesh")
    assert info.value.where == str(path) and "objects.a.mesh" in str(info.value)


def test_load_errors(tmp_path):
    check_error(tmp_path / "missing.obj", "not found")
    (tmp_path / "model.fbx").write_bytes(b"x")
    check_error(tmp_path / "model.fbx", "unsupported")
    garbage = np.random.default_rng(9).integers(0, 256, 512, dtype=np.uint8).tobytes()
    for suffix in (".obj", ".stl", ".ply", ".glb"):
        (tmp_path / f"bad{suffix}").write_bytes(garbage)
        check_error(tmp_path / f"bad{suffix}", "cannot read|no triangles")
    (tmp_path / "empty.stl").write_bytes(b"")
    check_error(tmp_path / "empty.stl", "no triangles")
    (tmp_path / "points.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    check_error(tmp_path / "points.obj", "no triangles")
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n")
    check_error(tmp_path / "nan.obj", "non-finite")
    (tmp_path / "inf.ply").write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
        "end_header\n0 0 0\n1 0 inf\n0 1 0\n3 0 1 2\n"
    )
    check_error(tmp_path / "inf.ply", "non-finite")


def test_surface_ids_join_coplanar_edge_neighbours_of_one_group_only():
    """`surface_ids`: the two halves of each side of a cube are one surface (6 in
    all); a tetrahedron's and an icosphere's faces are all separate; a quad
    folded along its diagonal, two triangles of one plane that share no edge, or
    the halves of a quad in two groups stay apart."""
    cube = primitive("cube", {}, "cube")
    tris = cube.vertices[cube.faces]
    ids = surface_ids(tris, np.zeros(len(tris), int))
    assert len(np.unique(ids)) == 6
    for k in range(6):  # each face group is one surface and no other
        members = np.flatnonzero(np.asarray(cube.face_groups) == f"face{k}")
        assert len(members) == 2 and len(np.unique(ids[members])) == 1
    tet = primitive("tetrahedron", {}, "t")
    assert len(np.unique(surface_ids(tet.vertices[tet.faces], np.zeros(4, int)))) == 4
    ico = trimesh.creation.icosphere(subdivisions=1)
    ids = surface_ids(ico.vertices[ico.faces], np.zeros(len(ico.faces), int))
    assert len(np.unique(ids)) == len(ico.faces)

    a, b, c, d = np.eye(3)[0], np.zeros(3), np.eye(3)[2], np.asarray([1.0, 0.0, 1.0])
    flat = np.stack([[b, c, a], [a, c, d]])
    assert len(np.unique(surface_ids(flat, np.zeros(2, int)))) == 1
    folded = flat.copy()
    folded[1, 2, 1] = 0.1  # lift the far corner out of the plane
    assert len(np.unique(surface_ids(folded, np.zeros(2, int)))) == 2
    assert len(np.unique(surface_ids(flat, np.asarray([0, 1])))) == 2
    shift = np.asarray([2.0, 0.0, 0.0])
    apart = np.stack([[b, c, a], [a + shift, c + shift, d + shift]])  # plane y = 0, no shared edge
    assert len(np.unique(surface_ids(apart, np.zeros(2, int)))) == 2
