"""Benchmarks, peer comparisons and figures; each module runs as `python -m experiments.NAME`.

The package never imports these modules. The peer comparisons (`vs_mitsuba`,
`vs_luxcore`) and `time_vs_error` share `export` (the scene as camera and
world-space triangles in PLY files), `metrics` (errors, Pareto fronts, time at
an error level, power-law fits), `timing` (warm medians, interleaved rounds,
the environment) and `cli` (their common options); `plotting` draws the
figures with matplotlib.
"""
