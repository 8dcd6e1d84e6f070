"""Beam paths for export: every ray of every beam, at each bin's central wavelength.

The beam pass (`passes.beams`) traces the rays; this module turns its per-bounce
records into paths a person or another program reads. `trace_paths(scene)`
returns a JSON-ready dict; `spectralgrad trace` writes it (`write_paths`).
Each path is one beam ray at one wavelength with its emitted power and its list
of events, each with the point, the surface's name, its outward normal, the
incoming and outgoing unit directions, the indices `n1` (incoming side) and `n2`
(far side), the power leaving the event, and its kind:

- `refract`: passed into or out of a dielectric (power times Fresnel's `1 - R`);
- `total_internal_reflection`: reflected inside a dielectric;
- `absorb`: reached a non-dielectric surface (which receives the power if the
  ray meets its lit side; `outgoing` and `n2` are null);
- `escape`: hit nothing (`point`, `surface` and `normal` are null);
- `bounce_limit`: met one dielectric surface more than the beam's `bounces`
  allows and was dropped.

(`reflect`, a mirror reflection, is in the vocabulary for surfaces that are
neither; beams in this renderer do not produce it: the Fresnel-reflected share
at a refraction is not followed.)
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.geometry.world import build_world
from spectralgrad.passes import beams

__all__ = ["trace_paths", "write_paths"]


def _trace_beam(structure, data, params, b: int):
    """Beam `b` traced at every bin's centre: `(wavelength, bin, power, Deposit, Events)`."""
    world = build_world(structure, data, params)
    edges = data["edges"]
    wl = 0.5 * (edges[:-1] + edges[1:])
    bins = jnp.arange(wl.shape[0], dtype=jnp.int32)
    column, power, dep, ev = beams.trace_beam(structure, data, params, world, b, wl, bins)
    return wl[column], column, power, dep, ev


_trace_jit = jax.jit(_trace_beam, static_argnums=(0, 3))


def _vec(x):
    return [float(c) for c in x]


def _events(ev, r: int, names) -> list[dict]:
    """Path `r`'s events (see the module docstring), up to its first `none` record."""
    events = []
    for k in range(ev.kind.shape[0]):
        kind = beams.EVENT_KINDS[int(ev.kind[k, r])]
        if kind == "none":
            break
        hit = kind != "escape"
        goes_on = kind in ("refract", "total_internal_reflection")
        events.append(
            {
                "kind": kind,
                "point": _vec(ev.point[k, r]) if hit else None,
                "surface": names[int(ev.index[k, r])] if hit else None,
                "normal": _vec(ev.normal[k, r]) if hit else None,
                "incoming": _vec(ev.incoming[k, r]),
                "outgoing": _vec(ev.outgoing[k, r]) if goes_on else None,
                "n1": float(ev.n1[k, r]),
                "n2": float(ev.n2[k, r]) if kind != "absorb" else None,
                "power": float(ev.power[k, r]),
            }
        )
    return events


def trace_paths(scene, params=None) -> dict:
    """Every beam ray at every bin centre with its events (see the module docstring).

    **Arguments:**

    - `scene`: a loaded `Scene`; `params`: optional parameter values.

    **Returns:**

    A dict: `wavelength_unit`, `beams` (name, rays, bins, bounces) and `paths`.
    """
    params = scene.params if params is None else params
    s = scene.structure
    names = scene.surface_names
    out_beams, paths = [], []
    for b, name in enumerate(s.optics.beam_names):
        wl, bins, power, dep, ev = jax.device_get(_trace_jit(s, scene.data, params, b))
        out_beams.append(
            {
                "name": name,
                "rays": s.optics.beam_rays[b],
                "bins": s.grid.bins,
                "bounces": s.optics.beam_bounces[b],
            }
        )
        ev = jax.tree_util.tree_map(np.asarray, ev)
        per_ray = s.grid.bins
        for r in range(len(wl)):
            paths.append(
                {
                    "beam": name,
                    "ray": r // per_ray,
                    "bin": int(bins[r]),
                    "wavelength": float(wl[r]),
                    "power": float(power[r]),
                    "deposited_power": float(dep.power[r]),
                    "events": _events(ev, r, names),
                }
            )
    return {"wavelength_unit": "nm", "beams": out_beams, "paths": paths}


def write_paths(path, paths: dict) -> None:
    """Write `trace_paths`' result as JSON, atomically."""
    from spectralgrad.io.images import atomic_write

    with atomic_write(path) as tmp:
        tmp.write_text(json.dumps(paths, indent=None, separators=(",", ":")) + "\n")
