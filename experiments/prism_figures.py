"""Figures of configs/prism.toml: the ray diagram, the rainbow texture, and banding error.

    .venv/bin/python -m experiments.prism_figures [--set KEY=VALUE ...] [--no-banding]

Writes under experiments/out/:

- `prism_rays.png`: a side view (the xy plane) of the room, the prism's
  cross-section and the middle ray of the fan at every bin centre, each drawn in
  its wavelength's colour (from `spectralgrad trace`'s events);
- `prism_texture.png`: the texture (texel grid) of the wall triangle that
  receives the most beam light, beam light only, upscaled;
- `banding.txt`: the relative L2 error of the beam light on the walls (XYZ per
  texel) against a 1 nm reference, against the bin count, with one wavelength
  per bin (the bin centre: bands) and with the default samples per bin.
"""

from __future__ import annotations

import argparse
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image

import spectralgrad as sg
from experiments import plotting
from spectralgrad.config.paths import parse_assignment
from spectralgrad.geometry.world import build_world
from spectralgrad.io.beam_paths import trace_paths
from spectralgrad.passes import beams
from spectralgrad.spectra import observer
from spectralgrad.spectra.materials import evaluate_spectra, fold

OUT = pathlib.Path(__file__).resolve().parent / "out"
CONFIG = pathlib.Path(__file__).resolve().parents[1] / "configs" / "prism.toml"


def wavelength_colour(wl: float) -> tuple[int, int, int]:
    """A displayable sRGB colour for a monochromatic wavelength (1 nm bin, normalised)."""
    grid = sg.WavelengthGrid(wl - 0.5, wl + 0.5, 1)
    xyz = observer.cmf_matrix(grid)[:, 0]
    rgb = np.clip(np.asarray(observer.xyz_to_linear_srgb(jnp.asarray(xyz))), 0, None)
    rgb = rgb / max(rgb.max(), 1e-12)
    return tuple(int(c) for c in observer.to_uint8(rgb[None, None] * 0.9)[0, 0])


def draw_rays(scene, path: pathlib.Path, size: int = 800) -> None:
    """The side view (xy plane): every triangle's outline, and the middle ray of the fan."""
    from matplotlib.collections import LineCollection

    world = build_world(scene.structure, scene.data, scene.params)
    tri = np.asarray(world.tri, np.float64)
    lo, hi = tri.reshape(-1, 3).min(0), tri.reshape(-1, 3).max(0)
    margin = 0.03 * (hi - lo).max()
    lo, hi = lo - margin, hi + margin
    span = (hi - lo)[:2].max()

    fig, ax = plotting.plt.subplots(figsize=(size / 100, size / 100), layout="constrained")
    fig.set_facecolor((18 / 255, 18 / 255, 22 / 255))
    ax.set_facecolor(fig.get_facecolor())
    names = scene.surface_names
    prism = np.array([n.startswith("prism") for n in names])
    outlines = np.concatenate([tri[:, :, :2], tri[:, :1, :2]], axis=1)  # closed
    for which, colour in ((~prism, "#5a5a5a"), (prism, "#96bee6")):
        ax.add_collection(LineCollection(outlines[which], colors=colour, linewidths=0.8))
    paths = trace_paths(scene)
    rays = paths["beams"][0]["rays"]
    for p in paths["paths"]:
        if p["ray"] != rays // 2:
            continue
        colour = np.asarray(wavelength_colour(p["wavelength"])) / 255
        start = np.asarray(scene.params["beams"][p["beam"]]["position"], np.float64)
        for k, ev in enumerate(p["events"]):
            end = ev["point"]
            if end is None:  # escaped: draw a stub
                end = start + 3 * np.asarray(ev["incoming"])
            end = np.asarray(end, np.float64)
            # Every wavelength shares the incoming ray: drawn white.
            ax.plot(*zip(start[:2], end[:2]), color="#ebebeb" if k == 0 else colour, lw=0.8)
            start = end
    ax.set_xlim(lo[0], lo[0] + span)
    ax.set_ylim(lo[1], lo[1] + span)
    ax.set_aspect("equal")
    ax.set_xlabel("x", color="0.8")
    ax.set_ylabel("y", color="0.8")
    ax.tick_params(colors="0.8")
    for spine in ax.spines.values():
        spine.set_color("0.5")
    plotting.save(fig, path)


def beam_light(scene):
    s, data, params = scene.structure, scene.data, scene.params

    @jax.jit
    def f(params):
        world = build_world(s, data, params)
        folded = fold(data["cmf"], evaluate_spectra(s, data, params))
        return beams.beam_light(s, data, params, world, folded)

    return np.asarray(f(params), np.float64)


def draw_texture(scene, light, path: pathlib.Path, zoom: int = 4) -> None:
    data = scene.data
    texel_tri = np.asarray(data["texel_tri"])
    energy = np.bincount(texel_tri, weights=light[:, 1], minlength=scene.structure.triangle_count)
    t = int(np.argmax(energy))
    rs, rt, off = (int(np.asarray(data[k])[t]) for k in ("res_s", "res_t", "offset"))
    xyz = light[off : off + rs * rt].reshape(rt, rs, 3)[::-1]  # t up
    rgb = np.asarray(observer.xyz_to_linear_srgb(jnp.asarray(xyz)))
    rgb = rgb / max(np.percentile(rgb.max(-1), 99.5), 1e-12)
    img = Image.fromarray(observer.to_uint8(rgb), "RGB")
    img = img.resize((rs * zoom, rt * zoom), Image.NEAREST)
    img.save(path)
    print(f"texture of {scene.surface_names[t]}: {rs} x {rt} texels -> {path}")


def banding(overrides, path: pathlib.Path) -> None:
    ref_bins = 340  # 1 nm over 380-720 nm
    ref = beam_light(
        sg.load_scene(
            CONFIG,
            overrides + [("wavelengths.bins", ref_bins), ("beams.sun.wavelength_samples", 1)],
        )
    )
    norm = np.linalg.norm(ref)
    lines = ["bins  samples/bin  rel. L2 error vs 1 nm  (XYZ of beam light per texel)"]
    for bins in (4, 8, 17, 34, 68, 170):
        for samples in (1, 4):
            t0 = time.perf_counter()
            light = beam_light(
                sg.load_scene(
                    CONFIG,
                    overrides
                    + [("wavelengths.bins", bins), ("beams.sun.wavelength_samples", samples)],
                )
            )
            err = np.linalg.norm(light - ref) / norm
            lines.append(
                f"{bins:4d}  {samples:11d}  {err:.4f}   ({time.perf_counter() - t0:.1f} s)"
            )
            print(lines[-1], flush=True)
    path.write_text("\n".join(lines) + "\n")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--no-banding", action="store_true", help="skip the (slower) banding study")
    args = p.parse_args(argv)
    overrides = [parse_assignment(s) for s in args.set]
    OUT.mkdir(parents=True, exist_ok=True)
    scene = sg.load_scene(CONFIG, overrides)
    draw_rays(scene, OUT / "prism_rays.png")
    print(f"ray diagram -> {OUT / 'prism_rays.png'}")
    draw_texture(scene, beam_light(scene), OUT / "prism_texture.png")
    if not args.no_banding:
        banding(overrides, OUT / "banding.txt")


if __name__ == "__main__":
    main()
