"""Beam pass cost against rays x wavelengths, and the float32 prism deviation error.

    .venv/bin/python -m experiments.bench_beams [--repeats 5] [--rays 16 64 256 1024]
        [--wavelengths 8 32 128]
    .venv/bin/python -m experiments.bench_beams --dark-bins [--bins 34 136]   # seconds

Part 1 times the beam pass of configs/prism.toml (trace through the prism and
splat into the lightmap, XYZ out; world building and spectra included), warm,
for each ray count and number of traced wavelengths (bins x samples per bin;
here `wavelength_samples = 1` and the bins are set to that number), forward and
forward + gradient with respect to the index coefficient, in float32.

Part 2 traces a 60° N-BK7 prism at the F, d and C lines over incidence angles
from 40° to 70° in float32 and prints the largest deviation error against
`δ = θ1 + asin(n sin(A − asin(sin θ1 / n))) − A`, and the minimum-deviation error
against `2 asin(n sin(A / 2)) − A`.

Part 3 (`--dark-bins` runs only this part) times the beam pass of
configs/prism_laser.toml, a 532 nm laser line from a CSV that is zero in all
but one or two bins, with `render.drop_dark_bins` on and off, forward and
forward + gradient, and prints both times and the ray-wavelengths traced. The
lightmaps must agree (checked, relative 1e-5 in float32).

Times are wall-clock; the host sometimes gives only one core's worth of CPU, so
compare numbers from one run.
"""

from __future__ import annotations

import argparse
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

import spectralgrad as sg
from experiments.timing import warm_time
from spectralgrad.geometry.world import build_world
from spectralgrad.optics import dielectric
from spectralgrad.passes import beams
from spectralgrad.spectra.materials import evaluate_spectra, fold

CONFIG = pathlib.Path(__file__).resolve().parents[1] / "configs" / "prism.toml"
LASER = CONFIG.with_name("prism_laser.toml")


def _timed(f, *args, repeats):
    return warm_time(lambda: f(*args), repeats)


def _beam_pass(scene):
    """The jitted beam pass of a scene, and its value and gradient in the index coefficient."""
    s, data = scene.structure, scene.data

    def light(params):
        world = build_world(s, data, params)
        folded = fold(data["cmf"], evaluate_spectra(s, data, params))
        return beams.beam_light(s, data, params, world, folded)

    def loss(coef, params):
        p = sg.replace(params, "materials.glass.index_coefficient", coef)
        return jnp.sum(light(p)[:, 1] ** 2)

    return jax.jit(light), jax.jit(jax.value_and_grad(loss))


def bench_pass(rays_list, wl_list, repeats):
    print("rays  wavelengths  ray-wl    forward ms  fwd+grad ms  µs/ray-wl (fwd)")
    for rays in rays_list:
        for w in wl_list:
            scene = sg.load_scene(
                CONFIG,
                [
                    ("beams.sun.rays", rays),
                    ("wavelengths.bins", w),
                    ("beams.sun.wavelength_samples", 1),
                ],
            )
            fwd, grad = _beam_pass(scene)
            coef = scene.params["materials"]["glass"]["index_coefficient"]
            t_f = _timed(fwd, scene.params, repeats=repeats)
            t_g = _timed(grad, coef, scene.params, repeats=repeats)
            n = rays * w
            print(
                f"{rays:4d}  {w:11d}  {n:7d}  {1e3 * t_f:10.1f}  {1e3 * t_g:11.1f}"
                f"  {1e6 * t_f / n:10.2f}",
                flush=True,
            )


def bench_dark_bins(bins_list, repeats):
    """The laser's beam pass with dark bins dropped and traced, on grids of each bin count."""
    print(f"{LASER.name}: beam pass with render.drop_dark_bins on and off (float32)")
    print("bins  drop   traced bins  ray-wl    forward ms  fwd+grad ms")
    for n in bins_list:
        lights = []
        for drop in (True, False):
            scene = sg.load_scene(LASER, [("wavelengths.bins", n), ("render.drop_dark_bins", drop)])
            o = scene.structure.optics
            traced = len(o.traced_bins(0, n))
            ray_wl = o.beam_rays[0] * o.beam_samples[0] * traced
            fwd, grad = _beam_pass(scene)
            coef = scene.params["materials"]["glass"]["index_coefficient"]
            t_f = _timed(fwd, scene.params, repeats=repeats)
            t_g = _timed(grad, coef, scene.params, repeats=repeats)
            lights.append(np.asarray(fwd(scene.params), np.float64))
            print(
                f"{n:4d}  {'on ' if drop else 'off'}  {traced:5d} of {n:<4d}  {ray_wl:6d}"
                f"  {1e3 * t_f:10.1f}  {1e3 * t_g:11.1f}",
                flush=True,
            )
        scale = np.abs(lights[1]).max()
        diff = np.abs(lights[0] - lights[1]).max() / scale
        print(f"      lightmaps on vs off: max difference {diff:.1e} of the brightest texel")
        if diff > 1e-5:
            raise SystemExit("dropping dark bins changed the beam's light")


def deviation_error():
    cfg = {
        "render": {"precision": "float32", "width": 8, "height": 8, "texel_density": 1.0},
        "materials": {
            "glass": {"type": "dielectric", "index_model": "sellmeier", "glass": "N-BK7"},
            "wall": {"diffuse": 0.5},
        },
        "objects": {
            "room": {"type": "room", "scale": 16.0, "material": "wall"},
            "prism": {"type": "prism", "material": "glass"},
        },
    }
    scene = sg.load_scene(cfg)
    s, data, p = scene.structure, scene.data, scene.params
    world = build_world(s, data, p)
    i = scene.surface_names.index("prism.left_face")
    normal = np.asarray(world.normal[i], np.float64)
    tangent = np.array([-normal[1], normal[0], 0.0])
    tangent *= np.sign(tangent[1])
    mid = np.array([-0.25, math.cos(math.pi / 6) / 6, 0.0])
    theta = np.radians(np.arange(40.0, 70.0, 0.01))
    d = np.cos(theta)[:, None] * -normal + np.sin(theta)[:, None] * tangent
    wl = np.array([486.1327, 587.5618, 656.2725])
    n64 = np.asarray(
        dielectric.index_of_refraction(
            "sellmeier",
            {
                k: np.asarray(v)
                for k, v in zip(("sellmeier_b", "sellmeier_c"), dielectric.GLASSES["N-BK7"])
            },
            wl,
        )
    )
    n_table = dielectric.index_table(s, p, jnp.asarray(wl, jnp.float32))
    r, w = len(theta), len(wl)
    origins = jnp.asarray(np.repeat(mid - 3 * d, w, 0), jnp.float32)
    dirs = jnp.asarray(np.repeat(d, w, 0), jnp.float32)
    column = jnp.tile(jnp.arange(w, dtype=jnp.int32), r)
    trace = jax.jit(beams.trace, static_argnums=(0, 8))
    _, ev = trace(s, data, world, n_table, origins, dirs, column, jnp.ones(r * w, jnp.float32), 4)
    kind = np.asarray(ev.kind)
    ok = (kind[0] == 1) & (kind[1] == 1)
    d_in = np.repeat(d, w, 0)
    d_out = np.asarray(ev.outgoing[1], np.float64)
    measured = np.arctan2(np.linalg.norm(np.cross(d_in, d_out), axis=-1), np.sum(d_in * d_out, -1))
    n = np.tile(n64, r)
    th = np.repeat(theta, w)
    apex = math.radians(60.0)
    expected = th + np.arcsin(n * np.sin(apex - np.arcsin(np.sin(th) / n))) - apex
    err = np.degrees(np.abs(measured - expected))[ok]
    m = measured.reshape(r, w)
    m = np.where(ok.reshape(r, w), m, np.inf)
    min_err = np.degrees(np.abs(m.min(0) - (2 * np.arcsin(n64 * math.sin(apex / 2)) - apex)))
    print(
        f"float32 prism deviation, N-BK7 F/d/C, θ1 40-70° ({ok.sum()} rays): "
        f"max error {err.max():.2e}°, rms {np.sqrt(np.mean(err**2)):.2e}°; "
        f"minimum deviation error {min_err.max():.2e}°"
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--rays", type=int, nargs="+", default=[16, 64, 256, 1024])
    p.add_argument("--wavelengths", type=int, nargs="+", default=[8, 32, 128])
    p.add_argument(
        "--dark-bins", action="store_true", help="only time the laser with dark bins on and off"
    )
    p.add_argument("--bins", type=int, nargs="+", default=[34], help="grids for --dark-bins")
    args = p.parse_args(argv)
    if not args.dark_bins:
        deviation_error()
        bench_pass(args.rays, args.wavelengths, args.repeats)
    bench_dark_bins(args.bins, args.repeats)


if __name__ == "__main__":
    main()
