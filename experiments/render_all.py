"""Render every scene config to float arrays, or compare two such folders bit for bit.

    .venv/bin/python -m experiments.render_all experiments/out/a
    .venv/bin/python -m experiments.render_all experiments/out/b --set render.shadows=false
    .venv/bin/python -m experiments.render_all --compare experiments/out/a experiments/out/b

The first form renders each scene config in `configs/` (fit configs, which name a
`scene`, are skipped) at its own size and writes `NAME.npy`, the linear image as
`sg.render` returns it. `--compare` prints, per image, whether the two arrays are
bit-identical and otherwise how many pixels differ and by how much; it exits 1
when any image differs or is missing. A refactor that must change no pixel
renders before and after and compares.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time
import tomllib

import numpy as np

CONFIGS = pathlib.Path(__file__).resolve().parents[1] / "configs"


def scene_configs(folder: pathlib.Path = CONFIGS) -> list[pathlib.Path]:
    """The scene configs in a folder: every TOML file that is not a fit config."""
    out = []
    for path in sorted(folder.glob("*.toml")):
        with path.open("rb") as f:
            if "scene" not in tomllib.load(f):
                out.append(path)
    return out


def render_all(out: pathlib.Path, overrides: list[str]) -> None:
    import spectralgrad as sg
    from spectralgrad.config.paths import parse_assignment

    out.mkdir(parents=True, exist_ok=True)
    sets = [parse_assignment(s) for s in overrides]
    for path in scene_configs():
        t0 = time.perf_counter()
        scene = sg.load_scene(path, sets)
        image = np.asarray(sg.render(scene))
        np.save(out / f"{path.stem}.npy", image)
        print(
            f"{path.stem:22s} {image.shape[1]}x{image.shape[0]}  {time.perf_counter() - t0:6.1f} s"
        )


def compare(a: pathlib.Path, b: pathlib.Path) -> int:
    names = sorted({p.name for p in a.glob("*.npy")} | {p.name for p in b.glob("*.npy")})
    if not names:
        print(f"no .npy images in {a} or {b}")
        return 1
    status = 0
    for name in names:
        pa, pb = a / name, b / name
        if not (pa.exists() and pb.exists()):
            print(f"{name:26s} missing in {b if pa.exists() else a}")
            status = 1
            continue
        x, y = np.load(pa), np.load(pb)
        if x.shape != y.shape:
            print(f"{name:26s} shapes differ: {x.shape} vs {y.shape}")
            status = 1
        elif np.array_equal(x, y):
            print(f"{name:26s} identical")
        else:
            moved = np.any(x != y, axis=-1)
            diff = np.abs(x.astype(np.float64) - y.astype(np.float64)).max()
            count = f"{int(moved.sum())} of {moved.size} pixels differ"
            print(f"{name:26s} {count}, max |diff| {diff:.3g}")
            status = 1
    return status


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", nargs="?", type=pathlib.Path, help="folder to write NAME.npy into")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--compare", nargs=2, type=pathlib.Path, metavar=("A", "B"))
    args = p.parse_args(argv)
    if args.compare:
        return compare(*args.compare)
    if args.out is None:
        p.error("give an output folder, or --compare A B")
    render_all(args.out, args.set)
    return 0


if __name__ == "__main__":
    sys.exit(main())
