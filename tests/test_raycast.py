"""Nearest hit and occlusion: against analytic planes, and their derivatives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from spectralgrad.rays import raycast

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


@pytest.mark.slow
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


def _pinhole_rays(eye, forward, right, up, n, seed, spread=1.2):
    rng = np.random.default_rng(seed)
    x = jnp.asarray(rng.uniform(-spread, spread, n))
    y = jnp.asarray(rng.uniform(-spread, spread, n))
    d = forward + x[:, None] * right + y[:, None] * up
    d = d / jnp.linalg.norm(d, axis=1, keepdims=True)
    return x, y, d


def _random_soup(seed):
    """Triangles all around an eye at the origin: in front, behind, straddling
    its plane, through it, tiny and huge, plus zero-area ones."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-6, 6, (60, 1, 3))
    sizes = rng.choice([0.01, 0.5, 3.0, 30.0], (60, 1, 1))
    tri = centres + sizes * rng.normal(size=(60, 3, 3))
    tri[0] = [[-5.0, -5.0, 0.0], [5.0, -5.0, 0.0], [0.0, 5.0, 0.0]]  # holds the eye: edge-on
    tri[1] = [[1.0, 1.0, 2.0], [2.0, 2.0, 2.0], [3.0, 3.0, 2.0]]  # zero area
    tri[2] = [[1.0, 1.0, 2.0], [1.0, 1.0, 2.0], [1.0, 1.0, 2.0]]  # a point
    return jnp.asarray(tri)


@pytest.mark.slow
def test_pinhole_hit_equals_moller_trumbore_everywhere():
    """The edge-function kernel finds the same nearest triangle, t, u and v as the
    general scan, for rays in every direction of the eye's half-space, triangles
    on both sides of the eye, edge-on and zero-area ones (float64)."""
    eye = jnp.zeros(3)
    forward, right, up = jnp.eye(3)[2], jnp.eye(3)[0], jnp.eye(3)[1]
    for seed in range(3):
        tri = _random_soup(seed)
        x, y, d = _pinhole_rays(eye, forward, right, up, 4000, seed, spread=3.0)
        a = raycast.nearest_hit(jnp.broadcast_to(eye, d.shape), d, tri, 1e-6)
        b = raycast.pinhole_hit(eye, (forward, right, up), x, y, d, tri, 1e-6)
        assert int(jnp.sum(a.index >= 0)) > 1000  # the test sees many hits
        np.testing.assert_array_equal(np.asarray(b.index), np.asarray(a.index))
        for p, q in ((b.t, a.t), (b.u, a.u), (b.v, a.v)):
            np.testing.assert_allclose(np.asarray(p), np.asarray(q), rtol=1e-9, atol=1e-9)


@pytest.mark.slow
def test_pinhole_hit_skips_only_triangles_no_ray_of_the_batch_can_meet():
    """Batches of rays in small windows of the image plane, where most of the
    soup's triangles are skipped (their edge functions are negative over the
    window), still find Möller–Trumbore's triangle, t, u and v (float64)."""
    eye = jnp.zeros(3)
    forward, right, up = jnp.eye(3)[2], jnp.eye(3)[0], jnp.eye(3)[1]
    tri = _random_soup(4)
    rng = np.random.default_rng(5)
    hits = 0
    for cx, cy in rng.uniform(-2.0, 2.0, (12, 2)):
        x = jnp.asarray(cx + rng.uniform(-0.1, 0.1, 300))
        y = jnp.asarray(cy + rng.uniform(-0.1, 0.1, 300))
        d = forward + x[:, None] * right + y[:, None] * up
        d = d / jnp.linalg.norm(d, axis=1, keepdims=True)
        a = raycast.nearest_hit(jnp.broadcast_to(eye, d.shape), d, tri, 1e-6)
        b = raycast.pinhole_hit(eye, (forward, right, up), x, y, d, tri, 1e-6)
        np.testing.assert_array_equal(np.asarray(b.index), np.asarray(a.index))
        for p, q in ((b.t, a.t), (b.u, a.u), (b.v, a.v)):
            np.testing.assert_allclose(np.asarray(p), np.asarray(q), rtol=1e-9, atol=1e-9)
        hits += int(jnp.sum(a.index >= 0))
    assert hits > 1000


def test_pinhole_hit_respects_tmin_and_a_tilted_camera():
    eye = jnp.array([0.3, -0.2, -1.0])
    forward = jnp.array([0.1, 0.2, 1.0]) / jnp.linalg.norm(jnp.array([0.1, 0.2, 1.0]))
    right = jnp.cross(forward, jnp.array([0.0, 1.0, 0.0]))
    right = right / jnp.linalg.norm(right)
    up = jnp.cross(right, forward)
    x, y, d = _pinhole_rays(eye, forward, right, up, 500, 7, spread=0.4)
    o = jnp.broadcast_to(eye, d.shape)
    for tmin in (1e-6, 1.5):  # 1.5 skips the first plane (t = 1 along z) for most rays
        a = raycast.nearest_hit(o, d, TRI, tmin)
        b = raycast.pinhole_hit(eye, (forward, right, up), x, y, d, TRI, tmin)
        np.testing.assert_array_equal(np.asarray(b.index), np.asarray(a.index))
        np.testing.assert_allclose(np.asarray(b.t), np.asarray(a.t), rtol=1e-9, atol=1e-12)
    assert int(jnp.sum(b.index == 1)) > int(jnp.sum(a.index == 0))


def test_pinhole_rays_through_a_shared_edge_hit():
    """Watertight like `nearest_hit`: rays through a quad's diagonal (float32)."""
    quad = jnp.array(
        [
            [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            [[1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]],
        ],
        jnp.float32,
    )
    eye = jnp.array([0.5, 0.5, -1.0], jnp.float32)
    f, r, u = (jnp.asarray(v, jnp.float32) for v in np.eye(3)[[2, 0, 1]])
    s = jnp.linspace(-0.5, 0.5, 1001, dtype=jnp.float32)
    x, y = s, -s  # the image of the diagonal from (1, 0) to (0, 1)
    d = f + x[:, None] * r + y[:, None] * u
    d = d / jnp.linalg.norm(d, axis=1, keepdims=True)
    hit = raycast.pinhole_hit(eye, (f, r, u), x, y, d, quad, 1e-6)
    assert bool(jnp.all(hit.index >= 0))


@pytest.mark.slow
def test_pinhole_hit_gradients_match_central_differences():
    """Through the eye, the ray directions and the triangles (float64)."""
    forward, right, up = jnp.eye(3)[2], jnp.eye(3)[0], jnp.eye(3)[1]
    x0, y0 = jnp.array([0.2, 0.31]), jnp.array([0.3, 0.22])

    def f(eye, tri):
        d = forward + x0[:, None] * right + y0[:, None] * up
        d = d / jnp.linalg.norm(d, axis=1, keepdims=True)
        hit = raycast.pinhole_hit(eye, (forward, right, up), x0, y0, d, tri, 1e-6)
        return jnp.sum(hit.t + 2 * hit.u + 3 * hit.v)

    eye0 = np.array([0.01, -0.02, -1.0])
    g = jax.grad(f, argnums=(0, 1))(jnp.asarray(eye0), TRI)
    fd_eye = central_difference(lambda e: f(e, TRI), eye0, 1e-6)
    fd_tri = central_difference(lambda t: f(jnp.asarray(eye0), t), np.asarray(TRI), 1e-6)
    np.testing.assert_allclose(g[0], fd_eye, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(g[1], fd_tri, rtol=1e-7, atol=1e-9)
    assert np.abs(np.asarray(g[1])).max() > 0.1
