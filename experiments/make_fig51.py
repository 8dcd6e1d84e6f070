"""The plain patch of `configs/fluorescence.toml` (the thesis's Fig. 5.1), and a check.

    .venv/bin/python -m experiments.make_fig51            # check only
    .venv/bin/python -m experiments.make_fig51 --write    # rewrite configs/data/fig51_plain.csv

The fluorescent patch has a grey substrate (`Kd = 0.5`) and a phosphor that
absorbs blue and emits yellow. The plain patch's reflectance is chosen so that
under D65 it returns exactly the spectrum the fluorescent patch returns,
`R(λ) = (M @ D65)(λ) / D65(λ)`, computed here at 1 nm with numpy (the
continuous model, independently of the renderer) and written at 5 nm. Then the
script renders the config and prints, for each lamp, the two patches' CIE xy and
their CIEDE2000 difference: alike under daylight, far apart under the blue lamp,
where the fluorescent one stays near the white point.
"""

from __future__ import annotations

import argparse
import pathlib
import tomllib
import warnings

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "fluorescence.toml"
CSV = ROOT / "configs" / "data" / "fig51_plain.csv"


def plain_reflectance(fluo: dict, kd: float) -> tuple[np.ndarray, np.ndarray]:
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", module=r"colour(\.|$)")
        import colour
    lam = np.arange(300.0, 781.0)
    d65 = colour.SDS_ILLUMINANTS["D65"]
    e = np.interp(lam, np.array(d65.wavelengths), np.array(d65.values)) / 100.0

    def gauss(c, w):
        return np.exp(-0.5 * ((lam - c) / w) ** 2)

    a = fluo["absorption"] * gauss(fluo["excitation_center"], fluo["excitation_width"])
    w = fluo["emission_width"]
    g = gauss(fluo["emission_center"], w) / (w * np.sqrt(2 * np.pi))
    photons = fluo["yield"] * a * lam * e
    out = kd * (1 - a) * e + g / lam * (np.cumsum(photons) - 0.5 * photons)
    r = out / e
    return lam[::5], r[::5]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--write", action="store_true", help="rewrite the plain patch's CSV")
    args = p.parse_args(argv)
    config = tomllib.loads(CONFIG.read_text())
    fluo = config["materials"]["fluorescent"]["fluorescence"]
    kd = config["materials"]["fluorescent"]["diffuse"]
    if args.write:
        lam, r = plain_reflectance(fluo, kd)
        header = (
            "# Reflectance of the plain patch of configs/fluorescence.toml: under D65 it\n"
            "# returns the fluorescent patch's spectrum. Written by experiments/make_fig51.py.\n"
            "wavelength_nm,reflectance\n"
        )
        CSV.write_text(header + "".join(f"{x:g},{v:.6f}\n" for x, v in zip(lam, r)))
        print(f"wrote {CSV} (max reflectance {r.max():.3f})")

    import jax

    jax.config.update("jax_enable_x64", True)
    import spectralgrad as sg
    from spectralgrad.passes.camera import project
    from spectralgrad.spectra import observer

    scene = sg.load_scene(CONFIG, [("render.width", 320), ("render.height", 180)])
    image = np.asarray(sg.render(scene), np.float64)
    xyz = np.asarray(observer.linear_srgb_to_xyz(image))
    white = np.asarray(observer.linear_srgb_to_xyz(np.ones(3)))
    for side in ("daylight", "blue"):
        centres = np.array(
            [config["objects"][f"{side}_{k}"]["position"] for k in ("plain", "fluorescent")]
        )
        pix = np.asarray(project(centres, 320, 180, scene.params["camera"])).astype(int)
        pair = xyz[pix[:, 1], pix[:, 0]]
        xy = pair[:, :2] / pair.sum(axis=1, keepdims=True)
        scale = pair[:, 1].max() / 0.5  # compare at Y = 0.5 for the brighter patch
        de = float(observer.delta_e_2000(pair[0] / scale, pair[1] / scale, white))
        print(
            f"{side:9s} plain xy ({xy[0, 0]:.3f}, {xy[0, 1]:.3f})  fluorescent xy "
            f"({xy[1, 0]:.3f}, {xy[1, 1]:.3f})  ΔE2000 {de:.2f}  (D65 white: 0.313, 0.329)"
        )


if __name__ == "__main__":
    main()
