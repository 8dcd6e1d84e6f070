"""Timing for the experiments: warm medians, interleaved rounds, full renders, the machine."""

from __future__ import annotations

import os
import statistics
import time

import jax

__all__ = ["warm_time", "time_interleaved", "full_render", "environment"]


def warm_time(fn, repeats: int, *, warmup: bool = True, reduce=statistics.median) -> float:
    """Wall time of `repeats` calls of `fn`, each waited for: their median (or `reduce`).

    With `warmup`, one untimed call first (it compiles).
    """
    if warmup:
        jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t)
    return reduce(times)


def time_interleaved(
    jobs, run, rounds, rng, *, runs_per_round=1, min_runs=0, budget_s=float("inf"), after=None
):
    """Time every job round by round, the jobs in a shuffled order each round.

    A change in the machine's load then hits every job alike.

    **Arguments:**

    - `jobs`: dicts, each with a `times` list that the timings are appended to.
    - `run`: a function of a job that renders it once and returns the result
      (finished: waited for).
    - `rounds`: how many rounds; `rng` a `random.Random` that shuffles each one.
    - `runs_per_round`: consecutive timed runs of a job in a round.
    - `min_runs`, `budget_s`: a job whose runs have taken more than `budget_s`
      in all stops after `min_runs`.
    - `after`: a function `(job, result)` called after each run, untimed.
    """
    for _ in range(rounds):
        order = [j for j in jobs if len(j["times"]) < min_runs or sum(j["times"]) < budget_s]
        rng.shuffle(order)
        for job in order:
            for _ in range(runs_per_round):
                t = time.perf_counter()
                out = run(job)
                job["times"].append(time.perf_counter() - t)
                if after is not None:
                    after(job, out)


def full_render(scene):
    """The whole image of a loaded scene (lightmap pass, then camera), uncached, waited for."""
    from spectralgrad.passes import compose as renderer

    st, data, params = scene.structure, scene.data, scene.params
    lightmap = renderer.lightmap_jit(st, data, params)
    return jax.block_until_ready(renderer.camera_jit(st, data, params, lightmap))


def environment() -> dict:
    """What a measurement ran on: the JAX version and backend, and the CPU count."""
    return {
        "jax": {"version": jax.__version__, "backend": jax.default_backend()},
        "cpu_count": os.cpu_count(),
    }
