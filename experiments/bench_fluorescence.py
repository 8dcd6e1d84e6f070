"""Low-rank against dense re-radiation: time per call at N = 32, 128 and 512 bins.

    .venv/bin/python -m experiments.bench_fluorescence [--bins 32 128 512] [--batch 4096]

Three operations, each jit-compiled, float32, from the six Gaussian parameters:

- `fold`: the material's observer response `C @ F` (3, N), what the renderer
  computes once per parameter change — low rank by a reversed cumulative sum,
  dense by building the N x N matrix and multiplying;
- `fold+grad`: the same with the gradient of its sum with respect to the six
  parameters;
- `apply`: `F @ E` for a batch of incident spectra (`--batch` of them).

Prints the best wall-clock time of each over the repeats (microseconds) and the largest
difference between the two paths relative to the largest value. The host
sometimes gives only one core's worth of CPU: compare numbers from one run.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from experiments.timing import warm_time
from spectralgrad.spectra import fluorescence, observer
from spectralgrad.spectra.spectrum import WavelengthGrid

PARAMS = {
    "excitation_center": 350.0,
    "excitation_width": 18.0,
    "absorption": 0.9,
    "emission_center": 445.0,
    "emission_width": 25.0,
    "yield": 0.8,
}


def _time(f, *args, repeats: int) -> float:
    return warm_time(lambda: f(*args), repeats, reduce=min) * 1e6  # the first call compiles


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bins", type=int, nargs="+", default=[32, 128, 512])
    p.add_argument("--batch", type=int, default=4096)
    p.add_argument("--repeats", type=int, default=200)
    args = p.parse_args(argv)

    params = {k: jnp.float32(v) for k, v in PARAMS.items()}
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}, float32, batch {args.batch}")
    print(
        f"{'N':>5} {'operation':>10} {'low rank µs':>12} {'dense µs':>10} {'dense/low':>10}"
        f" {'max rel diff':>13}"
    )
    for n in args.bins:
        grid = WavelengthGrid(300.0, 780.0, n)
        edges = jnp.asarray(grid.edges, jnp.float32)
        cmf = jnp.asarray(observer.cmf_matrix(grid), jnp.float32)
        spectra = jnp.asarray(np.random.default_rng(0).random((args.batch, n)), jnp.float32)

        # Edges and CMFs are arguments, as in the renderer (scene data): closed
        # over as constants, XLA:CPU folds them into the scan and recomputes the
        # Gaussian factors per batch row (30x slower).
        def fold_low(p, edges, cmf):
            return fluorescence.fold_observer(cmf, fluorescence.gaussian_reradiation(p, edges))

        def fold_dense(p, edges, cmf):
            return cmf @ fluorescence.dense_matrix(fluorescence.gaussian_reradiation(p, edges))

        def apply_low(p, edges, e):
            return fluorescence.apply(fluorescence.gaussian_reradiation(p, edges), 0.8, e)

        def apply_dense(p, edges, e):
            rr = fluorescence.gaussian_reradiation(p, edges)
            return 0.8 * rr.remain * e + e @ fluorescence.dense_matrix(rr).T

        def grad_of(f):
            return jax.grad(lambda p, e, c: jnp.sum(f(p, e, c)))

        cases = [
            ("fold", jax.jit(fold_low), jax.jit(fold_dense), (params, edges, cmf)),
            (
                "fold+grad",
                jax.jit(grad_of(fold_low)),
                jax.jit(grad_of(fold_dense)),
                (params, edges, cmf),
            ),
            ("apply", jax.jit(apply_low), jax.jit(apply_dense), (params, edges, spectra)),
        ]
        for name, low, dense, fargs in cases:
            repeats = args.repeats if name != "apply" else max(5, args.repeats // 10)
            t_low = _time(low, *fargs, repeats=repeats)
            t_dense = _time(dense, *fargs, repeats=repeats)
            a = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(low(*fargs))])
            b = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(dense(*fargs))])
            diff = np.abs(a - b).max() / np.abs(b).max()
            print(
                f"{n:>5} {name:>10} {t_low:>12.1f} {t_dense:>10.1f} {t_dense / t_low:>10.1f}"
                f" {diff:>13.1e}"
            )


if __name__ == "__main__":
    main()
