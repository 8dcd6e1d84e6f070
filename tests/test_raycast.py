"""Nearest hit and occlusion: against analytic planes, and their derivatives."""

import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad import raycast

from .helpers import central_difference

TRI = jnp.array(
    [
        [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        [[0.0, 0.0, 2.0], [3.0, 0.0, 2.0], [0.0, 3.0, 2.0]],
    ]
)


def test_nearest_hit_picks_the_closest_plane_and_its_barycentrics():
    o = jnp.array([[0.2, 0.3, -1.0], [0.8, 0.8, -1.0], [5.0, 5.0, -1.0], [0.2, 0.3, 1.0]])
    d = jnp.array([[0.0, 0.0, 1.0]] * 4)
    hit = raycast.nearest_hit(o, d, TRI, 1e-6)
    np.testing.assert_array_equal(np.asarray(hit.index), [0, 1, -1, 1])
    np.testing.assert_allclose(np.asarray(hit.t), [1.0, 3.0, 0.0, 1.0])
    np.testing.assert_allclose(np.asarray(hit.u), [0.2, 0.8 / 3, 0.0, 0.2 / 3])
    np.testing.assert_allclose(np.asarray(hit.v), [0.3, 0.8 / 3, 0.0, 0.1])


def test_skip_and_tmin():
    o = jnp.array([[0.2, 0.3, 0.0]])
    d = jnp.array([[0.0, 0.0, 1.0]])
    assert int(raycast.nearest_hit(o, d, TRI, 1e-6).index[0]) == 1  # t = 0 is ignored
    hit = raycast.nearest_hit(o - jnp.array([0, 0, 1.0]), d, TRI, 1e-6, skip=jnp.array([0]))
    assert int(hit.index[0]) == 1


def test_gradients_of_t_u_v_match_central_differences():
    o0 = np.array([0.21, 0.33, -1.2])
    d0 = np.array([0.1, -0.05, 1.0])

    def f(o, d, tri):
        hit = raycast.nearest_hit(o[None], d[None], tri, 1e-6)
        return hit.t[0] + 2 * hit.u[0] + 3 * hit.v[0]

    g = jax.grad(f, argnums=(0, 1, 2))(jnp.asarray(o0), jnp.asarray(d0), TRI)
    fd_o = central_difference(lambda o: f(o, jnp.asarray(d0), TRI), o0, 1e-6)
    fd_d = central_difference(lambda d: f(jnp.asarray(o0), d, TRI), d0, 1e-6)
    fd_t = central_difference(
        lambda t: f(jnp.asarray(o0), jnp.asarray(d0), t), np.asarray(TRI), 1e-6
    )
    np.testing.assert_allclose(g[0], fd_o, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(g[1], fd_d, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(g[2], fd_t, rtol=1e-7, atol=1e-9)
    # Forward mode agrees with reverse mode.
    jf = jax.jacfwd(f, argnums=2)(jnp.asarray(o0), jnp.asarray(d0), TRI)
    np.testing.assert_allclose(jf, g[2], rtol=1e-12, atol=1e-14)


def test_parallel_rays_and_degenerate_triangles_are_nan_free():
    tri = jnp.concatenate([TRI, jnp.array([[[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [2.0, 0.0, 1.0]]])])
    o = jnp.array([[0.2, 0.3, 0.0], [0.5, 0.0, 0.5], [0.1, 0.1, -1.0]])
    d = jnp.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])

    def f(o, d, tri):
        hit = raycast.nearest_hit(o, d, tri, 1e-6)
        return jnp.sum(hit.t + hit.u + hit.v)

    value, grads = jax.value_and_grad(f, argnums=(0, 1, 2))(o, d, tri)
    assert np.isfinite(float(value))
    assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)


def test_a_ray_through_a_shared_edge_hits():
    quad = jnp.array(
        [
            [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            [[1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]],
        ]
    )
    s = jnp.linspace(0.0, 1.0, 101, dtype=jnp.float32)
    o = jnp.stack([s, 1 - s, -jnp.ones_like(s)], axis=1)
    d = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0], jnp.float32), o.shape)
    hit = raycast.nearest_hit(o, d, quad.astype(jnp.float32), 1e-6)
    assert bool(jnp.all(hit.index >= 0))


def test_occluded_between_points():
    o = jnp.array([[0.2, 0.3, -1.0], [0.2, 0.3, -1.0], [4.0, 4.0, -1.0]])
    d = jnp.array([[0.0, 0.0, 1.0]] * 3)
    tmax = jnp.array([0.5, 1.5, 10.0])
    np.testing.assert_array_equal(
        np.asarray(raycast.occluded(o, d, tmax, TRI, 1e-6)), [False, True, False]
    )


def test_chunked_map_equals_unchunked():
    x = jnp.arange(10.0)[:, None] * jnp.ones((1, 3))
    out = raycast.chunked_map(lambda a: a * 2 + 1, x, 4)
    np.testing.assert_array_equal(np.asarray(out), np.asarray(x * 2 + 1))
