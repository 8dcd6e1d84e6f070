"""Aiming a beam at a prism at minimum deviation (`spectralgrad aim`).

A ray crosses a prism of apex angle `A` and index `n` with the least deviation
when its path inside is symmetric: it meets both faces at the internal angle
`A / 2` from their normals, so it enters at `θ = asin(n sin(A/2))` and is turned
by `δ = 2 θ − A`. `aim_beam` gives the beam's `position` and `target` for that
path at one wavelength: the target is the middle of the prism's `left_face`
(the face between the left base corner and the apex, halfway along the
extrusion), the position lies outside that face along the incoming ray, as far
from the target as the beam's configured position was. Where `n sin(A/2) ≥ 1`
no ray gets through both faces (the second one reflects it totally) and the
aim is refused with the index and the largest apex angle that would pass.

The geometry is taken from the prism's world vertices, so its rotation,
position and scale (per local axis) are accounted for; other objects between
the beam and the prism are not.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from spectralgrad.errors import ConfigError, suggest
from spectralgrad.optics import dielectric

__all__ = ["Aim", "aim_beam", "aim_lines"]


class Aim(NamedTuple):
    """A beam's aim: where it starts, where its axis points, and the optics."""

    position: np.ndarray
    target: np.ndarray
    index: float  # n at the wavelength
    incidence_deg: float  # angle of incidence on the entry face
    deviation_deg: float  # 2 θ − A
    apex_deg: float  # the prism's apex angle in the world


def _unit(v):
    return v / np.linalg.norm(v)


def _section(scene, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World left base corner, right base corner and apex of the prism's
    cross-section halfway along its length."""
    obj = scene.config["objects"][name]
    half = math.radians(obj["apex_angle"]) / 2
    w, h = math.sin(half), math.cos(half)
    local = np.array([[-w, -h / 3, 0.0], [w, -h / 3, 0.0], [0.0, 2 * h / 3, 0.0]])
    p = {k: np.asarray(v, np.float64) for k, v in scene.params["objects"][name].items()}
    # `geometry.transform` in float64: R = Rz Ry Rx, then the position.
    c, s = np.cos(np.deg2rad(p["rotation"])), np.sin(np.deg2rad(p["rotation"]))
    rx = np.array([[1, 0, 0], [0, c[0], -s[0]], [0, s[0], c[0]]])
    ry = np.array([[c[1], 0, s[1]], [0, 1, 0], [-s[1], 0, c[1]]])
    rz = np.array([[c[2], -s[2], 0], [s[2], c[2], 0], [0, 0, 1]])
    world = (local * p["scale"]) @ (rz @ ry @ rx).T + p["position"]
    left, right, apex = world
    return left, right, apex


def aim_beam(scene, beam: str, prism: str, wavelength: float = 550.0) -> Aim:
    """The `position` and `target` that send beam `beam`'s axis through object
    `prism` at minimum deviation for `wavelength` nm (see the module docstring).

    Raises `ConfigError` naming `--beam`, `--object` or `--wavelength` for a
    beam or object that does not exist, an object that is not a glass prism, or
    a prism that no ray crosses at that wavelength.
    """
    cfg = scene.config
    if beam not in cfg["beams"]:
        raise ConfigError("--beam", "no such beam" + suggest(beam, list(cfg["beams"])), beam)
    if prism not in cfg["objects"]:
        raise ConfigError(
            "--object", "no such object" + suggest(prism, list(cfg["objects"])), prism
        )
    obj = cfg["objects"][prism]
    if obj["type"] != "prism":
        raise ConfigError("--object", f"is a {obj['type']}, not a prism", prism)
    mat = cfg["materials"][obj["material"]]
    if mat["type"] != "dielectric":
        raise ConfigError(
            "--object", f"its material '{obj['material']}' is not a dielectric", prism
        )
    if not math.isfinite(wavelength) or wavelength <= 0:
        raise ConfigError("--wavelength", "must be a positive number of nanometres", wavelength)
    entry = scene.params["materials"][obj["material"]]
    params = {k: np.asarray(v, np.float64) for k, v in entry.items() if not isinstance(v, dict)}
    n = float(dielectric.index_of_refraction(mat["index_model"], params, np.float64(wavelength)))

    left, right, apex = _section(scene, prism)
    to_left, to_right = _unit(left - apex), _unit(right - apex)
    apex_angle = math.acos(float(np.clip(to_left @ to_right, -1, 1)))
    plane = _unit(np.cross(right - left, apex - left))
    bisector = _unit(to_left + to_right)
    inside = _unit(np.cross(bisector, plane))  # the symmetric internal path
    if inside @ (right - left) < 0:
        inside = -inside
    along = _unit(apex - left)  # the entry face, in the cross-section
    inward = _unit((right - left) - ((right - left) @ along) * along)
    cos_t = float(inside @ inward)
    sin_i = n * math.sqrt(max(0.0, 1 - cos_t * cos_t))
    if sin_i >= 1:
        largest = math.degrees(2 * math.asin(1 / n))
        raise ConfigError(
            "--object",
            f"no ray crosses it at {wavelength:g} nm: n = {n:.4f} reflects every ray at the "
            f"second face unless the apex angle is below {largest:.1f} degrees",
            prism,
        )
    tangent = _unit(inside - cos_t * inward)
    incidence = math.asin(sin_i)
    direction = math.cos(incidence) * inward + sin_i * tangent
    target = 0.5 * (left + apex)
    b = cfg["beams"][beam]
    distance = float(np.linalg.norm(np.subtract(b["target"], b["position"])))
    distance = distance if distance > 0 else 1.0
    return Aim(
        position=target - distance * direction,
        target=target,
        index=n,
        incidence_deg=math.degrees(incidence),
        deviation_deg=math.degrees(2 * incidence - apex_angle),
        apex_deg=math.degrees(apex_angle),
    )


def aim_lines(scene, beam: str, prism: str, wavelength: float = 550.0) -> str:
    """`aim_beam`'s result as TOML lines to paste into `[beams.BEAM]`."""
    a = aim_beam(scene, beam, prism, wavelength)

    def vec(v):
        return "[" + ", ".join(f"{float(c):.6g}" for c in v) + "]"

    return "\n".join(
        [
            f"# [beams.{beam}] into objects.{prism}.left_face at minimum deviation for "
            f"{wavelength:g} nm: n = {a.index:.5f}, apex {a.apex_deg:.4g} deg, incidence "
            f"{a.incidence_deg:.4g} deg, deviation {a.deviation_deg:.4g} deg",
            f"position = {vec(a.position)}",
            f"target = {vec(a.target)}",
        ]
    )
