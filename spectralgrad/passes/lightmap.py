"""The lightmap pass: ambient and diffuse light into per-triangle textures.

Every triangle owns a grid of texels over the parallelogram spanned by its edges
(see `geometry.texture_layout`). For each texel this pass computes, per light,
the geometric factor of Phong's diffuse term (`max(0, N.L)`, over `d^2` for a
point light) times the light's visibility (a shadow ray), and stores the texel's
XYZ colour: `C @ (Ka * Ia) + sum_l C @ (Kd * I_l) * factor_l`, with the spectral
products folded beforehand (`materials.fold`). It also keeps the per-light
visibility, which the camera pass looks up for the specular term.

It depends on lights, materials and geometry, never on the camera, so moving the
camera reuses it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.ad_checkpoint import checkpoint_name

from spectralgrad.geometry.world import World, shading_normal
from spectralgrad.optics import lights
from spectralgrad.optics.lights import light_directions
from spectralgrad.passes.devices import chunk_for, split_map
from spectralgrad.passes.film import Film
from spectralgrad.rays import raycast

__all__ = ["Lightmap", "light_factors", "compute_lightmap"]


class Lightmap(NamedTuple):
    """Lit textures.

    - `xyz`: (X, C) the colour each texel reflects (ambient + diffuse, plus any
      splatted beam light): C = 3 response channels (XYZ for CIE 1931), or one
      per bin for spectral output (`observer.render_matrices`).
    - `visibility`: (X, L) the fraction of each light that reaches the texel.
    - `planar`: optional copy of both, one (X,) array per channel, the colour
      in linear sRGB (see `table`).
    - `unshadowed`: optional (X, L) each light's diffuse factor without its
      shadow, `max(0, N.L) * falloff`; kept with `render.pixel_shadows`.
    - `near_edge`: optional (X,) 1 where a light's visibility differs between
      two texels of the 4 x 4 block around the bilinear cell whose first
      corner is this texel, else 0 (`near_edge`); kept with
      `render.pixel_shadows`.
    - `occluders`: optional per light `(order (T,), count)`, the triangles its
      shadow rays can meet (`shadow_candidates`), for the camera's pixel
      shadows: they change only with the lit textures.
    """

    xyz: jax.Array
    visibility: jax.Array
    planar: jax.Array | None = None
    unshadowed: jax.Array | None = None
    near_edge: jax.Array | None = None
    occluders: tuple | None = None

    def table(self, xyz_to_rgb) -> tuple[jax.Array, ...]:
        """C + L rows of (X,): each texel's colour in the output channels
        (`Film.rows`: `xyz_to_rgb @ xyz`: linear sRGB, a camera's raw RGB, or
        one per bin) and its `visibility`, one array per channel.

        What the pinhole camera pass reads: a channel's texels are contiguous,
        so its gathers and the arithmetic on them vectorise, and a pixel's
        colour needs no 3 x 3 product (whose fusion with the gathers repeated
        them for each output channel: 6 ms of the room's camera pass).
        `compose` stores it with the lit textures (`planar`), so camera-only
        renders do not compute it.

        Each row is an array of its own, not a row of one (C + L, X) array:
        under `jax.grad`, a loop that reads the rows adds each iteration's
        cotangent into them in place (a scatter-add), where rows of one array
        add a dense (C + L, X) cotangent per iteration (`docs/gradients.md`).
        The visibility and `near_edge` rows are `stop_gradient`: binary (shadow
        rays), their derivative is zero, and without a cotangent the loops that
        read them add none.
        """
        rows = self.planar
        if rows is None:
            rows = [*Film(xyz_to_rgb).rows(self.xyz), *self.visibility.T]
            if self.unshadowed is not None:  # C + 2L + 1 rows: then `unshadowed`, `near_edge`
                rows += [*self.unshadowed.T, self.near_edge]
        n_lights = self.visibility.shape[1]
        extra = n_lights + 1 if self.unshadowed is not None else 0
        colour = len(rows) - n_lights - extra  # C
        fixed = set(range(colour, colour + n_lights)) | ({len(rows) - 1} if extra else set())
        return tuple(jax.lax.stop_gradient(r) if i in fixed else r for i, r in enumerate(rows))


def light_factors(
    structure,
    params,
    world: World,
    tri_index,
    points,
    normals,
    tri_material=None,
    clusters=None,
    candidates=None,
):
    """Per-light diffuse factor `max(0, N.L) * falloff * visibility` and visibility.

    **Arguments:**

    - `tri_index`: (R,) the triangle each point lies on (its own shadow rays skip it).
    - `points`, `normals`: (R, 3) positions and shading normals.
    - `tri_material`: (T,) material per triangle; needed when the scene has glass.
    - `candidates`: optional per light `(order, count)`, the triangles its
      shadow rays can meet (`shadow_candidates`); without, every triangle.

    **Returns:**

    `(factor (R, L), visibility (R, L))`.
    """
    dirs, dist, fall = light_directions(structure, params, points)
    cos = jnp.maximum(jnp.einsum("rc,rlc->rl", normals, dirs), 0)
    if structure.shadows:
        eps = structure.ray_eps
        occluders = shadow_occluders(structure, world, tri_material)
        origin, tmax = shadow_ray_starts(world, tri_index, points, dirs, dist, eps)
        vis = []
        for l in range(structure.light_count):
            blocked = raycast.occluded(
                origin[:, l],
                dirs[:, l],
                tmax[:, l],
                occluders,
                eps,
                skip=tri_index,
                clusters=clusters,
                candidates=None if candidates is None else candidates[l],
            )
            vis.append(jnp.where(blocked, 0.0, 1.0).astype(points.dtype))
        # Named so that a checkpoint can keep it (`compute_lightmap`): under
        # `jax.grad` the shadow rays then run once, not again in the reverse pass.
        visibility = checkpoint_name(jnp.stack(vis, -1), "visibility")
    else:
        visibility = jnp.ones_like(cos)
    return cos * fall * visibility, visibility


def shadow_ray_starts(world: World, tri_index, points, dirs, dist, eps: float):
    """Where the shadow rays from `points` (R, 3) on triangles `tri_index`
    (R,) start and how far they run, towards lights at `dirs` (R, L, 3) and
    `dist` (R, L): `(origin (R, L, 3), tmax (R, L))`. Each starts `eps` off
    the point along its triangle's geometric normal, to the side the light is
    on, and stops `eps` short of the light's far side of that offset."""
    gn = world.normal[tri_index]
    side = jnp.sign(jnp.einsum("rc,rlc->rl", gn, dirs))
    return points[:, None] + gn[:, None] * (side[..., None] * eps), dist - 2 * eps


def shadow_occluders(structure, world: World, tri_material):
    """(T, 3, 3) the triangles that cast shadows: clear glass casts none (beams
    do its caustics), so its triangles are collapsed to a point."""
    if not structure.optics.any_dielectric:
        return world.tri
    glass = [m is not None for m in structure.optics.index_models]
    clear = jnp.asarray(glass)[tri_material]
    return jnp.where(clear[:, None, None], world.tri[:, :1], world.tri)


def shadow_candidates(structure, data, params, world: World):
    """Per light, the triangles its shadow rays can meet from any surface
    (`lights.shadow_candidates`), for `light_factors`' `candidates`; None
    without shadows or with cluster culling."""
    if not structure.shadows or structure.light_count == 0 or "clusters" in data:
        return None
    occluders = shadow_occluders(structure, world, data["tri_material"])
    return lights.shadow_candidates(structure, params, occluders, world.tri, world.normal)


def _point_on(tri, s, t):
    """(R, 3) points at (s, t) on (R, 3, 3) triangles."""
    return tri[:, 0] + s[:, None] * (tri[:, 1] - tri[:, 0]) + t[:, None] * (tri[:, 2] - tri[:, 0])


def texel_positions(data, world: World):
    """World position of every texel centre, its triangle and its (s, t)."""
    idx = data["texel_tri"]
    st = data["texel_st"]
    s, t = st[:, 0], st[:, 1]
    return idx, s, t, _point_on(world.tri[idx], s, t)


def compute_lightmap(structure, data, params, world: World, folded) -> Lightmap:
    """Light every texel (pure, jit-safe, chunked over texels; the texels split
    across `structure.devices` devices, `devices.split_map`)."""
    n_lights = structure.light_count
    candidates = shadow_candidates(structure, data, params, world)

    def chunk(args):
        i, p, nrm, m = args
        xyz = folded.ambient[m]
        if n_lights == 0:
            return xyz, jnp.zeros((p.shape[0], 0), p.dtype)
        factor, vis = light_factors(
            structure,
            params,
            world,
            i,
            p,
            nrm,
            data["tri_material"],
            data.get("clusters"),
            candidates,
        )
        xyz = xyz + jnp.einsum("rl,rlc->rc", factor, folded.diffuse[m])
        return xyz, vis

    def texels(rows):
        idx, st, back = rows
        s, t = st[:, 0], st[:, 1]
        points = _point_on(world.tri[idx], s, t)
        normals = shading_normal(world, idx, s, t, structure.any_smooth)
        if back is not None:  # back-side texels face the other way
            normals = jnp.where(back[:, None], -normals, normals)
        material = data["tri_material"][idx]
        # Under `jax.grad` a chunk is recomputed in the reverse pass rather than
        # keeping its shadow rays' intermediates (`jax.checkpoint`; the forward
        # computation is unchanged), all but its visibility: (chunk, L) values
        # whose derivative is zero, and whose shadow rays are most of the chunk's work.
        keep = jax.checkpoint_policies.save_only_these_names("visibility")
        xyz, vis = raycast.chunked_map(
            jax.checkpoint(chunk, policy=keep),
            (idx, points, normals, material),
            chunk_for(idx.shape[0], structure.chunk, structure.devices),
        )
        if not structure.pixel_shadows:
            return xyz, vis, None
        dirs, _, fall = light_directions(structure, params, points)
        return xyz, vis, jnp.maximum(jnp.einsum("rc,rlc->rl", normals, dirs), 0) * fall

    back = data["texel_back"] if structure.any_two_sided else None
    rows = (data["texel_tri"], data["texel_st"], back)
    xyz, vis, unshadowed = split_map(texels, rows, structure.devices)
    if not structure.pixel_shadows:
        return Lightmap(xyz, vis)
    return Lightmap(
        xyz,
        vis,
        unshadowed=unshadowed,
        near_edge=near_edge(data, vis, structure.devices),
        occluders=None if candidates is None else tuple(candidates),
    )


def near_edge(data, visibility, devices: int = 1):
    """(X,) per bilinear cell, named by its first corner texel `(i, j)`: 1 where
    some light's visibility differs between two neighbouring texels of the
    4 x 4 block `i - 1 .. i + 2`, `j - 1 .. j + 2` of its triangle's grid (no
    gradient), else 0 (each device its share of the texels' gathers).

    What the camera pass's `render.pixel_shadows` rule reads, one tap at a
    ray's first texel corner: a shadow edge may cross the ray's cell, even as
    the corner of a shadow that covers none of the cell's own four texels (a
    shadow that stays between the texels of the block, narrower than a texel
    in both directions, can still be missed).

    A texel's visibility differs from one of its 3 x 3 neighbours' exactly
    when the neighbourhood's largest or smallest value is not its own, and
    the neighbours inside the grid form a rectangle, so the test is a
    separable filter: the lights' (binary) visibilities packed into bits, a
    largest and a smallest value along each grid row (its neighbours in the
    row are its neighbours in memory: shifts, no gather), then across rows
    (two gathers, a row's stride apart). With a gather of every neighbour's
    visibility row instead (eight), the room's lightmap pass took 34.2–47.7
    ms against 16.6–31.4 ms, four runs each alternated, 2026-12-25, on 2
    cores of an AMD EPYC (`experiments/bench_render.py configs/room.toml`,
    `warm_lightmap_s`); the flags alone take 2.9 ms (`--breakdown`,
    `warm_near_edge_s`). The flags are the same
    (`tests/test_pixel_shadows.py`).
    """
    vis = jax.lax.stop_gradient(visibility)
    tri = data["texel_tri"]
    # A back-side texel's grid starts at its own base (two-sided surfaces).
    base = data["texel_base"] if "texel_base" in data else data["offset"][tri]
    k = jnp.arange(tri.shape[0], dtype=jnp.int32)
    rs, rt = data["res_s"][tri], data["res_t"][tri]
    q = k - base
    i, j = q % rs, q // rs
    code = packed_bits(vis > 0)  # (X, G): visibility is 0 or 1 (shadow rays)

    def along_row(a, di):  # a[k + di] where it is in the same row, else a[k]
        shifted = jnp.roll(a, -di, axis=0)
        inside = (i + di >= 0) & (i + di < rs)
        return jnp.where(inside.reshape((-1,) + (1,) * (a.ndim - 1)), shifted, a)

    up = jnp.where(j > 0, k - rs, k)
    down = jnp.where(j + 1 < rt, k + rs, k)
    left, right = along_row(code, -1), along_row(code, 1)
    row_max = jnp.maximum(code, jnp.maximum(left, right))
    row_min = jnp.minimum(code, jnp.minimum(left, right))
    rows = jnp.concatenate([row_max, row_min], axis=1)
    g = code.shape[1]

    def differs(k):
        near = jnp.stack([rows[k], rows[up[k]], rows[down[k]]])
        top, low = jnp.max(near[..., :g], axis=0), jnp.min(near[..., g:], axis=0)
        return jnp.any((top != code[k]) | (low != code[k]), axis=-1)

    flag = split_map(differs, k, devices)
    # Over the cell's corners (i, j) .. (i + 1, j + 1), clamped into the grid.
    pair = flag | along_row(flag, 1)
    return split_map(lambda k: pair[k] | pair[down[k]], k, devices).astype(visibility.dtype)


# Lights per int32 column of `packed_bits`.
BITS_PER_COLUMN = 30


def packed_columns(lights: int) -> int:
    """G, the columns `packed_bits` gives for `lights` lights (at least one)."""
    return max(1, -(-lights // BITS_PER_COLUMN))


def packed_bits(bits):
    """(X, L) bool -> (X, G) int32, `BITS_PER_COLUMN` lights per column
    (`packed_columns`): equal rows, equal codes. (`jnp.packbits`, bytes of 8
    lights, made the room's `near_edge` take 6.8 ms against 2.2-2.5:
    `bench_render --breakdown`, `warm_near_edge_s`.)"""
    n, per = bits.shape[1], BITS_PER_COLUMN
    groups = [bits[:, g : g + per] for g in range(0, packed_columns(n) * per, per)]
    return jnp.stack(
        [
            jnp.sum(
                b.astype(jnp.int32) << jnp.arange(b.shape[1], dtype=jnp.int32),
                axis=1,
                dtype=jnp.int32,
            )
            for b in groups
        ],
        axis=1,
    )
