"""Benchmarks, peer comparisons and figures; each module runs as `python -m experiments.NAME`.

The package never imports these modules. The peer comparisons share `export`
(the scene as world-space triangles in PLY files), `metrics` (errors, Pareto
fronts, time at an error level) and `timing` (warm medians, interleaved
rounds); `plotting` draws their figures.
"""
