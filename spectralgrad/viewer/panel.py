"""The viewer's parameter panel, built from the scene's parameters and the schema.

Every leaf of `scene.params` gets a control, except those the panel leaves to
others (`OWNED_ELSEWHERE`): the camera's pose and fov (the browser's camera),
tabulated spectra (`*.values`, shown in the plots) and objects' scale (it sets
the number of texels, which is static). A vector gets one slider per component.
Ranges come from the schema's bounds (`spectralgrad/config/schema.py`); where the
schema gives none, from the value: an angle spans -180 to 180 degrees, a
position the scene's extent around it, any other value up to four times it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import numpy as np

from spectralgrad.config import schema
from spectralgrad.optics.dielectric import GLASSES

__all__ = ["Control", "controls", "OWNED_ELSEWHERE", "field_of", "GLASS_CHOICES"]

OWNED_ELSEWHERE = (
    "camera.position",
    "camera.look_at",
    "camera.up",
    "camera.fov",
    "*.values",
    "objects.*.scale",
)
GLASS_CHOICES = tuple(GLASSES)


class Control(NamedTuple):
    """One slider: the parameter's dotted path, component, label, range and value."""

    group: str  # the config's table, e.g. "materials.glass"
    path: str  # dotted parameter path, e.g. "materials.glass.index_coefficient"
    index: int | None  # component of a vector, or None for a scalar
    label: str
    low: float
    high: float
    step: float
    value: float


def _owned_elsewhere(path: str) -> bool:
    parts = path.split(".")
    for pattern in OWNED_ELSEWHERE:
        pat = pattern.split(".")
        if pat[0] == "*":
            if parts[-len(pat) + 1 :] == pat[1:]:
                return True
        elif len(pat) == len(parts) and all(p in ("*", q) for p, q in zip(pat, parts)):
            return True
    return False


_SPECTRUM_BOUNDS = {  # spectrum parameters (spectrum.py): name -> (low, high)
    "center": (200.0, 2000.0),
    "width": (0.1, 1000.0),  # > 0: a Gaussian's standard deviation
    "temperature": (1.0, 1e5),
    "peak": (None, None),
    "offset": (None, None),
    "scale": (0.0, None),
    "value": (0.0, 1.0),  # a constant reflectance
}


def field_of(path: str) -> schema.Field | None:
    """The schema field a parameter path belongs to (None for spectrum parameters)."""
    parts = path.split(".")
    if parts[0] in schema.SECTIONS and len(parts) == 2:
        return schema.SECTIONS[parts[0]].get(parts[1])
    if parts[0] in schema.NAMED_SECTIONS and len(parts) == 3:
        return schema.NAMED_SECTIONS[parts[0]].get(parts[2])
    if parts[0] == "materials" and len(parts) == 4 and parts[2] == "fluorescence":
        return schema.FLUORESCENCE.get(parts[3])
    return None


def _bounds(path: str, value: float, extent: float) -> tuple[float, float]:
    parts = path.split(".")
    name = parts[-1]
    field = field_of(path)
    if field is not None and field.kind in ("float", "vec3", "scale", "auto_float"):
        low, high = field.low, field.high
    elif "spectrum" in parts or name == "value":
        low, high = _SPECTRUM_BOUNDS.get(name, (None, None))
    else:
        low, high = None, None
    if name in ("rotation",):
        low, high = -180.0 if low is None else low, 180.0 if high is None else high
    span = extent if name in ("position", "target", "direction") else max(4 * abs(value), 1.0)
    if low is None and high is None:
        if name in ("position", "target"):
            low, high = value - span, value + span
        elif name in ("direction", "spread_direction"):
            low, high = -1.0, 1.0
        else:
            low, high = value - span, value + span
    elif low is None:
        low = min(value, high) - span
    elif high is None:
        high = max(value, low) + span
    if name in ("center",):  # a band's centre: inside the spectrum's grid is enough
        low, high = max(low, value - 300.0), min(high, value + 300.0)
    if name == "temperature":
        low, high = max(low, 1000.0), min(high, 20000.0)
    if name == "width":
        high = min(high, max(4 * value, 100.0))
    if high - low > 1000 * max(abs(value), 1.0):  # a bound far away: the value's scale
        if field is not None and field.high is not None and high == field.high:
            high = max(value, low) + span
        else:
            low = min(value, high) - span
    low, high = float(low), float(high)
    if field is not None and field.open_low and low == field.low:
        low = low + _step(low, high)
    if field is not None and field.open_high and high == field.high:
        high = high - _step(low, high)
    low, high = min(low, value), max(high, value)
    return low, high


def _step(low: float, high: float) -> float:
    span = high - low
    if not (span > 0 and math.isfinite(span)):
        return 1e-3
    return float(10 ** math.floor(math.log10(span / 200)))  # 200 to 2000 steps: keys move it


def _label(path: str, index: int | None) -> str:
    parts = path.split(".")
    name = parts[-1]
    if name == "value":  # a constant spectrum: name it by its term (diffuse, specular)
        name = parts[-2]
    elif parts[-2] == "spectrum":
        name = f"spectrum {name}"
    if index is None:
        return name
    return f"{name} [{'xyz'[index]}]" if parts[-2] != "spectrum" else f"{name} [{index}]"


def _group(path: str) -> str:
    parts = path.split(".")
    return ".".join(parts[:2]) if parts[0] in schema.NAMED_SECTIONS else parts[0]


def controls(scene) -> list[Control]:
    """The panel's sliders for a scene.

    **Arguments:**

    - `scene`: a `Scene`.

    **Returns:**

    A list of `Control` (sorted by path, so grouped by table), one per scalar
    parameter and one per component of a vector parameter, for every parameter
    not in `OWNED_ELSEWHERE`.
    """
    corners = np.asarray(scene.data["local_tris"]).reshape(-1, 3)
    extent = _scene_extent(scene, corners)
    out = []
    for keys, leaf in jax.tree_util.tree_flatten_with_path(scene.params)[0]:
        path = ".".join(k.key for k in keys)
        if _owned_elsewhere(path):
            continue
        values = np.asarray(leaf, np.float64).reshape(-1)
        for i, v in enumerate(values):
            index = None if np.ndim(leaf) == 0 else i
            low, high = _bounds(path, float(v), extent)
            out.append(
                Control(
                    _group(path),
                    path,
                    index,
                    _label(path, index),
                    low,
                    high,
                    _step(low, high),
                    float(v),
                )
            )
    return out


def _scene_extent(scene, corners) -> float:
    positions = [np.asarray(o["position"]) for o in scene.params["objects"].values()]
    scales = [np.max(np.abs(np.asarray(o["scale"]))) for o in scene.params["objects"].values()]
    size = max([float(s) for s in scales] + [float(np.ptp(corners)) if corners.size else 1.0])
    spread = float(np.ptp(np.stack(positions))) if len(positions) > 1 else 0.0
    return max(size, spread, 1.0)
