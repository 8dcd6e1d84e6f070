"""A loaded scene as plain data for another renderer: camera, and triangles in PLY files."""

from __future__ import annotations

import pathlib

import numpy as np

__all__ = ["camera", "material_triangles", "write_ply", "read_ply", "write_meshes"]


def camera(scene) -> dict:
    """The pinhole camera: position, look_at, up (float lists) and the vertical fov in degrees."""
    cam = scene.params["camera"]
    return {k: np.asarray(cam[k], np.float64).tolist() for k in ("position", "look_at", "up")} | {
        "fov": float(cam["fov"])
    }


def material_triangles(scene) -> dict[str, np.ndarray]:
    """World-space triangles of each material, float64 (T, 3, 3), normals to the lit side."""
    from spectralgrad.geometry.world import build_world

    world = build_world(scene.structure, scene.data, scene.params)
    tri = np.asarray(world.tri, np.float64)
    mat = np.asarray(scene.data["tri_material"])
    return {
        name: tri[mat == i]
        for i, name in enumerate(scene.structure.material_names)
        if np.any(mat == i)
    }


def write_ply(path, tris) -> None:
    """Write triangles as a binary PLY file: 3 unshared float32 vertices per face.

    The vertex order of each face is kept, so the winding (and the side a peer
    treats as the front of a one-sided BSDF) is spectralgrad's.
    """
    tris = np.ascontiguousarray(np.asarray(tris, "<f4").reshape(-1, 3, 3))
    n = len(tris)
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {3 * n}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {n}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    faces = np.zeros(n, dtype=[("count", "u1"), ("index", "<i4", (3,))])
    faces["count"] = 3
    faces["index"] = np.arange(3 * n, dtype="<i4").reshape(n, 3)
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(tris.tobytes())
        f.write(faces.tobytes())


def read_ply(path) -> np.ndarray:
    """Read back a file from `write_ply`: (T, 3, 3) float32 triangles."""
    data = pathlib.Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").split("\n")
    counts = {w[1]: int(w[2]) for w in (line.split() for line in header) if w[:1] == ["element"]}
    nv, nf = counts["vertex"], counts["face"]
    verts = np.frombuffer(data, "<f4", 3 * nv, end).reshape(nv, 3)
    faces = np.frombuffer(data, [("count", "u1"), ("index", "<i4", (3,))], nf, end + 12 * nv)
    if np.any(faces["count"] != 3):
        raise ValueError("only triangles")
    return verts[faces["index"]]


def write_meshes(scene, folder) -> dict[str, str]:
    """One PLY file per material with triangles, `folder/<material>.ply` (folder created).

    **Returns:**

    Material name -> the path written, as a string, in material order.
    """
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name, tris in material_triangles(scene).items():
        paths[name] = folder / f"{name}.ply"
        write_ply(paths[name], tris)
    return {name: str(path) for name, path in paths.items()}
