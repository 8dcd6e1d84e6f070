"""Light directions: where each light is seen from a surface point.

The one definition of a light's direction, distance and inverse-square falloff,
read by the lightmap pass (Phong's diffuse term and shadow rays), by the camera
pass's pixel shadows and by its specular term. A point light at `p` is seen from
`x` along `(p - x) / |p - x|` with falloff `1 / |p - x|^2`; a directional light
along `-direction` (normalised) at distance `inf` with falloff 1.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.rays import raycast

__all__ = ["light_directions", "light_directions_split", "shadow_candidates"]


def _safe_norm(v):
    sq = jnp.sum(v * v, axis=-1)
    ok = sq > 0
    return jnp.where(ok, jnp.sqrt(jnp.where(ok, sq, 1)), 0)


def _toward(p):
    """The unit direction towards a directional light with parameters `p`."""
    w = -p["direction"]
    return w / _safe_norm(w)


def shadow_candidates(structure, params, occluders, receivers, receiver_normals):
    """Per light, `(order, count)`: the occluders its shadow rays can meet
    from the receivers (`raycast.shadow_candidates`; the objects whose meshes
    are closed solids, `Structure.object_closed`, lose their faces turned away
    from it)."""
    rows = []
    for name, kind in zip(structure.light_names, structure.light_kinds):
        p = params["lights"][name]
        if kind == "point":
            rows.append(jnp.append(p["position"], 1.0))
        else:
            rows.append(jnp.append(_toward(p), 0.0))
    solids = np.full(structure.triangle_count, -1)
    closed = [s for s, c in zip(structure.object_slices, structure.object_closed) if c]
    for k, (lo, hi) in enumerate(closed):
        solids[lo:hi] = k
    order, count = raycast.shadow_candidates(
        occluders,
        receivers,
        receiver_normals,
        jnp.stack(rows).astype(occluders.dtype),
        structure.ray_eps,
        solids,
    )
    return [(order[k], count[k]) for k in range(len(rows))]


def light_directions(structure, params, points):
    """Unit directions to each light, their distances and the inverse-square falloff.

    **Arguments:** `points`, (..., 3) surface points.

    **Returns:**

    `(dirs (..., L, 3), dist (..., L), falloff (..., L))`; for directional
    lights `dist` is `inf` and `falloff` is 1.
    """
    dirs, dist, fall = [], [], []
    for name, kind in zip(structure.light_names, structure.light_kinds):
        p = params["lights"][name]
        if kind == "point":
            vec = p["position"] - points
            d = _safe_norm(vec)
            ok = d > 0
            safe_d = jnp.where(ok, d, 1)
            dirs.append(jnp.where(ok[..., None], vec / safe_d[..., None], 0))
            dist.append(d)
            fall.append(jnp.where(ok, 1 / safe_d**2, 0))
        else:
            w = _toward(p)
            dirs.append(jnp.broadcast_to(w, points.shape))
            dist.append(jnp.full(points.shape[:-1], jnp.inf, points.dtype))
            fall.append(jnp.ones(points.shape[:-1], points.dtype))
    return jnp.stack(dirs, -2), jnp.stack(dist, -1), jnp.stack(fall, -1)


def light_directions_split(structure, params, point):
    """`light_directions` on per-component arrays, without distances.

    What the camera pass's specular term reads: XLA:CPU vectorises (R,) arrays
    far better than (R, L, 3) ones. A point light's direction is `vec *
    rsqrt(|vec|^2)` and its falloff `rsqrt(|vec|^2)^2` (one reciprocal square
    root instead of a square root and two divisions): the same values as
    `light_directions`' to rounding.

    **Arguments:** `point`, 3 arrays (x, y, z) of surface points.

    **Returns:** per light, `(direction, falloff)`: 3 arrays (or scalars, for a
    directional light) and an array (or 1.0).
    """
    out = []
    for name, kind in zip(structure.light_names, structure.light_kinds):
        p = params["lights"][name]
        if kind == "point":
            vec = [p["position"][c] - point[c] for c in range(3)]
            d2 = vec[0] * vec[0] + vec[1] * vec[1] + vec[2] * vec[2]
            ok = d2 > 0
            safe = jnp.where(ok, d2, 1)
            inv = jnp.where(ok, jax.lax.rsqrt(safe), 0)
            out.append(([c * inv for c in vec], inv * inv))
        else:
            w = _toward(p)
            out.append(([w[c] for c in range(3)], 1.0))
    return out
