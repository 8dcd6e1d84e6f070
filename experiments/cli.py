"""The command line the peer comparisons share: scene, size, output folder, quick mode, levels."""

from __future__ import annotations

import argparse
import pathlib

from spectralgrad.cli.devices import show_cpu_devices

__all__ = ["OUT", "comparison_parser", "parse_comparison"]

OUT = pathlib.Path(__file__).resolve().parent / "out"


def comparison_parser(doc: str, config, width: int, height: int) -> argparse.ArgumentParser:
    """A parser with `--config`, `--quick`, `--out`, `--width` and `--height`.

    The description is the first paragraph of `doc` (the script's docstring).
    """
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    p.add_argument("--config", default=str(config))
    p.add_argument("--quick", action="store_true", help="tiny smoke run (seconds)")
    p.add_argument("--out", default=str(OUT), help="output folder (default experiments/out)")
    p.add_argument("--width", type=int, default=width)
    p.add_argument("--height", type=int, default=height)
    return p


def parse_comparison(p, argv, levels, settings: dict, quick: dict) -> argparse.Namespace:
    """Add `--levels`, parse `argv`, then set `settings` on the result, and `quick` with --quick.

    `settings` are what the command line does not set (knob lists, say); `quick`
    replaces any of them, and of the options, for a smoke run.
    """
    p.add_argument("--levels", type=float, nargs="+", default=list(levels))
    args = p.parse_args(argv)
    # spectralgrad on every core, as its command line runs it (the peers use
    # every core too): one CPU device per core, before JAX starts.
    show_cpu_devices()
    for k, v in settings.items():
        setattr(args, k, v)
    if args.quick:
        for k, v in quick.items():
            setattr(args, k, v)
    return args
