"""spectralgrad against LuxCoreRender on the prism rainbow: time needed for a given error.

    .venv/bin/python -m experiments.vs_luxcore                        # full run, ~12 minutes
    .venv/bin/python -m experiments.vs_luxcore --quick                # smoke run, seconds
    .venv/bin/python -m experiments.vs_luxcore --luxcore-seconds 1200 # longer LuxCore runs

Both renderers draw `configs/prism_luxcore.toml`: a narrow cone of white light
from a point meets a 60° prism of Cauchy glass (n = A + B/λ², λ in µm) at
minimum deviation; the rainbow falls on a white screen in front of the right
wall of the 10 × 10 × 10 room; the camera (256 × 256) sees only the screen.
LuxCore gets the same world-space triangles (one PLY file per material, written
by `experiments.export`), glass with `interiorior = A`, `cauchyb = B`, a
`spot` light with the beam's position, target and half the cone's angle, matte
walls, and renders with its light tracer (`LIGHTCPU`): its path tracer finds no
caustic from a point light.

**Error.** Each renderer is measured against its own converged result, on the
rainbow region (pixels whose reference is above 2 % of its 99.5th percentile),
as relative RMSE over the three linear-sRGB channels. Hue is not compared:
LuxCore turns a sampled wavelength into RGB its own way.

- LuxCore: two independent runs (seeds 1 and 2) of `--luxcore-seconds / 2`
  each, the film read at 1, 2, 4, ... seconds. A snapshot of one run is
  compared with the other run's final film; that film's own noise ν (half the
  squared difference of the two final films) is subtracted in quadrature:
  `ε(t)² = |a(t) − B|² − ν²`. Where 1 % is not reached, the time is
  extrapolated with the slope of log ε against log t fitted to the snapshots
  from 4 s on, and marked `~`.
- spectralgrad is deterministic: its error comes from its knobs (bins, beam
  rays, the screen's texel density, splat width, supersampling), against a
  render at much higher settings; the room and the prism keep the config's
  coarse texels. Each setting is timed warm (lightmap + beam + camera pass,
  the whole image), median of several runs; the timing rounds are interleaved
  with the two LuxCore runs so that a change in the machine's load hits both.

**Geometry.** The same scene with non-dispersive glass of index n(λ) (B = 0,
A = n(λ)) puts a single-wavelength spot on the screen in both renderers; the
luminance-weighted centroids of the spots at 450, 550 and 650 nm are compared
in pixels, and so is the rainbow's extent along the dispersion direction (the
5 % and 95 % quantiles of its luminance, which LuxCore weights by its own
wavelength-to-RGB mapping, so they differ by more than the spots do).

Writes `vs_luxcore.json`, `vs_luxcore_images.png` (the two rainbows side by
side, each scaled to its own brightness, and the single-wavelength spots) and
`vs_luxcore_plot.png` (time against error) to `experiments/out/`. LuxCore is
optional (`pip install -e '.[luxcore]'`); the export needs only spectralgrad.
"""

from __future__ import annotations

import concurrent.futures
import json
import math
import multiprocessing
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

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "prism_luxcore.toml"
LEVELS = (0.10, 0.03, 0.01)
MONO_NM = (450.0, 550.0, 650.0)

# (bins, wavelength samples per bin, beam rays, the screen's texel density, splat sigma
# in texels, supersampling): spectralgrad's knobs, cheap to dear.
SG_KNOBS = [
    (8, 2, 256, 50.0, 1.0, 1),
    (17, 1, 512, 100.0, 1.0, 1),
    (34, 1, 1024, 100.0, 1.0, 1),
    (34, 1, 2048, 150.0, 1.0, 2),
    (68, 1, 2048, 200.0, 1.0, 2),
    (68, 1, 4096, 250.0, 1.0, 2),
    (80, 1, 4096, 250.0, 1.0, 2),
    (96, 1, 4096, 250.0, 1.0, 2),
    (68, 2, 4096, 250.0, 1.0, 3),
]
SG_REFERENCE = (136, 4, 8192, 300.0, 1.0, 6)
SNAPSHOTS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024, 2048)

QUICK = {
    "width": 64,
    "height": 64,
    "sg_knobs": [(8, 2, 256, 50.0, 1.0, 1), (17, 2, 1024, 100.0, 1.0, 1)],
    "sg_reference": (34, 4, 2048, 150.0, 1.0, 2),
    "luxcore_seconds": 4.0,
    "snapshots": (0.5, 1, 2),
    "mono_seconds": 1.0,
    "mono_nm": (450.0, 650.0),
    "repeats": 2,
    "levels": (0.3, 0.1),
}


# ------------------------------------------------------------------ scene export


def _glass(scene) -> tuple[str, float, float]:
    """The one dielectric material: (name, A, B); only Cauchy glass with C = 0 is allowed."""
    st, cfg, params = scene.structure, scene.config, scene.params
    names = [n for n in st.material_names if cfg["materials"][n].get("type") == "dielectric"]
    if len(names) != 1:
        raise ConfigError("materials", "exactly one dielectric material in this comparison")
    name = names[0]
    if cfg["materials"][name].get("index_model") != "cauchy":
        raise ConfigError(f"materials.{name}.index_model", "must be cauchy (LuxCore's cauchyb)")
    p = params["materials"][name]
    if float(p["cauchy_c"]) != 0.0:
        raise ConfigError(f"materials.{name}.cauchy_c", "must be 0 (LuxCore has no C term)")
    return name, float(p["cauchy_a"]), float(p["cauchy_b"])


def check_comparable(scene) -> None:
    """Refuse what LuxCore's light tracer would render differently.

    One cone beam (a spot light), no lamps, no ambient light, no specular terms,
    constant diffuse reflectances, flat shading, one Cauchy glass.
    """
    st, cfg, params = scene.structure, scene.config, scene.params
    if float(params["ambient"]["intensity"]) != 0.0:
        raise ConfigError("ambient.intensity", "must be 0: only the beam lights the scene")
    if st.light_names:
        raise ConfigError("lights", "no lamps: only the beam lights the scene")
    beams = list(cfg.get("beams", {}))
    if len(beams) != 1 or cfg["beams"][beams[0]].get("pattern") != "cone":
        raise ConfigError("beams", "exactly one beam, pattern = cone (LuxCore's spot light)")
    if any(st.object_smooth):
        raise ConfigError("objects", "flat shading only (the PLY files carry no normals)")
    glass = _glass(scene)[0]
    for name, has_s in zip(st.material_names, st.material_has_specular):
        if has_s:
            raise ConfigError(f"materials.{name}.specular", "no specular term in this comparison")
        if name != glass and not isinstance(cfg["materials"][name].get("diffuse"), int | float):
            raise ConfigError(f"materials.{name}.diffuse", "a constant reflectance (a number)")


def export_scene(scene, folder) -> dict:
    """Everything LuxCore needs, as plain data (PLY files written to `folder`).

    **Returns:**

    A JSON-able dict: `camera` (position, look_at, up, fov in degrees, the
    image's width and height), `glass` (material name, Cauchy A and B in µm²),
    `spot` (position, target, half angle in degrees) and `materials` (name ->
    PLY path and the diffuse reflectance, `None` for the glass).
    """
    check_comparable(scene)
    cfg, params = scene.config, scene.params
    glass, a, b = _glass(scene)
    beam = next(iter(cfg["beams"]))
    bp = params["beams"][beam]
    desc = {
        "camera": export.camera(scene)
        | {"width": scene.structure.width, "height": scene.structure.height},
        "glass": {"material": glass, "cauchy_a": a, "cauchy_b": b},
        "spot": {
            "position": np.asarray(bp["position"], np.float64).tolist(),
            "target": np.asarray(bp["target"], np.float64).tolist(),
            "half_angle": float(bp["spread"]) / 2,
        },
        "materials": {},
    }
    for name, path in export.write_meshes(scene, folder).items():
        kd = None if name == glass else float(cfg["materials"][name]["diffuse"])
        desc["materials"][name] = {"ply": path, "reflectance": kd}
    return desc


def cauchy_index(a: float, b: float, nm: float) -> float:
    """n(λ) = A + B / λ², λ in µm (the Cauchy model both renderers use)."""
    return a + b / (nm / 1000.0) ** 2


def luxcore_properties(desc, seed=1, threads=None, halt_s=None, mono_nm=None):
    """LuxCore's render-config and scene properties (text) for the exported scene.

    `mono_nm` replaces the dispersive glass by one of fixed index n(λ).
    """
    v = " ".join
    cam = desc["camera"]
    g = desc["glass"]
    a, b = g["cauchy_a"], g["cauchy_b"]
    if mono_nm is not None:
        a, b = cauchy_index(a, b, mono_nm), 0.0
    lines = [
        "scene.camera.type = perspective",
        f"scene.camera.lookat.orig = {v(f'{x:.9g}' for x in cam['position'])}",
        f"scene.camera.lookat.target = {v(f'{x:.9g}' for x in cam['look_at'])}",
        f"scene.camera.up = {v(f'{x:.9g}' for x in cam['up'])}",
        f"scene.camera.fieldofview = {cam['fov']:.9g}",
        "scene.lights.spot.type = spot",
        f"scene.lights.spot.position = {v(f'{x:.9g}' for x in desc['spot']['position'])}",
        f"scene.lights.spot.target = {v(f'{x:.9g}' for x in desc['spot']['target'])}",
        f"scene.lights.spot.coneangle = {desc['spot']['half_angle']:.9g}",
        "scene.lights.spot.conedeltaangle = 0.0",
        "scene.lights.spot.color = 1 1 1",
        "scene.lights.spot.gain = 1 1 1",
    ]
    for name, mat in desc["materials"].items():
        lines += [
            f"scene.shapes.{name}.type = mesh",
            f'scene.shapes.{name}.ply = "{mat["ply"]}"',
            f"scene.objects.{name}.shape = {name}",
            f"scene.objects.{name}.material = {name}",
        ]
        if name == g["material"]:
            lines += [
                f"scene.materials.{name}.type = glass",
                # The Fresnel-reflected share is not followed (as spectralgrad's beams).
                f"scene.materials.{name}.kr = 0 0 0",
                f"scene.materials.{name}.kt = 1 1 1",
                f"scene.materials.{name}.exteriorior = 1.0",
                f"scene.materials.{name}.interiorior = {a:.9g}",
                f"scene.materials.{name}.cauchyb = {b:.9g}",
            ]
        else:
            kd = mat["reflectance"]
            lines += [
                f"scene.materials.{name}.type = matte",
                f"scene.materials.{name}.kd = {kd:.9g} {kd:.9g} {kd:.9g}",
            ]
    scene_text = "\n".join(lines) + "\n"
    config = [
        "renderengine.type = LIGHTCPU",
        f"renderengine.seed = {int(seed)}",
        "sampler.type = RANDOM",
        # spot -> glass -> glass -> screen, plus a few total internal reflections;
        # the camera sees light on its first diffuse surface (as spectralgrad's beam).
        "light.maxdepth = 8",
        "path.clamping.variance.maxvalue = 0",
        f"film.width = {cam['width']}",
        f"film.height = {cam['height']}",
        "film.filter.type = BOX",
        "film.filter.width = 0.5",
        "film.imagepipelines.0.0.type = TONEMAP_LINEAR",
        "film.imagepipelines.0.0.scale = 1.0",
        "film.outputs.0.type = RGB_IMAGEPIPELINE",
        "film.outputs.0.filename = unused.exr",
        "batch.haltspp = 0",
        f"batch.halttime = {0 if halt_s is None else float(halt_s):.6g}",
    ]
    if threads:
        config.append(f"native.threads.count = {int(threads)}")
    return "\n".join(config) + "\n", scene_text


_INIT = []
LOG = {"path": None}


class _LuxLog:
    """Send LuxCore's log (it writes to file descriptor 1) to `LOG["path"]`, if set."""

    def __enter__(self):
        self.saved = None
        if LOG["path"]:
            sys.stdout.flush()
            self.saved = os.dup(1)
            fd = os.open(LOG["path"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
            os.dup2(fd, 1)
            os.close(fd)
        return self

    def __exit__(self, *exc):
        if self.saved is not None:
            os.dup2(self.saved, 1)
            os.close(self.saved)


def _pyluxcore():
    import pyluxcore

    if not _INIT:
        # No Python log handler: with one, WaitForDone() deadlocks (MEASUREMENTS.md).
        pyluxcore.Init()
        _INIT.append(True)
    return pyluxcore


def luxcore_render(desc, seconds, snapshots=(), seed=1, threads=None, mono_nm=None):
    """One LuxCore run of `seconds` (wall clock from Start), the film read at each snapshot.

    The run is in a child process of its own, started fresh (`spawn`): loading
    pyluxcore's library replaces the process's `malloc` with TBB's malloc
    proxy, and memory that JAX's runtime took before is then handed to the
    other allocator, so a process that renders with both aborts at exit
    ("free(): invalid pointer", exit 134). The child imports no JAX work.

    **Returns:**

    `(snaps, info)`: `snaps` a list of dicts `{"t": wall seconds since Start() was
    called, "engine_s", "samples", "image" (H, W, 3) linear RGB, top row first}`,
    the last one at the end of the run; `info` the version and threads.
    """
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=context) as child:
        args = (desc, seconds, tuple(snapshots), seed, threads, mono_nm, LOG["path"])
        return child.submit(_luxcore_render, *args).result()


def _luxcore_render(desc, seconds, snapshots, seed, threads, mono_nm, log_path):
    """`luxcore_render`'s run, in the child process."""
    LOG["path"] = log_path
    with _LuxLog():
        lux = _pyluxcore()
        config_text, scene_text = luxcore_properties(desc, seed, threads, None, mono_nm)
        scene = lux.Scene()
        scene.Parse(lux.Properties().SetFromString(scene_text))
        config = lux.RenderConfig(lux.Properties().SetFromString(config_text), scene)
        session = lux.RenderSession(config)
    w, h = desc["camera"]["width"], desc["camera"]["height"]

    def grab(t0):
        session.UpdateStats()
        stats = session.GetStats()
        buf = np.zeros((h, w, 3), np.float32)
        session.GetFilm().GetOutputFloat(lux.FilmOutputType.RGB_IMAGEPIPELINE, buf)
        return {
            "t": time.perf_counter() - t0,
            "engine_s": stats.Get("stats.renderengine.time").GetFloat(),
            "samples": stats.Get("stats.renderengine.total.samplecount").GetFloat(),
            # LuxCore's film has its first row at the bottom.
            "image": np.ascontiguousarray(buf[::-1].astype(np.float64)),
        }

    snaps = []
    with _LuxLog():
        t0 = time.perf_counter()
        session.Start()
        try:
            for s in [s for s in sorted(snapshots) if s < seconds] + [seconds]:
                while time.perf_counter() - t0 < s:
                    time.sleep(min(0.05, max(0.0, s - (time.perf_counter() - t0))))
                snaps.append(grab(t0))
        finally:
            session.Stop()
    info = {"version": lux.Version(), "threads": threads or os.cpu_count(), "seed": seed}
    return snaps, info


# -------------------------------------------------------------------- spectralgrad


def knob_overrides(knobs, width, height) -> list[tuple[str, object]]:
    """The config overrides for one knob setting at an image size.

    The density knob sets the screen's texels only (`objects.screen.texel_density`,
    and a cap that lets its 2-unit edges have all of them); the room's walls and the
    prism keep the config's coarse `render.texel_density`.
    """
    bins, samples, rays, density, sigma, ss = knobs
    return [
        ("wavelengths.bins", bins),
        ("beams.spot.wavelength_samples", samples),
        ("beams.spot.rays", rays),
        ("beams.spot.splat_sigma", sigma),
        ("objects.screen.texel_density", density),
        # The screen is 2 units wide: let it have all its texels.
        ("objects.screen.max_texture_resolution", max(2, math.ceil(2 * density))),
        ("render.supersampling", ss),
        ("render.width", width),
        ("render.height", height),
    ]


class SpectralgradRenderer:
    """The whole spectralgrad image (lightmap with the beam pass, then the camera)."""

    def __init__(self, config, knobs, width, height, extra=()):
        self.knobs = tuple(knobs)
        self.scene = sg.load_scene(config, knob_overrides(knobs, width, height) + list(extra))
        t = time.perf_counter()
        self.last = self.run()
        self.first_call_s = time.perf_counter() - t

    def run(self):
        return np.asarray(timing.full_render(self.scene), np.float64)


# ------------------------------------------------------------------------- metrics


def rainbow_mask(reference, fraction=0.02) -> np.ndarray:
    """Pixels whose luminance-like sum exceeds `fraction` of its 99.5th percentile."""
    lum = np.asarray(reference, np.float64).sum(-1)
    return lum > fraction * np.percentile(lum, 99.5)


def centroid(image) -> tuple[float, float]:
    """Luminance-weighted centroid (x, y) in pixels, (0, 0) the top-left pixel's centre."""
    lum = np.clip(np.asarray(image, np.float64).sum(-1), 0, None)
    ys, xs = np.mgrid[: lum.shape[0], : lum.shape[1]]
    return float((lum * xs).sum() / lum.sum()), float((lum * ys).sum() / lum.sum())


def traced_centroid(config, glass, n, width, height, rays=4096) -> tuple[float, float]:
    """Where a single-wavelength spot's centroid should be, from the rays alone.

    The beam is traced through glass of fixed index `n` (`spectralgrad trace`'s
    events), each ray's hit point on the screen projected into the camera and
    weighted by the power it deposits: no lightmap, splat or pixel sampling, so it
    tells which renderer's image sits off the geometry. Same pixel convention as
    `centroid`.
    """
    from spectralgrad.io.beam_paths import trace_paths
    from spectralgrad.passes import camera

    scene = sg.load_scene(
        config,
        [
            (f"materials.{glass}.cauchy_a", n),
            (f"materials.{glass}.cauchy_b", 0.0),
            ("beams.spot.rays", rays),
            ("wavelengths.bins", 1),
            ("render.width", width),
            ("render.height", height),
        ],
    )
    pts, w = [], []
    for path in trace_paths(scene)["paths"]:
        last = path["events"][-1]
        if last["kind"] == "absorb" and path["deposited_power"] > 0:
            pts.append(last["point"])
            w.append(path["deposited_power"])
    cam = {k: np.asarray(v, np.float64) for k, v in scene.params["camera"].items()}
    px = np.asarray(camera.project(np.asarray(pts), width, height, cam), np.float64) - 0.5
    w = np.asarray(w)
    return float(w @ px[:, 0] / w.sum()), float(w @ px[:, 1] / w.sum())


def extent_along(image, origin, axis, quantiles=(0.05, 0.95)) -> list[float]:
    """Luminance quantiles of the projection of pixel positions on `axis` (pixels from origin)."""
    lum = np.clip(np.asarray(image, np.float64).sum(-1), 0, None)
    ys, xs = np.mgrid[: lum.shape[0], : lum.shape[1]]
    s = (xs - origin[0]) * axis[0] + (ys - origin[1]) * axis[1]
    order = np.argsort(s.ravel())
    c = np.cumsum(lum.ravel()[order])
    c /= c[-1]
    return [float(s.ravel()[order][np.searchsorted(c, q)]) for q in quantiles]


def luxcore_curve(run_a, run_b, mask):
    """ε(t) of each snapshot of each run against the other run's final film, noise removed.

    **Returns:**

    `(points, nu2)`: points `(t, ε, seed)` and ν², the squared relative noise of
    one final film (half the squared difference of the two).
    """
    fa, fb = run_a[-1]["image"], run_b[-1]["image"]
    ref = 0.5 * (fa + fb)
    d = (fa - fb)[mask]
    nu2 = float(0.5 * np.sum(d**2) / np.sum(ref[mask] ** 2))
    pts = []
    for seed, run, other in ((1, run_a, fb), (2, run_b, fa)):
        for snap in run[:-1]:
            e2 = metrics.relative_sq_error(snap["image"], other, mask) - nu2
            pts.append((snap["t"], math.sqrt(max(e2, 0.0)), seed))
    return pts, nu2


# ------------------------------------------------------------------------ the run


def _time_sg(jobs, repeats, rng):
    """One round of spectralgrad timings: the settings shuffled, `repeats` runs each."""
    timing.time_interleaved(jobs, lambda job: job["obj"].run(), 1, rng, runs_per_round=repeats)


def _spectralgrad_jobs(args):
    """The spectralgrad reference and one job per knob setting, its error against it.

    **Returns:**

    `(reference image, its seconds, jobs)`; each job holds `knobs`, the renderer
    (`obj`), an empty `times` list and `rel_rmse` on the reference's rainbow.
    """
    w, h = args.width, args.height
    print(f"spectralgrad reference {args.sg_reference} ...", flush=True)
    t = time.perf_counter()
    sg_ref = SpectralgradRenderer(args.config, args.sg_reference, w, h).last
    sg_ref_s = time.perf_counter() - t
    mask_sg = rainbow_mask(sg_ref)
    jobs = []
    for knobs in args.sg_knobs:
        r = SpectralgradRenderer(args.config, knobs, w, h)
        err = math.sqrt(metrics.relative_sq_error(r.last, sg_ref, mask_sg))
        jobs.append({"knobs": list(knobs), "obj": r, "times": [], "rel_rmse": err})
        print(f"  spectralgrad {knobs}: first call {r.first_call_s:.2f} s, error {err:.4f}")
    return sg_ref, sg_ref_s, jobs


def _luxcore_runs(args, desc, cache, jobs, rng, load):
    """LuxCore's two runs (seeds 1 and 2), a round of spectralgrad timings after each.

    With `args.reuse_luxcore` the runs come from `cache`, else they are saved
    there. The 1-minute load average is noted in `load` before each run.

    **Returns:**

    `(runs, info)`: each run a list of snapshots (see `luxcore_render`).
    """
    runs = []
    for seed in (1, 2):
        load[f"luxcore_{seed}"] = os.getloadavg()[0]
        if args.reuse_luxcore:
            z = np.load(cache)
            meta = json.loads(str(z["meta"]))
            snaps = [m | {"image": z[f"run{seed}_{k}"]} for k, m in enumerate(meta[seed - 1])]
            lux_info = json.loads(str(z["info"])) | {"reused": str(cache)}
            print(f"LuxCore run {seed}: reused from {cache.name}")
        else:
            print(f"LuxCore run {seed}: {args.luxcore_seconds / 2:g} s ...", flush=True)
            snaps, lux_info = luxcore_render(
                desc, args.luxcore_seconds / 2, args.snapshots, seed, args.threads
            )
        runs.append(snaps)
        _time_sg(jobs, args.repeats, rng)
    if not args.reuse_luxcore:
        np.savez_compressed(
            cache,
            meta=json.dumps(
                [[{k: v for k, v in s.items() if k != "image"} for s in r] for r in runs]
            ),
            info=json.dumps(lux_info),
            **{f"run{i + 1}_{k}": s["image"] for i, r in enumerate(runs) for k, s in enumerate(r)},
        )
    return runs, lux_info


def _combine_runs(lux_pts):
    """LuxCore's curve: the two runs' points at each snapshot time, combined in quadrature."""
    by_t = {}
    for t_s, e, _seed in lux_pts:
        by_t.setdefault(round(math.log2(max(t_s, 1e-3))), []).append((t_s, e))
    return sorted(
        (statistics.mean(p[0] for p in v), math.sqrt(statistics.mean(p[1] ** 2 for p in v)))
        for v in by_t.values()
    )


def _levels(jobs, lux_curve, slope, intercept, levels):
    """Each renderer's time at each error level (LuxCore's extrapolated along its fit)."""
    sg_front = metrics.pareto([(j["time_s"], j["rel_rmse"], j) for j in jobs])
    extrapolate = {}
    if slope < 0:
        extrapolate["luxcore"] = lambda level: math.exp((math.log(level) - intercept) / slope)
    rows = metrics.times_at_levels(
        {"spectralgrad": sg_front, "luxcore": metrics.pareto(lux_curve)}, levels, extrapolate
    )
    for row in rows:
        row["ratio"] = row["ratio"]["luxcore"]
    return rows


def run(args):
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    LOG["path"] = str(out / "vs_luxcore_luxcore.log")
    w, h = args.width, args.height
    base = sg.load_scene(args.config, [("render.width", w), ("render.height", h)])
    desc = export_scene(base, out / "vs_luxcore_scene")
    _, a, b = _glass(base)
    glass = desc["glass"]["material"]
    rng = random.Random(0)
    load = {"start": os.getloadavg()[0]}

    sg_ref, sg_ref_s, jobs = _spectralgrad_jobs(args)
    # Interleave: spectralgrad timings, LuxCore run 1, timings, LuxCore run 2, timings.
    _time_sg(jobs, args.repeats, rng)
    runs, lux_info = _luxcore_runs(args, desc, out / "vs_luxcore_runs.npz", jobs, rng, load)
    load["end"] = os.getloadavg()[0]
    lux_ref = 0.5 * (runs[0][-1]["image"] + runs[1][-1]["image"])
    mask_lux = rainbow_mask(lux_ref)
    lux_pts, nu2 = luxcore_curve(runs[0], runs[1], mask_lux)

    for job in jobs:
        job["time_s"] = statistics.median(job["times"])
    lux_curve = _combine_runs(lux_pts)
    fit_pts = [p for p in lux_curve if p[0] >= args.fit_from and p[1] > 0] or lux_curve[-3:]
    slope, intercept = metrics.power_law([p[0] for p in fit_pts], [p[1] for p in fit_pts])
    levels = _levels(jobs, lux_curve, slope, intercept, args.levels)

    geometry = measure_geometry(args, desc, sg_ref, lux_ref, a, b)
    results = {
        "config": str(args.config),
        "image": [w, h],
        "error": "relative RMSE on the rainbow region (reference > 2 % of its 99.5th "
        "percentile), linear sRGB, each renderer against its own converged result",
        "glass": {"material": glass, "cauchy_a": a, "cauchy_b_um2": b},
        **timing.environment(),
        "load_average_1min": load,
        "spectralgrad": {
            "knobs": "bins, wavelength samples per bin, beam rays, screen texel density, "
            "splat sigma (texels), supersampling",
            "reference_knobs": list(args.sg_reference),
            "reference_seconds": sg_ref_s,
            "runs": [
                {k: v for k, v in j.items() if k not in ("obj",)}
                | {"first_call_s": j["obj"].first_call_s}
                for j in jobs
            ],
        },
        "luxcore": {
            **lux_info,
            "engine": "LIGHTCPU, RANDOM sampler, light.maxdepth 8, box filter 0.5",
            "seconds_per_run": args.luxcore_seconds / 2,
            "runs": [
                [{k: v for k, v in s.items() if k != "image"} for s in snaps] for snaps in runs
            ],
            "final_film_relative_noise": math.sqrt(nu2),
            "reference_relative_noise": math.sqrt(nu2 / 2),
            "curve": [{"t": t_s, "rel_rmse": e} for t_s, e in lux_curve],
            "points": [{"t": t_s, "rel_rmse": e, "seed": s} for t_s, e, s in lux_pts],
            "fit": {"from_s": args.fit_from, "slope": slope, "intercept": intercept},
        },
        "levels": levels,
        "geometry": geometry,
    }
    print_tables(results)
    draw_plot(out / "vs_luxcore_plot.png", jobs, lux_pts, lux_curve, slope, intercept, args)
    draw_images(out / "vs_luxcore_images.png", sg_ref, lux_ref, geometry)
    for spot in geometry["spots"]:
        del spot["images"]
    (out / "vs_luxcore.json").write_text(json.dumps(results, indent=2))
    print(f"wrote {out}/vs_luxcore.json, vs_luxcore_plot.png, vs_luxcore_images.png")
    return results


def measure_geometry(args, desc, sg_ref, lux_ref, a, b):
    """Single-wavelength spot centroids in both renderers, and the rainbow's extent."""
    w, h = args.width, args.height
    spots = []
    for nm in args.mono_nm:
        n = cauchy_index(a, b, nm)
        glass = desc["glass"]["material"]
        extra = [(f"materials.{glass}.cauchy_a", n), (f"materials.{glass}.cauchy_b", 0.0)]
        sg_img = SpectralgradRenderer(args.config, args.sg_knobs[-1], w, h, extra).last
        snaps, _ = luxcore_render(desc, args.mono_seconds, (), 3, args.threads, mono_nm=nm)
        lux_img = snaps[-1]["image"]
        c_sg, c_lux = centroid(sg_img), centroid(lux_img)
        c_ray = traced_centroid(args.config, glass, n, w, h)
        spots.append(
            {
                "nm": nm,
                "n": n,
                "spectralgrad_px": c_sg,
                "luxcore_px": c_lux,
                "traced_px": c_ray,
                "difference_px": [c_lux[0] - c_sg[0], c_lux[1] - c_sg[1]],
                "distance_px": math.dist(c_sg, c_lux),
                "images": (sg_img, lux_img),
            }
        )
    p0, p1 = np.array(spots[0]["spectralgrad_px"]), np.array(spots[-1]["spectralgrad_px"])
    axis = (p1 - p0) / np.linalg.norm(p1 - p0)
    ext_sg = extent_along(sg_ref, p0, axis)
    ext_lux = extent_along(lux_ref, p0, axis)
    return {
        "spots": spots,
        "dispersion_axis": axis.tolist(),
        "axis_origin_px": p0.tolist(),
        "extent_quantiles": [0.05, 0.95],
        "extent_spectralgrad_px": ext_sg,
        "extent_luxcore_px": ext_lux,
        "extent_difference_px": [ext_lux[0] - ext_sg[0], ext_lux[1] - ext_sg[1]],
        "rainbow_centroid_spectralgrad_px": centroid(sg_ref),
        "rainbow_centroid_luxcore_px": centroid(lux_ref),
    }


def print_tables(results):
    sgr = results["spectralgrad"]
    print("\nspectralgrad knobs (bins, samples, rays, density, sigma, ss)   time (ms)  rel RMSE")
    for j in sgr["runs"]:
        print(f"  {str(tuple(j['knobs'])):<58} {1e3 * j['time_s']:>9.1f}  {j['rel_rmse']:>8.4f}")
    lux = results["luxcore"]
    print(
        f"\nLuxCore {lux['version']} light tracer, 2 runs x {lux['seconds_per_run']:g} s; "
        f"final film's own noise {lux['final_film_relative_noise']:.4f}"
    )
    for p in lux["curve"]:
        print(f"  t = {p['t']:>7.1f} s  rel RMSE {p['rel_rmse']:.4f}")
    f = lux["fit"]
    print(f"  slope of log error on log time (t >= {f['from_s']:g} s): {f['slope']:.3f}")

    def cell(r):
        return metrics.level_cell(r, lambda s: f"{s:.3g}")

    print("\nrel RMSE  spectralgrad (s)  LuxCore (s)   ratio")
    for row in results["levels"]:
        mark = "~" if row["luxcore"]["how"] == "extrapolated" else ""
        mark = ">=" if row["spectralgrad"]["how"] == "at most" else mark
        ratio = f"{mark}{row['ratio']:.0f}x" if row["ratio"] else "-"
        print(
            f"{100 * row['rel_rmse']:>6.1f} %  {cell(row['spectralgrad']):>16}"
            f"  {cell(row['luxcore']):>11}  {ratio:>7}"
        )
    print("(~ : extrapolated along LuxCore's fitted slope; <= : spectralgrad's cheapest setting)")
    g = results["geometry"]
    print("\nsingle-wavelength spot centroids (x, y) in pixels")
    for s in g["spots"]:
        print(
            f"  {s['nm']:.0f} nm (n = {s['n']:.4f}): spectralgrad ({s['spectralgrad_px'][0]:.2f},"
            f" {s['spectralgrad_px'][1]:.2f})  LuxCore ({s['luxcore_px'][0]:.2f},"
            f" {s['luxcore_px'][1]:.2f})  distance {s['distance_px']:.2f} px; traced rays"
            f" ({s['traced_px'][0]:.2f}, {s['traced_px'][1]:.2f})"
        )
    print(
        "rainbow extent along the dispersion axis (5 % - 95 % of luminance, px): spectralgrad "
        f"{g['extent_spectralgrad_px'][0]:.1f} to {g['extent_spectralgrad_px'][1]:.1f}, LuxCore "
        f"{g['extent_luxcore_px'][0]:.1f} to {g['extent_luxcore_px'][1]:.1f}"
    )


# ------------------------------------------------------------------------ figures


def _display(img):
    """Scaled to its own brightness (99.5th percentile of the channel maximum -> 0.9)."""
    img = np.clip(np.asarray(img, np.float64), 0, None)
    return img * (0.9 / max(np.percentile(img.max(-1), 99.5), 1e-30))


def draw_images(path, sg_ref, lux_ref, geometry):
    from PIL import Image, ImageDraw

    sg_mono = sum(_display(s["images"][0]) for s in geometry["spots"])
    lux_mono = sum(_display(s["images"][1]) for s in geometry["spots"])
    plotting.image_strip(
        path,
        [_display(sg_ref), _display(lux_ref), sg_mono, lux_mono],
        [
            "spectralgrad",
            "LuxCore LIGHTCPU",
            "spectralgrad, 450/550/650 nm",
            "LuxCore, 450/550/650 nm",
        ],
    )
    # Mark the spectralgrad spot centroids (+) and LuxCore's (x) on the single-λ panels.
    img = Image.open(path)
    d = ImageDraw.Draw(img)
    w = sg_ref.shape[1]
    for k in (2, 3):
        x0 = k * (w + 4)
        for s in geometry["spots"]:
            (xa, ya), (xb, yb) = s["spectralgrad_px"], s["luxcore_px"]
            d.line([x0 + xa - 4, 18 + ya, x0 + xa + 4, 18 + ya], fill="white")
            d.line([x0 + xa, 18 + ya - 4, x0 + xa, 18 + ya + 4], fill="white")
            d.line([x0 + xb - 3, 18 + yb - 3, x0 + xb + 3, 18 + yb + 3], fill="yellow")
            d.line([x0 + xb - 3, 18 + yb + 3, x0 + xb + 3, 18 + yb - 3], fill="yellow")
    img.save(path)


def draw_plot(path, jobs, lux_pts, lux_curve, slope, intercept, args):
    series = {
        "spectralgrad settings": [(j["time_s"], j["rel_rmse"]) for j in jobs],
        "LuxCore snapshots": [(p[0], p[1]) for p in lux_pts if p[1] > 0],
    }
    t_end = max(math.exp((math.log(min(args.levels)) - intercept) / slope), lux_curve[-1][0])
    fit = [(t, math.exp(intercept) * t**slope) for t in (lux_curve[0][0], t_end)]
    plotting.loglog_plot(
        path,
        series,
        "seconds per image (LuxCore: since Start)",
        "rel. RMSE",
        title=f"rainbow's relative RMSE against each renderer's own converged result; "
        f"LuxCore fit: error ~ t^{slope:.2f}",
        highlight={"LuxCore fit": fit},
    )


# -------------------------------------------------------------------------- CLI


def main(argv=None):
    p = cli.comparison_parser(__doc__, CONFIG, 256, 256)
    p.add_argument(
        "--luxcore-seconds",
        type=float,
        default=600.0,
        help="LuxCore's budget: two independent runs of half this each",
    )
    p.add_argument("--mono-seconds", type=float, default=8.0, help="each single-λ LuxCore run")
    p.add_argument("--threads", type=int, help="LuxCore's threads (default: all cores)")
    p.add_argument("--repeats", type=int, default=1, help="timed runs per setting per round")
    p.add_argument("--fit-from", type=float, default=4.0, help="LuxCore's fit uses t >= this")
    p.add_argument(
        "--reuse-luxcore",
        action="store_true",
        help="take LuxCore's two runs from the last run's vs_luxcore_runs.npz",
    )
    settings = {
        "sg_knobs": SG_KNOBS,
        "sg_reference": SG_REFERENCE,
        "snapshots": SNAPSHOTS,
        "mono_nm": MONO_NM,
    }
    return run(cli.parse_comparison(p, argv, LEVELS, settings, QUICK))


if __name__ == "__main__":
    main()
