"""Cluster culling: an acceleration structure that suits XLA on the CPU.

Per-ray tree traversal (a stack machine in a `while_loop` under `vmap`) runs
badly on XLA:CPU: every step of every ray pays for gathers and stack scatters,
and it lost to brute force up to about 20,000 triangles on a 2-core AVX-512
Xeon (`python -m experiments.bench_accel`).
Instead the triangles are grouped at load time into spatially compact clusters
(the leaves of a median-split tree, `CLUSTER_SIZE` triangles each), and rays
are processed in packets of neighbouring rays (consecutive camera pixels,
consecutive texels of one triangle). For each packet, every cluster's bounding
box is tested against every ray at once (dense, vectorised); only the clusters
that some ray of the packet can hit, nearest first, are then brute-forced
against the whole packet, and a cluster whose box lies beyond every ray's
current hit is skipped. All loops run over whole packets, so the work stays
vectorised.

Cluster *membership* is static (decided at load time); cluster *bounds* are
recomputed from the current triangles in every call, so moving an object by a
parameter keeps queries exact.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "ACCELERATE_ABOVE",
    "CLUSTER_SIZE",
    "PACKET_SIZE",
    "build_clusters",
    "cluster_bounds",
    "search",
]

CLUSTER_SIZE = 32
PACKET_SIZE = 512
# Cluster culling beats brute force from about this many triangles on this
# machine: `experiments/bench_accel.py` (640x480, idle 2 cores) measured 0.50x
# at 92 triangles and 1.56x at 332; the log-linear crossing is near 200.
ACCELERATE_ABOVE = 200


def build_clusters(tri: np.ndarray, size: int = CLUSTER_SIZE) -> np.ndarray:
    """(C, size) triangle indices (-1 padding) of spatially compact clusters.

    Row 0 holds the largest triangles (those whose bounding box is over 8 times
    the median's, up to `size` of them: walls, floors): they would make any
    cluster's box huge, so every packet tests them first, which also gives most
    rays a near hit that culls the clusters behind it.
    """
    tri = np.asarray(tri, np.float64)
    centroids = tri.mean(axis=1)
    extent = np.linalg.norm(np.ptp(tri, axis=1), axis=-1)
    order = np.argsort(-extent, kind="stable")
    big = order[:size][extent[order[:size]] > 8 * np.median(extent)]
    rest = np.setdiff1d(np.arange(len(tri)), big)
    first = np.full(size, -1, np.int32)
    first[: len(big)] = big
    clusters = [first]

    def split(indices):
        if len(indices) <= size:
            row = np.full(size, -1, np.int32)
            row[: len(indices)] = indices
            clusters.append(row)
            return
        c = centroids[indices]
        axis = int(np.argmax(np.ptp(c, axis=0)))
        order = indices[np.argsort(c[:, axis], kind="stable")]
        # Split at a multiple of the cluster size so clusters are full.
        half = max(size, (len(order) // 2 + size - 1) // size * size)
        half = min(half, len(order) - 1)
        split(order[:half])
        split(order[half:])

    if len(rest):
        split(rest)
    return np.stack(clusters)


def cluster_bounds(clusters, tri):
    """Each cluster's bounding box `(lo, hi)`, (C, 3) each, from current triangles."""
    tri = jax.lax.stop_gradient(tri)
    valid = (clusters >= 0)[..., None, None]
    corners = tri[jnp.maximum(clusters, 0)]  # (C, K, 3, 3)
    big = jnp.asarray(jnp.finfo(tri.dtype).max, tri.dtype)
    lo = jnp.where(valid, corners, big).min(axis=(1, 2))
    hi = jnp.where(valid, corners, -big).max(axis=(1, 2))
    return lo, hi


def _packets(x, packet: int, n_packets: int, pad: int):
    """(R, ...) rows as (n_packets, packet, ...), padded with copies of the first row."""
    if pad:
        x = jnp.concatenate([x, jnp.broadcast_to(x[:1], (pad,) + x.shape[1:])])
    return x.reshape((n_packets, packet) + x.shape[1:])


def _cone_order(o, d, centre, radius, tiny):
    """The clusters a packet may hit, nearest first: `(order, count)`.

    The packet is taken as a fat cone: origins within `r_o` of their mean `o_c`,
    directions within `theta` of their mean axis. A cluster's bounding sphere
    (`centre`, `radius`) that no such ray can reach is culled for the whole packet
    at O(1) cost per cluster. Row 0 is left out: it is always tested first.

    **Returns:**

    `order`, (C,) cluster indices with the `count` touched ones first, by the
    distance along the axis to their bounding sphere.
    """
    o_c = o.mean(axis=0)
    r_o = jnp.sqrt(jnp.max(jnp.sum((o - o_c) ** 2, axis=-1)))
    dn = d / jnp.linalg.norm(d, axis=-1, keepdims=True)
    axis = dn.mean(axis=0)
    axis = axis / jnp.maximum(jnp.linalg.norm(axis), tiny)
    cos_t = jnp.min(dn @ axis)
    wide = cos_t <= 1e-3
    tan_t = jnp.sqrt(jnp.maximum(1 - cos_t**2, 0)) / jnp.where(wide, 1, cos_t)
    v = centre - o_c
    along = v @ axis
    perp = jnp.linalg.norm(v - along[:, None] * axis, axis=-1)
    ahead = along + radius + r_o >= 0
    inside = perp <= r_o + radius + tan_t * (jnp.maximum(along + radius, 0) + r_o)
    touched = (wide | (ahead & inside)).at[0].set(False)  # row 0 is always tested
    order = jnp.argsort(jnp.where(touched, along - radius, jnp.inf))
    return order, touched.sum()


def _box_reached(lo, hi, o, inv_d, tmin, tmax, best_t):
    """(P,) whether each ray's segment `(tmin, min(tmax, best_t))` meets the box `[lo, hi]`."""
    t1 = (lo - o) * inv_d
    t2 = (hi - o) * inv_d
    tnear = jnp.minimum(t1, t2).max(-1)
    tfar = jnp.maximum(t1, t2).min(-1)
    return (tnear <= tfar) & (tfar > tmin) & (tnear < tmax) & (tnear < best_t)


def _cluster_triangles(tri, ids):
    """(K, 3, 3) a cluster's triangles; zero (degenerate, never hit) where `ids` pads."""
    return jnp.where((ids >= 0)[:, None, None], tri[jnp.maximum(ids, 0)], 0)


def search(
    origin,
    direction,
    tri,
    clusters,
    kernel,
    init,
    best_t_of,
    done_of,
    tmin,
    tmax,
    per_ray=(),
    packet: int = PACKET_SIZE,
):
    """Run `kernel` over the clusters each packet of rays can hit.

    Per packet: row 0 (the largest triangles) first, then every cluster the packet's
    cone touches (`_cone_order`), nearest first, skipping those whose box lies
    beyond every ray's current hit, until `done_of`.

    **Arguments:**

    - `origin`, `direction`: (R, 3) rays; `tri`: (T, 3, 3); `clusters`: (C, K).
    - `kernel(o, d, extra, tri_c, ids, carry) -> carry`: brute force of a packet
      against one cluster's triangles (`ids` -1 where padded; those triangles
      are degenerate and never hit).
    - `init(n) -> carry`: the initial carry of a packet of n rays.
    - `best_t_of(carry)`: (P,) current nearest hit (for culling far clusters).
    - `done_of(carry)`: () bool, the packet needs no more work (any-hit queries).
    - `tmin`, `tmax`: (R,) or scalar bounds of the query; `per_ray`: extra (R, ...)
      arrays passed to `kernel` per packet.

    **Returns:**

    The carries of all packets, concatenated over rays.
    """
    origin, direction, tri = jax.lax.stop_gradient((origin, direction, tri))
    lo, hi = cluster_bounds(clusters, tri)
    n = origin.shape[0]
    tmax = jnp.broadcast_to(jnp.asarray(tmax, origin.dtype), (n,))
    n_packets = -(-n // packet)
    pad = n_packets * packet - n
    tiny = jnp.asarray(1e-30, origin.dtype)
    centre = 0.5 * (lo + hi)
    radius = 0.5 * jnp.linalg.norm(hi - lo, axis=-1)

    def one(args):
        o, d, tm, extra = args
        order, count = _cone_order(o, d, centre, radius, tiny)
        inv_d = 1.0 / jnp.where(d == 0, tiny, d)

        def cond(state):
            j, carry = state
            return (j < count) & ~done_of(carry)

        def body(state):
            j, carry = state
            c = order[j]
            reach = _box_reached(lo[c], hi[c], o, inv_d, tmin, tm, best_t_of(carry))

            def run(carry):
                ids = clusters[c]
                return kernel(o, d, extra, _cluster_triangles(tri, ids), ids, carry)

            return j + 1, jax.lax.cond(jnp.any(reach), run, lambda carry: carry, carry)

        ids = clusters[0]
        carry = kernel(o, d, extra, _cluster_triangles(tri, ids), ids, init(packet))
        _, carry = jax.lax.while_loop(cond, body, (jnp.int32(0), carry))
        return carry

    def split(x):
        return _packets(x, packet, n_packets, pad)

    extra = tuple(split(x) for x in per_ray)
    out = jax.lax.map(one, (split(origin), split(direction), split(tmax), extra))
    return jax.tree_util.tree_map(lambda y: y.reshape((n_packets * packet,) + y.shape[2:])[:n], out)
