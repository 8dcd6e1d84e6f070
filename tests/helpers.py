"""Shared test helpers: small scenes and float64 finite differences."""

from __future__ import annotations

import copy
import dataclasses

import jax.numpy as jnp
import numpy as np

from spectralgrad.config.paths import set_by_path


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
    return scene.with_structure(st)


def central_difference(f, x, h):
    """Float64 central difference of a scalar f at array x along every element;
    `h` is one step, or one per element."""
    x = np.asarray(x, np.float64)
    h = np.broadcast_to(np.asarray(h, np.float64), x.shape)
    out = np.zeros_like(x)
    for i in np.ndindex(x.shape):
        e = np.zeros_like(x)
        e[i] = h[i]
        out[i] = (float(f(jnp.asarray(x + e))) - float(f(jnp.asarray(x - e)))) / (2 * h[i])
    return out


def floor_toml(
    *, width: int = 24, height: int = 16, bins: int = 12, lamp: str = "", floor: str = ""
) -> str:
    """A TOML scene: a grey 10 x 10 floor quad at y = 0 under a lamp at (0, 3, 0),
    seen from above. `lamp` and `floor` add lines to those tables (a key given
    again replaces the default: `floor='type = "cube"'`)."""
    floor_keys = {"type": '"quad"', "scale": "10.0"}
    for line in filter(None, floor.splitlines()):
        key, value = (s.strip() for s in line.split("=", 1))
        floor_keys[key] = value
    floor_lines = "".join(f"{k} = {v}\n" for k, v in floor_keys.items())
    lamp_lines = lamp.rstrip("\n") + "\n" if lamp else ""
    return f"""
[render]
width = {width}
height = {height}
texel_density = 2.0
[wavelengths]
bins = {bins}
[camera]
position = [0.0, 6.0, 0.1]
look_at = [0.0, 0.0, 0.0]
[lights.lamp]
position = [0.0, 3.0, 0.0]
intensity = 20.0
{lamp_lines}[materials.grey]
diffuse = 0.5
[objects.floor]
{floor_lines}material = "grey"
"""


def quiet_colour():
    """colour-science, imported without the warnings it gives at import."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", module=r"colour(\.|$)")
        import colour
    return colour
