"""The beam pass: point sources whose rays refract through dielectrics and are splatted.

A beam (`[beams.NAME]`, the thesis's point source) sends a deterministic pattern
of rays from a position towards a target: a fan in one plane, or a cone. Every
ray carries every wavelength bin the beam emits into; to spread a bin's power
over the span its wavelength interval covers once dispersed (no banding), each
bin is traced at `wavelength_samples` evenly spaced wavelengths inside it, each
with an equal share of the bin's power.

Dark bins (`dark_bins`): a bin is *dark* for a beam when its spectrum is zero
there whatever the values of its parameters that keep the data: only tabulated
spectra (CSV files, named illuminants, ColorChecker patches) have them, the bins
whose binned data is `<= 0` (emission is `max(data * scale, 0)`, zero for every
`scale >= 0`). With `render.drop_dark_bins` (the default) a beam is traced only
in its other bins (`OpticsStructure.beam_bins`, static), so a narrow-band beam
costs what its band costs. Nothing is lost: a dark bin carries no power, and
fluorescence of beam light re-emits from the power deposited in the traced bins
(`materials.Folded.response`), so it never needs a dark one. Analytic spectra
(constants, Gaussians, black bodies) are positive everywhere for some value of
their parameters (a Gaussian's centre and width move in a fit), so they are
never dropped. Tabulated data is a parameter too (`spectrum.values`); a value
that lights a dropped bin is caught on the host by `check_dark_bins` (which
`render` calls) and `fit` keeps every bin of a beam whose spectrum data is free.

Tracing (`trace`): nearest triangle; at a dielectric, vector Snell refraction or
total internal reflection (`dielectric.interact`), the power weighted by Fresnel's
transmittance (the reflected share is not followed); at most `bounces`
dielectric surfaces per ray. The first non-dielectric surface a ray reaches
absorbs it and, when the ray meets its lit (front) side, receives its power.

Splatting (`splat`): a deposit's power goes to the texels of the triangle hit
through a Gaussian in texel space (sigma `splat_sigma` texels, cut at 3 sigma,
less its tangent at the cut so that the kernel and its slope are continuous),
its weights renormalised over the texels of that triangle so that no energy is
created or lost. Dividing
by the texel's area and the bin's width gives spectral irradiance, which the
material's folded response
(`materials.Folded.response`) turns into the XYZ added to the lightmap. It is
differentiable with respect to where rays land, hence with respect to index
parameters, geometry and the beam.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.errors import ConfigError
from spectralgrad.geometry.transforms import face_areas, normalise
from spectralgrad.optics import dielectric
from spectralgrad.passes.devices import split_map, split_sum
from spectralgrad.rays import raycast
from spectralgrad.spectra.spectrum import SpectrumSpec, evaluate_spectrum

__all__ = [
    "OpticsStructure",
    "EVENT_KINDS",
    "beam_params",
    "generate_beam",
    "dark_bins",
    "check_dark_bins",
    "sample_wavelengths",
    "beam_rays",
    "Deposit",
    "trace",
    "trace_beam",
    "splat_weights",
    "splat",
    "median_filter",
    "beam_light",
]

# Event codes of `trace`'s records.
EVENT_KINDS = (
    "none",
    "refract",
    "reflect",
    "total_internal_reflection",
    "absorb",
    "escape",
    "bounce_limit",
)
_NONE, _REFRACT, _REFLECT, _TIR, _ABSORB, _ESCAPE, _LIMIT = range(7)
# The splat kernel's radius in sigmas: 36 texels at sigma 1. A 5-sigma cut took
# 100 texels and 2.5x the splat time for 1 % of the Gaussian's mass.
_CUTOFF = 3.0
DARK_SHARE = 1e-9  # the largest share of a beam's power a dropped bin may carry


@dataclass(frozen=True)
class OpticsStructure:
    """The static part of dielectrics and beams (a field of `scene.Structure`).

    - `index_models`: per material, its index model or `None` (not a dielectric).
    - `fresnel`: per material, whether transmitted power is Fresnel weighted.
    - `beam_*`: per beam, its name, pattern, ray count, bounce limit, wavelength
      samples per bin, splat sigma (texels) and median post-filter switch.
    - `beam_bins`: per beam, the bins it is traced in (increasing); empty (the
      default) means every bin.
    - `beam_dark`: per beam, how many of its bins are dark (`dark_bins`), traced
      or not.
    - `glass_bounces`: dielectric surfaces a camera ray passes before it stops.
    """

    index_models: tuple[str | None, ...] = ()
    fresnel: tuple[bool, ...] = ()
    beam_names: tuple[str, ...] = ()
    beam_patterns: tuple[str, ...] = ()
    beam_rays: tuple[int, ...] = ()
    beam_bounces: tuple[int, ...] = ()
    beam_samples: tuple[int, ...] = ()
    beam_sigma: tuple[float, ...] = ()
    beam_median: tuple[bool, ...] = ()
    beam_bins: tuple[tuple[int, ...], ...] = ()
    beam_dark: tuple[int, ...] = ()
    glass_bounces: int = 4

    @property
    def any_dielectric(self) -> bool:
        return any(m is not None for m in self.index_models)

    @property
    def beam_pass(self) -> bool:
        """Whether the beam pass runs: a dielectric and a beam source."""
        return self.any_dielectric and bool(self.beam_names)

    def traced_bins(self, b: int, bins: int) -> tuple[int, ...]:
        """The bins beam `b` is traced in, on a grid of `bins` bins."""
        return self.beam_bins[b] if self.beam_bins else tuple(range(bins))


def beam_params(beam: dict) -> dict[str, np.ndarray]:
    """A validated `[beams.NAME]` table's parameters (all but the spectrum)."""
    keys = ("position", "target", "power", "spread", "spread_direction")
    return {k: np.asarray(beam[k], np.float64) for k in keys}


def dark_bins(spec: SpectrumSpec, params: dict) -> tuple[int, ...]:
    """The bins in which a beam's spectrum is zero for every value of its scale.

    Only tabulated spectra have dark bins: those whose binned data is `<= 0`
    (the beam emits `max(data * scale, 0)`; `== 0` where the loaded scale is
    negative). Constants, Gaussians and black bodies have none: some value of
    their parameters lights every bin.

    **Arguments:**

    - `spec`: the spectrum's static spec; `params`: its parameters as loaded
      (numpy arrays).

    **Returns:**

    The dark bins' indices, increasing.
    """
    if spec.kind != "tabulated":
        return ()
    values = np.asarray(params["values"])
    if "scale" in params and float(np.asarray(params["scale"])) < 0:
        return tuple(int(i) for i in np.flatnonzero(values == 0))  # the only zeros it keeps
    return tuple(int(i) for i in np.flatnonzero(values <= 0))


def _host_emission(spec: SpectrumSpec, params: dict, edges: np.ndarray) -> np.ndarray:
    """`max(spectrum, 0)` per bin, in float64 numpy (a tabulated spectrum without jax)."""
    leaves = {k: np.asarray(v, np.float64) for k, v in params.items()}
    if spec.kind == "tabulated":
        spectrum = leaves["values"] * leaves.get("scale", 1.0)
    else:
        spectrum = np.asarray(evaluate_spectrum(spec, leaves, edges), np.float64)
    return np.maximum(spectrum, 0)


def check_dark_bins(structure, params) -> None:
    """Check on the host that no dropped bin of a beam emits for these parameter values.

    A beam's dropped bins were dark for the values it was loaded with; a new
    `spectrum.values` (or a negative `scale`) may light one, and the beam pass
    would then leave that power out. Cheap (numpy, a few bins per beam); a no-op
    for scenes that drop nothing.

    **Arguments:**

    - `structure`: the scene's `Structure`; `params`: concrete parameter values.

    **Raises:**

    `ConfigError` naming the beam's spectrum key when its dropped bins receive
    more than `DARK_SHARE` of its power.
    """
    o = structure.optics
    n = structure.grid.bins
    edges = structure.grid.edges
    for b, name in enumerate(o.beam_names):
        traced = o.traced_bins(b, n)
        if len(traced) == n:
            continue
        path = f"beams.{name}.spectrum"
        leaves = params["beams"][name]["spectrum"]
        weight = _host_emission(structure.spectrum_spec(path), leaves, edges) * np.diff(edges)
        total = float(weight.sum())
        dropped = np.ones(n, bool)
        dropped[list(traced)] = False
        lost = float(weight[dropped].sum())
        if total > 0 and lost > DARK_SHARE * total:
            negative = "scale" in leaves and float(np.asarray(leaves["scale"])) < 0
            key = f"{path}.scale" if negative else f"{path}.values"
            lit = np.flatnonzero(dropped & (weight > 0))
            raise ConfigError(
                key,
                f"beam '{name}' would send {lost / total:.3g} of its power into "
                f"{lit.size} bin(s) that were dark when the scene was loaded and are not "
                "traced (bins "
                + ", ".join(str(int(i)) for i in lit[:6])
                + (", ..." if lit.size > 6 else "")
                + "); load the scene with these values, or set render.drop_dark_bins = false",
            )


def _perpendicular(axis, hint):
    """A unit vector perpendicular to `axis`, towards `hint` (any if parallel)."""
    p = hint - jnp.dot(hint, axis) * axis
    fallback = jnp.where(jnp.abs(axis[0]) < 0.9, jnp.eye(3, dtype=axis.dtype)[0], jnp.eye(3)[1])
    fallback = fallback.astype(axis.dtype)
    q = fallback - jnp.dot(fallback, axis) * axis
    big = jnp.sum(p * p) > 1e-12 * jnp.sum(hint * hint)
    return normalise(jnp.where(big, p, q))


def generate_beam(pattern: str, rays: int, p) -> tuple[jax.Array, jax.Array]:
    """A beam's rays: deterministic, differentiable in position, target and spread.

    - `fan`: `rays` directions at equal angular steps across `spread` degrees, in
      the plane of the axis and `spread_direction`.
    - `cone`: a sunflower (golden-angle) pattern filling a disc of directions of
      full angle `spread` about the axis, equal solid angle per ray.

    **Arguments:**

    - `pattern`: "fan" or "cone" (static); `rays`: the count (static).
    - `p`: the beam's parameters (`position`, `target`, `spread`, `spread_direction`).

    **Returns:**

    `(origins, directions)`, each (rays, 3), unit directions.
    """
    axis = normalise(p["target"] - p["position"])
    dtype = axis.dtype
    u = _perpendicular(axis, p["spread_direction"])
    w = jnp.cross(axis, u)
    half = jnp.deg2rad(p["spread"]) / 2
    k = (jnp.arange(rays, dtype=dtype) + 0.5) / rays
    if pattern == "fan":
        theta = (2 * k - 1) * half
        d = jnp.cos(theta)[:, None] * axis + jnp.sin(theta)[:, None] * u
    elif pattern == "cone":
        # Equal solid angle: cos(theta) uniform between 1 and cos(half).
        cos_t = 1 - k * (1 - jnp.cos(half))
        sq = 1 - cos_t * cos_t
        pos = sq > 0
        sin_t = jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1)), 0)
        phi = jnp.arange(rays, dtype=dtype) * (math.pi * (3 - math.sqrt(5)))
        d = (
            cos_t[:, None] * axis
            + (sin_t * jnp.cos(phi))[:, None] * u
            + (sin_t * jnp.sin(phi))[:, None] * w
        )
        if rays == 1:  # a single ray is the axis
            d = axis[None, :]
    else:
        raise ValueError(f"unknown beam pattern {pattern!r}")
    d = normalise(d)
    return jnp.broadcast_to(p["position"], d.shape), d


def sample_wavelengths(
    edges, samples: int, bins: tuple[int, ...] | None = None
) -> tuple[jax.Array, jax.Array]:
    """`samples` evenly spaced wavelengths inside each bin (midpoints of sub-intervals).

    **Arguments:**

    - `edges`: (N + 1,) bin edges; `samples`: wavelengths per bin (static).
    - `bins`: the bins to sample (static, e.g. `OpticsStructure.beam_bins`);
      default every bin.

    **Returns:**

    `(wavelengths (B * samples,), bin index (B * samples,))`, bin-major, over
    the B bins sampled; the indices are into the full grid.
    """
    index = np.arange(edges.shape[0] - 1) if bins is None else np.asarray(bins, np.int64)
    lo, width = edges[:-1][index], (edges[1:] - edges[:-1])[index]
    frac = (jnp.arange(samples, dtype=edges.dtype) + 0.5) / samples
    wl = (lo[:, None] + frac[None, :] * width[:, None]).reshape(-1)
    return wl, jnp.asarray(np.repeat(index, samples), jnp.int32)


def beam_rays(structure, data, params, b: int, wavelengths, bins):
    """Every ray-wavelength of beam `b`: origins, directions, columns and power.

    The beam's `power` is split over all bins of the grid in proportion to its
    spectrum times the bin width, then equally over its rays and over the
    wavelengths given in a bin. A bin that `bins` leaves out is not traced and
    its share is not emitted: none, when it is dark (`dark_bins`), so the traced
    rows still carry `power` in total.

    **Arguments:**

    - `b`: the beam's index in `structure.optics.beam_names` (static).
    - `wavelengths`, `bins`: (W,) the wavelengths traced and the bin of each
      (e.g. from `sample_wavelengths`).

    **Returns:**

    `(origins, directions, column, power)` over `rays * W` rows, ray-major;
    `column` (int32) is each row's index into `wavelengths`.
    """
    o = structure.optics
    name = o.beam_names[b]
    p = params["beams"][name]
    edges = data["edges"]
    spec = evaluate_spectrum(
        structure.spectrum_spec(f"beams.{name}.spectrum"), p["spectrum"], edges
    )
    weight = jnp.maximum(spec, 0) * (edges[1:] - edges[:-1])
    total = jnp.sum(weight)
    ok = total > 0
    bin_power = jnp.where(ok, p["power"] * weight / jnp.where(ok, total, 1), 0)
    rays = o.beam_rays[b]
    origins, dirs = generate_beam(o.beam_patterns[b], rays, p)
    per_bin = jnp.bincount(bins, length=edges.shape[0] - 1)[bins]
    power = bin_power[bins] / (rays * per_bin).astype(bin_power.dtype)
    w = wavelengths.shape[0]
    return (
        jnp.repeat(origins, w, axis=0),
        jnp.repeat(dirs, w, axis=0),
        jnp.tile(jnp.arange(w, dtype=jnp.int32), rays),
        jnp.tile(power, rays),
    )


class Deposit(NamedTuple):
    """Where each ray-wavelength ended and what it deposited.

    - `index`: (P,) triangle receiving power (-1: none); `u`, `v`: (P,) barycentrics.
    - `power`: (P,) power deposited (0 where nothing is).
    - `transmittance`: (P,) the product of the Fresnel transmittances along the path.
    """

    index: jax.Array
    u: jax.Array
    v: jax.Array
    power: jax.Array
    transmittance: jax.Array


class Events(NamedTuple):
    """Per-bounce records of `trace`, each (steps, P, ...): for export, not for gradients.

    `kind` (int8, codes of `EVENT_KINDS`), `index` (triangle, -1 none), `point`,
    `normal` (the surface's outward geometric normal), `incoming`, `outgoing`
    (unit directions), `n1`, `n2` (indices on the incoming and far side), `power`
    (the power leaving the event).
    """

    kind: jax.Array
    index: jax.Array
    point: jax.Array
    normal: jax.Array
    incoming: jax.Array
    outgoing: jax.Array
    n1: jax.Array
    n2: jax.Array
    power: jax.Array


def _material_mask(structure) -> tuple[np.ndarray, np.ndarray]:
    o = structure.optics
    return (
        np.asarray([m is not None for m in o.index_models], bool),
        np.asarray(o.fresnel if o.fresnel else [True] * len(o.index_models), bool),
    )


class _Surfaces(NamedTuple):
    """What a bounce of `trace` reads of the scene: constant over the bounces.

    - `tri`, `normal`: the world's triangles and geometric normals.
    - `tri_material`: (T,) each triangle's material; `dielectric`, `fresnel`: (M,)
      whether a material is a dielectric and whether its transmission is Fresnel
      weighted.
    - `n_table`: (M, W) indices; `column`: (P,) each ray's column of `n_table`.
    - `eps`: the ray offset of `raycast.nearest_hit`.
    """

    tri: jax.Array
    normal: jax.Array
    tri_material: jax.Array
    dielectric: jax.Array
    fresnel: jax.Array
    n_table: jax.Array
    column: jax.Array
    eps: float


class _Path(NamedTuple):
    """Every ray-wavelength between two surfaces: the carry of `trace`'s scan.

    - `origin`, `direction`: (P, 3) where each ray leaves its last surface.
    - `power`: (P,) the power it carries; `transmittance`: (P,) the product of the
      Fresnel transmittances so far.
    - `alive`: (P,) whether it is still travelling; `last`: (P,) the triangle it
      leaves (-1 at the source), skipped by the next intersection.
    - `deposit`: the `Deposit` so far.
    """

    origin: jax.Array
    direction: jax.Array
    power: jax.Array
    transmittance: jax.Array
    alive: jax.Array
    last: jax.Array
    deposit: Deposit


def _start(origins, dirs, power) -> _Path:
    """The paths at their source: alive, full transmittance, nothing deposited."""
    n, dtype = origins.shape[0], origins.dtype
    zero = jnp.zeros((n,), dtype)
    dep0 = Deposit(jnp.full((n,), -1, jnp.int32), zero, zero, zero, jnp.ones((n,), dtype))
    last = jnp.full((n,), -1, jnp.int32)
    return _Path(origins, dirs, power, jnp.ones((n,), dtype), jnp.ones((n,), bool), last, dep0)


def _bounce(surfaces: _Surfaces, bounces: int, path: _Path, b) -> tuple[_Path, Events]:
    """Carry every path to its next surface and act there (bounce `b` of `trace`)."""
    o, d, pw, trans, alive = path.origin, path.direction, path.power, path.transmittance, path.alive
    dep = path.deposit
    n = o.shape[0]
    hit = raycast.nearest_hit(o, d, surfaces.tri, surfaces.eps, skip=path.last)
    idx = jnp.where(hit.valid, hit.index, 0)
    m = surfaces.tri_material[idx]
    point = o + hit.t[:, None] * d
    normal = surfaces.normal[idx]
    diel = surfaces.dielectric[m] & hit.valid & alive
    allowed = b < bounces
    act = dielectric.interact(d, normal, surfaces.n_table[m, surfaces.column], surfaces.fresnel[m])
    passes = diel & allowed
    absorb = hit.valid & alive & ~surfaces.dielectric[m]
    front = jnp.sum(d * normal, axis=-1) < 0
    give = absorb & front
    escape = alive & ~hit.valid
    kind = jnp.full((n,), _NONE, jnp.int8)
    kind = jnp.where(passes, jnp.where(act.tir, _TIR, _REFRACT), kind)
    kind = jnp.where(diel & ~allowed, _LIMIT, kind)
    kind = jnp.where(absorb, _ABSORB, kind)
    kind = jnp.where(escape, _ESCAPE, kind)
    new_d = jnp.where(passes[:, None], act.direction, d)
    t_here = jnp.where(passes, act.transmittance, 1)
    new_pw = pw * t_here
    new_dep = Deposit(
        index=jnp.where(give, hit.index, dep.index),
        u=jnp.where(give, hit.u, dep.u),
        v=jnp.where(give, hit.v, dep.v),
        power=jnp.where(give, pw, dep.power),
        transmittance=jnp.where(alive, trans * t_here, trans),
    )
    record = Events(
        kind=kind,
        index=jnp.where(hit.valid & alive, hit.index, -1),
        point=point,
        normal=normal,
        incoming=d,
        outgoing=jnp.where(passes[:, None], act.direction, 0),
        n1=jnp.where(diel, act.n1, 1),
        n2=jnp.where(diel, act.n2, 1),
        power=jnp.where(passes, new_pw, jnp.where(give, pw, 0)),
    )
    return _Path(point, new_d, new_pw, trans * t_here, passes, hit.index, new_dep), record


def _idle(path: _Path, b) -> tuple[_Path, Events]:
    """A bounce once every path has ended: nothing to trace, and an empty record."""
    o, d = path.origin, path.direction
    n, dtype = o.shape[0], o.dtype
    zero_v = jnp.zeros_like(o)
    record = Events(
        kind=jnp.full((n,), _NONE, jnp.int8),
        index=jnp.full((n,), -1, jnp.int32),
        point=o,
        normal=zero_v,
        incoming=d,
        outgoing=zero_v,
        n1=jnp.ones((n,), dtype),
        n2=jnp.ones((n,), dtype),
        power=jnp.zeros((n,), dtype),
    )
    return path, record


def trace(structure, data, world, n_table, origins, dirs, column, power, bounces: int):
    """Trace ray-wavelengths through dielectrics to the first other surface (pure).

    Each of `bounces + 1` steps carries every ray to its next surface
    (`raycast.nearest_hit`): at a dielectric it refracts or is totally internally
    reflected (`dielectric.interact`), at any other surface it ends and, on the lit
    side, deposits its power. Once no ray is alive, the remaining steps are skipped.

    **Arguments:**

    - `world`: the scene's `World`.
    - `n_table`: (M, W) each material's index at each of W wavelengths
      (`dielectric.index_table`).
    - `origins`, `dirs`: (P, 3) rays (unit directions); `column`: (P,) int, each
      ray's wavelength as a column of `n_table`; `power`: (P,) emitted power.
    - `bounces`: the most dielectric surfaces a ray passes (static); a ray that
      meets one more is dropped.

    **Returns:**

    `(Deposit, Events)`.
    """
    dielectric_mask, fresnel_mask = (jnp.asarray(a) for a in _material_mask(structure))
    surfaces = _Surfaces(
        world.tri,
        world.normal,
        data["tri_material"],
        dielectric_mask,
        fresnel_mask,
        n_table,
        column,
        structure.ray_eps,
    )

    def step(path, b):
        # A prism's rays end on a wall after two refractions: the remaining
        # bounces are skipped once no ray is alive (differentiable; under `vmap`
        # both branches run).
        return jax.lax.cond(
            jnp.any(path.alive), functools.partial(_bounce, surfaces, bounces), _idle, path, b
        )

    path, events = jax.lax.scan(step, _start(origins, dirs, power), jnp.arange(bounces + 1))
    return path.deposit, events


def trace_beam(structure, data, params, world, b: int, wavelengths, bins):
    """Trace every ray of beam `b` at the given wavelengths (pure).

    **Arguments:**

    - `world`: the scene's `World`; `b`: the beam's index (static).
    - `wavelengths`, `bins`: (W,) the wavelengths traced and the bin of each
      (as for `beam_rays`).

    **Returns:**

    `(column, power, Deposit, Events)` over `rays * W` ray-wavelengths, ray-major:
    each one's index into `wavelengths`, its emitted power, and `trace`'s result.
    """
    origins, dirs, column, power = beam_rays(structure, data, params, b, wavelengths, bins)
    n_table = dielectric.index_table(structure, params, wavelengths)
    bounces = structure.optics.beam_bounces[b]

    devices = structure.devices
    if devices == 1:
        dep, events = trace(structure, data, world, n_table, origins, dirs, column, power, bounces)
        return column, power, dep, events

    def share(rows):  # Events are (bounces + 1, P): ray-major while split
        dep, events = trace(structure, data, world, n_table, *rows, bounces)
        return dep, jax.tree_util.tree_map(lambda a: jnp.swapaxes(a, 0, 1), events)

    dep, events = split_map(share, (origins, dirs, column, power), devices)
    return column, power, dep, jax.tree_util.tree_map(lambda a: jnp.swapaxes(a, 0, 1), events)


def _texel_area(data, world):
    """(T,) world area of one texel of each triangle (its parallelogram / texel count)."""
    cells = (data["res_s"] * data["res_t"]).astype(world.tri.dtype)
    return 2 * face_areas(world.tri) / cells


def splat_weights(data, index, u, v, sigma: float):
    """Texels and weights of the Gaussian splat kernel at points of triangles.

    The kernel is `g(ρ²) − g(c²) − g'(c²) (ρ² − c²)` with `g(s) = exp(−s / 2)`,
    `ρ = r / σ < c` (c = 3) and `r` the distance in texels from the point to a
    texel's centre: the Gaussian less its tangent (in ρ²) at the cut, so that
    the kernel and its slope both vanish there and the splat is C¹ in where a
    ray lands. It runs over the texels of the same triangle whose lower corner
    lies in it (`i / res_s + j / res_t <= 1`), normalised to sum to one.
    Differentiable in `u` and `v`.

    **Arguments:**

    - `index`: (P,) triangles (valid indices); `u`, `v`: (P,) barycentrics.
    - `sigma`: the kernel's width in texels (static).

    **Returns:**

    `(texels (P, K), weights (P, K))`, K = (2 ceil(3 σ))²; unused entries have
    weight 0 (and texel 0).
    """
    h = int(math.ceil(_CUTOFF * sigma))
    rs = data["res_s"][index]
    rt = data["res_t"][index]
    base = data["offset"][index]
    dtype = u.dtype
    x = u * rs.astype(dtype) - 0.5
    y = v * rt.astype(dtype) - 0.5
    i0 = jnp.floor(jax.lax.stop_gradient(x)).astype(jnp.int32)
    j0 = jnp.floor(jax.lax.stop_gradient(y)).astype(jnp.int32)
    off = jnp.arange(-h + 1, h + 1, dtype=jnp.int32)
    i = (i0[:, None] + off[None, :])[:, None, :]  # (P, 1, 2h)
    j = (j0[:, None] + off[None, :])[:, :, None]  # (P, 2h, 1)
    # Separable: exp(-r²/2) = exp(-dx²/2) exp(-dy²/2) and r² = dx² + dy², so the
    # 2h + 2h exponentials of the rows and columns make all (2h)² weights.
    qx = ((i.astype(dtype) - x[:, None, None]) / sigma) ** 2  # (P, 1, 2h)
    qy = ((j.astype(dtype) - y[:, None, None]) / sigma) ** 2  # (P, 2h, 1)
    floor = math.exp(-0.5 * _CUTOFF**2)
    # Minus the tangent at the cut (g' = -g / 2): zero value and zero slope there.
    w = jnp.exp(-0.5 * qx) * jnp.exp(-0.5 * qy) + 0.5 * floor * (qx + qy)
    w = jnp.maximum(w - floor * (1 + 0.5 * _CUTOFF**2), 0)
    rs_, rt_ = rs[:, None, None], rt[:, None, None]
    inside = (i >= 0) & (i < rs_) & (j >= 0) & (j < rt_)
    inside &= i * rt_ + j * rs_ <= rs_ * rt_  # lower corner in the triangle
    w = jnp.where(inside, w, 0).reshape(index.shape[0], -1)
    total = jnp.sum(w, axis=-1, keepdims=True)
    ok = total > 0
    w = jnp.where(ok, w / jnp.where(ok, total, 1), 0)
    texels = jnp.where(inside, base[:, None, None] + j * rs_ + i, 0).reshape(index.shape[0], -1)
    return texels, w


def splat(data, texel_count: int, index, u, v, values, sigma: float, chunk: int = 4096):
    """Add `values` at points of triangles into per-texel sums through the splat kernel.

    **Arguments:**

    - `index`: (P,) triangles (-1: nothing to add); `u`, `v`: (P,) barycentrics.
    - `values`: (P, C) what each point adds (e.g. power per bin, or XYZ).
    - `sigma`: kernel width in texels (static); `chunk`: points per step (memory).

    **Returns:**

    (X, C): `sum_p w_p(texel) values_p`; each point's weights sum to one, so
    the total over texels equals the total of `values` over valid points.
    """
    valid = index >= 0
    safe = jnp.where(valid, index, 0)
    values = jnp.where(valid[:, None], values, 0)
    out = jnp.zeros((texel_count, values.shape[1]), values.dtype)
    n = index.shape[0]
    if n <= chunk:
        t, w = splat_weights(data, safe, u, v, sigma)
        return out.at[t.reshape(-1)].add(
            (w[..., None] * values[:, None, :]).reshape(-1, values.shape[1])
        )
    n_chunks = -(-n // chunk)
    pad = n_chunks * chunk - n

    def split(x):
        x = jnp.concatenate([x, jnp.zeros((pad,) + x.shape[1:], x.dtype)]) if pad else x
        return x.reshape((n_chunks, chunk) + x.shape[1:])

    def body(acc, args):
        s, uu, vv, val = args
        t, w = splat_weights(data, s, uu, vv, sigma)
        return acc.at[t.reshape(-1)].add(
            (w[..., None] * val[:, None, :]).reshape(-1, val.shape[1])
        ), None

    out, _ = jax.lax.scan(body, out, (split(safe), split(u), split(v), split(values)))
    return out


def median_filter(data, values):
    """A 3 x 3 median per channel over each triangle's texel grid (edges clamped)."""
    tri = data["texel_tri"]
    rs, rt = data["res_s"][tri], data["res_t"][tri]
    base = data["texel_base"] if "texel_base" in data else data["offset"][tri]  # two-sided
    local = jnp.arange(tri.shape[0], dtype=jnp.int32) - base
    i, j = local % rs, local // rs
    neighbours = []
    for dj in (-1, 0, 1):
        for di in (-1, 0, 1):
            ii = jnp.clip(i + di, 0, rs - 1)
            jj = jnp.clip(j + dj, 0, rt - 1)
            neighbours.append(values[base + jj * rs + ii])
    return jnp.median(jnp.stack(neighbours), axis=0)


def _splat_rows(data, texel_count: int, sigma: float, rows):
    return splat(data, texel_count, *rows, sigma)


def beam_light(structure, data, params, world, folded):
    """The XYZ every texel reflects of the light all beams deposit: (X, 3) (pure).

    Each beam is traced in its `OpticsStructure.beam_bins` only; the caller
    vouches that its dropped bins are still dark for `params` (`render` checks
    with `check_dark_bins`, `fit` keeps the bins of a free spectrum).

    **Arguments:**

    - `world`: the scene's `World`; `folded`: `materials.fold`'s result (its
      `response`, (M, 3, N), turns deposited irradiance per bin into XYZ).
    """
    o = structure.optics
    area = _texel_area(data, world)
    total = jnp.zeros((structure.texel_count, folded.response.shape[1]), world.tri.dtype)
    for b in range(len(o.beam_names)):
        traced = o.traced_bins(b, structure.grid.bins)
        if not traced:  # a beam dark in every bin emits nothing
            continue
        wl, bins = sample_wavelengths(data["edges"], o.beam_samples[b], traced)
        column, _, dep, _ = trace_beam(structure, data, params, world, b, wl, bins)
        safe = jnp.where(dep.index >= 0, dep.index, 0)
        m = data["tri_material"][safe]
        # Irradiance per nm: the observer's response takes bin-averaged spectral densities.
        k = bins[column]
        width = data["edges"][1:] - data["edges"][:-1]
        irradiance = dep.power / (area[safe] * width[k])
        xyz = folded.response[m, :, k] * irradiance[:, None]
        light = split_sum(
            functools.partial(_splat_rows, data, structure.texel_count, o.beam_sigma[b]),
            (dep.index, dep.u, dep.v, xyz),
            structure.devices,
        )
        if o.beam_median[b]:
            light = median_filter(data, light)
        total = total + light
    return total
