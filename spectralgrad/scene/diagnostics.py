"""Warnings about light that a scene loses without an error.

A scene that renders black where the author expected light is usually one of
these; each is a `warnings.warn` of a `SceneWarning` subclass (the command
line prints each as one line on stderr, and `spectralgrad info` lists them):

- `DarkSourceWarning` (at load, free): a light or beam whose spectrum is zero
  in every bin of the wavelength grid, though its intensity or power is not.
- `BeamLostWarning` (`check_scene`): a beam none of whose power reaches a lit
  surface: where it went instead (total internal reflection, dropped after
  `bounces`, escaped the room, met the unlit side of a surface), from the same
  trace as `spectralgrad trace`.
- `GlassBudgetWarning` (`check_scene`): camera rays still inside glass after
  `render.glass_bounces` dielectric surfaces, which the camera pass draws
  black; the message gives the budget this view needs.
- `BackFaceWarning` (`check_scene`): a one-sided surface the camera sees from
  behind (no light reaches it from there but the ambient term, so it shows
  flat); `objects.NAME.two_sided = true` lights and shows both sides.

`check_scene` traces one ray per pixel of a probe image of at most
`PROBE_WIDTH` pixels across (nearest hits and refraction at the grid's central
wavelength, as the camera pass does) and each beam once; it is one compiled
function per scene structure, run by `spectralgrad render` and `info`.
"""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.geometry.world import build_world
from spectralgrad.optics import dielectric
from spectralgrad.passes import camera
from spectralgrad.rays import raycast
from spectralgrad.spectra.spectrum import evaluate_spectra

__all__ = [
    "SceneWarning",
    "DarkSourceWarning",
    "BeamLostWarning",
    "GlassBudgetWarning",
    "BackFaceWarning",
    "source_warnings",
    "check_scene",
    "show_one_line",
]

PROBE_WIDTH = 320  # probe pixels across; rows keep the image's aspect
MAX_PROBE_BOUNCES = 64  # the schema's limit of render.glass_bounces


class SceneWarning(UserWarning):
    """A scene loses light silently (see the module docstring)."""


class DarkSourceWarning(SceneWarning):
    """A light or beam emits nothing inside the wavelength grid."""


class BeamLostWarning(SceneWarning):
    """A beam's power reaches no lit surface."""


class GlassBudgetWarning(SceneWarning):
    """Camera rays were dropped (black) after `render.glass_bounces`."""


class BackFaceWarning(SceneWarning):
    """The camera sees a one-sided surface from behind."""


def source_warnings(scene) -> list[tuple[type, str]]:
    """Lights and beams that emit nothing in the grid (cheap: no tracing)."""
    s, p = scene.structure, scene.params
    edges = np.asarray(scene.data["edges"])
    out = []
    grid = f"the wavelength grid ({edges[0]:g}-{edges[-1]:g} nm)"
    specs = tuple(s.spectrum_spec(f"lights.{name}.spectrum") for name in s.light_names)
    values = evaluate_spectra(specs, [p["lights"][n]["spectrum"] for n in s.light_names], edges)
    for name, spec in zip(s.light_names, values):
        light = p["lights"][name]
        if float(light["intensity"]) > 0 and not np.any(np.asarray(spec) > 0):
            out.append((DarkSourceWarning, f"lights.{name}: its spectrum is zero in all of {grid}"))
    for b, name in enumerate(s.optics.beam_names):
        if s.optics.beam_dark[b] >= s.grid.bins and float(p["beams"][name]["power"]) > 0:
            out.append((DarkSourceWarning, f"beams.{name}: its spectrum is zero in all of {grid}"))
    return out


def _probe_size(structure) -> tuple[int, int]:
    w = min(structure.width, PROBE_WIDTH)
    return w, max(1, round(structure.height * w / structure.width))


@functools.partial(jax.jit, static_argnums=0)
def _camera_probe(structure, data, params):
    """Per probe pixel: the triangle its ray ends on (-1: none), whether that
    triangle is seen from behind, and the dielectric surfaces it passed
    (`MAX_PROBE_BOUNCES + 1` where it was still in glass after the schema's
    largest budget)."""
    world = build_world(structure, data, params)
    cam = params["camera"]
    w, h = _probe_size(structure)
    dtype = world.tri.dtype
    n_tri = world.tri.shape[0]
    px = (jnp.arange(w, dtype=dtype) + 0.5) * (structure.width / w)
    py = (jnp.arange(h, dtype=dtype) + 0.5) * (structure.height / h)
    px, py = (a.reshape(-1) for a in jnp.meshgrid(px, py))
    x, y = camera.to_plane(px, py, structure.width, structure.height, cam)
    origins, dirs = camera.rays_through(x, y, camera.camera_basis(cam), cam["position"])
    o = structure.optics
    edges = data["edges"]
    central = 0.5 * (edges[:1] + edges[-1:])
    n_central = dielectric.index_table(structure, params, central)[:, 0]
    is_glass = jnp.asarray([m is not None for m in o.index_models])
    fresnel = jnp.asarray(o.fresnel)
    tri_two = data["two_sided"] if structure.any_two_sided else jnp.zeros((n_tri,), bool)
    clusters = data.get("clusters")
    n = origins.shape[0]

    def step(state):
        k, origins, dirs, alive, last, end, passed = state
        hit = raycast.nearest_hit(
            origins, dirs, world.tri, structure.ray_eps, skip=last, clusters=clusters
        )
        idx = jnp.where(hit.valid, hit.index, 0)
        glass = is_glass[data["tri_material"][idx]] & hit.valid
        stops = alive & ~glass
        end = jnp.where(stops, jnp.where(hit.valid, hit.index, -1), end)
        passed = jnp.where(alive & glass, k + 1, passed)
        act = dielectric.interact(
            dirs,
            world.normal[idx],
            n_central[data["tri_material"][idx]],
            fresnel[data["tri_material"][idx]],
        )
        points = origins + hit.t[:, None] * dirs
        dirs = jnp.where(glass[:, None], act.direction, dirs)
        return k + 1, points, dirs, alive & glass, hit.index, end, passed

    def more(state):
        return (state[0] <= MAX_PROBE_BOUNCES) & jnp.any(state[3])

    state = (
        jnp.int32(0),
        origins,
        dirs,
        jnp.ones((n,), bool),
        jnp.full((n,), -1, jnp.int32),
        jnp.full((n,), -1, jnp.int32),
        jnp.zeros((n,), jnp.int32),
    )
    state = jax.lax.while_loop(more, step, state)
    _, _, dirs, alive, _, end, passed = state
    passed = jnp.where(alive, MAX_PROBE_BOUNCES + 1, passed)
    e = jnp.maximum(end, 0)
    behind = (end >= 0) & ~tri_two[e] & (jnp.sum(dirs * world.normal[e], axis=-1) > 0)
    return end, behind, passed


def _camera_warnings(scene) -> list[tuple[type, str]]:
    s = scene.structure
    end, behind, passed = jax.device_get(_camera_probe(s, scene.data, scene.params))
    out = []
    total = end.size
    budget = s.optics.glass_bounces
    if s.optics.any_dielectric:
        # Passing `budget` glass surfaces is allowed; a ray that meets one more is dropped.
        dropped = passed > budget
        if np.any(dropped):
            need = int(passed.max())
            fix = (
                f"render.glass_bounces = {need} draws them"
                if need <= MAX_PROBE_BOUNCES
                else f"they are still in glass after {MAX_PROBE_BOUNCES}"
            )
            out.append(
                (
                    GlassBudgetWarning,
                    f"render.glass_bounces = {budget}: {100 * dropped.mean():.3g} % of the "
                    f"image is black, its camera rays still in glass; {fix}",
                )
            )
    if np.any(behind):
        counts: dict[str, int] = {}
        for i in end[behind]:
            counts[scene.surface_names[int(i)].split(".")[0]] = (
                counts.get(scene.surface_names[int(i)].split(".")[0], 0) + 1
            )
        for name, c in counts.items():
            out.append(
                (
                    BackFaceWarning,
                    f"objects.{name}: the camera sees {100 * c / total:.3g} % of the image on its "
                    "unlit back side (ambient light only); set objects."
                    f"{name}.two_sided = true or turn it",
                )
            )
    return out


def _beam_warnings(scene) -> list[tuple[type, str]]:
    from spectralgrad.io.beam_paths import trace_paths

    s = scene.structure
    if not s.optics.beam_names:
        return []
    paths = trace_paths(scene)["paths"]
    out = []
    for name in s.optics.beam_names:
        mine = [p for p in paths if p["beam"] == name]
        emitted = sum(p["power"] for p in mine)
        deposited = sum(p["deposited_power"] for p in mine)
        if emitted <= 0 or deposited > 1e-6 * emitted:
            continue
        where: dict[str, float] = {}
        for p in mine:
            last = p["events"][-1]["kind"] if p["events"] else "escape"
            if last == "absorb":
                last = "the unlit side of a surface"
            where[last] = where.get(last, 0.0) + p["power"]
        labels = {
            "escape": "left the scene",
            "bounce_limit": f"dropped after beams.{name}.bounces",
            "total_internal_reflection": "totally internally reflected",
        }
        parts = [
            f"{100 * v / emitted:.3g} % {labels.get(k, k)}"
            for k, v in sorted(where.items(), key=lambda kv: -kv[1])
        ]
        hint = (
            " (spectralgrad aim finds a minimum-deviation aim)" if s.optics.any_dielectric else ""
        )
        out.append(
            (
                BeamLostWarning,
                f"beams.{name}: no power reaches a lit surface: {', '.join(parts)}" + hint,
            )
        )
    return out


def check_scene(scene, warn: bool = True) -> list[tuple[type, str]]:
    """Every `SceneWarning` of a scene (see the module docstring), as
    `(category, message)` pairs; with `warn`, the tracing checks are also
    issued with `warnings.warn` (the load-time ones were at load)."""
    traced = _camera_warnings(scene) + _beam_warnings(scene)
    if warn:
        for category, message in traced:
            warnings.warn(message, category, stacklevel=2)
    return source_warnings(scene) + traced


def show_one_line(message, category, filename, lineno, file=None, line=None):
    """`warnings.showwarning` for the command line: a `SceneWarning` is one
    line, `spectralgrad: warning: ...`; other warnings print as usual."""
    import sys

    if issubclass(category, SceneWarning):
        print(f"spectralgrad: warning: {message}", file=file or sys.stderr)
        return
    _default_show(message, category, filename, lineno, file, line)


_default_show = warnings.showwarning
