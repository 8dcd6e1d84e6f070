"""Time against error: sweep the static knobs of a scene against a reference.

    .venv/bin/python -m experiments.time_vs_error configs/room.toml
    .venv/bin/python -m experiments.time_vs_error configs/room.toml --quick   # smoke run
    .venv/bin/python -m experiments.time_vs_error configs/room.toml --devices 1

For each setting of the static knobs (wavelength bins, texel density,
supersampling, image size, and beam rays / splat radius where the scene has
beams) it renders the scene, measures its error against a high-quality
reference of the same scene (mean and 95th-percentile ΔE2000, relative RMSE of
linear sRGB) and its time (first call, and the warm median of several runs of
the full render: lightmap + camera), marks the Pareto front, and writes
`experiments/out/time_vs_error_<scene>.json` and `.png`. The CPU shows up as
one device per core, as the command line sets it up (`--devices 1`: one
device). Lower-resolution renders are compared after box-upsampling to the
reference size, which is what a viewer of the smaller image sees.
"""

from __future__ import annotations

import argparse
import functools
import json
import pathlib
import time

import numpy as np

from experiments import metrics, plotting, timing
from spectralgrad.cli.devices import show_cpu_devices

OUT = pathlib.Path(__file__).resolve().parent / "out"


def render_timed(config, overrides, repeats):
    """The scene's image, its first call's time and the warm median of `repeats` more."""
    import jax

    import spectralgrad as sg
    from spectralgrad.passes import compose as renderer

    scene = sg.load_scene(config, overrides)
    fn = functools.partial(renderer.render_uncached, scene)
    t = time.perf_counter()
    image = jax.block_until_ready(fn())
    first = time.perf_counter() - t
    warm = timing.warm_time(fn, repeats, warmup=False)
    return np.asarray(image, np.float64), first, warm, scene


def _time_and_error(point) -> tuple[float, float]:
    return point["warm_s"], point["de_mean"]


def sweeps(scene, quick: bool) -> tuple[dict, list[dict]]:
    """The reference settings and the list of settings to try, for a loaded scene."""
    s = scene.structure
    w, h = s.width, s.height
    has_beams = bool(s.optics.beam_names)
    if quick:
        ref = {
            "render.width": 64,
            "render.height": 48,
            "wavelengths.bins": 84,
            "render.texel_density": 16.0,
            "render.supersampling": 3,
            "render.adaptive_supersampling": False,
        }
        grid = [{}, {"wavelengths.bins": 14}, {"render.texel_density": 4.0}]
        base = {"render.width": 64, "render.height": 48}
        return ref, [(g, {**base, **g}) for g in grid]
    ref = {
        "render.width": w,
        "render.height": h,
        "wavelengths.bins": 420,
        "render.texel_density": 64.0,
        # Every pixel 64 rays, on an 8 x 8 grid of sub-pixel positions
        # (i + 1/2) / 8 that no swept setting (1 to 4 per side) shares: with 4
        # x 4, the sweep's 4 x 4 edge pixels traced the reference's own rays.
        "render.supersampling": 8,
        "render.adaptive_supersampling": False,
    }
    default = {
        "render.width": w,
        "render.height": h,
        "wavelengths.bins": s.grid.bins,
        "render.texel_density": float(scene.config["render"]["texel_density"]),
        "render.supersampling": s.supersampling,
    }
    grid = [{}]  # the defaults themselves
    for bins in (10, 21, 42, 84):
        grid.append({"wavelengths.bins": bins})
    for density in (5.0, 10.0, 20.0, 40.0):
        grid.append({"render.texel_density": density})
    for ss in (1, 2, 3, 4):
        grid.append({"render.supersampling": ss})
    # Every pixel supersampled, not only those at edges (what `adaptive` saves).
    grid.append({"render.adaptive_supersampling": False})
    grid.append({"render.width": w // 2, "render.height": h // 2})
    for density, ss in ((10.0, 1), (20.0, 1), (10.0, 3), (40.0, 2), (40.0, 3)):
        grid.append({"render.texel_density": density, "render.supersampling": ss})
    if s.pixel_shadows:
        # Shadows from the texels alone (what pixel shadows buy), at the
        # defaults and at finer texels.
        for density in (default["render.texel_density"], 20.0, 40.0):
            grid.append({"render.pixel_shadows": False, "render.texel_density": density})
    if has_beams:
        beams = scene.config.get("beams", {})
        for name, b in beams.items():
            rays = int(b.get("rays", 64))
            sigma = float(b.get("splat_sigma", 1.0))
            # The reference traces 16x the default rays (beam noise falls with rays).
            ref[f"beams.{name}.rays"] = 16 * rays
            for r in (rays // 4, rays // 2, 2 * rays, 4 * rays):
                grid.append({f"beams.{name}.rays": max(r, 1)})
            for sg_ in (0.5 * sigma, 2 * sigma):
                grid.append({f"beams.{name}.splat_sigma": sg_})
    # Render each distinct setting once (a variation equal to the defaults is
    # the defaults; a combination may repeat a single knob's setting).
    out, seen = [], []
    for g in grid:
        setting = {**default, **g}
        if setting not in seen:
            seen.append(setting)
            out.append((g, setting))
    return ref, out


def plot(points: list[dict], front: list[dict], name: str, out: pathlib.Path) -> None:
    """The time-against-error plot: a series per varied knob, the defaults drawn
    last (on top), the Pareto front as a line."""
    keys = sorted({k for pt in points for k in pt["setting"]})
    short = {k: k.split(".")[-1] for k in keys}
    series: dict[str, list] = {}
    for pt in points:
        if pt["varied"]:
            label = "+".join(short[k] for k in sorted(pt["varied"]))
            series.setdefault(label, []).append((pt["warm_s"], pt["de_mean"]))
    series["defaults"] = [(pt["warm_s"], pt["de_mean"]) for pt in points if not pt["varied"]]
    plotting.loglog_plot(
        out / f"time_vs_error_{name}.png",
        series,
        "warm render time (s)",
        "mean dE2000",
        title=f"{name}: time against error",
        highlight={"Pareto front": [(p["warm_s"], p["de_mean"]) for p in front]},
    )


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("config", nargs="?", default="configs/room.toml")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--quick", action="store_true", help="tiny smoke run (seconds)")
    p.add_argument("--out", type=pathlib.Path, default=OUT)
    p.add_argument("--replot", action="store_true", help="redraw the plot from the last run's JSON")
    p.add_argument(
        "--devices",
        choices=("auto", "1"),
        default="auto",
        help="CPU devices: one per core, as the command line runs a render (auto), or one",
    )
    args = p.parse_args(argv)
    # Before JAX starts: the shipped `render.devices = "auto"` then means what
    # it means on the command line (`cli.devices`).
    show_cpu_devices(None if args.devices == "auto" else 1)
    if args.replot:
        name = pathlib.Path(args.config).stem
        points = json.loads((args.out / f"time_vs_error_{name}.json").read_text())["points"]
        front = sorted((pt for pt in points if pt["pareto"]), key=lambda pt: pt["warm_s"])
        plot(points, front, name, args.out)
        return

    import spectralgrad as sg

    scene = sg.load_scene(args.config)
    ref_settings, settings = sweeps(scene, args.quick)
    reference, ref_first, ref_warm, _ = render_timed(args.config, list(ref_settings.items()), 1)
    points = [
        measure(args.config, varied, setting, reference, args.repeats)
        for varied, setting in settings
    ]
    front = metrics.pareto(points, key=_time_and_error)
    for pt in points:
        pt["pareto"] = pt in front
    default = next(pt for pt in points if not pt["varied"])
    beaten_by = [
        q
        for q in points
        if q is not default and metrics.dominates(_time_and_error(q), _time_and_error(default))
    ]

    name = pathlib.Path(args.config).stem
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / f"time_vs_error_{name}.json", "w") as f:
        json.dump(
            {
                "config": args.config,
                "reference": ref_settings,
                "reference_warm_s": ref_warm,
                "points": points,
            },
            f,
            indent=2,
        )
    print(f"reference: {ref_settings} ({ref_warm:.2f} s)")
    print_table(points, default)
    if not beaten_by:
        print("defaults: on the Pareto front")
    else:
        print(
            "defaults: NOT on the Pareto front; beaten in time and mean ΔE2000 by "
            + "; ".join(str(q["varied"]) for q in beaten_by)
        )
    plot(points, front, name, args.out)
    print(f"wrote {args.out / f'time_vs_error_{name}.json'} and .png")


def measure(config, varied, setting, reference, repeats) -> dict:
    """One point of the sweep: a setting's times and its errors against the reference."""
    image, first, warm, _ = render_timed(config, list(setting.items()), repeats)
    image = metrics.upsample(image, reference.shape)
    de = metrics.delta_e_map(image, reference)
    return {
        "varied": varied,
        "setting": setting,
        "first_s": first,
        "warm_s": warm,
        "de_mean": float(de.mean()),
        "de_p95": float(np.percentile(de, 95)),
        "rel_rmse": metrics.relative_rmse(image, reference),
    }


def print_table(points, default) -> None:
    """One row per setting: its knobs, times, errors, and whether it is on the front."""
    keys = sorted({k for pt in points for k in pt["setting"]})
    short = {k: k.split(".")[-1] for k in keys}
    header = "  ".join(f"{short[k]:>13}" for k in keys)
    print(
        f"{header}  {'first s':>8} {'warm s':>8} {'ΔE mean':>8} {'ΔE p95':>8} "
        f"{'rel RMSE':>9}  pareto"
    )
    for pt in points:
        vals = "  ".join(f"{pt['setting'].get(k, ''):>13}" for k in keys)
        print(
            f"{vals}  {pt['first_s']:>8.3f} {pt['warm_s']:>8.3f} {pt['de_mean']:>8.3f} "
            f"{pt['de_p95']:>8.3f} {pt['rel_rmse']:>9.4f}  {'*' if pt['pareto'] else ''}"
            f"{'  <- defaults' if pt is default else ''}"
        )


if __name__ == "__main__":
    main()
