"""The statements of docs/model.md about each primitive's geometry, before the transform."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spectralgrad.geometry.mesh import primitive


def _faces(kind, **opts):
    mesh = primitive(kind, opts, "objects.x")
    tri = mesh.vertices[mesh.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return mesh, tri, n / np.linalg.norm(n, axis=1, keepdims=True)


def _by_group(mesh, tri, normal):
    out = {}
    for g, t, n in zip(mesh.face_groups, tri, normal):
        out.setdefault(g, []).append((t, n))
    return out


@pytest.mark.parametrize("kind, inward", [("room", True), ("cube", False)])
def test_room_and_cube_are_the_unit_box_facing_in_and_out(kind, inward):
    mesh, tri, normal = _faces(kind)
    np.testing.assert_allclose(np.abs(mesh.vertices), 0.5)
    groups = ["floor", "ceiling", "left", "right", "back", "front"]
    if not inward:
        groups = [f"face{k}" for k in range(6)]
    axes = [(1, -1), (1, 1), (0, -1), (0, 1), (2, -1), (2, 1)]
    faces = _by_group(mesh, tri, normal)
    assert list(faces) == groups
    for g, (axis, sign) in zip(groups, axes):
        for t, n in faces[g]:
            np.testing.assert_allclose(t[:, axis], 0.5 * sign)
            expected = np.eye(3)[axis] * sign * (-1 if inward else 1)
            np.testing.assert_allclose(n, expected, atol=1e-12)


def test_tetrahedron_is_regular_with_a_horizontal_bottom_face():
    mesh, tri, normal = _faces("tetrahedron")
    v = np.unique(np.round(mesh.vertices, 12), axis=0)
    assert len(v) == 4
    d = np.linalg.norm(v[:, None] - v[None], axis=-1)[np.triu_indices(4, 1)]
    np.testing.assert_allclose(d, 1.0)
    np.testing.assert_allclose(v.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(sorted(v[:, 1])[:3], -math.sqrt(2 / 3) / 4)
    assert round(v[:, 1].max(), 3) == 0.612 and round(v[:, 1].min(), 3) == -0.204
    assert any(np.allclose(n, [0, -1, 0]) for n in normal)


@pytest.mark.parametrize("apex", [60.0, 45.0])
def test_prism_cross_section_extrusion_and_faces(apex):
    mesh, tri, normal = _faces("prism", apex_angle=apex)
    v = np.unique(np.round(mesh.vertices, 12), axis=0)
    np.testing.assert_allclose(sorted(set(np.round(v[:, 2], 12))), [-0.5, 0.5])
    section = v[v[:, 2] == 0.5][:, :2]
    top = section[np.argmax(section[:, 1])]
    base = section[np.argsort(section[:, 1])[:2]]
    np.testing.assert_allclose(base[0, 1], base[1, 1])  # base parallel to x
    np.testing.assert_allclose(np.linalg.norm(base - top, axis=1), 1.0)
    a, b = base - top
    angle = math.degrees(math.acos(a @ b / np.linalg.norm(a) / np.linalg.norm(b)))
    assert angle == pytest.approx(apex)
    np.testing.assert_allclose(section.mean(axis=0), 0.0, atol=1e-12)
    faces = _by_group(mesh, tri, normal)
    assert faces["left_face"][0][1][0] < 0 < faces["right_face"][0][1][0]
    assert faces["cap_front"][0][1][2] > 0 > faces["cap_back"][0][1][2]
    np.testing.assert_allclose(faces["base"][0][1], [0, -1, 0], atol=1e-12)


def test_quad_is_the_unit_square_in_the_xz_plane_facing_up():
    mesh, tri, normal = _faces("quad")
    np.testing.assert_allclose(mesh.vertices[:, 1], 0.0)
    np.testing.assert_allclose(np.abs(mesh.vertices[:, [0, 2]]), 0.5)
    np.testing.assert_allclose(normal, np.tile([0.0, 1.0, 0.0], (len(normal), 1)), atol=1e-12)
