"""The camera pass: primary rays, nearest hit, texture lookup, specular.

A pinhole camera (position, look-at point, up vector, vertical field of view)
shoots `supersampling^2` rays per pixel on a regular sub-pixel grid. Each ray's
nearest triangle is looked up in the lit textures (bilinear), and Phong's
view-dependent specular term `Ks I (V.R)^n` is added per pixel, shadowed by the
per-light visibility stored in the lightmap. Rays that hit nothing are black.
The result is box filtered per pixel and converted to linear sRGB.

Glass (a dielectric material) has no texture: a camera ray meeting it refracts
at the grid's central wavelength and goes on, through at most
`render.glass_bounces` dielectric surfaces, its throughput weighted by Fresnel's
transmittance; at the first glass surface the Fresnel-reflected branch is
followed too (one more nearest hit), so glass is seen transparent and with its
outer reflection.
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.geometry.texture import texel_coordinates, texel_corners
from spectralgrad.geometry.transforms import normalise
from spectralgrad.geometry.world import World, blend_normals, shading_normal
from spectralgrad.optics import dielectric
from spectralgrad.optics.lights import light_directions, light_directions_split
from spectralgrad.passes.devices import chunk_for, split_map
from spectralgrad.passes.film import Film
from spectralgrad.passes.lightmap import Lightmap, packed_bits, packed_columns, shadow_ray_starts
from spectralgrad.passes.tiles import DEFAULT_TILING, Tiles, Tiling, z_order
from spectralgrad.rays import raycast

__all__ = [
    "camera_basis",
    "image_plane",
    "to_plane",
    "rays_through",
    "generate_rays",
    "assemble_image",
    "project",
    "shade",
    "first_hit",
    "shade_sparse",
    "camera_pass",
]


def camera_basis(cam):
    """(forward, right, up) unit vectors of a camera's parameters."""
    forward = normalise(cam["look_at"] - cam["position"])
    right = normalise(jnp.cross(forward, cam["up"]))
    up = jnp.cross(right, forward)
    return forward, right, up


def _sub_pixel_tiles(width: int, height: int, supersampling: int, tiling: Tiling) -> Tiles:
    """The general path's sub-pixel grid in tiles of `tiling.packet`.

    Not evened out as the pinhole pass's tiles are: cluster culling
    (`accel.search`) cuts a chunk into packets of `accel.PACKET_SIZE`
    consecutive rays, and a tile of exactly that many rays is one packet, one
    compact patch of the image; tiles of another size would make packets
    straddle two tiles and widen their cones.
    """
    return Tiles(width * supersampling, height * supersampling, tiling.packet, even=False)


def image_plane(width: int, height: int, supersampling: int, cam, tiling: Tiling = DEFAULT_TILING):
    """Image-plane coordinates of the sub-pixel grid, in tile order.

    Ray `i` runs along `forward + x[i] * right + y[i] * up` (see `generate_rays`
    for the order and the padding).

    **Returns:**

    `(x, y, (forward, right, up))`: (N,) coordinates and the camera basis.
    """
    ss = supersampling
    forward, right, up = camera_basis(cam)
    col, row = _sub_pixel_tiles(width, height, ss, tiling).padded_col_row(forward.dtype)
    x, y = to_plane((col + 0.5) / ss, (row + 0.5) / ss, width, height, cam)
    return x, y, (forward, right, up)


def to_plane(px, py, width: int, height: int, cam):
    """Image-plane coordinates of continuous pixel positions (pixel centres at +0.5)."""
    half = jnp.tan(jnp.deg2rad(cam["fov"]) / 2)
    return (2 * px / width - 1) * half * (width / height), (1 - 2 * py / height) * half


def rays_through(x, y, basis, eye):
    """Origins and unit directions of the rays through image-plane points `x`, `y`."""
    forward, right, up = basis
    d = normalise(forward + x[:, None] * right + y[:, None] * up)
    return jnp.broadcast_to(eye, d.shape), d


def generate_rays(
    width: int, height: int, supersampling: int, cam, tiling: Tiling = DEFAULT_TILING
):
    """Primary rays through a regular sub-pixel grid, in tile order.

    Rays are ordered tile by tile (`tiling.packet` sub-pixels each, row-major
    inside a tile; `tiles.Tiles`), so consecutive rays are neighbours in the
    image: packets of them form narrow cones, which is what cluster culling
    (`accel`) needs. The grid is padded to whole tiles; `assemble_image` undoes
    the order and the padding.

    **Returns:**

    `(origins, directions)`, each (tiles * tile size, 3), unit directions.
    """
    x, y, basis = image_plane(width, height, supersampling, cam, tiling)
    return rays_through(x, y, basis, cam["position"])


def assemble_image(
    values, width: int, height: int, supersampling: int, tiling: Tiling = DEFAULT_TILING
):
    """Per-ray values in tile order -> (H, W, C), box filtered over sub-pixels."""
    ss = supersampling
    grid = _sub_pixel_tiles(width, height, ss, tiling).to_grid(values)
    return grid.reshape(height, ss, width, ss, values.shape[-1]).mean(axis=(1, 3))


def project(points, width: int, height: int, cam):
    """Pixel coordinates (x right, y down, continuous; pixel centres at +0.5) of points."""
    forward, right, up = camera_basis(cam)
    rel = points - cam["position"]
    z = rel @ forward
    half = jnp.tan(jnp.deg2rad(cam["fov"]) / 2)
    x = (rel @ right) / (z * half * width / height)
    y = (rel @ up) / (z * half)
    return jnp.stack([(x + 1) * width / 2, (1 - y) * height / 2], axis=-1)


def shade(
    structure, data, params, world: World, lightmap: Lightmap, folded, origins, dirs, plane=None
):
    """XYZ seen along each ray: lit texture plus specular, through glass (pure, jit-safe).

    `plane`, optional: `(eye, basis, x, y)` when every ray starts at `eye` along
    `forward + x right + y up` (see `image_plane`); then the first nearest hit is
    `raycast.pinhole_hit` unless the scene uses cluster culling.
    """
    if structure.optics.any_dielectric:
        return _shade_through_glass(
            structure, data, params, world, lightmap, folded, origins, dirs, plane
        )
    hit = first_hit(structure, data, world, origins, dirs, plane)
    return _shade_hit(structure, data, params, world, lightmap, folded, origins, dirs, hit)


def first_hit(structure, data, world, origins, dirs, plane):
    """The first nearest hit of camera rays (see `shade` for `plane`)."""
    clusters = data.get("clusters")
    if plane is not None and clusters is None:
        eye, basis, x, y = plane
        return raycast.pinhole_hit(eye, basis, x, y, dirs, world.tri, structure.ray_eps)
    return raycast.nearest_hit(origins, dirs, world.tri, structure.ray_eps, clusters=clusters)


def _shade_hit(structure, data, params, world, lightmap, folded, origins, dirs, hit):
    """XYZ of the surface each ray hits (0 where it hits nothing)."""
    idx = jnp.where(hit.valid, hit.index, 0)
    tex = _texture_index(structure, data, world, idx, [dirs[:, c] for c in range(3)])
    ti, tw = texel_coordinates(_texture_layout(structure, data), tex, hit.u, hit.v)
    xyz = jnp.einsum("rk,rkc->rc", tw, lightmap.xyz[ti])
    if structure.any_specular and structure.light_count:
        xyz = xyz + _specular(
            structure, data, params, world, lightmap, folded, origins, dirs, hit, ti, tw
        )
    return jnp.where(hit.valid[:, None], xyz, 0)


def _specular(structure, data, params, world, lightmap, folded, origins, dirs, hit, ti, tw):
    """Phong's `Ks I (V.R)^n` per ray, summed over lights, shadowed by the
    lightmap's per-light visibility read at the hit's texels `ti` with weights `tw`."""
    idx = jnp.where(hit.valid, hit.index, 0)
    normal = shading_normal(world, idx, hit.u, hit.v, structure.any_smooth)
    if structure.any_two_sided:  # the back side of a two-sided surface faces the viewer
        normal = normal * _side(data, world.normal[idx], idx, dirs.T)[:, None]
    m = data["tri_material"][idx]
    vis = jnp.einsum("rk,rkl->rl", tw, lightmap.visibility[ti])
    colour = folded.specular[m]  # (R, L, C): C colour channels, or one per bin
    spec = _specular_terms(
        structure,
        params,
        [normal[:, k] for k in range(3)],
        [dirs[:, k] for k in range(3)],
        [origins[:, k] + hit.t * dirs[:, k] for k in range(3)],
        folded.shininess[m],
        [vis[:, k] for k in range(structure.light_count)],
        [[colour[:, k, c] for c in range(colour.shape[-1])] for k in range(structure.light_count)],
    )
    return jnp.stack(spec, axis=-1)


def _side(data, face_normal, idx, d):
    """-1 where a ray along `d` (3 components) sees a two-sided triangle `idx`
    from behind (against its geometric normal `face_normal`, (R, 3)), else 1."""
    behind = sum(face_normal[:, c] * d[c] for c in range(3)) > 0
    return jnp.where(data["two_sided"][idx] & behind, -1, 1).astype(face_normal.dtype)


def _texture_layout(structure, data):
    """The texture layout the camera reads: with two-sided triangles, entry
    `T + i` is triangle `i`'s back side (offset `back_offset`; see
    `scene.two_sided_layout`)."""
    layout = (data["res_s"], data["res_t"], data["offset"])
    if not structure.any_two_sided:
        return layout
    return (
        jnp.concatenate([data["res_s"], data["res_s"]]),
        jnp.concatenate([data["res_t"], data["res_t"]]),
        jnp.concatenate([data["offset"], data["back_offset"]]),
    )


def _texture_index(structure, data, world, idx, d):
    """The `_texture_layout` entry a ray along `d` (3 components) reads on triangle `idx`."""
    if not structure.any_two_sided:
        return idx
    back = _side(data, world.normal[idx], idx, d) < 0
    return jnp.where(back, idx + data["offset"].shape[0], idx)


def _specular_terms(structure, params, n, d, point, shininess, vis, colour):
    """The specular XYZ per ray, on per-component (R,) arrays (lists of them).

    **Arguments:** the shading normal `n`, ray direction `d` and hit `point`
    (3 arrays each), the Phong exponent, per-light visibility (L arrays) and
    per-light specular colour (L lists of C arrays: `C @ (Ks I_l)`).
    """
    factors = _specular_factors(structure, params, n, d, point, shininess, vis)
    channels = len(colour[0])
    return [sum(f * colour[k][c] for k, f in enumerate(factors)) for c in range(channels)]


def _specular_factors(structure, params, n, d, point, shininess, vis):
    """Per light, the scalar `(V.R)^n falloff visibility` of Phong's specular term.

    On per-component arrays (`lights.light_directions_split`). `V.R = 2
    (N.L)(N.V) - L.V` needs no reflected vector; `x^n` is `exp(n log x)`, which
    XLA:CPU runs about 4x faster than its `pow`.
    """
    v = [-c for c in d]
    ndotv = n[0] * v[0] + n[1] * v[1] + n[2] * v[2]
    out = []
    for k, (ldir, fall) in enumerate(light_directions_split(structure, params, point)):
        ndotl = n[0] * ldir[0] + n[1] * ldir[1] + n[2] * ldir[2]
        ldotv = ldir[0] * v[0] + ldir[1] * v[1] + ldir[2] * v[2]
        vdotr = 2 * ndotl * ndotv - ldotv
        lit = (ndotl > 0) & (vdotr > 0)
        power = jnp.exp(shininess * jnp.log(jnp.where(lit, vdotr, 1)))
        out.append(jnp.where(lit, power, 0) * fall * vis[k])
    return out


def _shade_through_glass(structure, data, params, world, lightmap, folded, origins, dirs, plane):
    """`shade` where the scene has dielectrics (see the module docstring).

    Each bounce after the first, and the outer reflection, runs under a
    `lax.cond` on whether any ray of the chunk still needs it: rays are in tile
    order, so most chunks of a view with a little glass in it stop after one
    nearest hit instead of paying for `glass_bounces + 2` (both branches are
    differentiable; under `vmap` the conds become selects and everything runs).
    """
    o = structure.optics
    edges = data["edges"]
    central = 0.5 * (edges[:1] + edges[-1:])
    n_central = dielectric.index_table(structure, params, central)[:, 0]  # (M,)
    is_glass = jnp.asarray([m is not None for m in o.index_models])
    fresnel = jnp.asarray(o.fresnel)
    eps = structure.ray_eps
    clusters = data.get("clusters")
    n = origins.shape[0]

    def shade_hit(o_, d_, hit):
        return _shade_hit(structure, data, params, world, lightmap, folded, o_, d_, hit)

    def bounce(state, final: bool, first: bool = False):
        origins, dirs, throughput, alive, last, acc = state
        if first:  # from the camera: no surface to skip
            hit = first_hit(structure, data, world, origins, dirs, plane)
        else:
            hit = raycast.nearest_hit(origins, dirs, world.tri, eps, skip=last, clusters=clusters)
        idx = jnp.where(hit.valid, hit.index, 0)
        m = data["tri_material"][idx]
        glass = is_glass[m] & hit.valid
        seen = shade_hit(origins, dirs, hit)
        acc = acc + jnp.where(alive & ~glass, throughput, 0)[:, None] * seen
        if final:
            return (origins, dirs, throughput, alive & False, last, acc), None
        act = dielectric.interact(dirs, world.normal[idx], n_central[m], fresnel[m])
        points = origins + hit.t[:, None] * dirs
        refl = (points, act, hit, glass, alive, throughput)
        throughput = throughput * jnp.where(glass, act.transmittance, 1)
        alive = alive & glass
        dirs = jnp.where(glass[:, None], act.direction, dirs)
        return (points, dirs, throughput, alive, hit.index, acc), refl

    def reflection(acc, refl):
        """The outer reflection at the first glass surface (one more nearest hit)."""
        points, act, hit, glass, alive, throughput = refl
        rhit = raycast.nearest_hit(
            points, act.reflected, world.tri, eps, skip=hit.index, clusters=clusters
        )
        rm = data["tri_material"][jnp.where(rhit.valid, rhit.index, 0)]
        rseen = shade_hit(points, act.reflected, rhit)
        weight = jnp.where(alive & glass & ~act.tir & ~is_glass[rm], act.reflectance, 0)
        return acc + (throughput * weight)[:, None] * rseen

    state = (
        origins,
        dirs,
        jnp.ones((n,), origins.dtype),
        jnp.ones((n,), bool),
        jnp.full((n,), -1, jnp.int32),
        jnp.zeros((n, folded.ambient.shape[-1]), origins.dtype),
    )
    state, refl = bounce(state, final=o.glass_bounces == 0, first=True)
    if refl is not None:
        acc = jax.lax.cond(jnp.any(refl[3]), lambda a: reflection(a, refl), lambda a: a, state[-1])
        state = state[:-1] + (acc,)
    for b in range(1, o.glass_bounces + 1):
        final = b == o.glass_bounces
        state = jax.lax.cond(
            jnp.any(state[3]),
            lambda s, final=final: bounce(s, final)[0],
            lambda s: s,
            state,
        )
    return state[-1]


def camera_pass(
    structure,
    data,
    params,
    world: World,
    lightmap: Lightmap,
    folded,
    tiling: Tiling = DEFAULT_TILING,
):
    """Render the (H, W, 3) linear sRGB image (pure, jit-safe, chunked over rays).

    `tiling`: the pass's work sizes (`tiles.Tiling`); they decide the compiled
    program, never the image.
    """
    cam = params["camera"]
    h, w, ss = structure.height, structure.width, structure.supersampling
    if structure.pinhole_camera:  # decided at load: no glass, no cluster culling
        return _pinhole_pass(structure, data, params, world, lightmap, folded, tiling)
    # Glass, or a scene large enough for cluster culling.
    x, y, basis = image_plane(w, h, ss, cam, tiling)
    origins, dirs = rays_through(x, y, basis, cam["position"])

    def chunk(args):
        o, d, x, y = args
        plane = (cam["position"], basis, x, y)
        return shade(structure, data, params, world, lightmap, folded, o, d, plane)

    xyz = split_map(
        lambda a: raycast.chunked_map(
            chunk, a, chunk_for(a[0].shape[0], structure.chunk, structure.devices)
        ),
        (origins, dirs, x, y),
        structure.devices,
    )
    xyz = assemble_image(xyz, w, h, ss, tiling)
    return Film.of(data, params).develop(xyz)


class _ZOrder:
    """The rays of `tiles` packed in Z order of their tiles (slots), so that a run
    of consecutive flagged rays covers a compact patch of tiles (fewer
    triangles to test)."""

    def __init__(self, tiles: Tiles):
        z = z_order(tiles.nx, tiles.ny)  # slot -> tile
        self.z_of = jnp.asarray(np.argsort(z).astype(np.int32))  # tile -> slot
        self.z = jnp.asarray(z)
        self.per, self.n = tiles.per, tiles.n

    def ray_of(self, p):
        """The tile-order ray of slot-order entry `p`."""
        return self.z[p // self.per] * self.per + p % self.per

    def slot_of(self, ray):
        """The slot-order entry of tile-order ray `ray`."""
        return self.z_of[ray // self.per] * self.per + ray % self.per

    def pack(self, a):
        """(n,) in tile order -> (n,) in slot order."""
        return a.reshape(-1, self.per)[self.z].reshape(-1)

    def scatter(self, rgb, values, where):
        """`rgb` (n, C), tile order, with `values` written at slot-order entries
        `where` (`n` for none, as `shade_sparse` gives them)."""
        n = self.n
        where = jnp.where(where < n, self.ray_of(jnp.minimum(where, n - 1)), n)
        return rgb.at[where].set(values, mode="drop")


def _pinhole_pass(structure, data, params, world, lightmap, folded, tiling: Tiling):
    """(H, W, 3) linear sRGB, for scenes without glass whose nearest hits are
    brute force.

    **Tiles.** Rays go in tiles of `tiling.tile` rays (`tiles.Tiles`): the
    nearest-hit search tests only the triangles that can meet some ray of a
    tile, and specular is evaluated only in tiles that show a material with a
    specular term (`structure.specular_split`; where every material has one,
    everywhere).

    **Supersampling.** Without `structure.adaptive_supersampling`, every pixel
    is the box-filtered mean of its `ss x ss` sub-pixel rays, as in the general
    path. With it, each pixel first gets one ray through its centre; then the
    pixels at a geometric edge (`edge_pixels`: the surface seen changes between
    neighbouring pixels, or a vertex projects into the pixel) get all `ss x ss`
    rays instead, the same rays the full grid gives them, in a loop over just
    those pixels (`shade_sparse`; decided at load time, `structure.sparse_camera`:
    not for small images, where compiling the loop costs more than it saves).

    Which tiles and pixels get the extra work depends on the geometry and the
    camera only, never on material or light values, so a fit of those sees one
    smooth function.
    """
    ss = structure.supersampling
    height, width = structure.height, structure.width
    dtype = world.tri.dtype
    adaptive = structure.adaptive_supersampling

    def shader(cull, trace=True):
        return _pinhole_shader(structure, data, params, world, lightmap, folded, cull, trace)

    grid = 1 if adaptive else ss  # rays per pixel along each axis in the first loop
    # With the sparse loop, shadow-edge rays are shaded again (below: with the
    # supersampled pixels, or in a loop of their own); otherwise a tile with
    # one traces them in place.
    sparse = structure.sparse_camera
    tiles, rgb, (hit, flag) = _first_loop(
        structure, data, params, world, lightmap, folded, tiling, grid, not sparse
    )
    if adaptive or (sparse and structure.pixel_shadows):
        order = _ZOrder(tiles)
        if adaptive:
            if structure.pixel_shadows:
                # No derivative: with its inputs under `stop_gradient`, `jax.grad`
                # traces the loop once, as a plain forward computation.
                fixed = jax.lax.stop_gradient((params, world, lightmap, folded))
                f = _frame(structure, data, *fixed)
                flag = _shadow_crossings(f, tiles, hit, flag, tiling.sparse_block_rays)
            flagged = _refined_pixels(structure, data, params, world, tiles, order, hit, flag)
            positions, rays = _sub_pixel_positions(tiles, order, ss, dtype), ss * ss
        else:
            # Shadow-edge rays the first loop did not shade: their own shadow
            # rays, one loop iteration per block of them.
            flagged = order.pack(flag)

            def positions(p):
                col, row = tiles.col_row(order.ray_of(p))
                x = ((col.astype(dtype) + 0.5) / grid)[:, None]
                return x, ((row.astype(dtype) + 0.5) / grid)[:, None]

            rays = 1
        channels = data["xyz_to_rgb"].shape[0]  # output channels: 3, or one per bin
        values, where = shade_sparse(
            shader(tiling.cull_rays),
            flagged,
            positions,
            rays,
            dtype,
            channels,
            tiling.sparse_block_rays,
            structure.devices,
        )
        rgb = order.scatter(rgb, values, where)
    image = tiles.to_grid(rgb)  # (H grid, W grid, C)
    return image.reshape(height, grid, width, grid, image.shape[-1]).mean(axis=(1, 3))


def _first_loop(structure, data, params, world, lightmap, folded, tiling: Tiling, grid, trace):
    """The pinhole pass's first loop: `grid x grid` rays per pixel in tiles
    (`_run_blocks`), tracing shadow-edge rays' own shadow rays with `trace`.
    **Returns:** `(tiles, rgb, (hit, flag))`."""
    tiles = Tiles(structure.width * grid, structure.height * grid, tiling.tile)
    dtype = world.tri.dtype

    def xy(ray):
        col, row = tiles.col_row(ray)
        return (col.astype(dtype) + 0.5) / grid, (row.astype(dtype) + 0.5) / grid

    shade = _pinhole_shader(structure, data, params, world, lightmap, folded, tiles.per, trace)
    out = _run_blocks(shade, tiles, structure.chunk, xy, tiling.chunks_per_block, structure.devices)
    return (tiles, *out)


def shadow_edges(structure, data, params, world, lightmap, folded, tiling: Tiling = DEFAULT_TILING):
    """(H, W) bool: the pixels whose centre ray sees a `Lightmap.near_edge`
    cell, the rays that trace their own shadow rays (with supersampling, each
    of those pixels' rays does). The pinhole pass's first loop at one ray per
    pixel, for diagnostics; `structure.pixel_shadows` must be on
    (`compose.shadow_edge_pixels` checks it)."""
    tiles, _, (_, flag) = _first_loop(
        structure, data, params, world, lightmap, folded, tiling, 1, False
    )
    return tiles.to_grid(flag)


def _refined_pixels(structure, data, params, world, tiles: Tiles, order: _ZOrder, hit, flag):
    """(n,) in slot order: the pixels the adaptive pass supersamples.

    `edge_pixels` in tile order, written by one scatter, so that the prefix sum
    of `_compact` reads it instead of recomputing it in its levels. With
    `structure.pixel_shadows`, the shadow-edge pixels that a shadow edge may
    cross (`flag`, from `_shadow_crossings`) too, each sub-pixel ray with its
    own shadow rays: the edge is antialiased like a silhouette, in the same
    loop. (A loop of their own at one ray each measured about 5 ms of CPU
    less on the room, 61 against 66 ms, with 1-pixel steps along the edges.)
    """
    index = tiles.to_grid(hit.index)  # (H, W), -1 for none
    surface = jnp.where(index >= 0, data["surface"][jnp.maximum(index, 0)], -1)
    changes = order.pack(tiles.from_grid(_surface_changes(surface), False))
    col, row, inside = _vertex_pixels(world.tri, params["camera"], tiles.w, tiles.h)
    at = jnp.where(inside, order.slot_of(tiles.ray_at(col, row)), tiles.n)
    edge = changes.at[at].set(True, mode="drop")
    if structure.pixel_shadows:
        edge = edge | order.pack(flag)
    return edge


def _shadow_crossings(f: _Frame, tiles: Tiles, hit, flag, block_rays: int):
    """(n,) bool in tile order: the shadow-edge pixels (`flag`, of the first
    loop's one ray per pixel) that the adaptive pass supersamples.

    Each flagged pixel's centre ray traces one shadow ray per light from its
    hit point (`_own_blocked`, the first loop's `hit`). A pixel is kept where
    its bilinear cell's four taps do not all see what its own shadow rays see
    (the first loop's texel colour is then not its own), or where its own
    visibility differs from one of its 8 neighbours' that was traced too (a
    shadow edge crosses it or the pixel next to it: a straight edge that
    crosses a pixel always parts its centre from one of the 8 neighbours'
    centres, whose hull holds the pixel). The other flagged pixels' colour
    from the first loop is their own visibility's, to rounding. On the room
    at 640 x 480 this keeps 8,874 of the 23,725 flagged pixels
    (`experiments/bench_render.py --breakdown` counts them).

    The rays go in blocks of `block_rays`, each under a `lax.cond` that skips
    it once the flagged rays are used up; with `structure.devices`, each
    device runs every `devices`-th block (`devices.split_map`). A second loop
    over the same blocks compares each flagged pixel's visibility (the
    lights' bits, `lightmap.packed_bits`) with its 8 neighbours', read by
    their rank among the flagged pixels (`_ranks`), so that nothing the size
    of the image is scattered or shifted: with the visibilities scattered
    into an (H, W, L) grid and compared there, this took 8.9–10.4 ms on the
    room against 6.5–7.1 ms (`experiments/bench_render.py --breakdown`,
    `warm_shadow_crossings_s`; `docs/pixel-shadows.md`). Nothing here has a
    derivative: which pixels are kept depends on geometry, the camera and
    light positions only.
    """
    st = f.structure
    n, devices, dtype = flag.shape[0], st.devices, f.world.tri.dtype
    per = max(1, min(block_rays, n))
    count, block, where = _packed_blocks(flag, per, devices)
    hit = jax.lax.stop_gradient(hit)
    nc, n_lights = f.nc, st.light_count

    def one(args):
        b, p = args

        def run(p):
            r = jnp.minimum(p, n - 1)
            h = jax.tree_util.tree_map(lambda a: a[r], hit)
            col, row = tiles.col_row(r)
            cam = f.params["camera"]
            x, y = to_plane(
                col.astype(dtype) + 0.5, row.astype(dtype) + 0.5, st.width, st.height, cam
            )
            d = _direction(f, x, y)
            blocked = _own_blocked(st, f.params, f.world, f.per_tri, h, d)
            corners = _corners(f, h, d)
            differs = jnp.zeros(p.shape, bool)
            for li, bl in enumerate(blocked):
                own = jnp.where(bl, 0.0, 1.0).astype(dtype)
                for i, _ in corners:
                    differs = differs | (f.table[nc + li][i] != own)
            return packed_bits(jnp.stack(blocked, -1)), differs

        def skip(p):
            codes = jnp.zeros(p.shape + (packed_columns(n_lights),), jnp.int32)
            return codes, jnp.zeros(p.shape, bool)

        return jax.lax.cond(b * per < count, run, skip, p)

    code, differs = split_map(lambda a: jax.lax.map(one, a), (block, where), devices)
    code, differs = (_in_entry_order(a, devices) for a in (code, differs))
    rank = _ranks(flag)  # tile-order ray -> its entry, -1 where not flagged

    def steps(args):  # whether a traced neighbour's visibility differs
        b, p = args

        def run(p):
            r = jnp.minimum(p, n - 1)  # padding entries: any ray, never read back
            mine = code[jnp.maximum(rank[r], 0)]
            col, row = tiles.col_row(r, clamp=False)
            out = jnp.zeros(p.shape, bool)
            for dy in (-1, 0, 1):
                for dx in (-1, 0, 1):
                    if (dy, dx) == (0, 0):
                        continue
                    c, w = col + dx, row + dy  # the neighbour's column and row
                    there = (c >= 0) & (c < tiles.w) & (w >= 0) & (w < tiles.h)
                    q = rank[tiles.ray_at(jnp.clip(c, 0, tiles.w - 1), jnp.clip(w, 0, tiles.h - 1))]
                    other = code[jnp.maximum(q, 0)]
                    out = out | (there & (q >= 0) & jnp.any(other != mine, axis=-1))
            return out & (col < tiles.w) & (row < tiles.h)  # not for padding rays

        return jax.lax.cond(b * per < count, run, lambda p: jnp.zeros(p.shape, bool), p)

    stepped = split_map(lambda a: jax.lax.map(steps, a), (block, where), devices)
    kept = differs | _in_entry_order(stepped, devices)
    return flag & kept[jnp.maximum(rank, 0)]


def _sub_pixel_positions(tiles: Tiles, order: _ZOrder, ss: int, dtype):
    """`positions` for `shade_sparse`: the `ss x ss` sub-pixel rays of the
    pixels at slot-order entries `p`, the same rays the full grid gives them."""
    sub = jnp.arange(ss * ss, dtype=jnp.int32)
    sub_x = ((sub % ss).astype(dtype) + 0.5) / ss  # offsets from the pixel's corner
    sub_y = ((sub // ss).astype(dtype) + 0.5) / ss

    def positions(p):
        col, row = tiles.col_row(order.ray_of(p))
        return col.astype(dtype)[:, None] + sub_x, row.astype(dtype)[:, None] + sub_y

    return positions


def _compact(flag, size: int):
    """The indices of `flag`'s True entries, in order, padded with `n` to `size`
    (entries past `size` are left out).

    `jnp.nonzero(flag, size=...)`, about 3x faster on XLA:CPU: a prefix sum by
    `lax.associative_scan` (5x faster there than `jnp.cumsum`) and one scatter.
    """
    n = flag.shape[0]
    slot = jnp.where(flag, _ranks(flag), size)
    out = jnp.full((size,), n, jnp.int32)
    return out.at[slot].set(jnp.arange(n, dtype=jnp.int32), mode="drop")


def _ranks(flag):
    """(n,) int32: each True entry's place among them (a prefix sum by
    `lax.associative_scan`), -1 at the False ones."""
    rank = jax.lax.associative_scan(jnp.add, flag.astype(jnp.int32)) - 1
    return jnp.where(flag, rank, -1)


def _block_turn(blocks: int, devices: int) -> np.ndarray:
    """The order `_packed_blocks` runs `blocks` blocks in: block d, d + devices, ...
    on device d (`devices` divides `blocks`)."""
    return np.arange(blocks).reshape(-1, devices).T.reshape(-1)


def _in_entry_order(a, devices: int):
    """(B, per, ...) per block in `_packed_blocks`' order -> (B * per, ...)
    entry by entry in `_compact`'s order: entry k is the k-th flagged one."""
    if devices > 1:
        a = a[np.argsort(_block_turn(a.shape[0], devices))]
    return a.reshape((-1,) + a.shape[2:])


def _packed_blocks(flag, per: int, devices: int):
    """The True entries of `flag` (n,) packed to the front (`_compact`) in
    blocks of `per`, as many blocks as `n` entries need, rounded up to a
    multiple of `devices`: `(count, block (B,), where (B, per))`, with `n` for
    padding. With `devices`, device d runs blocks d, d + devices, ...
    (`devices.split_map` gives each device a contiguous share of the rows):
    the flagged entries are packed to the front, so contiguous shares would
    leave all the work to the first device."""
    n = flag.shape[0]
    blocks = -(-n // per)
    blocks = -(-blocks // devices) * devices
    where = _compact(flag, blocks * per).reshape(blocks, per)
    block = jnp.arange(blocks, dtype=jnp.int32)
    if devices > 1:
        turn = _block_turn(blocks, devices)
        block, where = block[turn], where[turn]
    return jnp.sum(flag), block, where


def shade_sparse(
    shade_block,
    flag,
    positions,
    rays: int,
    dtype,
    channels: int = 3,
    block_rays: int = Tiling.sparse_block_rays,
    devices: int = 1,
):
    """Shade the flagged entries of `flag` (n,): `rays` rays each, averaged.

    The flagged indices are packed to the front (`_compact`) and shaded in
    blocks of `block_rays // rays` entries (`Tiling.sparse_block_rays`), each block under a
    `lax.cond` that skips it once they are used up. The blocks go in groups
    of about the square root of their number, each group under a `lax.cond`
    too: under `jax.grad`, every skipped `lax.cond` adds a dense cotangent of
    each lit-texture row it reads (a zero array the size of the table), so
    a group skipped whole adds one, not one per block: about 2 sqrt(B) dense
    cotangents for B blocks instead of B. `positions(p)` gives the
    (entries, rays) pixel positions of the rays of entries `p`. With
    `devices`, each device runs every `devices`-th block (`devices.split_map`).

    **Returns:** `(values, where)`: (B * per, 3) linear sRGB and the entries
    they belong to (`n`, out of range, for padding: scatter them with
    `mode="drop"`).
    """
    n = flag.shape[0]
    per = max(1, min(block_rays // rays, n))
    count, block, where = _packed_blocks(flag, per, devices)
    blocks = block.shape[0]

    def one(args):
        b, p = args

        def run(p):
            px, py = positions(jnp.minimum(p, n - 1))
            rgb = shade_block((px.reshape(1, -1), py.reshape(1, -1)))[0]
            return tuple(c.reshape(per, rays).mean(axis=1) for c in rgb)

        def skip(p):
            return tuple(jnp.zeros((per,), dtype) for _ in range(channels))

        return jax.lax.cond(b * per < count, run, skip, p)

    def share(args):  # this device's blocks, in increasing order
        b, p = args
        local = b.shape[0]
        size = math.isqrt(local - 1) + 1 if local > 1 else 1  # blocks per group
        groups = -(-local // size)
        pad = groups * size - local
        b = jnp.concatenate([b, jnp.full((pad,), blocks, b.dtype)]).reshape(groups, size)
        p = jnp.concatenate([p, jnp.full((pad, per), n, p.dtype)]).reshape(groups, size, per)

        def group(args):
            def skip(_):
                return tuple(jnp.zeros((size, per), dtype) for _ in range(channels))

            run = functools.partial(jax.lax.map, jax.checkpoint(one))
            return jax.lax.cond(args[0][0] * per < count, run, skip, args)

        # `jax.checkpoint` keeps the lit textures, which every group reads,
        # out of the residuals stacked per group (a `lax.cond`'s residuals
        # are its outputs, and would be).
        out = jax.lax.map(jax.checkpoint(group), (b, p))
        return tuple(c.reshape(groups * size, per)[:local] for c in out)

    values = split_map(share, (block, where), devices)
    return jnp.stack([c.reshape(-1) for c in values], axis=-1), where.reshape(-1)


def edge_pixels(index, tri, cam):
    """(H, W) bool: the pixels the adaptive camera pass supersamples.

    **Arguments:** `index`, (H, W) int: the surface each pixel centre sees
    (`texture.surface_ids` of its nearest triangle; -1 for none); `tri`, (T,
    3, 3) world triangles; the camera's parameters.

    A pixel is flagged where its surface differs from one of its 8 neighbours'
    (silhouettes, creases, material boundaries; not the seam of two coplanar
    triangles of one surface) or where a vertex in front of the camera projects
    into it, which catches triangles smaller than a pixel that no centre ray
    hits. A triangle thinner than a pixel along its whole length can still be
    missed, as by any renderer that refines from one ray per pixel.
    """
    h, w = index.shape
    col, row, inside = _vertex_pixels(tri, cam, w, h)
    flat = jnp.where(inside, row * w + col, h * w)
    return _surface_changes(index).reshape(-1).at[flat].set(True, mode="drop").reshape(h, w)


def _surface_changes(index):
    """(H, W) bool: the surface in `index` differs from one of the 8 neighbours'."""
    h, w = index.shape
    padded = jnp.pad(index, 1, mode="edge")
    flag = jnp.zeros((h, w), bool)
    for dy in (0, 1, 2):
        for dx in (0, 1, 2):
            if (dy, dx) != (1, 1):
                flag = flag | (padded[dy : dy + h, dx : dx + w] != index)
    return flag


def _vertex_pixels(tri, cam, w: int, h: int):
    """The pixel (column, row) of each vertex of `tri`, and whether it is in
    front of the camera and inside the `w x h` image."""
    vertices = jax.lax.stop_gradient(tri.reshape(-1, 3))
    cam = jax.lax.stop_gradient(cam)
    forward, _, _ = camera_basis(cam)
    pix = project(vertices, w, h, cam)
    front = (vertices - cam["position"]) @ forward > 0
    col = jnp.floor(pix[:, 0]).astype(jnp.int32)
    row = jnp.floor(pix[:, 1]).astype(jnp.int32)
    return col, row, front & (col >= 0) & (col < w) & (row >= 0) & (row < h)


def _run_blocks(
    shade_block, tiles: Tiles, chunk: int, pixel_xy, chunks_per_block: int, devices: int = 1
):
    """Run `shade_block` over the `tiles.n` rays of `tiles`, ray `r` through
    pixel position `pixel_xy(r)`.

    Rays go in `n_blocks` blocks of `k` equal chunks of whole tiles (the last
    padded with copies of the last tile); with `devices`, `k` is a multiple of
    it and each device runs `k / devices` chunks of a block (`devices.split_map`).
    Within a block every loop takes and gives (k, size) arrays, so nothing is
    copied between them; blocks bound the memory those arrays take.

    **Returns:** `(rgb, (hit, flag))`: (n, 3) linear sRGB, the (n,)
    `raycast.Hit` and the (n,) shadow-edge flags (None without
    `structure.pixel_shadows`; see `_pinhole_shader`).
    """
    n, t = tiles.n, tiles.count
    n_chunks = -(-n // chunk)
    n_blocks = -(-n_chunks // chunks_per_block)
    k = -(-n_chunks // n_blocks)
    k = -(-k // devices) * devices  # each device its share of a block's chunks
    per_chunk = -(-t // (n_blocks * k))  # tiles
    tile = jnp.minimum(jnp.arange(n_blocks * k * per_chunk, dtype=jnp.int32), t - 1)
    ray = tile[:, None] * tiles.per + jnp.arange(tiles.per, dtype=jnp.int32)
    ray = ray.reshape(n_blocks, k, per_chunk * tiles.per)

    def block(r):
        return split_map(lambda r: shade_block(pixel_xy(r)), r, devices)

    if n_blocks == 1:
        rgb, hit, flag = block(ray[0])
    else:
        rgb, hit, flag = jax.lax.map(block, ray)
    rgb = jnp.stack([c.reshape(-1)[:n] for c in rgb], axis=-1)
    return rgb, jax.tree_util.tree_map(lambda a: a.reshape(-1)[:n], (hit, flag))


def _divisor_at_most(size: int, target: int) -> int:
    """The largest divisor of `size` that is at most `target` (at least 1)."""
    return max(d for d in range(1, min(size, target) + 1) if size % d == 0)


class _Frame(NamedTuple):
    """What every run of the pinhole pass reads (built once per call of
    `_pinhole_shader`): the camera, the lit textures as one array per
    channel (`Lightmap.table`: output channels, then per-light visibility) and
    per-triangle tables, one array per channel too, for the specular term and
    pixel shadows."""

    structure: Any
    data: Any
    params: Any
    world: World
    film: Film
    eye: jax.Array
    basis: tuple
    layout: tuple
    table: tuple
    per_tri: dict
    has_specular: jax.Array | None
    nc: int  # output channels: 3, or one per bin
    specular: bool  # the scene has a specular term and lights


def _rows(a):
    """(N, R) -> R arrays of (N,): per-row tables read inside the pass's loops
    (see `Lightmap.table` for why rows are arrays of their own)."""
    return tuple(a.T)


def _frame(structure, data, params, world, lightmap, folded) -> _Frame:
    cam = params["camera"]
    film = Film.of(data, params)
    basis = camera_basis(cam)
    layout = _texture_layout(structure, data)
    table = lightmap.table(film.response)  # C + L rows of (X,): output channels, visibility
    nc, n_lights = film.channels, structure.light_count
    m_t = data["tri_material"]
    specular = structure.any_specular and n_lights > 0
    per_tri = {}
    has_specular = None
    if specular:
        per_tri["shininess"] = folded.shininess[m_t]
        colour = film.per_light(folded.specular)  # linear sRGB
        per_tri["colour"] = _rows(colour[m_t].reshape(-1, nc * n_lights))  # C L of (T,)
        per_tri["normal"] = _rows(world.normal)  # 3 of (T,)
        if structure.any_smooth:
            per_tri["vertex_normals"] = _rows(world.vertex_normals.reshape(-1, 9))  # 9 of (T,)
            per_tri["smooth"] = world.smooth
        has_specular = jnp.asarray(structure.material_has_specular)[m_t]
    if structure.pixel_shadows:
        # Each light's diffuse colour (the texel colour's `C @ (Kd * I_l)`) in the
        # output channels (linear sRGB, a camera's raw RGB, or one per bin).
        diffuse = film.per_light(folded.diffuse)
        per_tri["diffuse"] = _rows(diffuse[m_t].reshape(-1, nc * n_lights))  # C L of (T,)
        # Per light, the triangles that can shadow a surface from it, as the
        # lightmap pass found them (no glass in a pinhole pass: they are the
        # same occluders).
        per_tri["occluders"] = lightmap.occluders or [None] * n_lights
    return _Frame(
        structure,
        data,
        params,
        world,
        film,
        cam["position"],
        basis,
        layout,
        table,
        per_tri,
        has_specular,
        nc,
        specular,
    )


def _pinhole_shader(structure, data, params, world, lightmap, folded, cull: int, trace=True):
    """The pinhole pass's shading of one block of camera rays.

    Returns `shade_block((px, py))`: from (k, size) continuous pixel positions
    (pixel centres at +0.5), `(rgb, hit, flag)`: a tuple of 3 (k, size) linear
    sRGB channels, the (k, size) `raycast.Hit` and the (k, size) shadow-edge
    flags (None without `structure.pixel_shadows`).

    **Pixel shadows.** With `structure.pixel_shadows`, a ray is flagged where
    its bilinear cell is `Lightmap.near_edge` (one gather, at its first
    corner; a tap per corner measured about 2 ms more CPU time on the room,
    alternated under load). With `trace`, a run with a flagged ray traces one
    shadow ray per light from each ray's own hit point (under a `lax.cond`,
    `_own_shadows`), and a flagged ray's colour takes that visibility in place
    of the texels' for each light's diffuse and specular terms; without
    `trace` the flags are only returned (`_pinhole_pass` shades those rays
    again, supersampled or in a loop of their own). Flags depend on the
    texels' visibility, that is on geometry and light positions only.

    The block goes in runs of `cull` consecutive rays (about: a divisor of
    `size`), one loop iteration each, small enough that a run's arrays stay in
    cache. Per run (`_shade_run`): the nearest hit (`raycast.pinhole_hit`:
    edge functions, no division; it tests only the triangles that can meet a
    ray of the run) and the texel corners; the lit texture's gathers; Phong's
    specular term (with `structure.specular_split`, under a `lax.cond` that
    skips a run none of whose rays sees a material with a specular term); the
    sum, in linear sRGB. Optimisation barriers between the stages measured 2
    ms faster on the room (24.5 against 26.6 ms), although XLA:CPU drops them
    before it fuses: a fused loop with a gather in it does not vectorise, and
    is repeated for each output channel, so the stages are written to need no
    cross-channel mixing (`Lightmap.table` is already in linear sRGB).
    Everything is on per-component (R,) arrays. The result is the same
    function of the parameters as `shade`'s.
    """
    f = _frame(structure, data, params, world, lightmap, folded)

    def shade_block(pixel_xy):
        x, y = to_plane(*pixel_xy, structure.width, structure.height, params["camera"])
        k, size = x.shape
        runs = k * (size // _divisor_at_most(size, cull))

        def fine(a):  # (k, size) -> (runs, size * k // runs), rows still consecutive rays
            return a.reshape(runs, -1)

        def coarse(a):
            return a.reshape(k, size)

        x, y = fine(x), fine(y)
        box = (jnp.min(x, axis=1), jnp.max(x, axis=1), jnp.min(y, axis=1), jnp.max(y, axis=1))
        tests = raycast.pinhole_candidates(f.eye, f.basis, world.tri, *box)  # all runs at once

        def one(args):
            x, y, order, count = args
            return _shade_run(f, x, y, tests._replace(order=order, count=count), trace)

        # Under `jax.grad` each run is recomputed in the reverse pass instead of
        # keeping its intermediates for every run (`jax.checkpoint`; the
        # forward computation is unchanged).
        rgb, hit, flag = jax.lax.map(jax.checkpoint(one), (x, y, tests.order, tests.count))
        hit, flag = jax.tree_util.tree_map(coarse, (hit, flag))
        return tuple(coarse(c) for c in rgb), hit, flag

    return shade_block


def _shade_run(f: _Frame, x, y, candidates, trace: bool):
    """One run of rays through image-plane points `x`, `y`, stage by stage,
    barriers between the stages: `(rgb, hit, flag)`."""
    st = f.structure
    pixel = st.pixel_shadows
    hit, corners = jax.lax.optimization_barrier(_visible(f, x, y, candidates))
    rgb = jax.lax.optimization_barrier(_texels(f, corners, range(f.nc)))
    flag = _edge_flag(f, hit, corners) if pixel else None
    own = None
    if pixel and trace:
        rgb, vis = _traced_shadows(f, hit, corners, x, y, flag, rgb)
        own = (flag, vis)
    extra = None
    if f.specular:
        extra = jax.lax.optimization_barrier(_pinhole_specular(f, hit, corners, x, y, own))
    if extra is not None:
        rgb = [rgb[c] + extra[c] for c in range(len(rgb))]
    return f.film.expose(rgb), hit, flag


def _direction(f: _Frame, x, y):
    """Unit directions (3 components) of the rays through image-plane points `x`, `y`."""
    forward, right, up = f.basis
    d = [forward[c] + x * right[c] + y * up[c] for c in range(3)]
    inv = jax.lax.rsqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    return [c * inv for c in d]


def _visible(f: _Frame, x, y, candidates):
    """The nearest hit of each ray and its four texel corners `(row, weight)`."""
    d = _direction(f, x, y)
    st, world = f.structure, f.world
    hit = raycast.pinhole_hit(f.eye, f.basis, x, y, tuple(d), world.tri, st.ray_eps, candidates)
    return hit, _corners(f, hit, d)


def _corners(f: _Frame, hit, d):
    """The four texel corners `(row, weight)` of hits `hit` of rays along `d`
    (3 components)."""
    idx = jnp.where(hit.valid, hit.index, 0)
    tex = _texture_index(f.structure, f.data, f.world, idx, d)
    row0, rs, fu, fv = texel_corners(f.layout, tex, hit.u, hit.v)
    valid = hit.valid
    fu0, fv0 = jnp.where(valid, 1 - fu, 0), 1 - fv
    corners = ((row0, fu0 * fv0), (row0 + 1, fu * fv0), (row0 + rs, fu0 * fv))
    corners += ((row0 + rs + 1, jnp.where(valid, fu, 0) * fv),)
    return corners


def _texels(f: _Frame, corners, channels):
    """The bilinear lookup of rows `channels` of the table at `corners`."""
    return [sum(wt * f.table[c][i] for i, wt in corners) for c in channels]


def _edge_flag(f: _Frame, hit, corners):
    """Rays whose bilinear cell is `Lightmap.near_edge` (read at its first corner)."""
    edge_row = f.nc + 2 * f.structure.light_count
    return hit.valid & (f.table[edge_row][corners[0][0]] > 0)


def _pinhole_specular(f: _Frame, hit, corners, x, y, own):
    """Phong's specular term of a run, in the output channels; with
    `structure.specular_split`, under a `lax.cond` that skips a run that shows
    no material with one. `own`: `(flag, visibility)` of pixel shadows, or None."""
    st = f.structure
    nc, per_tri = f.nc, f.per_tri

    def run(_):
        idx = jnp.where(hit.valid, hit.index, 0)
        got = {
            "vis": _texels(f, corners, range(nc, nc + st.light_count)),
            "shininess": per_tri["shininess"][idx],
            "colour": [col[idx] for col in per_tri["colour"]],
            "normal": _shading_normal(per_tri, idx, hit.u, hit.v),
        }
        got = jax.lax.optimization_barrier(got)  # gathers apart from the arithmetic
        if own is not None:
            flag, vis = own
            got["vis"] = [jnp.where(flag, v, t) for v, t in zip(vis, got["vis"])]
        d = _direction(f, x, y)
        point = [f.eye[c] + hit.t * d[c] for c in range(3)]
        normal = got["normal"]
        if st.any_two_sided:  # the back side of a two-sided surface faces the viewer
            idx = jnp.where(hit.valid, hit.index, 0)
            side = _side(f.data, f.world.normal[idx], idx, d)
            normal = [c * side for c in normal]
        factors = _specular_factors(st, f.params, normal, d, point, got["shininess"], got["vis"])
        colour = got["colour"]
        return [sum(fa * colour[nc * li + c] for li, fa in enumerate(factors)) for c in range(nc)]

    if not st.specular_split:
        return run(None)
    shows = jnp.any(hit.valid & f.has_specular[jnp.where(hit.valid, hit.index, 0)])
    return jax.lax.cond(shows, run, lambda _: [jnp.zeros_like(x) for _ in range(nc)], None)


def _traced_shadows(f: _Frame, hit, corners, x, y, flag, rgb):
    """`_own_shadows` under a `lax.cond` that skips a run with no flagged ray."""

    def run(_):
        d = _direction(f, x, y)
        return _own_shadows(
            f.structure, f.params, f.world, f.table, f.per_tri, hit, corners, d, flag, rgb
        )

    def skip(_):
        return rgb, [jnp.ones_like(x) for _ in range(f.structure.light_count)]

    return jax.lax.cond(jnp.any(flag), run, skip, None)


def _own_shadows(structure, params, world, table, per_tri, hit, corners, d, flag, rgb):
    """Pixel shadows of a run of rays: the flagged rays' colour with their own
    visibility, and that visibility per light.

    From each ray's hit point, one shadow ray per light (`_own_blocked`; no
    triangle is glass in a pinhole pass). The texels' colour holds each
    light's `D_l * unshadowed_l * visibility_l`, interpolated; a flagged ray
    swaps that term for `D_l * interp(unshadowed_l) * own visibility_l`, so
    that the smooth part of the light (the cosine and falloff) stays the
    texels', and where the ray's own visibility equals all four taps' the
    colour is unchanged (to rounding).

    **Returns:** `(rgb, visibility)`: C (output channels) and L arrays like `x`'s.
    """
    n_lights = structure.light_count
    nc = len(rgb)  # output channels
    idx = jnp.where(hit.valid, hit.index, 0)
    vis, lit = [], []
    for li, blocked in enumerate(_own_blocked(structure, params, world, per_tri, hit, d)):
        own = jnp.where(blocked, 0.0, 1.0).astype(rgb[0].dtype)
        free, shown = nc + n_lights + li, nc + li
        taps = [(w, table[free][i], table[shown][i]) for i, w in corners]
        unshadowed = sum(w * f for w, f, _ in taps)
        texels = sum(w * f * v for w, f, v in taps)
        vis.append(own)
        lit.append(own * unshadowed - texels)
    colour = [c[idx] for c in per_tri["diffuse"]]
    new = [rgb[c] + sum(colour[nc * li + c] * lit[li] for li in range(n_lights)) for c in range(nc)]
    return [jnp.where(flag, new[c], rgb[c]) for c in range(nc)], vis


def _own_blocked(structure, params, world, per_tri, hit, d):
    """Per light, (R,) bool: whether the shadow ray from each hit point of rays
    along `d` (3 components) from the eye is blocked.

    One shadow ray per light (`raycast.occluded` over the triangles that can
    shadow anything from that light, `raycast.shadow_candidates`), started as
    the lightmap pass starts a texel's (`lightmap.shadow_ray_starts`)."""
    eps = structure.ray_eps
    idx = jnp.where(hit.valid, hit.index, 0)
    eye = params["camera"]["position"]
    point = jnp.stack([eye[c] + hit.t * d[c] for c in range(3)], axis=-1)
    dirs, dist, _ = light_directions(structure, params, point)
    origin, tmax = shadow_ray_starts(world, idx, point, dirs, dist, eps)
    blocked = raycast.occluded_lights(
        jnp.swapaxes(origin, 0, 1),
        jnp.swapaxes(dirs, 0, 1),
        tmax.T,
        world.tri,
        eps,
        skip=idx,
        candidates=per_tri["occluders"],
    )
    return list(blocked)


def _shading_normal(per_tri, idx, u, v):
    """`world.shading_normal` from channel-major per-triangle tables."""
    flat = [per_tri["normal"][c][idx] for c in range(3)]
    if "vertex_normals" not in per_tri:
        return flat
    vn = per_tri["vertex_normals"]
    vertex = [[vn[3 * j + c][idx] for c in range(3)] for j in range(3)]
    return blend_normals(flat, vertex, per_tri["smooth"][idx], u, v)
