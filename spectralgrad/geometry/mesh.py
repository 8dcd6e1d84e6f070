"""Triangle meshes: the built-in primitives and meshes read from files.

Conventions: a right-handed world with y up. A triangle `(a, b, c)` is wound so that
its geometric normal `normalise((b - a) × (c - a))` points to the side that is lit and
seen: outward for solids, inward for the room (which is seen from inside).

Meshes are built in numpy at load time, in local coordinates; `transforms` places
them in the world at render time.
"""

from __future__ import annotations

import math
import pathlib
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from spectralgrad.errors import ConfigError, suggest

__all__ = [
    "MESH_FORMATS",
    "PRIMITIVES",
    "Mesh",
    "is_closed",
    "is_closed_solid",
    "load_mesh",
    "primitive",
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


def _merged_faces(mesh: Mesh) -> np.ndarray:
    """(F, 3) faces over vertices merged by position (to 1e-9)."""
    _, ids = np.unique(np.round(mesh.vertices, 9), axis=0, return_inverse=True)
    return np.asarray(ids).reshape(-1)[mesh.faces]


def is_closed(mesh: Mesh) -> bool:
    """Whether every edge of `mesh` (vertices compared by position) borders exactly
    two triangles: a closed solid, whose inside no camera outside it sees."""
    f = _merged_faces(mesh)
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool(len(counts)) and bool(np.all(counts == 2))


def is_closed_solid(mesh: Mesh) -> bool:
    """Whether `mesh` is closed and consistently wound: every directed edge
    (vertices compared by position) is met exactly once by its reverse, so that
    its faces' normals all point out of it or all into it. A shadow ray from a
    light outside such a solid meets first a face that faces the light
    (`raycast.shadow_candidates`)."""
    f = _merged_faces(mesh)
    if len(f) == 0 or np.any((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])):
        return False
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    forward, counts = np.unique(directed, axis=0, return_counts=True)
    if np.any(counts != 1):
        return False
    reverse = np.unique(directed[:, ::-1], axis=0)
    return len(reverse) == len(forward) and bool(np.all(reverse == forward))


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
    return _join_pieces(_read_pieces(file, suffix, origin), file, origin)


def _read_pieces(file: str, suffix: str, origin: str) -> list:
    """The file's triangle geometries: `(node name, trimesh.Trimesh, (4, 4) transform)`."""
    import trimesh  # deferred: importing trimesh is slow and only loading needs it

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
    return pieces


def _join_pieces(pieces: list, file: str, origin: str) -> Mesh:
    """Place each piece by its node transform, merge its vertices, and join them."""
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
