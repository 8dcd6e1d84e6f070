"""Fit recovery: run a fit config from N random initial values within its bounds.

    .venv/bin/python -m experiments.fit_recovery configs/fit_phong.toml -n 20
    .venv/bin/python -m experiments.fit_recovery configs/fit_dispersion.toml \
        --stages pixel --stages cumsum:x,pixel      # success with and without widening

Each run draws every free parameter uniformly within its bounds (so every
bound must be finite), fits, and counts as a success when the solver converged
and every parameter is within its `tolerance` of the truth. Prints one line per
run, then per stage list: the success rate, the median and worst error of each
parameter over the successes (absolute, and relative to the truth), and the
times (the first fit on each device includes compilation; the others reuse
it) and the batch's wall time. `--json FILE` also writes the numbers. With
noise (`--noise`, or the config's `[noise]`), start i gets a fresh draw,
seeded `seed + i`.

Devices: `--devices all` spreads the starts over every device (the CPU shows
as one device per core, or `SPECTRALGRAD_CPU_DEVICES`, as on the command
line), each device running its own starts one at a time, each start's scenes
rendering on its one device (`spectralgrad.fit.starts`); `--devices 1` runs
them all on one device, one after another. `auto` (the default) is `all`
except on a CPU: on 2 CPU cores shown as two devices, `1` measured the faster
(each device compiles the fit, and one fit already keeps both cores busy:
docs/performance.md, "Batched fits").

Targets rendered otherwise than the fit: `--target-set KEY=VALUE` (repeatable)
loads the targets' scenes with these overrides too (over `--set` and the fit
config's `[set]`; a target's own `set` still applies after them), renders
every target from the truth once, and fits those images with the fit's own
scenes; e.g. targets at 1 nm bins against a fit at 10 nm:

    .venv/bin/python -m experiments.fit_recovery configs/fit_fluorescence.toml \
        --target-set wavelengths.bins=360 --truth-seed 1

Truths other than the config's: `--truth-set PATH=VALUE` (a free parameter's
path, repeatable), or `--truth-seed N`, which draws every free parameter's
truth uniformly within the middle half of its bounds (printed).

Stage lists: comma-separated stages, each `pixel`, `cumsum:AXIS` (x, y, both,
or xy for the integral image) or `blur:SIGMA` (pixels); e.g.
`blur:4,blur:1,pixel`. Without `--stages`, the config's own stages run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import sys
import time

import jax
import numpy as np

from spectralgrad.cli.devices import show_cpu_devices
from spectralgrad.config.paths import parse_assignment
from spectralgrad.errors import ConfigError
from spectralgrad.fit import spec as fitting
from spectralgrad.fit.config import load_fit_config
from spectralgrad.fit.layout import resolve_free, set_free
from spectralgrad.fit.starts import batch_devices, random_initial, run_starts


def parse_stages(text: str) -> list[fitting.Stage]:
    stages = []
    for part in text.split(","):
        kind, _, arg = part.strip().partition(":")
        if kind == "cumsum":
            stages.append(fitting.Stage("cumsum", axis=arg or "x"))
        elif kind == "blur":
            stages.append(fitting.Stage("blur", sigma=float(arg or 2.0)))
        else:
            stages.append(fitting.Stage(kind))
    for i, st in enumerate(stages):
        fitting.check_stage(st, f"--stages[{i}]")
    return stages


def draw_initial(spec: fitting.FitSpec, rng) -> dict[str, object]:
    """Uniform initial values inside every free parameter's bounds."""
    return random_initial(spec, rng, "random starts")


def draw_truth(spec: fitting.FitSpec, seed: int) -> dict[str, object]:
    """Truths drawn uniformly within the middle half of every free parameter's bounds."""
    layout = resolve_free(spec.free, [t.scene or spec.scene for t in spec.targets])
    lo, hi = layout.low, layout.high
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ConfigError("--truth-seed", "every free parameter needs finite bounds")
    x = np.random.default_rng(seed).uniform(lo + 0.25 * (hi - lo), hi - 0.25 * (hi - lo))
    return {
        s.name: x[s.offset : s.offset + s.size].reshape(s.shape).tolist()
        if s.shape
        else float(x[s.offset])
        for s in layout.slots
    }


def with_truth(spec: fitting.FitSpec, truth: dict[str, object]) -> fitting.FitSpec:
    unknown = sorted(set(truth) - {f.path for f in spec.free})
    if unknown:
        raise ConfigError(f"--truth-set {unknown[0]}", "is not a free parameter of the fit")
    free = [dataclasses.replace(f, truth=truth.get(f.path, f.truth)) for f in spec.free]
    return dataclasses.replace(spec, free=free)


def target_config(path: str, overrides: list[tuple[str, object]]) -> dict:
    """The fit config with `overrides` added to its `[set]` (so they win over it)."""
    import pathlib

    from spectralgrad.scene.load import load_config

    cfg, base_dir = load_config(path)
    if isinstance(cfg.get("scene"), str):
        cfg["scene"] = str(pathlib.Path(base_dir) / cfg["scene"])
    cfg["set"] = dict(cfg.get("set", {})) | dict(overrides)
    return cfg


def rendered_targets(fit_spec: fitting.FitSpec, target_spec: fitting.FitSpec) -> fitting.FitSpec:
    """`fit_spec` with every target replaced by its image rendered from `target_spec`'s scene."""
    import jax.numpy as jnp

    from spectralgrad.passes.compose import render_uncached

    scenes = [t.scene or target_spec.scene for t in target_spec.targets]
    layout = resolve_free(target_spec.free, scenes)
    targets = []
    for fit_target, target, scene in zip(fit_spec.targets, target_spec.targets, scenes):
        if target.image is not None:
            raise ConfigError(f"target '{target.name}'", "--target-set needs synthetic targets")
        params = set_free(scene.params, layout.slots, jnp.asarray(layout.truth))
        image = np.asarray(render_uncached(scene, params), np.float64)
        targets.append(dataclasses.replace(fit_target, image=image))
    return dataclasses.replace(fit_spec, targets=targets)


def run(spec, n, seed, stages, solver, verbose=True, devices=None):
    """`n` fits from random starts, spread over `devices` (default: JAX's
    default device), one result dict per start, in order."""
    rng = np.random.default_rng(seed)
    initials = [draw_initial(spec, rng) for _ in range(n)]

    def overrides(i):
        kw = {"uncertainty": False}
        if stages is not None:
            kw["stages"] = stages
        if solver:
            kw["solver"] = solver
        if spec.noise is not None:
            # A fresh noise draw per start: one fixed draw would bias every run alike.
            kw["noise"] = dataclasses.replace(spec.noise, seed=spec.noise.seed + i)
        return kw

    def line(start):
        res = start.result
        err = {k: np.abs(np.asarray(v, np.float64)) for k, v in res.error.items()}
        ok = res.converged and res.within_tolerance
        errs = "  ".join(f"{_name(k)} {_num(v)}" for k, v in err.items())
        print(
            f"  run {start.index + 1:3d}: {'ok  ' if ok else 'FAIL'} {res.steps:4d} steps "
            f"{res.wall_time:7.2f} s  loss {res.loss:.2e}  |error| {errs}"
            + (f"  [{start.device}]" if devices is not None and len(devices) > 1 else "")
            + ("" if res.converged else f"  ({res.result})"),
            flush=True,
        )

    devices = list(devices) if devices is not None else [jax.devices()[0]]
    batch = run_starts(
        spec, initials, devices, overrides=overrides, on_done=line if verbose else None
    )
    if batch.interrupted:
        raise KeyboardInterrupt
    first = {}  # the first start each device ran: it compiled the device's programs
    for start in batch.runs:
        first.setdefault(start.device, start.index)
    runs = []
    for start in batch.runs:
        res = start.result
        signed = {k: np.asarray(v, np.float64) for k, v in res.error.items()}
        err = {k: np.abs(v) for k, v in signed.items()}
        rel = {
            k: err[k] / np.maximum(np.abs(np.asarray(res.truth[k], np.float64)), 1e-300)
            for k in err
        }
        runs.append(
            {
                "initial": start.initial,
                "values": res.values,
                "error": {k: v.tolist() for k, v in err.items()},
                "relative_error": {k: v.tolist() for k, v in rel.items()},
                "signed_error": {k: v.tolist() for k, v in signed.items()},
                "converged": res.converged,
                "success": res.converged and res.within_tolerance,
                "steps": res.steps,
                "loss": res.loss,
                "time": res.wall_time,
                "result": res.result,
                "device": start.device,
                "compiled": first[start.device] == start.index,
            }
        )
    return runs


def _name(path: str) -> str:
    return ".".join(path.split(".")[-2:])


def _num(v) -> str:
    v = np.asarray(v, np.float64)
    return f"{float(v.max()):.2e}"


def report(label, runs, parameters) -> dict:
    n = len(runs)
    good = [r for r in runs if r["success"]]
    # The first start on each device compiled its programs; the others reuse them.
    first = [r["time"] for r in runs if r.get("compiled", r is runs[0])]
    times = [r["time"] for r in runs if not r.get("compiled", r is runs[0])]
    out = {
        "stages": label,
        "runs": n,
        "successes": len(good),
        "success_rate": len(good) / n if n else math.nan,
        "first_time": max(first) if first else math.nan,
        "median_time": statistics.median(times) if times else math.nan,
        "max_time": max(times) if times else math.nan,
        "median_steps": statistics.median(r["steps"] for r in runs) if runs else math.nan,
        "errors": {},
    }
    print(f"stages {label}: {len(good)}/{n} succeeded ({100 * out['success_rate']:.0f} %)")
    for p in parameters:
        errs = [float(np.max(r["error"][p])) for r in good]
        rels = [float(np.max(r["relative_error"][p])) for r in good]
        if errs:
            med, worst = statistics.median(errs), max(errs)
            rmed, rworst = statistics.median(rels), max(rels)
            out["errors"][p] = {
                "median": med,
                "max": worst,
                "relative_median": rmed,
                "relative_max": rworst,
            }
            print(
                f"  {p}: |error| median {med:.3g}, max {worst:.3g} "
                f"(relative {100 * rmed:.2g} %, {100 * rworst:.2g} %) over successes"
            )
    for p in parameters:  # the bias: signed errors over every run, converged or not
        signed = [float(np.ravel(r["signed_error"][p])[0]) for r in runs]
        truth = float(np.ravel(runs[0]["values"][p])[0]) - signed[0] if runs else math.nan
        if signed:
            med = statistics.median(signed)
            out["errors"].setdefault(p, {})["signed_median_all"] = med
            print(
                f"  {p}: signed error median {med:+.3g} over all runs "
                f"({100 * med / truth:+.2g} % of the truth {truth:.6g})"
            )
    print(
        f"  time per fit: first {out['first_time']:.2f} s (with compilation), "
        f"then median {out['median_time']:.2f} s, max {out['max_time']:.2f} s; "
        f"median {out['median_steps']} steps"
    )
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("config", help="a fit config (configs/fit_*.toml)")
    p.add_argument("-n", type=int, default=20, help="random starts (default 20)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--stages",
        action="append",
        help="a stage list to compare (repeatable), e.g. pixel or cumsum:x,pixel",
    )
    p.add_argument("--solver", choices=fitting.SOLVERS)
    p.add_argument("--noise", type=float, help="relative noise on synthetic targets")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument(
        "--target-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="render the targets with this scene override too (repeatable)",
    )
    p.add_argument(
        "--truth-set",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="a free parameter's true value for the targets (repeatable)",
    )
    p.add_argument(
        "--truth-seed", type=int, help="draw the truths within the middle half of the bounds"
    )
    p.add_argument(
        "--devices",
        default="auto",
        help="all: spread the starts over every device, each device its own starts "
        "(the CPU shows as one device per core, as on the command line); 1: one device; "
        "auto (default): all, except on a CPU, where 1 measured faster",
    )
    p.add_argument("--quiet", action="store_true", help="no line per run")
    p.add_argument("--json", help="also write the numbers to this file")
    return p


def _spec(args):
    """The fit spec of the command line: noise, true values and rendered targets applied."""
    overrides = [parse_assignment(s) for s in args.set]
    spec = load_fit_config(args.config, overrides)
    if args.noise is not None:
        spec.noise = fitting.Noise(relative=args.noise, seed=args.seed)
    truth = draw_truth(spec, args.truth_seed) if args.truth_seed is not None else {}
    truth.update(dict(parse_assignment(s) for s in args.truth_set))
    if truth:
        spec = with_truth(spec, truth)
        print(
            "truths"
            + (f" (seed {args.truth_seed})" if args.truth_seed is not None else "")
            + ": "
            + ", ".join(f"{_name(k)} = {v:.6g}" for k, v in truth.items())
        )
    if args.target_set:
        if spec.noise is not None:
            raise ConfigError("--target-set", "noise is added only to synthetic targets")
        target_spec = load_fit_config(
            target_config(args.config, [parse_assignment(s) for s in args.target_set]),
            overrides,
        )
        if truth:
            target_spec = with_truth(target_spec, truth)
        spec = rendered_targets(spec, target_spec)
        ts = target_spec.scene.structure
        print(
            f"targets rendered with {', '.join(args.target_set)} "
            f"({ts.grid.bins} bins, {ts.width}x{ts.height}, "
            f"direct light {ts.direct_light})"
        )
    return spec


def _devices(text: str) -> list:
    if text not in ("auto", "all", "1"):
        raise ConfigError("--devices", "expected auto, all or 1", text)
    return batch_devices(text)


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        show_cpu_devices()  # before JAX starts, as the command line does
        devices = _devices(args.devices)
        spec = _spec(args)
        lists = [(s, parse_stages(s)) for s in args.stages] if args.stages else [(None, None)]
        parameters = [f.path for f in spec.free]
        s = spec.scene.structure
        print(
            f"{args.config}: {len(spec.targets)} targets at {s.width}x{s.height}, "
            f"{s.grid.bins} bins, {s.dtype}, direct light {s.direct_light}; "
            f"solver {args.solver or spec.solver}; "
            f"{args.n} random starts (seed {args.seed}) on {len(devices)} "
            f"device{'s' if len(devices) > 1 else ''}"
            + (f"; noise {args.noise:g}" if args.noise else "")
        )
        summaries = []
        for text, stages in lists:
            label = text or ",".join(st.label() for st in spec.stages)
            t0 = time.perf_counter()
            runs = run(spec, args.n, args.seed, stages, args.solver, not args.quiet, devices)
            wall = time.perf_counter() - t0
            out = report(label, runs, parameters)
            out["wall_time"] = wall
            out["devices"] = len(devices)
            print(f"  batch: {args.n} starts on {len(devices)} device(s) in {wall:.2f} s")
            out["runs_detail"] = runs
            summaries.append(out)
    except ConfigError as e:
        print(f"fit_recovery: error: {e}", file=sys.stderr)
        return 2
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(summaries, f, indent=2, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
