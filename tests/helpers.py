"""Shared test helpers: small scenes and float64 finite differences."""

from __future__ import annotations

import copy
import dataclasses

import jax.numpy as jnp
import numpy as np

from spectralgrad.scene.load import Scene, set_by_path


def plane_scene(**over) -> dict:
    """A 20 x 20 floor quad at y = 0 under one point light, camera looking down."""
    cfg = {
        "wavelengths": {"bins": 16},
        "render": {"width": 32, "height": 32, "texel_density": 4.0, "precision": "float64"},
        "camera": {
            "position": [0.0, 8.0, 0.0],
            "look_at": [0.0, 0.0, 0.0],
            "up": [0.0, 0.0, -1.0],
            "fov": 60.0,
        },
        "lights": {
            "lamp": {
                "type": "point",
                "position": [1.0, 3.0, -0.5],
                "spectrum": 1.0,
                "intensity": 10.0,
            }
        },
        "materials": {"grey": {"diffuse": 0.5}},
        "objects": {"floor": {"type": "quad", "scale": 20.0, "material": "grey"}},
    }
    for key, value in over.items():
        cfg = set_by_path(cfg, key, value)
    return copy.deepcopy(cfg)


def sparse_camera(scene):
    """`scene` with the camera's sparse loops, as the loader gives an image of
    at least `SPARSE_CAMERA_FROM` pixels (`Structure.sparse_camera`)."""
    st = dataclasses.replace(scene.structure, sparse_camera=scene.structure.pinhole_camera)
    return Scene(st, scene.data, scene.params, scene.config, scene.base_dir, scene.surface_names)


def central_difference(f, x, h):
    """Float64 central difference of a scalar f at array x along every element."""
    x = np.asarray(x, np.float64)
    out = np.zeros_like(x)
    for i in np.ndindex(x.shape):
        e = np.zeros_like(x)
        e[i] = h
        out[i] = (float(f(jnp.asarray(x + e))) - float(f(jnp.asarray(x - e)))) / (2 * h)
    return out
