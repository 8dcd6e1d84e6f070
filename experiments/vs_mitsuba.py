"""spectralgrad against Mitsuba 3 on the same scene: time needed for a given error.

    .venv/bin/python -m experiments.vs_mitsuba                 # full run, about 4 minutes
    .venv/bin/python -m experiments.vs_mitsuba --quick         # smoke run, seconds
    .venv/bin/python -m experiments.vs_mitsuba --reference-passes 16 --no-cache

Both renderers draw `configs/room_direct.toml`: a diffuse room with cubes and
tetrahedra, ColorChecker reflectances, three point lights with blackbody and
Gaussian spectra, direct light with shadows. Mitsuba gets the same world-space
triangles (one PLY file per material, written by `experiments.export`, winding
kept), the same continuous spectra sampled every 1 nm (not spectralgrad's bin
averages) and a box pixel filter, and renders with its `direct` integrator. Both
compute one physical quantity: π × the radiance leaving each surface
(spectralgrad's diffuse term is `Kd × irradiance` without 1/π; Mitsuba's diffuse
BSDF is ρ/π and its point light's `intensity` is a radiant intensity, like
ours), seen by the CIE 1931 2° observer, in linear sRGB. Mitsuba's `hdrfilm`
uses its own 5-nm CIE table (0.1 % from the 1-nm table spectralgrad bins, for
these spectra); `--film specfilm` uses the 1-nm table exactly, at about 1.6x
Mitsuba's cost per sample.

The one reference is Mitsuba with its orthogonal-array sampler at
`--reference-spp` samples per pixel in each of `--reference-passes` independent
passes (their spread gives the reference's own noise), cached in the output
folder. Each renderer is timed warm (median of several runs, Mitsuba with
`dr.sync_thread()`) across its quality knobs: Mitsuba's samples per pixel with
its default (independent) sampler and with the orthogonal-array one, which
converges fastest here; spectralgrad's texel density, supersampling and bins.
The runs of all settings are interleaved in shuffled rounds, so a change in the
machine's load hits both renderers. For each error level it prints the time each
needs (log-log interpolation along each one's Pareto front) and the ratio, and
writes `vs_mitsuba.json`, a time-against-error plot `vs_mitsuba_plot.png` and
the renders side by side, `vs_mitsuba_images.png`, to `experiments/out/`.

Mitsuba is optional (`pip install -e '.[mitsuba]'`; its `llvm_ad_spectral`
variant needs Debian's `libllvm19`, else `scalar_spectral` is used; see
docs/README-mitsuba.md). The export functions here need only spectralgrad.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import os
import pathlib
import random
import statistics
import sys
import time

import numpy as np

import spectralgrad as sg
from experiments import cli, export, metrics, plotting, timing
from spectralgrad.errors import ConfigError
from spectralgrad.spectra import observer, spectrum

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "room_direct.toml"
LIBLLVM = "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1"

# The observer's tabulated range: Mitsuba samples wavelengths over all of it.
OBSERVER_RANGE = (360.0, 830.0)
STEP_NM = 1.0

# (texel density, supersampling, bins): spectralgrad's quality knobs, cheap to dear.
SG_KNOBS = [
    (1.0, 1, 7),
    (2.5, 1, 14),
    (5.0, 1, 21),
    (10.0, 2, 42),
    (10.0, 4, 42),  # adaptive supersampling makes more rays at edges cheap
    (15.0, 4, 42),
    (20.0, 3, 42),
    (30.0, 4, 42),
    (40.0, 6, 84),
    (80.0, 8, 84),
]
# Mitsuba's default sampler, and the one that converges fastest on this scene
# (randomised orthogonal arrays: spp must be the square of a prime).
MITSUBA_SPP = {
    "independent": [1, 4, 16, 64, 256, 1024],
    "orthogonal": [4, 9, 25, 49, 121, 289, 529],
}
LEVELS = (0.10, 0.03, 0.01)

QUICK = {
    "width": 48,
    "height": 36,
    "sg_knobs": [(2.5, 1, 14), (5.0, 2, 21)],
    "mitsuba": {"independent": [1, 4, 16], "orthogonal": [4, 25]},
    "reference_spp": 49,
    "reference_passes": 2,
    "repeats": 2,
    "min_runs": 2,
    "levels": (0.3, 0.1),
}


# ------------------------------------------------------------------ scene export


def check_direct_only(scene) -> None:
    """Refuse a scene whose physics Mitsuba's `direct` integrator would not match.

    Ambient light, specular terms and directional lights have no counterpart in a
    physically based direct-lighting render, so the scene must have none.
    """
    st, params = scene.structure, scene.params
    if float(params["ambient"]["intensity"]) != 0.0:
        raise ConfigError("ambient.intensity", "must be 0 for the Mitsuba comparison")
    for name, has_s in zip(st.material_names, st.material_has_specular):
        if has_s:
            raise ConfigError(f"materials.{name}.specular", "no specular term in this comparison")
    for name, kind in zip(st.light_names, st.light_kinds):
        if kind != "point":
            raise ConfigError(f"lights.{name}.type", "only point lights in this comparison")
    if not st.shadows:
        raise ConfigError("render.shadows", "must be true (Mitsuba always traces shadows)")
    if any(st.object_smooth):
        raise ConfigError("objects", "flat shading only (the PLY files carry no normals)")


def _planck_ratio(wavelengths, temperature):
    c2 = spectrum._C2
    lam = np.asarray(wavelengths, np.float64)
    ref = spectrum.REFERENCE_WAVELENGTH

    def planck(x):
        return x**-5 / np.expm1(c2 / (x * temperature))

    return planck(lam) / planck(ref)


def _on_grid(wl, values, step=STEP_NM):
    """Samples of a tabulated (piecewise-linear, zero outside) spectrum every `step` nm.

    Exact when the tabulated wavelengths lie on the grid (ColorChecker, CIE
    illuminants): the interpolant through the new samples is the same function.
    """
    lo = math.ceil(wl[0] / step) * step
    hi = math.floor(wl[-1] / step) * step
    grid = np.arange(lo, hi + step / 2, step)
    return float(lo), float(hi), np.interp(grid, wl, values)


def spectrum_samples(value, base_dir=ROOT, step=STEP_NM):
    """A config spectrum as continuous samples every `step` nm, for Mitsuba.

    The same definition spectralgrad bins (`spectrum.parse_spectrum`): a number,
    an illuminant name, or a table of type constant, gaussian, blackbody,
    illuminant, colorchecker or csv, times an optional `scale`. Analytic spectra
    cover the observer's range (360-830 nm); tabulated ones cover their data
    and are zero outside it, as spectralgrad treats them.

    **Returns:**

    `(lo, hi, values)`: wavelengths `lo, lo + step, ..., hi` in nm and the values
    there (a `regular` spectrum in Mitsuba's terms).
    """
    lo, hi = OBSERVER_RANGE
    full = np.arange(lo, hi + step / 2, step)
    scale = 1.0
    if isinstance(value, bool) or not isinstance(value, int | float | str | dict):
        raise ConfigError("spectrum", "unsupported spectrum", value)
    if isinstance(value, int | float):
        return lo, hi, np.full(full.shape, float(value))
    if isinstance(value, str):
        value = {"type": "illuminant", "name": value}
    kind = value["type"]
    scale = float(value.get("scale", 1.0))
    if kind == "constant":
        out = lo, hi, np.full(full.shape, float(value["value"]))
    elif kind == "gaussian":
        c, w, p = (
            np.atleast_1d(np.asarray(value[k], np.float64)) for k in ("center", "width", "peak")
        )
        c, w, p = np.broadcast_arrays(c, w, p)
        vals = np.sum(p[:, None] * np.exp(-0.5 * ((full[None] - c[:, None]) / w[:, None]) ** 2), 0)
        out = lo, hi, vals + float(value.get("offset", 0.0))
    elif kind == "blackbody":
        out = lo, hi, _planck_ratio(full, float(value["temperature"]))
    elif kind == "illuminant":
        out = _on_grid(*spectrum.named_illuminant(value["name"]), step)
    elif kind == "colorchecker":
        chart = value.get("chart", spectrum.DEFAULT_CHART)
        out = _on_grid(*spectrum.colorchecker_reflectance(value["name"], chart), step)
    elif kind == "csv":
        out = _on_grid(*spectrum.read_spectrum_csv(pathlib.Path(base_dir) / value["file"]), step)
    else:
        raise ConfigError("spectrum.type", "unsupported spectrum type", kind)
    return out[0], out[1], out[2] * scale


def export_scene(scene, folder) -> dict:
    """Everything Mitsuba needs, as plain data (PLY files written to `folder`).

    **Returns:**

    A JSON-able dict: `camera` (position, look_at, up, vertical fov),
    `lights` (name -> position and the 1-nm radiant intensity spectrum, i.e.
    spectrum × intensity), `materials` (name -> PLY path and the 1-nm diffuse
    reflectance).
    """
    check_direct_only(scene)
    cfg, params = scene.config, scene.params
    desc = {
        "camera": export.camera(scene) | {"exposure": float(params["camera"]["exposure"])},
        "lights": {},
        "materials": {},
    }
    for name in scene.structure.light_names:
        lo, hi, vals = spectrum_samples(cfg["lights"][name]["spectrum"], scene.base_dir)
        intensity = float(params["lights"][name]["intensity"])
        desc["lights"][name] = {
            "position": np.asarray(params["lights"][name]["position"], np.float64).tolist(),
            "spectrum": [lo, hi, (vals * intensity).tolist()],
        }
    for name, path in export.write_meshes(scene, folder).items():
        lo, hi, vals = spectrum_samples(cfg["materials"][name]["diffuse"], scene.base_dir)
        desc["materials"][name] = {"ply": path, "reflectance": [lo, hi, vals.tolist()]}
    return desc


# ------------------------------------------------------------------------- Mitsuba


_MITSUBA: dict = {}


def setup_mitsuba(variant: str | None = None):
    """Import Mitsuba and pick a spectral variant: llvm_ad_spectral, else scalar_spectral.

    **Returns:**

    `(mitsuba, drjit, variant)`; `RuntimeError` if no spectral variant renders.
    """
    if variant in _MITSUBA:
        return _MITSUBA[variant]
    if os.path.exists(LIBLLVM):
        os.environ.setdefault("DRJIT_LIBLLVM_PATH", LIBLLVM)
    import drjit as dr
    import mitsuba as mi

    probe = {
        "type": "scene",
        "integrator": {"type": "direct"},
        "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 2, "height": 2}},
        "sphere": {"type": "sphere"},
    }
    for v in [variant] if variant else ["llvm_ad_spectral", "scalar_spectral"]:
        try:
            mi.set_variant(v)
            # A tiny render proves the variant works (libLLVM loads and compiles).
            mi.render(mi.load_dict(probe), spp=1)
        except Exception as error:  # any failure means: try the next variant
            print(f"Mitsuba variant {v} unavailable: {error}", file=sys.stderr)
            continue
        mi.set_log_level(mi.LogLevel.Error)  # e.g. the samplers' notes on rounding spp
        _MITSUBA[variant] = mi, dr, v
        return _MITSUBA[variant]
    raise RuntimeError("no working Mitsuba spectral variant")


def _regular(spec) -> dict:
    lo, hi, vals = spec
    return {
        "type": "regular",
        "wavelength_min": lo,
        "wavelength_max": hi,
        "values": ", ".join(f"{v:.9g}" for v in vals),
    }


def _film(kind: str, width: int, height: int) -> dict:
    """Mitsuba's film: `hdrfilm` (linear sRGB) or `specfilm` with 1-nm CIE 1931 channels.

    `hdrfilm` in a spectral variant turns each sample into XYZ with Mitsuba's own
    CIE 1931 table (5 nm, linearly interpolated, divided by 106.75) and then to
    linear sRGB, with no white balance. `specfilm` with the three colour matching
    functions at 1 nm as its channels gives exactly the observer spectralgrad bins
    (`∫ L x̄ dλ` etc., unnormalised), at about 1.6x the cost per sample here.
    """
    film = {
        "type": kind,
        "width": width,
        "height": height,
        "rfilter": {"type": "box"},
        "component_format": "float32",
    }
    if kind == "hdrfilm":
        film["pixel_format"] = "rgb"
        return film
    if kind != "specfilm":
        raise ValueError(f"unknown film {kind!r}")
    lo, hi = OBSERVER_RANGE
    grid = np.arange(lo, hi + STEP_NM / 2, STEP_NM)
    wl, cmf = observer._CMF_WAVELENGTHS, observer._CMF_VALUES
    # Channels come out in alphabetical order of their names: x, y, z.
    for k, ch in enumerate("xyz"):
        film[ch] = _regular((lo, hi, np.interp(grid, wl, cmf[:, k])))
    return film


def mitsuba_scene(mi, desc: dict, width: int, height: int, sampler: str, film: str):
    """Load the exported scene into Mitsuba (direct integrator, point lights only)."""
    cam = desc["camera"]
    scene = {
        "type": "scene",
        # Point lights are found only by emitter sampling: BSDF samples add nothing.
        "integrator": {"type": "direct", "emitter_samples": 1, "bsdf_samples": 0},
        "sensor": {
            "type": "perspective",
            "fov": cam["fov"],
            "fov_axis": "y",
            "near_clip": 1e-3,
            "to_world": mi.ScalarTransform4f().look_at(
                origin=cam["position"], target=cam["look_at"], up=cam["up"]
            ),
            "film": _film(film, width, height),
            "sampler": {"type": sampler, "sample_count": 4},
        },
    }
    for name, light in desc["lights"].items():
        scene[f"light_{name}"] = {
            "type": "point",
            "position": light["position"],
            "intensity": _regular(light["spectrum"]),
        }
    for name, mat in desc["materials"].items():
        scene[f"shape_{name}"] = {
            "type": "ply",
            "filename": mat["ply"],
            "face_normals": True,
            "bsdf": {"type": "diffuse", "reflectance": _regular(mat["reflectance"])},
        }
    return mi.load_dict(scene)


def mitsuba_to_srgb(raw, film: str, exposure: float = 1.0) -> np.ndarray:
    """Mitsuba's film to spectralgrad's image: π × radiance, linear sRGB, times exposure.

    π turns the radiance of a Lambertian surface (Mitsuba's diffuse BSDF is ρ/π)
    into spectralgrad's Phong value `Kd × irradiance`.
    """
    raw = np.asarray(raw, np.float64)
    if film == "specfilm":
        raw = (raw / observer.Y_NORM) @ observer.XYZ_TO_LINEAR_SRGB.T
    return raw * (math.pi * exposure)


class MitsubaRenderer:
    """Renders the exported scene at a given spp with fresh seeds, synchronously."""

    def __init__(self, desc, width, height, sampler, film="hdrfilm", variant=None):
        self.mi, self.dr, self.variant = setup_mitsuba(variant)
        self.scene = mitsuba_scene(self.mi, desc, width, height, sampler, film)
        self.exposure = desc["camera"]["exposure"]
        self.sampler, self.film = sampler, film
        self._seed = 1

    def run(self, spp: int, seed: int | None = None):
        """One render; returns the (unconverted) drjit tensor after it has finished."""
        if seed is None:
            seed, self._seed = self._seed, self._seed + 1
        img = self.mi.render(self.scene, spp=spp, seed=seed)
        self.dr.eval(img)
        self.dr.sync_thread()
        return img

    def image(self, tensor) -> np.ndarray:
        return mitsuba_to_srgb(np.array(tensor), self.film, self.exposure)


# -------------------------------------------------------------------- spectralgrad


class SpectralgradRenderer:
    """A full (lightmap + camera) spectralgrad render at fixed static knobs."""

    def __init__(self, config, density, supersampling, bins, width, height, chunk=None):
        self.knobs = (density, supersampling, bins)
        self.scene = sg.load_scene(
            config,
            [
                ("render.texel_density", density),
                ("render.supersampling", supersampling),
                ("wavelengths.bins", bins),
                ("render.width", width),
                ("render.height", height),
            ]
            + ([("render.chunk", chunk)] if chunk else []),
        )
        check_direct_only(self.scene)
        t = time.perf_counter()
        timing.full_render(self.scene)
        self.first_call_s = time.perf_counter() - t

    def run(self):
        return timing.full_render(self.scene)

    def image(self, out) -> np.ndarray:
        return np.asarray(out, np.float64)

    def camera_only_s(self, repeats=3) -> float:
        from spectralgrad.passes import compose as renderer

        st, data, params = self.scene.structure, self.scene.data, self.scene.params
        lm = renderer.lightmap_jit(st, data, params)
        return timing.warm_time(
            lambda: renderer.camera_jit(st, data, params, lm), repeats, warmup=False
        )


# ------------------------------------------------------------------------ the run


def _reference(desc, args, out):
    """Mitsuba at `args.reference_spp` x `args.reference_passes`, cached by scene and settings.

    **Returns:**

    `(image, info)`: the mean of the passes, and a dict with the reference's own
    relative noise (the spread of the passes over the square root of their number).
    """
    plies = [
        hashlib.sha256(pathlib.Path(m["ply"]).read_bytes()).hexdigest()
        for m in desc["materials"].values()
    ]
    settings = [
        args.width,
        args.height,
        args.reference_sampler,
        args.reference_spp,
        args.reference_passes,
        args.film,
    ]
    key = json.dumps(
        [
            desc["camera"],
            desc["lights"],
            {k: m["reflectance"] for k, m in desc["materials"].items()},
            plies,
            settings,
        ]
    )
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    path = out / f"vs_mitsuba_reference_{digest}.npz"
    if path.exists() and not args.no_cache:
        z = np.load(path)
        info = json.loads(str(z["info"]))
        print(f"reference: {path.name} (cached)")
        return z["image"], info | {"cached": True}
    mr = MitsubaRenderer(
        desc, args.width, args.height, args.reference_sampler, args.film, args.variant
    )
    passes = []
    t = time.perf_counter()
    for k in range(args.reference_passes):
        passes.append(mr.image(mr.run(args.reference_spp, seed=10**9 + k)))
    seconds = time.perf_counter() - t
    passes = np.asarray(passes)
    mean = passes.mean(axis=0)
    k = len(passes)
    noise = (
        float(np.sqrt(np.mean(passes.var(axis=0, ddof=1)) / k / np.mean(mean**2)))
        if k > 1
        else float("nan")
    )
    info = {
        "renderer": f"Mitsuba {mr.mi.__version__} {mr.variant}",
        "sampler": args.reference_sampler,
        "film": args.film,
        "spp": args.reference_spp * k,
        "passes": k,
        "relative_noise": noise,
        "seconds": seconds,
    }
    np.savez(path, image=mean, info=json.dumps(info))
    print(
        f"reference: {info['spp']} spp ({args.reference_sampler}) in {seconds:.1f} s, "
        f"own relative noise {noise:.2e}"
    )
    return mean, info | {"cached": False}


def _extrapolate(jobs, level):
    """Mitsuba beyond its dearest setting: error ~ spp^-b, time ~ spp.

    `b` is fitted (log-log least squares) to the three highest spp measured, and
    the time per sample is the highest spp's. Marked "extrapolated" in the table.
    """
    pts = sorted((j["spp"], j["rel_rmse"], j["time_s"]) for j in jobs)[-3:]
    b = -metrics.power_law([p[0] for p in pts], [p[1] for p in pts])[0]
    spp, err, seconds = pts[-1]
    if b <= 0:
        return None
    return seconds * (err / level) ** (1 / b)


def run(args):
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    base = sg.load_scene(
        args.config, [("render.width", args.width), ("render.height", args.height)]
    )
    desc = export_scene(base, out / "vs_mitsuba_scene")
    reference, ref_info = _reference(desc, args, out)
    jobs, mr = _jobs(args, desc)
    _time_jobs(jobs, reference, args)
    groups = {"spectralgrad": [j for j in jobs if j["renderer"] == "spectralgrad"]}
    for sampler in args.mitsuba:
        groups[f"mitsuba/{sampler}"] = [j for j in jobs if j.get("sampler") == sampler]
    fronts = {
        k: metrics.pareto([(j["time_s"], j["rel_rmse"], j) for j in v]) for k, v in groups.items()
    }
    extrapolate = {
        name: functools.partial(_extrapolate, group)
        for name, group in groups.items()
        if name != "spectralgrad" and len(group) >= 3
    }
    levels = metrics.times_at_levels(fronts, args.levels, extrapolate)

    best = min(groups["spectralgrad"], key=lambda j: j["rel_rmse"])
    results = {
        "config": str(args.config),
        "image": [args.width, args.height],
        "error": "relative RMSE: RMS(image - reference) / RMS(reference), linear sRGB",
        "reference": ref_info,
        "mitsuba": {
            "version": mr.mi.__version__,
            "variant": mr.variant,
            "film": args.film,
            "integrator": "direct (emitter_samples 1, bsdf_samples 0), box filter",
        },
        **timing.environment(),
        "spectralgrad_chunk": args.chunk,
        "best_spectralgrad_vs_reference": best["rel_rmse"],
        "runs": [{k: v for k, v in j.items() if k not in ("obj", "run", "image")} for j in jobs],
        "levels": levels,
    }
    _print_tables(results, jobs, list(fronts))
    (out / "vs_mitsuba.json").write_text(json.dumps(results, indent=2))
    draw_plot(out / "vs_mitsuba_plot.png", jobs, fronts, args.levels, ref_info["relative_noise"])
    draw_images(out / "vs_mitsuba_images.png", jobs, reference, args.levels)
    print(f"wrote {out}/vs_mitsuba.json, vs_mitsuba_plot.png, vs_mitsuba_images.png")
    return results


def _jobs(args, desc):
    """One job per Mitsuba sampler and spp, and per spectralgrad knob setting.

    **Returns:**

    `(jobs, the last MitsubaRenderer)`: each job a dict with the renderer's
    knobs, `obj` (the renderer), `run` (one render) and empty `times` and
    `errors` lists.
    """
    jobs = []
    for sampler, spps in args.mitsuba.items():
        mr = MitsubaRenderer(desc, args.width, args.height, sampler, args.film, args.variant)
        for spp in spps:
            if spp <= 128:
                mr.run(spp)  # warm-up: compiles this spp's kernel (about 0.3 s)
            # (above 128 spp the compile is a few per cent of one run; the median drops it)
            jobs.append(
                {
                    "renderer": "mitsuba",
                    "sampler": sampler,
                    "spp": spp,
                    "obj": mr,
                    "run": (lambda mr=mr, spp=spp: mr.run(spp)),
                    "times": [],
                    "errors": [],
                }
            )
    print(f"Mitsuba {mr.mi.__version__}, variant {mr.variant}, film {args.film}")
    for density, ss, bins in args.sg_knobs:
        r = SpectralgradRenderer(
            args.config, density, ss, bins, args.width, args.height, args.chunk
        )
        jobs.append(
            {
                "renderer": "spectralgrad",
                "texel_density": density,
                "supersampling": ss,
                "bins": bins,
                "texels": r.scene.structure.texel_count,
                "first_call_s": r.first_call_s,
                "obj": r,
                "run": r.run,
                "times": [],
                "errors": [],
            }
        )
    return jobs, mr


def _time_jobs(jobs, reference, args):
    """Time the jobs in interleaved rounds; each job's time, error and mean ΔE2000."""

    def keep_error(job, out):
        img = job["obj"].image(out)
        if job["renderer"] == "mitsuba" or not job["errors"]:
            # Mitsuba's error differs per seed: keep each (their RMS is reported).
            job["errors"].append(metrics.relative_rmse(img, reference))
            job["image"] = img

    timing.time_interleaved(
        jobs,
        lambda job: job["run"](),
        args.repeats,
        random.Random(0),
        min_runs=args.min_runs,
        budget_s=args.job_budget,
        after=keep_error,
    )
    for job in jobs:
        job["runs"] = len(job["times"])
        job["time_s"] = statistics.median(job["times"])
        job["rel_rmse"] = float(np.sqrt(np.mean(np.square(job["errors"]))))
        job["mean_delta_e2000"] = metrics.mean_delta_e(job["image"], reference)
        if job["renderer"] == "spectralgrad":
            job["camera_only_s"] = job["obj"].camera_only_s()


def _knobs(j):
    if j["renderer"] == "mitsuba":
        return f"{j['sampler']}, {j['spp']} spp"
    return f"density {j['texel_density']:g}, ss {j['supersampling']}, bins {j['bins']}"


def _print_tables(results, jobs, names):
    print("\nrenderer      knobs                           runs  time (ms)  rel RMSE  mean dE2000")
    for j in jobs:
        print(
            f"{j['renderer']:<13} {_knobs(j):<31} {j['runs']:>4}  {1e3 * j['time_s']:>9.1f}"
            f"  {j['rel_rmse']:>8.4f}  {j['mean_delta_e2000']:>11.3f}"
        )
    ref = results["reference"]
    print(
        f"\nreference: {ref['renderer']}, {ref['sampler']} sampler, {ref['spp']} spp; its own "
        f"relative noise {ref['relative_noise']:.2e} (adds in quadrature to every error)"
    )
    print(f"closest spectralgrad to the reference: {results['best_spectralgrad_vs_reference']:.4f}")

    def cell(r):
        return metrics.level_cell(r, lambda s: f"{1e3 * s:.0f}")

    others = [n for n in names if n != "spectralgrad"]
    head = "rel RMSE  spectralgrad (ms)" + "".join(f"  {n + ' (ms)':>24}  ratio" for n in others)
    print("\n" + head)
    for row in results["levels"]:
        line = f"{100 * row['rel_rmse']:>6.1f} %  {cell(row['spectralgrad']):>17}"
        for n in others:
            ratio = row["ratio"][n]
            mark = ">=" if row["spectralgrad"]["how"] == "at most" else ""
            mark = "~" if row[n]["how"] == "extrapolated" else mark
            line += f"  {cell(row[n]):>24}  " + (f"{mark}{ratio:.0f}x" if ratio else "-")
        print(line)
    print(
        "(<= : even the cheapest setting is better than the level, so the ratio is a lower"
        " bound; ~ : extrapolated, error ~ spp^-b fitted to the three highest spp, time ~ spp)"
    )


# ------------------------------------------------------------------------ figures

COLOURS = {
    "spectralgrad": "#c82828",
    "mitsuba/independent": "#7896e6",
    "mitsuba/orthogonal": "#1432aa",
}


def _font(size=12):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1
        return ImageFont.load_default()


def _group(j):
    return "spectralgrad" if j["renderer"] == "spectralgrad" else f"mitsuba/{j['sampler']}"


def _legend(name):
    if name == "spectralgrad":
        return "spectralgrad (texel density / supersampling / bins)"
    return f"Mitsuba 3, {name.split('/')[1]} sampler (spp)"


def draw_plot(path, jobs, fronts, levels, ref_noise):
    """Time against relative RMSE on log-log axes: every setting, each renderer's front."""
    series, labels, lines, colours = {}, {}, {}, {}
    for name, front in fronts.items():
        mine = [j for j in jobs if _group(j) == name]
        key = _legend(name)
        series[key] = [(j["time_s"], j["rel_rmse"]) for j in mine]
        labels[key] = [
            f"{j['texel_density']:g}/{j['supersampling']}/{j['bins']}"
            if name == "spectralgrad"
            else str(j["spp"])
            for j in mine
        ]
        lines[key] = [(p[0], p[1]) for p in front]
        colours[key] = COLOURS.get(name, "black")
    hlines = [(level, "dashed", "") for level in levels]
    lowest = min([j["rel_rmse"] for j in jobs] + list(levels))
    if ref_noise == ref_noise and ref_noise > 10.0 ** math.floor(math.log10(lowest)):
        hlines.append((ref_noise, "solid", "reference's own noise"))
    plotting.loglog_plot(
        path,
        series,
        "warm time per render (same run, interleaved)",
        "relative RMSE against the one reference (Mitsuba, high spp)",
        lines=lines,
        colours=colours,
        point_labels=labels,
        hlines=hlines,
        xformat=lambda t: f"{t * 1e3:g} ms" if t < 1 else f"{t:g} s",
        yformat=lambda e: f"{100 * e:g} %",
        size=(8.6, 5.8),
    )


def _closest(jobs, group, level):
    cands = [j for j in jobs if _group(j) == group]
    return min(cands, key=lambda j: abs(math.log(j["rel_rmse"] / level)))


def draw_images(path, jobs, reference, levels):
    """spectralgrad | Mitsuba (each sampler) | reference, near the lowest level; |diff| x 10."""
    from PIL import Image, ImageDraw

    level = min(levels)
    h, w = reference.shape[:2]
    scale = max(1, 320 // w)
    panels = []
    for group in sorted(set(map(_group, jobs)), key=lambda g: g != "spectralgrad"):
        j = _closest(jobs, group, level)
        if group == "spectralgrad":
            what = f"sg {j['texel_density']:g}/{j['supersampling']}/{j['bins']}"
        else:
            what = f"Mitsuba {j['sampler'][:5]}. {j['spp']} spp"
        label = f"{what}: {1e3 * j['time_s']:.0f} ms, {100 * j['rel_rmse']:.1f} %"
        panels.append((j["image"], label))
    panels.append((reference, "reference"))
    n = len(panels)
    canvas = Image.new("RGB", (n * w * scale, 2 * h * scale + 44), "white")
    d = ImageDraw.Draw(canvas)
    for k, (im, label) in enumerate(panels):
        for row, tile in enumerate([im, np.abs(im - reference) * 10]):
            pic = Image.fromarray(observer.to_uint8(tile))
            pic = pic.resize((w * scale, h * scale), Image.NEAREST)
            canvas.paste(pic, (k * w * scale, 22 + row * h * scale))
        d.text((k * w * scale + 4, 5), label, fill="black", font=_font(11))
    d.text(
        (4, 2 * h * scale + 26),
        "bottom row: |image - reference| x 10 (linear sRGB, encoded)",
        fill="black",
        font=_font(11),
    )
    canvas.save(path)


# -------------------------------------------------------------------------- CLI


def main(argv=None):
    p = cli.comparison_parser(__doc__, CONFIG, 320, 240)
    p.add_argument("--reference-spp", type=int, default=961, help="spp of each reference pass")
    p.add_argument("--reference-passes", type=int, default=4)
    p.add_argument("--reference-sampler", default="orthogonal")
    p.add_argument("--film", default="hdrfilm", choices=["hdrfilm", "specfilm"])
    p.add_argument("--repeats", type=int, default=5, help="most timed runs per setting")
    p.add_argument("--min-runs", type=int, default=3, help="fewest timed runs per setting")
    p.add_argument(
        "--job-budget",
        type=float,
        default=10.0,
        help="seconds per setting after which it stops at --min-runs",
    )
    p.add_argument(
        "--chunk",
        type=int,
        default=16384,
        help="spectralgrad's render.chunk (rays per batch; changes speed, not the image)",
    )
    p.add_argument("--variant", help="Mitsuba variant (default: llvm_ad_spectral if it works)")
    p.add_argument("--no-cache", action="store_true", help="re-render the reference")
    settings = {"sg_knobs": SG_KNOBS, "mitsuba": MITSUBA_SPP}
    return run(cli.parse_comparison(p, argv, LEVELS, settings, QUICK))


if __name__ == "__main__":
    main()
