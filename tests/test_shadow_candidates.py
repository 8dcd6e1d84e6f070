"""Shadow rays test only the triangles that can block them
(`raycast.shadow_candidates`): the visibility they give equals testing every
triangle, from points all over every surface of every shipped scene and of
scenes built to break the rule's assumptions (a light inside a closed solid,
a solid wound inwards, a solid with a glass face, a light in a triangle's
plane)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import spectralgrad as sg
from experiments.render_all import scene_configs
from spectralgrad.geometry.mesh import is_closed_solid, primitive
from spectralgrad.geometry.world import build_world
from spectralgrad.passes import lightmap

from .helpers import plane_scene


def _points(tri: np.ndarray, per: int, seed: int = 0):
    """Per triangle its vertices, its edge midpoints and `per` random points:
    `(index (R,), s (R,), t (R,))`."""
    rng = np.random.default_rng(seed)
    fixed = np.array([[0, 0], [1, 0], [0, 1], [0.5, 0], [0, 0.5], [0.5, 0.5]])
    st = rng.uniform(size=(per, 2))
    st = np.where(st.sum(1, keepdims=True) > 1, 1 - st, st)
    st = np.concatenate([fixed, st])
    index = np.repeat(np.arange(len(tri)), len(st))
    return index, *np.tile(st, (len(tri), 1)).T


def _visibility(scene, per: int = 40):
    """(R, L) visibility from points on every triangle, with the candidates
    and with every triangle tested, and the candidates."""
    st, data, params = scene.structure, scene.data, scene.params
    tri = np.asarray(build_world(st, data, params).tri)
    index, s, t = (jnp.asarray(a) for a in _points(tri, per))

    @jax.jit
    def run(params, index, s, t):
        world = build_world(st, data, params)
        tri = world.tri[index]
        s, t = s.astype(tri.dtype), t.astype(tri.dtype)
        points = (
            tri[:, 0] + s[:, None] * (tri[:, 1] - tri[:, 0]) + t[:, None] * (tri[:, 2] - tri[:, 0])
        )
        candidates = lightmap.shadow_candidates(st, data, params, world)
        assert candidates is not None

        def vis(c):
            return lightmap.light_factors(
                st,
                params,
                world,
                index,
                points,
                world.normal[index],
                data["tri_material"],
                candidates=c,
            )[1]

        return vis(candidates), vis(None), candidates

    culled, every, candidates = run(params, index.astype(jnp.int32), s, t)
    return np.asarray(culled), np.asarray(every), candidates


@pytest.mark.parametrize("path", [p for p in scene_configs()], ids=lambda p: p.stem)
def test_shipped_scenes_see_the_same_shadows_with_the_candidates(path):
    scene = sg.load_scene(path)
    if not scene.structure.shadows or scene.structure.light_count == 0:
        pytest.skip("no shadow rays")
    if "clusters" in scene.data:
        pytest.skip("cluster culling tests its clusters instead")
    culled, every, _ = _visibility(scene)
    np.testing.assert_array_equal(culled, every)


def test_the_room_tests_a_third_of_its_triangles():
    scene = sg.load_scene("configs/room.toml")
    _, _, candidates = _visibility(scene, per=2)
    counts = [int(n) for _, n in candidates]
    assert all(n <= 16 for n in counts), counts  # of 44
    assert all(n >= 8 for n in counts), counts  # each light sees both cubes' lit sides


def _box_scene(**over):
    cfg = plane_scene(**{"render.precision": "float32", **over})
    cfg["objects"]["box"] = {
        "type": "cube",
        "position": [1.0, 1.5, 0.5],
        "scale": 2.0,
        "material": "grey",
    }
    cfg["objects"]["wall"] = {
        "type": "cube",
        "position": [-3.0, 2.0, 0.0],
        "scale": [0.5, 4.0, 6.0],
        "material": "grey",
    }
    return cfg


@pytest.mark.parametrize(
    "case",
    [
        "inside the box",
        "touching the box",
        "in the floor's plane",
        "directional",
        "inward box",
        "glass face",
    ],
)
def test_scenes_that_break_the_rules_assumptions_see_the_same_shadows(case):
    cfg = _box_scene()
    lamp = cfg["lights"]["lamp"]
    if case == "inside the box":
        lamp["position"] = [1.2, 1.6, 0.4]
    elif case == "touching the box":
        lamp["position"] = [1.0, 2.5 + 1e-4, 0.5]
    elif case == "in the floor's plane":
        lamp["position"] = [6.0, 0.0, 2.0]
    elif case == "directional":
        cfg["lights"]["lamp"] = {
            "type": "directional",
            "direction": [0.4, -1.0, 0.3],
            "spectrum": 1.0,
            "intensity": 2.0,
        }
    elif case == "inward box":  # closed, its faces wound to point into it
        cfg["objects"]["box"]["type"] = "room"
    elif case == "glass face":
        cfg["materials"]["glass"] = {
            "type": "dielectric",
            "index_model": "linear",
            "base_index": 1.5,
            "index_coefficient": 0.0,
        }
        cfg["objects"]["box"]["face_materials"] = {"face1": "glass"}  # its top
    scene = sg.load_scene(cfg)
    culled, every, _ = _visibility(scene, per=60)
    np.testing.assert_array_equal(culled, every)
    assert 0 < every.mean() < 1  # some points lit, some shadowed


def test_a_light_inside_a_closed_box_keeps_all_its_faces():
    cfg = _box_scene()
    cfg["lights"]["lamp"]["position"] = [1.2, 1.6, 0.4]
    scene = sg.load_scene(cfg)
    _, every, candidates = _visibility(scene, per=4)
    order, count = candidates[0]
    box = scene.structure.object_names.index("box")
    lo, hi = scene.structure.object_slices[box]
    assert set(range(lo, hi)) <= set(np.asarray(order[: int(count)]).tolist())


def test_closed_solids_are_closed_and_consistently_wound():
    cube = primitive("cube", {}, "objects.box")
    assert is_closed_solid(cube)
    assert is_closed_solid(primitive("tetrahedron", {}, "objects.t"))
    assert is_closed_solid(primitive("prism", {}, "objects.p"))
    assert not is_closed_solid(primitive("quad", {}, "objects.q"))
    flipped = dataclasses.replace(
        cube, faces=np.concatenate([cube.faces[:1, ::-1], cube.faces[1:]])
    )
    assert not is_closed_solid(flipped)  # closed, but one face wound the other way
    open_box = dataclasses.replace(cube, faces=cube.faces[2:])
    assert not is_closed_solid(open_box)


def test_candidates_need_no_gradient_and_do_not_recompile_when_the_light_moves():
    scene = sg.load_scene(_box_scene())
    st, data, params = scene.structure, scene.data, scene.params
    traces = []

    @jax.jit
    def counts(params):
        traces.append(1)
        world = build_world(st, data, params)
        return [n for _, n in lightmap.shadow_candidates(st, data, params, world)]

    a = counts(params)
    moved = sg.replace(params, "lights.lamp.position", jnp.asarray([1.2, 1.6, 0.4], jnp.float32))
    b = counts(moved)
    assert len(traces) == 1
    assert int(b[0]) > int(a[0])  # inside the box: all its faces are candidates
