"""ColorChecker colour error against colour-science at 1 nm, per illuminant and bin count.

    .venv/bin/python -m experiments.colorchecker_error
    .venv/bin/python -m experiments.colorchecker_error --bins 7 13 42 126 --mode bins exact

Each patch of a chart (BabelColor Average and ColorChecker N Ohta) is a
material lit by an ambient illuminant whose intensity makes a perfect white
reflector `Y = 1`; the XYZ the renderer folds for it (`Folded.ambient`, what
every texel of an ambient-only scene shows) is compared with colour-science's
`sd_to_XYZ(..., method="Integration")` of the patch aligned to 360-830 nm at
1 nm, by CIEDE2000 under the illuminant's white. Prints mean and max ΔE2000 per
illuminant, chart, bin count and `render.direct_light` mode.
"""

from __future__ import annotations

import argparse
import json
import warnings

import numpy as np

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", module=r"colour(\.|$)")
    import colour

ILLUMINANTS = ("D65", "A", "FL2", "FL11", "LED-B1")
CHARTS = ("BabelColor Average", "ColorChecker N Ohta")
SHAPE = colour.SpectralShape(360, 830, 1)
CMFS = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(SHAPE)


def reference(illuminant: str, chart: str) -> tuple[np.ndarray, np.ndarray]:
    """colour-science's XYZ of each patch (white Y = 1) and the white's XYZ."""
    sd_light = colour.SDS_ILLUMINANTS[illuminant].copy().align(SHAPE)
    patches = colour.SDS_COLOURCHECKERS[chart]
    xyz = [
        colour.sd_to_XYZ(sd.copy().align(SHAPE), CMFS, sd_light, method="Integration")
        for sd in patches.values()
    ]
    white = colour.sd_to_XYZ(colour.sd_ones(SHAPE), CMFS, sd_light, method="Integration")
    return np.array(xyz) / 100.0, np.asarray(white) / 100.0


def ambient_intensity(illuminant: str) -> float:
    """The ambient intensity that makes a perfect white Y = 1 (the illuminant is 1 at 560 nm)."""
    sd_light = colour.SDS_ILLUMINANTS[illuminant].copy().align(SHAPE)
    ybar = CMFS.values[:, 1]
    values = sd_light.values / np.interp(560.0, sd_light.wavelengths, sd_light.values)
    return float(ybar.sum() / (values * ybar).sum())


def chart_config(illuminant: str, chart: str, bins: int, mode: str) -> dict:
    materials = {
        f"p{i}": {"diffuse": {"type": "colorchecker", "name": name, "chart": chart}}
        for i, name in enumerate(colour.SDS_COLOURCHECKERS[chart])
    }
    return {
        "wavelengths": {"start": 360.0, "end": 780.0, "bins": bins},
        "render": {"width": 8, "height": 8, "precision": "float64", "direct_light": mode},
        "ambient": {"spectrum": illuminant, "intensity": ambient_intensity(illuminant)},
        "materials": materials,
        "objects": {"card": {"type": "quad", "material": "p0"}},
    }


def folded_ambient(scene) -> np.ndarray:
    """The (M, 3) XYZ of each material under the ambient light, as the renderer folds it."""
    from spectralgrad.passes import compose as renderer

    _, folded = renderer.prepare(scene.structure, scene.data, scene.params)
    return np.asarray(folded.ambient, np.float64)


def errors(illuminant: str, chart: str, bins: int, mode: str) -> np.ndarray:
    import spectralgrad as sg
    from spectralgrad.spectra.observer import delta_e_2000

    scene = sg.load_scene(chart_config(illuminant, chart, bins, mode))
    ref, white = reference(illuminant, chart)
    return delta_e_2000(folded_ambient(scene), ref, white)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bins", type=int, nargs="+", default=[7, 10, 13, 21, 42, 84, 126])
    p.add_argument("--mode", nargs="+", default=["bins", "exact"], choices=["bins", "exact"])
    p.add_argument("--illuminants", nargs="+", default=list(ILLUMINANTS))
    p.add_argument("--json")
    args = p.parse_args(argv)
    rows = []
    print(
        "| illuminant | chart | bins | " + " | ".join(f"{m} mean / max" for m in args.mode) + " |"
    )
    print("|---|---|---:|" + "---:|" * len(args.mode))
    for illuminant in args.illuminants:
        for chart in CHARTS:
            for bins in args.bins:
                cells = []
                for mode in args.mode:
                    de = errors(illuminant, chart, bins, mode)
                    rows.append(
                        dict(
                            illuminant=illuminant,
                            chart=chart,
                            bins=bins,
                            mode=mode,
                            mean=float(de.mean()),
                            max=float(de.max()),
                        )
                    )
                    cells.append(f"{de.mean():.2g} / {de.max():.2g}")
                print(f"| {illuminant} | {chart} | {bins} | " + " | ".join(cells) + " |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
