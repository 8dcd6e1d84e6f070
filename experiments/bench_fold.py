"""What folding the direct light costs: on the render's bins and at 1 nm, forward and with gradient.

    .venv/bin/python -m experiments.bench_fold configs/room.toml configs/fluorescent_patch.toml

For each scene and each `render.direct_light` mode, times (warm, median of
`--repeats`) the jit-compiled evaluation of every spectrum plus the fold into
`Folded` (what `renderer.prepare` does besides building the world), and the
gradient of a scalar of the folded colours with respect to every parameter.
Prints one table row per scene and mode.
"""

from __future__ import annotations

import argparse
import functools

import jax
import jax.numpy as jnp

from experiments.timing import warm_time


def _folded(structure, data, params):
    from spectralgrad.spectra.direct import exact_fold
    from spectralgrad.spectra.materials import evaluate_spectra, fold

    folded = fold(data["cmf"], evaluate_spectra(structure, data, params))
    if structure.direct_light == "exact":
        folded = exact_fold(structure, data, params, folded)
    return folded


def _scalar(structure, data, params):
    f = _folded(structure, data, params)
    return jnp.sum(f.ambient) + jnp.sum(f.diffuse) + jnp.sum(f.specular) + jnp.sum(f.response)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("configs", nargs="+")
    p.add_argument("--repeats", type=int, default=50)
    args = p.parse_args(argv)
    import spectralgrad as sg

    print("| scene | direct light | bins | fine samples | fold | fold + gradient |")
    print("|---|---|---:|---:|---:|---:|")
    for config in args.configs:
        for mode in ("bins", "exact"):
            scene = sg.load_scene(config, [("render.direct_light", mode)])
            st, data, params = scene.structure, scene.data, scene.params
            forward = jax.jit(_folded, static_argnums=0)
            grad = jax.jit(jax.grad(_scalar, argnums=2), static_argnums=0)
            t_f = warm_time(functools.partial(forward, st, data, params), args.repeats)
            t_g = warm_time(functools.partial(grad, st, data, params), args.repeats)
            fine = st.fine_grid.bins if st.fine_grid else "-"
            print(
                f"| {config} | {mode} | {st.grid.bins} | {fine} | "
                f"{1e6 * t_f:.0f} µs | {1e6 * t_g:.0f} µs |",
                flush=True,
            )


if __name__ == "__main__":
    main()
