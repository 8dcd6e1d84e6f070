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

import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.geometry.texture import texel_coordinates, texel_corners
from spectralgrad.geometry.transforms import normalise
from spectralgrad.geometry.world import World, blend_normals, shading_normal
from spectralgrad.optics import dielectric
from spectralgrad.passes.lightmap import Lightmap
from spectralgrad.rays import raycast

__all__ = [
    "camera_basis",
    "image_plane",
    "generate_rays",
    "assemble_image",
    "project",
    "shade",
    "camera_pass",
]


def camera_basis(cam):
    """(forward, right, up) unit vectors of a camera's parameters."""
    forward = normalise(cam["look_at"] - cam["position"])
    right = normalise(jnp.cross(forward, cam["up"]))
    up = jnp.cross(right, forward)
    return forward, right, up


TILE = (16, 32)  # sub-pixel rows x columns of one tile: one packet of neighbouring rays


def _tile_grid(width: int, height: int, supersampling: int):
    """Sub-pixel grid padded to whole tiles: (rows, cols, tile rows, tile cols)."""
    th, tw = TILE
    rows, cols = height * supersampling, width * supersampling
    return -(-rows // th), -(-cols // tw), th, tw


def image_plane(width: int, height: int, supersampling: int, cam):
    """Image-plane coordinates of the sub-pixel grid, in tile order.

    Ray `i` runs along `forward + x[i] * right + y[i] * up` (see `generate_rays`
    for the order and the padding).

    **Returns:**

    `(x, y, (forward, right, up))`: (N,) coordinates and the camera basis.
    """
    ss = supersampling
    n_ty, n_tx, th, tw = _tile_grid(width, height, ss)
    forward, right, up = camera_basis(cam)
    dtype = forward.dtype
    sub_y = jnp.arange(n_ty * th, dtype=dtype).reshape(n_ty, 1, th, 1)
    sub_x = jnp.arange(n_tx * tw, dtype=dtype).reshape(1, n_tx, 1, tw)
    py = jnp.broadcast_to((sub_y + 0.5) / ss, (n_ty, n_tx, th, tw)).reshape(-1)
    px = jnp.broadcast_to((sub_x + 0.5) / ss, (n_ty, n_tx, th, tw)).reshape(-1)
    x, y = _to_plane(px, py, width, height, cam)
    return x, y, (forward, right, up)


def _to_plane(px, py, width: int, height: int, cam):
    """Image-plane coordinates of continuous pixel positions (pixel centres at +0.5)."""
    half = jnp.tan(jnp.deg2rad(cam["fov"]) / 2)
    return (2 * px / width - 1) * half * (width / height), (1 - 2 * py / height) * half


def _rays(x, y, basis, eye):
    """Origins and unit directions of the rays through image-plane points `x`, `y`."""
    forward, right, up = basis
    d = normalise(forward + x[:, None] * right + y[:, None] * up)
    return jnp.broadcast_to(eye, d.shape), d


def generate_rays(width: int, height: int, supersampling: int, cam):
    """Primary rays through a regular sub-pixel grid, in tile order.

    Rays are ordered tile by tile (`TILE` sub-pixels each, row-major inside a
    tile), so consecutive rays are neighbours in the image: packets of them
    form narrow cones, which is what cluster culling (`accel`) needs. The grid
    is padded to whole tiles; `assemble_image` undoes the order and the padding.

    **Returns:**

    `(origins, directions)`, each (tiles * tile size, 3), unit directions.
    """
    x, y, basis = image_plane(width, height, supersampling, cam)
    return _rays(x, y, basis, cam["position"])


def assemble_image(values, width: int, height: int, supersampling: int):
    """Per-ray values in tile order -> (H, W, C), box filtered over sub-pixels."""
    ss = supersampling
    n_ty, n_tx, th, tw = _tile_grid(width, height, ss)
    c = values.shape[-1]
    grid = values.reshape(n_ty, n_tx, th, tw, c).transpose(0, 2, 1, 3, 4)
    grid = grid.reshape(n_ty * th, n_tx * tw, c)[: height * ss, : width * ss]
    return grid.reshape(height, ss, width, ss, c).mean(axis=(1, 3))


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
    hit = _first_hit(structure, data, world, origins, dirs, plane)
    return _shade_hit(structure, data, params, world, lightmap, folded, origins, dirs, hit)


def _first_hit(structure, data, world, origins, dirs, plane):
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

    XLA:CPU vectorises (R,) arrays far better than (R, L, 3) ones. `V.R = 2
    (N.L)(N.V) - L.V` needs no reflected vector; `x^n` is `exp(n log x)`, which
    XLA:CPU runs about 4x faster than its `pow`.
    """
    v = [-c for c in d]
    ndotv = n[0] * v[0] + n[1] * v[1] + n[2] * v[2]
    out = []
    for k, (name, kind) in enumerate(zip(structure.light_names, structure.light_kinds)):
        p = params["lights"][name]
        if kind == "point":
            vec = [p["position"][c] - point[c] for c in range(3)]
            d2 = vec[0] * vec[0] + vec[1] * vec[1] + vec[2] * vec[2]
            ok = d2 > 0
            safe = jnp.where(ok, d2, 1)
            inv = jnp.where(ok, jax.lax.rsqrt(safe), 0)
            ldir = [c * inv for c in vec]
            fall = inv * inv
        else:
            w = -p["direction"]
            w = w / jnp.sqrt(jnp.sum(w * w))
            ldir = [w[c] for c in range(3)]
            fall = 1.0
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
            hit = _first_hit(structure, data, world, origins, dirs, plane)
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


def camera_pass(structure, data, params, world: World, lightmap: Lightmap, folded):
    """Render the (H, W, 3) linear sRGB image (pure, jit-safe, chunked over rays)."""
    cam = params["camera"]
    h, w, ss = structure.height, structure.width, structure.supersampling
    if structure.pinhole_camera:  # decided at load: no glass, no cluster culling
        return _pinhole_pass(structure, data, params, world, lightmap, folded)
    # Glass, or a scene large enough for cluster culling.
    x, y, basis = image_plane(w, h, ss, cam)
    origins, dirs = _rays(x, y, basis, cam["position"])

    def chunk(args):
        o, d, x, y = args
        plane = (cam["position"], basis, x, y)
        return shade(structure, data, params, world, lightmap, folded, o, d, plane)

    xyz = raycast.chunked_map(chunk, (origins, dirs, x, y), structure.chunk)
    xyz = assemble_image(xyz, w, h, ss)
    return jnp.einsum("ij,hwj->hwi", data["xyz_to_rgb"], xyz) * cam["exposure"]


# Chunks per block of the pinhole pass: a block's intermediate arrays (about 35
# per ray) stay bounded (a 1920 x 1080 x 4 render: 7 blocks, 0.93 GB peak RSS
# instead of 1.7 GB in one), while a 640 x 480 x 4 render stays one block (in
# three blocks its camera pass measured 2x slower; bench_render.py).
_CHUNKS_PER_BLOCK = 20
# Rays per block of the sparse loop (`_sparse`): each block is skipped under
# a `lax.cond` once the flagged pixels are used up. A block that runs costs
# about 0.4 ms on top of its rays (its loops' iterations), so blocks are large.
_SPARSE_BLOCK_RAYS = 16384
# The pinhole pass traces its rays in tiles of at most this many rays (wide,
# high), one loop iteration each, and culls triangles per tile
# (`raycast.pinhole_candidates`); the sparse loop, per run of about _CULL_RAYS
# consecutive rays. Runs of a few thousand rays keep a loop iteration's
# arrays in cache: the room's nearest hits took 3.3 ms in tiles of 64 x 64
# rays against 7.8 ms in 5 chunks of 61,440, and its camera pass 32.6 against 48.1 ms
# (micro-benchmarks alternating the two, 2026-12-12, on the 2-core Xeon).
_TILE = (64, 32)
_CULL_RAYS = 1024


class _Tiles:
    """A `w x h` grid of rays in tiles of `tw x th`: tiles row-major, rays
    row-major within a tile. The grid is padded to whole tiles; a padding ray
    repeats the nearest ray inside the grid (its result is dropped)."""

    def __init__(self, w: int, h: int, tile=None):
        tw, th = tile or _TILE
        self.nx, self.ny = -(-w // tw), -(-h // th)
        # As many tiles as tiles of at most `tile`, as even as that allows (a
        # 36-row grid is two tiles of 18 rows, not 32 + 4 and 28 rows of padding).
        self.w, self.h, self.tw, self.th = w, h, -(-w // self.nx), -(-h // self.ny)
        self.per = self.tw * self.th  # rays per tile
        self.count = self.nx * self.ny  # tiles
        self.n = self.count * self.per

    def col_row(self, r):
        """Grid column and row of ray `r` (tile order), clamped into the grid."""
        tile, i = r // self.per, r % self.per
        col = (tile % self.nx) * self.tw + i % self.tw
        row = (tile // self.nx) * self.th + i // self.tw
        return jnp.minimum(col, self.w - 1), jnp.minimum(row, self.h - 1)

    def ray_at(self, col, row):
        """The ray (tile order) at grid column `col` and row `row` (inside the grid)."""
        tile = (row // self.th) * self.nx + col // self.tw
        return tile * self.per + (row % self.th) * self.tw + col % self.tw

    def to_grid(self, a):
        """(n, ...) in tile order -> (h, w, ...)."""
        rest = a.shape[1:]
        a = a.reshape((self.ny, self.nx, self.th, self.tw) + rest)
        a = jnp.swapaxes(a, 1, 2).reshape((self.ny * self.th, self.nx * self.tw) + rest)
        return a[: self.h, : self.w]

    def from_grid(self, a, fill):
        """(h, w) -> (n,) in tile order, padding rays `fill`."""
        a = jnp.pad(
            a,
            ((0, self.ny * self.th - self.h), (0, self.nx * self.tw - self.w)),
            constant_values=fill,
        )
        return jnp.swapaxes(a.reshape(self.ny, self.th, self.nx, self.tw), 1, 2).reshape(-1)


def _z_order(nx: int, ny: int) -> np.ndarray:
    """The tiles of an `nx x ny` grid (row-major numbers) in Z (Morton) order."""
    tx, ty = np.meshgrid(np.arange(nx), np.arange(ny))
    code = np.zeros(tx.shape, np.int64)
    for bit in range(max(nx, ny).bit_length()):
        code |= ((tx >> bit) & 1) << (2 * bit) | ((ty >> bit) & 1) << (2 * bit + 1)
    return np.argsort(code.reshape(-1), kind="stable").astype(np.int32)


def _pinhole_pass(structure, data, params, world, lightmap, folded):
    """(H, W, 3) linear sRGB, for scenes without glass whose nearest hits are
    brute force.

    **Tiles.** Rays go in tiles of `_TILE` rays (`_Tiles`): the nearest-hit
    search tests only the triangles that can meet some ray of a tile, and
    specular is evaluated only in tiles that show a material with a specular
    term (`structure.specular_split`; where every material has one, everywhere).

    **Supersampling.** Without `structure.adaptive_supersampling`, every pixel
    is the box-filtered mean of its `ss x ss` sub-pixel rays, as in the general
    path. With it, each pixel first gets one ray through its centre; then the
    pixels at a geometric edge (`edge_pixels`: the surface seen changes between
    neighbouring pixels, or a vertex projects into the pixel) get all `ss x ss`
    rays instead, the same rays the full grid gives them, in a loop over just
    those pixels (`_sparse`; decided at load time, `scene.SPARSE_CAMERA_FROM`:
    not for small images, where compiling the loop costs more than it saves).

    Which tiles and pixels get the extra work depends on the geometry and the
    camera only, never on material or light values, so a fit of those sees one
    smooth function.
    """
    cam = params["camera"]
    ss = structure.supersampling
    height, width = structure.height, structure.width
    dtype = world.tri.dtype
    adaptive = structure.adaptive_supersampling

    def shader(cull, trace=True):
        return _pinhole_shader(structure, data, params, world, lightmap, folded, cull, trace)

    grid = 1 if adaptive else ss  # rays per pixel along each axis in the first loop
    tiles = _Tiles(width * grid, height * grid)

    def xy(ray):
        col, row = tiles.col_row(ray)
        return (col.astype(dtype) + 0.5) / grid, (row.astype(dtype) + 0.5) / grid

    # With the sparse loop, shadow-edge rays are shaded again (below: with the
    # supersampled pixels, or in a loop of their own); otherwise a tile with
    # one traces them in place.
    sparse = structure.sparse_camera
    rgb, (hit, flag) = _run_blocks(shader(tiles.per, not sparse), tiles, structure.chunk, xy)
    per, n = tiles.per, tiles.n
    if adaptive or (sparse and structure.pixel_shadows):
        # Packed in Z order of the tiles, so that a run of consecutive edge
        # pixels covers a compact patch of tiles (fewer triangles to test).
        z = _z_order(tiles.nx, tiles.ny)  # slot -> tile
        z_of = jnp.asarray(np.argsort(z).astype(np.int32))  # tile -> slot
        z = jnp.asarray(z)

        def ray_of(p):  # slot-order entry -> tile-order ray
            return z[p // per] * per + p % per

    edge = None
    channels = data["xyz_to_rgb"].shape[0]  # output channels: 3, or one per bin
    if adaptive:
        # edge_pixels in tile order; written by one scatter, so that the prefix
        # sum of _compact reads it instead of recomputing it in its levels.
        index = tiles.to_grid(hit.index)  # (H, W), -1 for none
        surface = jnp.where(index >= 0, data["surface"][jnp.maximum(index, 0)], -1)
        changes = tiles.from_grid(_surface_changes(surface), False).reshape(-1, per)[z]
        col, row, inside = _vertex_pixels(world.tri, cam, width, height)
        at = tiles.ray_at(col, row)
        at = jnp.where(inside, z_of[at // per] * per + at % per, n)
        edge = changes.reshape(-1).at[at].set(True, mode="drop")
        if structure.pixel_shadows:
            # Shadow-edge pixels are supersampled too, each sub-pixel ray with
            # its own shadow rays: the edge is antialiased like a silhouette,
            # in the same loop. (A loop of their own at one ray each measured
            # about 5 ms of CPU less on the room, 61 against 66 ms, with
            # 1-pixel steps along the edges.)
            edge = edge | flag.reshape(-1, per)[z].reshape(-1)
        sub = jnp.arange(ss * ss, dtype=jnp.int32)
        sub_x = ((sub % ss).astype(dtype) + 0.5) / ss  # offsets from the pixel's corner
        sub_y = ((sub // ss).astype(dtype) + 0.5) / ss

        def subpixels(p):
            col, row = tiles.col_row(ray_of(p))
            return col.astype(dtype)[:, None] + sub_x, row.astype(dtype)[:, None] + sub_y

        values, where = _sparse(shader(_CULL_RAYS), edge, subpixels, ss * ss, dtype, channels)
        where = jnp.where(where < n, ray_of(jnp.minimum(where, n - 1)), n)
        rgb = rgb.at[where].set(values, mode="drop")
    if sparse and structure.pixel_shadows and not adaptive:
        # Shadow-edge rays the supersampling loop did not shade: their own
        # shadow rays, one loop iteration per block of them.
        own = flag.reshape(-1, per)[z].reshape(-1)
        if edge is not None:
            own = own & ~edge

        def centres(p):
            col, row = tiles.col_row(ray_of(p))
            return ((col.astype(dtype) + 0.5) / grid)[:, None], ((row.astype(dtype) + 0.5) / grid)[
                :, None
            ]

        values, where = _sparse(shader(_CULL_RAYS), own, centres, 1, dtype, channels)
        where = jnp.where(where < n, ray_of(jnp.minimum(where, n - 1)), n)
        rgb = rgb.at[where].set(values, mode="drop")
    image = tiles.to_grid(rgb)  # (H grid, W grid, C)
    return image.reshape(height, grid, width, grid, image.shape[-1]).mean(axis=(1, 3))


def _compact(flag, size: int):
    """The indices of `flag`'s True entries, in order, padded with `n` to `size`
    (entries past `size` are left out).

    `jnp.nonzero(flag, size=...)`, about 3x faster on XLA:CPU: a prefix sum by
    `lax.associative_scan` (5x faster there than `jnp.cumsum`) and one scatter.
    """
    n = flag.shape[0]
    rank = jax.lax.associative_scan(jnp.add, flag.astype(jnp.int32)) - 1
    slot = jnp.where(flag, rank, size)
    out = jnp.full((size,), n, jnp.int32)
    return out.at[slot].set(jnp.arange(n, dtype=jnp.int32), mode="drop")


def _sparse(shade_block, flag, positions, rays: int, dtype, channels: int = 3):
    """Shade the flagged entries of `flag` (n,): `rays` rays each, averaged.

    The flagged indices are packed to the front (`_compact`) and shaded in
    blocks of `_SPARSE_BLOCK_RAYS // rays` entries, each block under a
    `lax.cond` that skips it once they are used up. `positions(p)` gives the
    (entries, rays) pixel positions of the rays of entries `p`.

    **Returns:** `(values, where)`: (B * per, 3) linear sRGB and the entries
    they belong to (`n`, out of range, for padding: scatter them with
    `mode="drop"`).
    """
    n = flag.shape[0]
    per = max(1, min(_SPARSE_BLOCK_RAYS // rays, n))
    blocks = -(-n // per)
    count = jnp.sum(flag)
    where = _compact(flag, blocks * per).reshape(blocks, per)

    def one(args):
        b, p = args

        def run(p):
            px, py = positions(jnp.minimum(p, n - 1))
            rgb = shade_block((px.reshape(1, -1), py.reshape(1, -1)))[0]
            return tuple(c.reshape(per, rays).mean(axis=1) for c in rgb)

        def skip(p):
            return tuple(jnp.zeros((per,), dtype) for _ in range(channels))

        return jax.lax.cond(b * per < count, run, skip, p)

    values = jax.lax.map(jax.checkpoint(one), (jnp.arange(blocks, dtype=jnp.int32), where))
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


def _run_blocks(shade_block, tiles: _Tiles, chunk: int, pixel_xy):
    """Run `shade_block` over the `tiles.n` rays of `tiles`, ray `r` through
    pixel position `pixel_xy(r)`.

    Rays go in `n_blocks` blocks of `k` equal chunks of whole tiles (the last
    padded with copies of the last tile). Within a block every loop takes and
    gives (k, size) arrays, so nothing is copied between them; blocks bound the
    memory those arrays take.

    **Returns:** `(rgb, (hit, flag))`: (n, 3) linear sRGB, the (n,)
    `raycast.Hit` and the (n,) shadow-edge flags (None without
    `structure.pixel_shadows`; see `_pinhole_shader`).
    """
    n, t = tiles.n, tiles.count
    n_chunks = -(-n // chunk)
    n_blocks = -(-n_chunks // _CHUNKS_PER_BLOCK)
    k = -(-n_chunks // n_blocks)
    per_chunk = -(-t // (n_blocks * k))  # tiles
    tile = jnp.minimum(jnp.arange(n_blocks * k * per_chunk, dtype=jnp.int32), t - 1)
    ray = tile[:, None] * tiles.per + jnp.arange(tiles.per, dtype=jnp.int32)
    ray = ray.reshape(n_blocks, k, per_chunk * tiles.per)
    if n_blocks == 1:
        rgb, hit, flag = shade_block(pixel_xy(ray[0]))
    else:
        rgb, hit, flag = jax.lax.map(lambda r: shade_block(pixel_xy(r)), ray)
    rgb = jnp.stack([c.reshape(-1)[:n] for c in rgb], axis=-1)
    return rgb, jax.tree_util.tree_map(lambda a: a.reshape(-1)[:n], (hit, flag))


def _divisor_at_most(size: int, target: int) -> int:
    """The largest divisor of `size` that is at most `target` (at least 1)."""
    return max(d for d in range(1, min(size, target) + 1) if size % d == 0)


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
    cache. Per run: the nearest hit (`raycast.pinhole_hit`: edge functions, no
    division; it tests only the triangles that can meet a ray of the run) and
    the texel corners; the lit texture's gathers; Phong's specular term (with
    `structure.specular_split`, under a `lax.cond` that skips a run none of
    whose rays sees a material with a specular term); the sum, in linear sRGB.
    Optimisation barriers between the stages measured 2 ms faster on the room
    (24.5 against 26.6 ms), although XLA:CPU drops them before it fuses: a
    fused loop with a gather in it does not vectorise, and is repeated for each
    output channel, so the stages are written to need no cross-channel mixing
    (`Lightmap.table` is already in linear sRGB). Everything is on
    per-component (R,) arrays. The result is the same function of the
    parameters as `shade`'s.
    """
    cam = params["camera"]
    forward, right, up = basis = camera_basis(cam)
    eye = cam["position"]
    layout = _texture_layout(structure, data)

    def direction(x, y):
        d = [forward[c] + x * right[c] + y * up[c] for c in range(3)]
        inv = jax.lax.rsqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        return [c * inv for c in d]

    def visible(args):
        x, y, candidates = args
        d = jnp.stack(direction(x, y), axis=-1)
        hit = raycast.pinhole_hit(eye, basis, x, y, d, world.tri, structure.ray_eps, candidates)
        idx = jnp.where(hit.valid, hit.index, 0)
        tex = _texture_index(structure, data, world, idx, [d[:, c] for c in range(3)])
        row0, rs, fu, fv = texel_corners(layout, tex, hit.u, hit.v)
        valid = hit.valid
        fu0, fv0 = jnp.where(valid, 1 - fu, 0), 1 - fv
        corners = ((row0, fu0 * fv0), (row0 + 1, fu * fv0), (row0 + rs, fu0 * fv))
        corners += ((row0 + rs + 1, jnp.where(valid, fu, 0) * fv),)
        return hit, corners

    table = lightmap.table(data["xyz_to_rgb"])  # (C + L, X): output channels, visibility
    m_t = data["tri_material"]
    n_lights = structure.light_count
    nc = data["xyz_to_rgb"].shape[0]  # output channels: 3, or one per bin
    specular = structure.any_specular and n_lights > 0
    per_tri = {}
    if specular:
        per_tri["shininess"] = folded.shininess[m_t]
        colour = jnp.einsum("rc,mlc->mlr", data["xyz_to_rgb"], folded.specular)  # linear sRGB
        per_tri["colour"] = colour[m_t].reshape(-1, nc * n_lights).T  # (CL, T)
        per_tri["normal"] = world.normal.T  # (3, T)
        if structure.any_smooth:
            per_tri["vertex_normals"] = world.vertex_normals.reshape(-1, 9).T  # (9, T)
            per_tri["smooth"] = world.smooth
        has_specular = jnp.asarray(structure.material_has_specular)[m_t]

    exposure = cam["exposure"]

    def texels(corners, channels):
        return [sum(wt * table[c][i] for i, wt in corners) for c in channels]

    def fetch(corners):
        return texels(corners, range(nc))

    def spec_inputs(hit, corners):
        idx = jnp.where(hit.valid, hit.index, 0)
        got = {
            "vis": texels(corners, range(nc, nc + n_lights)),
            "shininess": per_tri["shininess"][idx],
            "colour": [col[idx] for col in per_tri["colour"]],
            "normal": _shading_normal(per_tri, idx, hit.u, hit.v),
        }
        return jax.lax.optimization_barrier(got)  # gathers apart from the arithmetic

    def spec(args):
        hit, corners, x, y, own = args

        def run(_):
            got = spec_inputs(hit, corners)
            if own is not None:
                flag, vis = own
                got["vis"] = [jnp.where(flag, v, t) for v, t in zip(vis, got["vis"])]
            d = direction(x, y)
            point = [eye[c] + hit.t * d[c] for c in range(3)]
            normal = got["normal"]
            if structure.any_two_sided:  # the back side of a two-sided surface faces the viewer
                idx = jnp.where(hit.valid, hit.index, 0)
                side = _side(data, world.normal[idx], idx, d)
                normal = [c * side for c in normal]
            factors = _specular_factors(
                structure, params, normal, d, point, got["shininess"], got["vis"]
            )
            colour = got["colour"]
            return [sum(f * colour[nc * li + c] for li, f in enumerate(factors)) for c in range(nc)]

        if not structure.specular_split:
            return run(None)
        shows = jnp.any(hit.valid & has_specular[jnp.where(hit.valid, hit.index, 0)])
        return jax.lax.cond(shows, run, lambda _: [jnp.zeros_like(x) for _ in range(nc)], None)

    pixel = structure.pixel_shadows
    if pixel:
        # Each light's diffuse colour (the texel colour's `C @ (Kd * I_l)`) in the
        # output channels (linear sRGB, a camera's raw RGB, or one per bin).
        diffuse = jnp.einsum("rc,mlc->mlr", data["xyz_to_rgb"], folded.diffuse)
        per_tri["diffuse"] = diffuse[m_t].reshape(-1, nc * n_lights).T  # (C L, T)
        edge_row = nc + 2 * n_lights

    def edge_flag(hit, corners):
        return hit.valid & (table[edge_row][corners[0][0]] > 0)

    def own_shadows(args):
        hit, corners, x, y, flag, rgb = args

        def run(_):
            return _own_shadows(
                structure, params, world, table, per_tri, hit, corners, direction(x, y), flag, rgb
            )

        def skip(_):
            return rgb, [jnp.ones_like(x) for _ in range(n_lights)]

        return jax.lax.cond(jnp.any(flag), run, skip, None)

    def combine(args):
        rgb, extra = args
        if extra is not None:
            rgb = [rgb[c] + extra[c] for c in range(len(rgb))]
        return tuple(c * exposure for c in rgb)

    def shade_block(pixel_xy):
        x, y = _to_plane(*pixel_xy, structure.width, structure.height, cam)
        k, size = x.shape
        runs = k * (size // _divisor_at_most(size, cull))

        def fine(a):  # (k, size) -> (runs, size * k // runs), rows still consecutive rays
            return a.reshape(runs, -1)

        def coarse(a):
            return a.reshape(k, size)

        x, y = fine(x), fine(y)
        box = (jnp.min(x, axis=1), jnp.max(x, axis=1), jnp.min(y, axis=1), jnp.max(y, axis=1))
        tests = raycast.pinhole_candidates(eye, basis, world.tri, *box)  # all runs at once

        def one(args):  # a run of rays, stage by stage, barriers between the stages
            x, y, order, count = args
            candidates = tests._replace(order=order, count=count)
            hit, corners = jax.lax.optimization_barrier(visible((x, y, candidates)))
            rgb = jax.lax.optimization_barrier(fetch(corners))
            flag = edge_flag(hit, corners) if pixel else None
            own = None
            if pixel and trace:
                rgb, vis = own_shadows((hit, corners, x, y, flag, rgb))
                own = (flag, vis)
            extra = None
            if specular:
                extra = jax.lax.optimization_barrier(spec((hit, corners, x, y, own)))
            return combine((rgb, extra)), hit, flag

        # Under `jax.grad` each run is recomputed in the reverse pass instead of
        # keeping its intermediates for every run (`jax.checkpoint`; the
        # forward computation is unchanged).
        rgb, hit, flag = jax.lax.map(jax.checkpoint(one), (x, y, tests.order, tests.count))
        hit, flag = jax.tree_util.tree_map(coarse, (hit, flag))
        return tuple(coarse(c) for c in rgb), hit, flag

    return shade_block


def _own_shadows(structure, params, world, table, per_tri, hit, corners, d, flag, rgb):
    """Pixel shadows of a run of rays: the flagged rays' colour with their own
    visibility, and that visibility per light.

    From each ray's hit point, one shadow ray per light (`raycast.occluded`
    over every triangle, offset along the geometric normal to the light's
    side, as the lightmap pass offsets a texel's: see `lightmap.light_factors`;
    no triangle is glass in a pinhole pass). The texels' colour holds each
    light's `D_l * unshadowed_l * visibility_l`, interpolated; a flagged ray
    swaps that term for `D_l * interp(unshadowed_l) * own visibility_l`, so
    that the smooth part of the light (the cosine and falloff) stays the
    texels', and where the ray's own visibility equals all four taps' the
    colour is unchanged (to rounding).

    **Returns:** `(rgb, visibility)`: C (output channels) and L arrays like `x`'s.
    """
    from spectralgrad.passes.lightmap import light_directions

    n_lights, eps = structure.light_count, structure.ray_eps
    nc = len(rgb)  # output channels
    idx = jnp.where(hit.valid, hit.index, 0)
    eye = params["camera"]["position"]
    point = jnp.stack([eye[c] + hit.t * d[c] for c in range(3)], axis=-1)
    dirs, dist, _ = light_directions(structure, params, point)
    gn = world.normal[idx]
    side = jnp.sign(jnp.einsum("rc,rlc->rl", gn, dirs))
    flat, size = table.reshape(-1), table.shape[1]

    def tap(row, i):  # one gather from the flat table: no copy of the row
        return flat[row * size + i]

    vis, lit = [], []
    for li in range(n_lights):
        blocked = raycast.occluded(
            point + gn * (side[:, li, None] * eps),
            dirs[:, li],
            dist[:, li] - 2 * eps,
            world.tri,
            eps,
            skip=idx,
        )
        own = jnp.where(blocked, 0.0, 1.0).astype(rgb[0].dtype)
        free, shown = nc + n_lights + li, nc + li
        taps = [(w, tap(free, i), tap(shown, i)) for i, w in corners]
        unshadowed = sum(w * f for w, f, _ in taps)
        texels = sum(w * f * v for w, f, v in taps)
        vis.append(own)
        lit.append(own * unshadowed - texels)
    colour = [c[idx] for c in per_tri["diffuse"]]
    new = [rgb[c] + sum(colour[nc * li + c] * lit[li] for li in range(n_lights)) for c in range(nc)]
    return [jnp.where(flag, new[c], rgb[c]) for c in range(nc)], vis


def _shading_normal(per_tri, idx, u, v):
    """`world.shading_normal` from channel-major per-triangle tables."""
    flat = [per_tri["normal"][c][idx] for c in range(3)]
    if "vertex_normals" not in per_tri:
        return flat
    vn = per_tri["vertex_normals"]
    vertex = [[vn[3 * j + c][idx] for c in range(3)] for j in range(3)]
    return blend_normals(flat, vertex, per_tri["smooth"][idx], u, v)
