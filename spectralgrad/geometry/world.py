"""The scene's triangles in world space, built from local geometry and transforms.

Transforms are parameters, so this runs inside the compiled passes and is
differentiable with respect to every object's position, scale and rotation.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from spectralgrad.geometry.transforms import face_normals, transform, transform_normals

__all__ = ["World", "blend_normals", "build_world", "shading_normal"]


class World(NamedTuple):
    """Triangles in world space.

    - `tri`: (T, 3, 3) vertices in canonical order (see `texture.canonical_vertex_order`).
    - `normal`: (T, 3) unit geometric normals (zero for degenerate triangles).
    - `vertex_normals`: (T, 3, 3) unit vertex normals (for smooth shading).
    - `smooth`: (T,) bool, whether a triangle is smooth shaded.
    """

    tri: jax.Array
    normal: jax.Array
    vertex_normals: jax.Array
    smooth: jax.Array


def build_world(structure, data, params) -> World:
    """Apply each object's transform to its local triangles (pure, jit-safe)."""
    tris, vns, smooth = [], [], []
    for name, (lo, hi), sm in zip(
        structure.object_names, structure.object_slices, structure.object_smooth
    ):
        p = params["objects"][name]
        local = data["local_tris"][lo:hi].reshape(-1, 3)
        tris.append(transform(local, p["position"], p["scale"], p["rotation"]).reshape(-1, 3, 3))
        if sm:
            vn = data["local_normals"][lo:hi].reshape(-1, 3)
            vns.append(transform_normals(vn, p["scale"], p["rotation"]).reshape(-1, 3, 3))
        else:
            vns.append(None)
        smooth.append(jnp.full((hi - lo,), sm))
    tri = jnp.concatenate(tris)
    normal = face_normals(tri)
    vertex_normals = jnp.concatenate(
        [
            vn if vn is not None else jnp.broadcast_to(normal[lo:hi, None], (hi - lo, 3, 3))
            for vn, (lo, hi) in zip(vns, structure.object_slices)
        ]
    )
    return World(tri, normal, vertex_normals, jnp.concatenate(smooth))


def shading_normal(world: World, index, u, v, any_smooth: bool):
    """The shading normal at barycentrics (u, v) of triangles `index`."""
    flat = world.normal[index]
    if not any_smooth:
        return flat
    vn = world.vertex_normals[index]
    normal = blend_normals(
        [flat[..., c] for c in range(3)],
        [[vn[..., j, c] for c in range(3)] for j in range(3)],
        world.smooth[index],
        u,
        v,
    )
    return jnp.stack(normal, axis=-1)


def blend_normals(flat, vertex, smooth, u, v):
    """`shading_normal` on per-component arrays: the vertex normals interpolated
    at (u, v) and renormalised where `smooth`, else the flat normal.

    **Arguments:** `flat`, 3 arrays; `vertex`, 3 lists (one per corner) of 3
    arrays; `smooth`, a bool array; `u`, `v`, barycentrics along `b - a`, `c - a`.
    """
    b = (1 - u - v, u, v)
    interp = [b[0] * vertex[0][c] + b[1] * vertex[1][c] + b[2] * vertex[2][c] for c in range(3)]
    sq = interp[0] * interp[0] + interp[1] * interp[1] + interp[2] * interp[2]
    ok = sq > 0
    inv = jnp.where(ok, 1 / jnp.sqrt(jnp.where(ok, sq, 1)), 0)
    return [jnp.where(smooth, interp[c] * inv, flat[c]) for c in range(3)]
