"""Tiles: the order in which the camera pass runs a grid of rays.

Rays run tile by tile (tiles row-major, rays row-major within a tile), so that
consecutive rays are neighbours in the image: a tile, or a chunk of tiles, is a
packet of rays with a narrow cone, which is what triangle culling needs (the
pinhole pass's `raycast.pinhole_candidates`, the general path's cluster culling
in `accel`). The lightmap pass has no tiles: its texels are already in an order
where neighbours lie on one triangle, and it runs them in plain chunks
(`raycast.chunked_map`).

`Tiling` holds the work sizes of the camera pass. Each value decides the
compiled program (not the image), so it is a static argument: the scene loader
never sets one, tests pass small ones to make several tiles or blocks run.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

__all__ = ["Tiling", "DEFAULT_TILING", "Tiles", "z_order"]


@dataclasses.dataclass(frozen=True)
class Tiling:
    """Work sizes of the camera pass (hashable; static under `jax.jit`).

    - `tile`: (wide, high) rays per tile of the pinhole pass, one loop iteration
      each, its triangles culled per tile. Runs of a few thousand rays keep a
      loop iteration's arrays in cache: the room's nearest hits took 3.3 ms in
      tiles of 64 x 64 rays against 7.8 ms in 5 chunks of 61,440, and its camera
      pass 32.6 against 48.1 ms (micro-benchmarks alternating the two,
      2026-12-12, on the 2-core Xeon).
    - `packet`: (wide, high) sub-pixels per tile of the general camera path
      (glass, cluster culling): one packet of neighbouring rays, as many as
      `accel.PACKET_SIZE` (512), the rays cluster culling tests together.
    - `chunks_per_block`: chunks per block of the pinhole pass: a block's
      intermediate arrays (about 35 per ray) stay bounded (a 1920 x 1080 x 4
      render: 7 blocks, 0.93 GB peak RSS instead of 1.7 GB in one), while a
      640 x 480 x 4 render stays one block (in three blocks its camera pass
      measured 2x slower; bench_render.py).
    - `sparse_block_rays`: rays per block of the sparse loop (`camera.shade_sparse`):
      each block is skipped under a `lax.cond` once the flagged pixels are used
      up. A block that runs costs about 0.4 ms on top of its rays (its loops'
      iterations), so blocks are large.
    - `cull_rays`: rays per culling run of the sparse loop (about: a divisor of
      the block's size).
    """

    tile: tuple[int, int] = (64, 32)
    packet: tuple[int, int] = (32, 16)
    chunks_per_block: int = 20
    sparse_block_rays: int = 16384
    cull_rays: int = 1024


DEFAULT_TILING = Tiling()


class Tiles:
    """A `w x h` grid of rays in tiles of at most `tile = (tw, th)`: tiles
    row-major, rays row-major within a tile. The grid is padded to whole tiles.

    With `even`, there are as many tiles as tiles of at most `tile` need, as
    even as that allows (a 36-row grid is two tiles of 18 rows, not 32 + 4 and
    28 rows of padding); without it, every tile is `tile`.
    """

    def __init__(self, w: int, h: int, tile: tuple[int, int], even: bool = True):
        tw, th = tile
        self.nx, self.ny = -(-w // tw), -(-h // th)
        if even:
            tw, th = -(-w // self.nx), -(-h // self.ny)
        self.w, self.h, self.tw, self.th = w, h, tw, th
        self.per = self.tw * self.th  # rays per tile
        self.count = self.nx * self.ny  # tiles
        self.n = self.count * self.per

    def col_row(self, r, clamp: bool = True):
        """Grid column and row of ray `r` (tile order), clamped into the grid:
        a padding ray repeats the nearest ray inside it (without `clamp`: where
        the padded grid puts it)."""
        tile, i = r // self.per, r % self.per
        col = (tile % self.nx) * self.tw + i % self.tw
        row = (tile // self.nx) * self.th + i // self.tw
        if not clamp:
            return col, row
        return jnp.minimum(col, self.w - 1), jnp.minimum(row, self.h - 1)

    def padded_col_row(self, dtype):
        """(n,) column and row of every ray (tile order) as `dtype`, padding rays
        past the grid's edge (where the padded grid puts them)."""
        sub_y = jnp.arange(self.ny * self.th, dtype=dtype).reshape(self.ny, 1, self.th, 1)
        sub_x = jnp.arange(self.nx * self.tw, dtype=dtype).reshape(1, self.nx, 1, self.tw)
        shape = (self.ny, self.nx, self.th, self.tw)
        return (
            jnp.broadcast_to(sub_x, shape).reshape(-1),
            jnp.broadcast_to(sub_y, shape).reshape(-1),
        )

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


def z_order(nx: int, ny: int) -> np.ndarray:
    """The tiles of an `nx x ny` grid (row-major numbers) in Z (Morton) order."""
    tx, ty = np.meshgrid(np.arange(nx), np.arange(ny))
    code = np.zeros(tx.shape, np.int64)
    for bit in range(max(nx, ny).bit_length()):
        code |= ((tx >> bit) & 1) << (2 * bit) | ((ty >> bit) & 1) << (2 * bit + 1)
    return np.argsort(code.reshape(-1), kind="stable").astype(np.int32)
