"""Triangle meshes, rigid transforms and per-triangle texel grids.

Conventions: a right-handed world with y up. A triangle `(a, b, c)` is wound so that
its geometric normal `normalise((b - a) × (c - a))` points to the side that is lit and
seen: outward for solids, inward for the room (which is seen from inside).

Meshes are built in numpy at load time, in local coordinates. Placement (position,
scale, rotation) is applied in JAX at render time, because it is a fittable parameter.
Every JAX function here returns the floating dtype of its main input (`float32` stays
`float32` when x64 is enabled); other arguments are cast to that dtype.
"""

from __future__ import annotations

import math
import pathlib
from collections.abc import Mapping
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np
from jax import dtypes

from spectralgrad.errors import ConfigError, suggest

__all__ = [
    "MESH_FORMATS",
    "PRIMITIVES",
    "Mesh",
    "TextureLayout",
    "canonical_vertex_order",
    "face_areas",
    "face_normals",
    "load_mesh",
    "primitive",
    "rotation_matrix",
    "surface_ids",
    "texel_coordinates",
    "texel_corners",
    "texture_layout",
    "transform",
    "transform_normals",
    "validate_scale",
]

PRIMITIVES = ("room", "cube", "tetrahedron", "prism", "quad")
MESH_FORMATS = (".obj", ".ply", ".stl", ".glb")

_OPTIONS = {"room": (), "cube": (), "tetrahedron": (), "prism": ("apex_angle",), "quad": ()}

# The sides of the unit box, in face-group order: (axis, sign, room label).
_BOX_SIDES = (
    (1, -1, "floor"),
    (1, 1, "ceiling"),
    (0, -1, "left"),
    (0, 1, "right"),
    (2, -1, "back"),
    (2, 1, "front"),
)


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh in local coordinates.

    Faces are wound so that `(b - a) × (c - a)` points to the lit side. Primitives
    with hard edges do not share vertices between faces of different normal, so
    their smooth shading equals flat shading.

    **Arguments:**

    - `vertices`: `(V, 3)` float64 positions.
    - `faces`: `(F, 3)` int32 vertex indices.
    - `vertex_normals`: `(V, 3)` float64 unit normals for smooth shading: the
        area-weighted mean of the adjacent face normals for primitives; for loaded
        files, the file's own normals where it has them, else trimesh's
        (angle-weighted) ones.
    - `face_groups`: one label per face, naming the surface in ray traces.
    """

    vertices: np.ndarray
    faces: np.ndarray
    vertex_normals: np.ndarray
    face_groups: tuple[str, ...]

    @property
    def triangles(self) -> np.ndarray:
        """The `(F, 3, 3)` corner positions of every face."""
        return self.vertices[self.faces]


def _unit_rows(v: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, norm, out=np.zeros_like(v), where=norm > 0)


def _area_weighted_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    tri = vertices[faces]
    # The cross product's length is twice the area, so summing it weights by area.
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    acc = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(acc, faces[:, k], cross)
    return _unit_rows(acc)


def _mesh(polygons: list[np.ndarray], groups: list[str]) -> Mesh:
    """Fan-triangulate flat convex polygons (corners wound towards the lit side)."""
    vertices, faces, labels, start = [], [], [], 0
    for corners, group in zip(polygons, groups, strict=True):
        vertices.append(corners)
        for k in range(1, len(corners) - 1):
            faces.append((start, start + k, start + k + 1))
            labels.append(group)
        start += len(corners)
    v = np.concatenate(vertices).astype(np.float64)
    f = np.asarray(faces, dtype=np.int32)
    return Mesh(v, f, _area_weighted_normals(v, f), tuple(labels))


def _outward(corners: np.ndarray) -> np.ndarray:
    """Order a convex solid's flat face so that it faces away from the origin."""
    normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
    return corners if normal @ corners.mean(axis=0) > 0 else corners[::-1]


def _box_side(axis: int, sign: int) -> np.ndarray:
    """The unit box's side at `sign * 0.5` along `axis`, wound to face outward."""
    u, v = np.eye(3)[(axis + 1) % 3], np.eye(3)[(axis + 2) % 3]  # u × v = e_axis
    if sign < 0:
        u, v = v, u
    centre = 0.5 * sign * np.eye(3)[axis]
    return centre + 0.5 * np.stack([-u - v, u - v, u + v, v - u])


def _box(inward: bool) -> Mesh:
    sides = [_box_side(axis, sign) for axis, sign, _ in _BOX_SIDES]
    if inward:
        return _mesh([s[::-1] for s in sides], [label for *_, label in _BOX_SIDES])
    return _mesh(sides, [f"face{k}" for k in range(len(sides))])


def _tetrahedron() -> Mesh:
    height = math.sqrt(2.0 / 3.0)
    radius = 1.0 / math.sqrt(3.0)
    angles = np.deg2rad([90.0, 210.0, 330.0])
    base = np.stack(
        [radius * np.cos(angles), np.full(3, -height / 4), radius * np.sin(angles)], axis=1
    )
    apex = np.array([0.0, 0.75 * height, 0.0])
    corners = [base, *[np.stack([base[k], base[(k + 1) % 3], apex]) for k in range(3)]]
    return _mesh([_outward(c) for c in corners], [f"face{k}" for k in range(4)])


def _prism(apex_angle: float) -> Mesh:
    half = math.radians(apex_angle) / 2.0
    width, height = math.sin(half), math.cos(half)
    # Cross-section: base corners left, right and the apex, centroid at the origin.
    xy = np.array([[-width, -height / 3], [width, -height / 3], [0.0, 2 * height / 3]])
    back = np.column_stack([xy, np.full(3, -0.5)])
    front = np.column_stack([xy, np.full(3, 0.5)])

    def side(i: int, j: int) -> np.ndarray:
        return _outward(np.stack([back[i], back[j], front[j], front[i]]))

    polygons = [side(0, 1), side(2, 0), side(1, 2), _outward(front), _outward(back)]
    return _mesh(polygons, ["base", "left_face", "right_face", "cap_front", "cap_back"])


def _apex_angle(value: object, where: str) -> float:
    key = f"{where}.apex_angle"
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(key, "apex angle must be a number of degrees", value)
    if not 0.0 < value < 180.0:
        raise ConfigError(key, "apex angle must lie strictly between 0 and 180 degrees", value)
    return float(value)


def primitive(kind: str, options: Mapping[str, object], where: str) -> Mesh:
    """Build one of the built-in meshes, centred on the origin.

    `room` and `cube` are the box `[-0.5, 0.5]³` (the room wound inward, with groups
    `floor`, `ceiling`, `left`, `right`, `back`, `front` at y-, y+, x-, x+, z-, z+; the
    cube outward, with `face0`..`face5` in that order). `tetrahedron` is regular with
    edge 1, its centroid at the origin and one face horizontal at the bottom. `prism`
    is extruded along z over `[-0.5, 0.5]`; its cross-section is an isosceles triangle
    with equal sides 1 meeting at the top at `apex_angle` degrees (default 60), its
    centroid at the origin. `quad` is the unit square in the xz-plane facing +y.

    **Arguments:**

    - `kind`: one of `PRIMITIVES`.
    - `options`: the options for that kind (only `prism` has one, `apex_angle`).
    - `where`: the config key of the object, for errors.

    **Returns:**

    The `Mesh`. Raises `ConfigError` for an unknown kind or option, or a bad value.
    """
    if kind not in _OPTIONS:
        raise ConfigError(
            f"{where}.type", "unknown primitive" + suggest(str(kind), PRIMITIVES), kind
        )
    options = dict(options or {})
    for key in options:
        if key not in _OPTIONS[kind]:
            known = _OPTIONS[kind]
            hint = suggest(str(key), known) or (
                f"; '{kind}' takes {', '.join(known)}" if known else f"; '{kind}' takes none"
            )
            raise ConfigError(f"{where}.{key}", "unknown option" + hint, options[key])
    if kind == "room":
        return _box(inward=True)
    if kind == "cube":
        return _box(inward=False)
    if kind == "tetrahedron":
        return _tetrahedron()
    if kind == "prism":
        return _prism(_apex_angle(options.get("apex_angle", 60.0), where))
    return _mesh([_box_side(1, 1) * [1.0, 0.0, 1.0]], ["face0"])


def is_closed(mesh: Mesh) -> bool:
    """Whether every edge of `mesh` (vertices compared by position) borders exactly
    two triangles: a closed solid, whose inside no camera outside it sees."""
    _, ids = np.unique(np.round(mesh.vertices, 9), axis=0, return_inverse=True)
    f = np.asarray(ids).reshape(-1)[mesh.faces]
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool(len(counts)) and bool(np.all(counts == 2))


def load_mesh(path: pathlib.Path, where: str) -> Mesh:
    """Load a triangle mesh from an OBJ, PLY, STL or GLB file.

    A file holding several geometries (a GLB scene) is flattened into one mesh with
    its node transforms applied, and its faces are grouped by node name. A single
    geometry's faces (trimesh reads an OBJ's objects as one) are labelled `face0`,
    `face1`, ... Duplicate vertices are merged unless their file normals differ, so
    shared vertices shade smoothly, also across hard edges.

    **Arguments:**

    - `path`: the mesh file.
    - `where`: the config key that named the file, for errors.

    **Returns:**

    The `Mesh`. Raises `ConfigError` (its `where` the file path) for a missing,
    unreadable or unsupported file, one without triangles, or non-finite vertices.
    """
    import trimesh  # deferred: importing trimesh is slow and only loading needs it

    path = pathlib.Path(path)
    file = str(path)
    origin = f" (set by {where})" if where else ""
    suffix = path.suffix.lower()
    if suffix not in MESH_FORMATS:
        raise ConfigError(
            file, f"unsupported mesh format; use one of {', '.join(MESH_FORMATS)}{origin}", suffix
        )
    if not path.is_file():
        raise ConfigError(file, f"mesh file not found{origin}")
    try:
        scene = trimesh.load_scene(file, file_type=suffix[1:], process=False)
        pieces = []
        for node in scene.graph.nodes_geometry:
            matrix, name = scene.graph[node]
            geometry = scene.geometry[name]
            if isinstance(geometry, trimesh.Trimesh) and len(geometry.faces):
                pieces.append((str(node), geometry.copy(), np.asarray(matrix, dtype=float)))
    except Exception as error:  # trimesh raises anything from KeyError to struct.error
        # Undecodable text ends in trimesh asking for an optional decoding package.
        text = isinstance(error, UnicodeError | ImportError)
        reason = "its contents are not valid text" if text else str(error) or type(error).__name__
        raise ConfigError(
            file, f"cannot read {suffix[1:].upper()} file{origin}: {reason}"
        ) from None
    if not pieces:
        raise ConfigError(file, f"mesh file contains no triangles{origin}")

    vertices, faces, normals, groups, start = [], [], [], [], 0
    for node, piece, matrix in pieces:
        if not np.isfinite(piece.vertices).all():
            raise ConfigError(file, f"mesh has non-finite vertex coordinates{origin}")
        if piece.faces.min() < 0 or piece.faces.max() >= len(piece.vertices):
            raise ConfigError(file, f"mesh has faces indexing missing vertices{origin}")
        piece.apply_transform(matrix)
        piece.merge_vertices()
        if not np.isfinite(piece.vertices).all():
            raise ConfigError(file, f"mesh has non-finite node transforms{origin}")
        vertices.append(piece.vertices)
        faces.append(piece.faces + start)
        normals.append(piece.vertex_normals)
        groups.extend([node] * len(piece.faces))
        start += len(piece.vertices)
    v = np.concatenate(vertices).astype(np.float64)
    f = np.concatenate(faces).astype(np.int32)
    n = _unit_rows(np.nan_to_num(np.concatenate(normals).astype(np.float64)))
    missing = np.linalg.norm(n, axis=1) == 0
    if missing.any():
        n[missing] = _area_weighted_normals(v, f)[missing]
    if len(pieces) == 1:
        groups = [f"face{k}" for k in range(len(f))]
    return Mesh(v, f, n, tuple(groups))


def validate_scale(value: object, where: str) -> np.ndarray:
    """Check a configured scale: one positive number or three.

    A negative (or zero) component would turn the surface inside out: the winding,
    hence the lit side, flips. So scales must be strictly positive.

    **Arguments:**

    - `value`: a number or a sequence of three numbers.
    - `where`: the config key, for errors.

    **Returns:**

    The scale as a `(3,)` float64 array. Raises `ConfigError` otherwise.
    """
    try:
        if isinstance(value, bool | str) or (
            isinstance(value, list | tuple) and any(isinstance(x, bool | str) for x in value)
        ):
            raise TypeError
        scale = np.broadcast_to(np.asarray(value, dtype=np.float64), (3,)).copy()
    except (TypeError, ValueError):
        raise ConfigError(
            where, "scale must be a number or a list of three numbers", value
        ) from None
    if not (np.isfinite(scale).all() and (scale > 0).all()):
        raise ConfigError(where, "scale must be finite and positive", value)
    return scale


def _float(x) -> jnp.ndarray:
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(dtypes.canonicalize_dtype(float))
    return x


def _normalise(v: jnp.ndarray) -> jnp.ndarray:
    """Unit vectors along the last axis; zero (with zero gradient) for zero vectors."""
    sq = jnp.sum(v * v, axis=-1, keepdims=True)
    ok = sq > jnp.finfo(v.dtype).tiny
    return jnp.where(ok, v * jnp.reciprocal(jnp.sqrt(jnp.where(ok, sq, 1))), 0)


def rotation_matrix(angles_deg) -> jnp.ndarray:
    """Rotation matrix from Euler angles in degrees about the fixed x, y and z axes.

    The rotation about x is applied first, then y, then z: `R = Rz @ Ry @ Rx` (scipy's
    extrinsic `"xyz"`). Differentiable everywhere.

    **Arguments:**

    - `angles_deg`: `(..., 3)` angles about x, y and z in degrees.

    **Returns:**

    The `(..., 3, 3)` rotation matrices, in the dtype of `angles_deg`.
    """
    angles = jnp.deg2rad(_float(angles_deg))
    c, s = jnp.cos(angles), jnp.sin(angles)
    one, zero = jnp.ones_like(c[..., 0]), jnp.zeros_like(c[..., 0])

    def matrix(*rows):
        return jnp.stack([jnp.stack(row, axis=-1) for row in rows], axis=-2)

    rx = matrix((one, zero, zero), (zero, c[..., 0], -s[..., 0]), (zero, s[..., 0], c[..., 0]))
    ry = matrix((c[..., 1], zero, s[..., 1]), (zero, one, zero), (-s[..., 1], zero, c[..., 1]))
    rz = matrix((c[..., 2], -s[..., 2], zero), (s[..., 2], c[..., 2], zero), (zero, zero, one))
    return rz @ ry @ rx


def transform(vertices, position, scale, rotation_deg) -> jnp.ndarray:
    """Place local points in the world: `R @ (scale * v) + position`.

    **Arguments:**

    - `vertices`: `(..., 3)` local positions.
    - `position`: `(3,)` translation.
    - `scale`: a scalar or a `(3,)` per-axis scale (see `validate_scale`).
    - `rotation_deg`: `(3,)` Euler angles in degrees, as for `rotation_matrix`.

    **Returns:**

    The `(..., 3)` world positions, in the dtype of `vertices`.
    """
    v = _float(vertices)
    r = rotation_matrix(jnp.asarray(rotation_deg, dtype=v.dtype))
    scaled = v * jnp.asarray(scale, dtype=v.dtype)
    return scaled @ r.T + jnp.asarray(position, dtype=v.dtype)


def transform_normals(normals, scale, rotation_deg) -> jnp.ndarray:
    """Carry shading normals through `transform`, renormalised.

    Uses the cofactor matrix `R @ diag(sy sz, sx sz, sx sy)`, the inverse transpose
    times the determinant: it keeps normals perpendicular to transformed surfaces
    under non-uniform scale, stays finite when a scale is zero, and transforms
    normals exactly as the cross product of transformed edges does, so shading and
    geometric normals always agree. Under a negative scale both flip with the winding
    (the surface turns inside out), which is why `validate_scale` forbids it. Zero
    results give zero vectors with zero gradient, never NaN.

    **Arguments:**

    - `normals`: `(..., 3)` local normals.
    - `scale`: a scalar or a `(3,)` per-axis scale.
    - `rotation_deg`: `(3,)` Euler angles in degrees.

    **Returns:**

    The `(..., 3)` unit world normals, in the dtype of `normals`.
    """
    n = _float(normals)
    s = jnp.broadcast_to(jnp.asarray(scale, dtype=n.dtype), (3,))
    cofactor = jnp.stack([s[1] * s[2], s[0] * s[2], s[0] * s[1]])
    r = rotation_matrix(jnp.asarray(rotation_deg, dtype=n.dtype))
    return _normalise((n * cofactor) @ r.T)


def _cross(tri: jnp.ndarray) -> jnp.ndarray:
    tri = _float(tri)
    return jnp.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :])


def face_normals(tri) -> jnp.ndarray:
    """Unit geometric normals `normalise((b - a) × (c - a))`.

    **Arguments:**

    - `tri`: `(..., 3, 3)` triangle corners `a`, `b`, `c`.

    **Returns:**

    The `(..., 3)` normals; zero vectors, with zero gradient, for zero-area triangles.
    """
    return _normalise(_cross(tri))


def face_areas(tri) -> jnp.ndarray:
    """Triangle areas, with a finite (zero) gradient at zero area.

    **Arguments:**

    - `tri`: `(..., 3, 3)` triangle corners.

    **Returns:**

    The `(...)` areas.
    """
    cross = _cross(tri)
    sq = jnp.sum(cross * cross, axis=-1)
    ok = sq > 0
    return jnp.where(ok, 0.5 * jnp.sqrt(jnp.where(ok, sq, 1)), 0)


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
    s, t = _float(s), _float(t)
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
