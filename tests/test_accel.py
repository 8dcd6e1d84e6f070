"""Cluster culling returns exactly what brute force returns."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

import spectralgrad as sg
from spectralgrad.rays import accel, raycast

from .helpers import plane_scene


def _soup(seed, n):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-3, 3, (n, 1, 3))
    return jnp.asarray(centres + rng.normal(0, 0.3, (n, 3, 3)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nearest_and_occluded_match_brute_force_on_random_soups(seed):
    tri = _soup(seed, 300)
    rng = np.random.default_rng(seed + 10)
    # Coherent packets (a camera) and incoherent ones (random rays) alike.
    o = jnp.asarray(
        np.concatenate([np.tile([0.0, 0.0, 8.0], (1024, 1)), rng.uniform(-4, 4, (1000, 3))])
    )
    d = np.concatenate(
        [
            np.stack(
                [
                    *np.meshgrid(np.linspace(-0.4, 0.4, 32), np.linspace(-0.4, 0.4, 32)),
                    -np.ones((32, 32)),
                ],
                -1,
            ).reshape(-1, 3),
            rng.normal(size=(1000, 3)),
        ]
    )
    d = jnp.asarray(d / np.linalg.norm(d, axis=1, keepdims=True))
    clusters = jnp.asarray(accel.build_clusters(np.asarray(tri)))
    a = raycast.nearest_hit(o, d, tri, 1e-6)
    b = raycast.nearest_hit(o, d, tri, 1e-6, clusters=clusters)
    np.testing.assert_array_equal(np.asarray(a.index), np.asarray(b.index))
    np.testing.assert_array_equal(np.asarray(a.t), np.asarray(b.t))
    tmax = jnp.asarray(rng.uniform(0.5, 10, len(o)))
    np.testing.assert_array_equal(
        np.asarray(raycast.occluded(o, d, tmax, tri, 1e-6)),
        np.asarray(raycast.occluded(o, d, tmax, tri, 1e-6, clusters=clusters)),
    )
    assert 0 < int((a.index >= 0).sum()) < len(o)


def test_clusters_cover_every_triangle_once():
    tri = np.asarray(_soup(3, 1000))
    c = accel.build_clusters(tri)
    ids = c[c >= 0]
    np.testing.assert_array_equal(np.sort(ids), np.arange(1000))


def test_scene_renders_and_differentiates_the_same_with_and_without_clusters(tmp_path):
    trimesh.creation.icosphere(subdivisions=2, radius=1.0).export(tmp_path / "ball.ply")
    images, grads = [], []
    for mode in ("none", "clusters"):
        # Pixel shadows are a rule of the pinhole pass, which cluster culling does
        # not use: compare the two ray queries under texel shadows.
        cfg = plane_scene(
            **{
                "render.acceleration": mode,
                "render.width": 24,
                "render.height": 24,
                "render.pixel_shadows": False,
            }
        )
        cfg["objects"]["ball"] = {
            "type": "mesh",
            "file": str(tmp_path / "ball.ply"),
            "position": [0.5, 1.2, 0.0],
            "material": "grey",
        }
        scene = sg.load_scene(cfg)
        assert scene.structure.accelerate == (mode == "clusters")
        images.append(np.asarray(sg.render(scene)))
        loss = lambda p, scene=scene: jnp.sum(sg.render(scene, p) ** 2)  # noqa: E731
        g = jax.grad(loss)(scene.params)
        grads.append(np.asarray(g["lights"]["lamp"]["position"]))
    # The same hits; the two scans fuse their arithmetic differently, so t, u
    # and v may differ in the last bit.
    np.testing.assert_allclose(images[0], images[1], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(grads[0], grads[1], rtol=1e-12)
