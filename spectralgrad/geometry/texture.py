"""Per-triangle texel grids: their layout in one flat texel array and bilinear lookups.

A triangle `(a, b, c)` owns a grid over its parallelogram `a + s (b - a) + t (c - a)`;
`canonical_vertex_order` picks the corner order that covers it most tightly, and
`surface_ids` names the flat surfaces that several triangles make.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from spectralgrad.geometry.transforms import as_float

__all__ = [
    "TexelBudgetError",
    "TextureLayout",
    "canonical_vertex_order",
    "surface_ids",
    "texel_coordinates",
    "texel_corners",
    "texture_layout",
]


@dataclass(frozen=True, eq=False)
class TextureLayout:
    """Per-triangle texel grids packed into one flat texel array.

    Triangle `i` owns a `res_s[i] × res_t[i]` grid over its parallelogram
    `a + s (b - a) + t (c - a)`, `s, t ∈ [0, 1]`; texel `(si, tj)` has its centre at
    `((si + 0.5) / res_s, (tj + 0.5) / res_t)` and flat index
    `offset[i] + tj * res_s[i] + si`. Texels with `s + t > 1` lie outside the triangle;
    they are kept so that bilinear lookups near the long edge have neighbours.

    **Arguments:**

    - `res_s`, `res_t`: `(T,)` int32 texels along `b - a` and along `c - a`.
    - `offset`: `(T,)` int32 flat index of each triangle's first texel.
    - `texel_tri`: `(X,)` int32 triangle of each texel.
    - `texel_s`, `texel_t`: `(X,)` float64 texel centre coordinates.
    """

    res_s: np.ndarray
    res_t: np.ndarray
    offset: np.ndarray
    texel_tri: np.ndarray
    texel_s: np.ndarray
    texel_t: np.ndarray

    @property
    def count(self) -> int:
        """The number of texels, `X`."""
        return len(self.texel_tri)

    def lookup_arrays(self) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
        """`(res_s, res_t, offset)` as JAX arrays, for `texel_coordinates`."""
        return jnp.asarray(self.res_s), jnp.asarray(self.res_t), jnp.asarray(self.offset)


def surface_ids(tris: np.ndarray, group: np.ndarray) -> np.ndarray:
    """(T,) int32: one id per flat surface made of several triangles.

    Triangles get the same id when they share an edge (both vertices equal),
    face the same way in one plane and have the same `group` (e.g. object and material): the
    two halves of a quad, a wall of the room. The camera's adaptive
    supersampling treats the seam between them as no edge. `tris`, (T, 3, 3),
    are in one frame per group (an object's local vertices), so the ids hold
    for any placement of the object.
    """
    tris = np.asarray(tris, np.float64)
    t = len(tris)
    parent = np.arange(t)

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    normal = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    length = np.linalg.norm(normal, axis=-1)
    ok = length > 0
    unit = np.where(ok[:, None], normal / np.where(ok, length, 1)[:, None], 0)
    edges = {}
    for i in np.flatnonzero(ok):
        for a, b in ((0, 1), (1, 2), (2, 0)):
            key = tuple(sorted((tuple(tris[i, a]), tuple(tris[i, b])))) + (int(group[i]),)
            edges.setdefault(key, []).append(i)
    for members in edges.values():
        for i in members[1:]:
            j = members[0]
            # Sharing an edge, they are coplanar iff their normals agree.
            if float(unit[i] @ unit[j]) > 1 - 1e-9:
                parent[root(i)] = root(j)
    ids = np.asarray([root(i) for i in range(t)])
    return np.unique(ids, return_inverse=True)[1].astype(np.int32)


def canonical_vertex_order(tri: np.ndarray) -> np.ndarray:
    """Cyclically rotate each triangle so that `a` is opposite its longest edge.

    Rotation keeps the winding. Then `b - a` and `c - a` are the two shorter edges and
    the parallelogram they span covers the triangle most tightly. Ties go to the
    earliest vertex.

    **Arguments:**

    - `tri`: `(T, 3, 3)` triangle corners.

    **Returns:**

    `(T, 3)` indices into each triangle's corners: `tri[i, order[i]]` is reordered.
    """
    tri = np.asarray(tri, dtype=np.float64)
    opposite = np.stack(
        [np.linalg.norm(tri[:, (k + 2) % 3] - tri[:, (k + 1) % 3], axis=-1) for k in range(3)],
        axis=-1,
    )
    first = np.argmax(opposite, axis=-1)
    return ((first[:, None] + np.arange(3)) % 3).astype(np.int32)


def texture_layout(
    tri_world: np.ndarray,
    density: float | np.ndarray,
    max_res: int | np.ndarray = 512,
    max_texels: int | None = None,
) -> TextureLayout:
    """Allocate a texel grid for every triangle, sized by its world edge lengths.

    `res_s = clip(ceil(|b - a| * density), 2, max_res)`, likewise `res_t` along
    `c - a`; zero-area triangles get 2 × 2. The corner order is taken as given, so
    reorder with `canonical_vertex_order` first.

    **Arguments:**

    - `tri_world`: `(T, 3, 3)` world-space triangle corners.
    - `density`: texels per world unit, positive and finite: one number for every
      triangle, or a `(T,)` array of one per triangle.
    - `max_res`: the most texels along one edge, an integer of at least 2: one for
      every triangle, or a `(T,)` array.
    - `max_texels`: when given, a layout of more texels raises `TexelBudgetError`
      before its per-texel arrays are allocated.

    **Returns:**

    The `TextureLayout`.
    """
    tri, density, max_res = _layout_arguments(tri_world, density, max_res)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    len1, len2 = np.linalg.norm(e1, axis=-1), np.linalg.norm(e2, axis=-1)
    res_s = np.clip(np.ceil(len1 * density), 2, max_res).astype(np.int32)
    res_t = np.clip(np.ceil(len2 * density), 2, max_res).astype(np.int32)
    flat = np.linalg.norm(np.cross(e1, e2), axis=-1) <= 1e-12 * np.maximum(len1, len2) ** 2
    res_s[flat] = res_t[flat] = 2
    counts = res_s.astype(np.int64) * res_t
    ends = np.cumsum(counts)
    if max_texels is not None and len(ends) and ends[-1] > max_texels:
        raise TexelBudgetError(int(ends[-1]))
    if len(ends) and ends[-1] > np.iinfo(np.int32).max:
        raise ValueError(f"texture layout needs {ends[-1]} texels, more than int32 can index")
    offset = (ends - counts).astype(np.int32)
    texel_tri = np.repeat(np.arange(len(tri), dtype=np.int32), counts)
    local = np.arange(int(ends[-1]) if len(ends) else 0) - offset[texel_tri]
    rs, rt = res_s[texel_tri], res_t[texel_tri]
    texel_s = (local % rs + 0.5) / rs
    texel_t = (local // rs + 0.5) / rt
    return TextureLayout(res_s, res_t, offset, texel_tri, texel_s, texel_t)


def _layout_arguments(tri_world, density, max_res) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`texture_layout`'s arguments checked, as float64 `(T, 3, 3)`, `(T,)` and `(T,)`."""
    tri = np.asarray(tri_world, dtype=np.float64)
    if tri.ndim != 3 or tri.shape[1:] != (3, 3):
        raise ValueError(f"triangles must have shape (T, 3, 3), got {tri.shape}")
    if not np.isfinite(tri).all():
        raise ValueError("triangles must be finite")
    density = _per_triangle(density, len(tri), "texel density")
    bad = ~(np.isfinite(density) & (density > 0))
    if bad.any():
        raise ValueError(f"texel density must be positive and finite, got {density[bad][0]:g}")
    max_res = _per_triangle(max_res, len(tri), "max_res")
    top = np.iinfo(np.int32).max
    bad = ~(np.isfinite(max_res) & (max_res == np.round(max_res)) & (max_res >= 2))
    bad |= max_res > top
    if bad.any():
        raise ValueError(f"max_res must be an integer from 2 to {top}, got {max_res[bad][0]:g}")
    return tri, density, max_res


class TexelBudgetError(ValueError):
    """A texture layout would hold more texels than `max_texels` (`.count` of them)."""

    def __init__(self, count: int):
        self.count = count
        super().__init__(f"texture layout needs {count} texels")


def _per_triangle(value, count: int, name: str) -> np.ndarray:
    """A scalar or `(T,)` argument of `texture_layout` as a `(T,)` float64 array."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number or an array of numbers, got {value!r}") from None
    if arr.ndim == 0:
        return np.full(count, float(arr))
    if arr.shape != (count,):
        raise ValueError(f"{name} must be a number or have shape ({count},), got {arr.shape}")
    return arr


def texel_corners(layout_arrays, tri_index, s, t):
    """`texel_coordinates` unstacked: the corner `(i, j)`, the row length and the fractions.

    **Returns:**

    `(row0, res_s, fu, fv)`: the flat index of corner `(i, j)` (the others are
    `row0 + 1`, `row0 + res_s`, `row0 + res_s + 1`), the triangle's texels per
    row, and the bilinear fractions along `s` and `t`.
    """
    res_s, res_t, offset = (jnp.asarray(a) for a in layout_arrays)
    s, t = as_float(s), as_float(t)
    dtype = jnp.result_type(s, t)
    s, t = jnp.broadcast_arrays(s.astype(dtype), t.astype(dtype))
    rs, rt = res_s[tri_index].astype(jnp.int32), res_t[tri_index].astype(jnp.int32)
    base = offset[tri_index].astype(jnp.int32)

    def axis(x, res):
        x = jnp.where(jnp.isfinite(x), x, 0)  # e.g. a missed ray's coordinates
        size = res.astype(dtype)
        u = jnp.clip(x * size - 0.5, 0, size - 1)
        i = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, res - 2)
        return i, u - i.astype(dtype)

    i, fu = axis(s, rs)
    j, fv = axis(t, rt)
    return base + j * rs + i, rs, fu, fv


def texel_coordinates(layout_arrays, tri_index, s, t) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The four texels and bilinear weights for a point of a triangle.

    Texel centres sit at `(i + 0.5) / res`; coordinates are clamped to the span of the
    centres, so points near an edge use the nearest texels; non-finite coordinates
    read as 0. Weights sum to one and are differentiable in `s` and `t` (with zero
    gradient where clamped).

    **Arguments:**

    - `layout_arrays`: `(res_s, res_t, offset)` as from `TextureLayout.lookup_arrays`.
    - `tri_index`: `(...)` int triangle indices.
    - `s`, `t`: `(...)` coordinates along `b - a` and `c - a`.

    **Returns:**

    `(indices, weights)`, each `(..., 4)`: int32 flat texel indices for the corners
    `(i, j)`, `(i + 1, j)`, `(i, j + 1)`, `(i + 1, j + 1)`, and weights in the dtype of
    `s` and `t`.
    """
    row0, rs, fu, fv = texel_corners(layout_arrays, tri_index, s, t)
    row1 = row0 + rs
    indices = jnp.stack([row0, row0 + 1, row1, row1 + 1], axis=-1)
    weights = jnp.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], axis=-1)
    return indices, weights
