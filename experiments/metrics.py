"""Errors of an image against a reference, Pareto fronts and the time to reach an error.

What the time-against-error experiments share: relative RMSE and ΔE2000 of
linear sRGB images, the front of settings no other beats in both time and
error, log-log interpolation along it, power-law fits of error against time
(or samples), and the table of times at a few error levels.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

__all__ = [
    "relative_sq_error",
    "relative_rmse",
    "delta_e_map",
    "mean_delta_e",
    "upsample",
    "dominates",
    "pareto",
    "time_at_error",
    "power_law",
    "times_at_levels",
    "level_cell",
]


def relative_sq_error(image, reference, mask=None) -> float:
    """Σ(image − reference)² / Σ reference², over the pixels of `mask` (all of them if None)."""
    image = np.asarray(image, np.float64)
    reference = np.asarray(reference, np.float64)
    if mask is not None:
        image, reference = image[mask], reference[mask]
    d = image - reference
    return float(np.sum(d**2) / np.sum(reference**2))


def relative_rmse(image, reference, mask=None) -> float:
    """RMS of the difference over RMS of the reference (all channels of the pixels of `mask`)."""
    return math.sqrt(relative_sq_error(image, reference, mask))


def delta_e_map(image, reference) -> np.ndarray:
    """ΔE2000 per pixel of two linear sRGB images, white = D65 at Y = 1 (colour-science)."""
    import colour

    white = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    srgb = colour.RGB_COLOURSPACES["sRGB"]
    lab = [
        colour.XYZ_to_Lab(
            colour.RGB_to_XYZ(np.clip(x, 0, None), srgb, apply_cctf_decoding=False), white
        )
        for x in (image, reference)
    ]
    return colour.delta_E(lab[0], lab[1], method="CIE 2000")


def mean_delta_e(image, reference) -> float:
    """Mean CIEDE2000 over pixels, against a D65 white at the reference's 99th-percentile Y."""
    from spectralgrad.spectra import observer

    xyz_ref = np.asarray(observer.linear_srgb_to_xyz(reference), np.float64)
    xyz = np.asarray(observer.linear_srgb_to_xyz(image), np.float64)
    white = observer.LINEAR_SRGB_TO_XYZ @ np.ones(3)
    white = white * np.percentile(xyz_ref[..., 1], 99) / white[1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(np.mean(observer.delta_e_2000(xyz, xyz_ref, white)))


def upsample(image: np.ndarray, shape) -> np.ndarray:
    """Box-upsample an image to `shape` (whole factors): what a viewer of the smaller one sees."""
    fy, fx = shape[0] // image.shape[0], shape[1] // image.shape[1]
    return np.repeat(np.repeat(image, fy, axis=0), fx, axis=1)


def dominates(q, p) -> bool:
    """`q = (time, error, ...)` is at least as fast and as good as `p`, and not the same point."""
    return q[0] <= p[0] and q[1] <= p[1] and (q[0], q[1]) != (p[0], p[1])


def pareto(points, key=None) -> list:
    """The points no other point dominates (in time and error), fastest first.

    **Arguments:**

    - `points`: a sequence of `(time, error, ...)`, or of anything `key` maps to
      `(time, error)`.
    - `key`: a function of a point to its `(time, error)`; None for the point's
      first two entries.

    **Returns:**

    The front, sorted by time; each point on it has a lower error than every
    faster one. Points with the same time and error are all kept.
    """
    key = key or (lambda p: (p[0], p[1]))
    front, best, last = [], math.inf, None
    for p in sorted(points, key=key):
        t, e = key(p)
        if e < best or (t, e) == last:
            front.append(p)
            best, last = e, (t, e)
    return front


def time_at_error(front, level):
    """Time to reach `level` along a front of `(time, error, ...)`, log-log interpolated.

    **Returns:**

    `(seconds, how)`: `how` is "interpolated", "at most" (even the fastest point
    is better than `level`, so its time bounds the answer from above) or
    "not reached" (seconds is None).
    """
    if not front:
        return None, "not reached"
    if front[0][1] <= level:
        return front[0][0], "at most"
    for (t0, e0, *_), (t1, e1, *_) in zip(front, front[1:]):
        if e0 >= level >= e1:
            f = (math.log(level) - math.log(e0)) / (math.log(e1) - math.log(e0))
            return math.exp(math.log(t0) + f * (math.log(t1) - math.log(t0))), "interpolated"
    return None, "not reached"


def power_law(xs, ys) -> tuple[float, float]:
    """Least squares of log y on log x: `(slope, intercept)`, i.e. y ≈ exp(intercept) x^slope."""
    b, a = np.polyfit(np.log(xs), np.log(ys), 1)
    return float(b), float(a)


def times_at_levels(fronts: dict, levels, extrapolate=None, reference="spectralgrad") -> list:
    """The time each front needs for each error level, and its ratio to the reference's.

    **Arguments:**

    - `fronts`: name -> a Pareto front of `(time, error, ...)`.
    - `levels`: the errors asked for.
    - `extrapolate`: name -> a function of a level to seconds (or None), used
      where that name's front does not reach the level (marked "extrapolated").
    - `reference`: the name whose time divides the others'.

    **Returns:**

    One dict per level: `rel_rmse` (the level), each name -> `{"seconds", "how"}`
    (see `time_at_error`), and `ratio`: each other name -> its time over the
    reference's (None where either is missing).
    """
    extrapolate = extrapolate or {}
    rows = []
    for level in levels:
        row = {"rel_rmse": level}
        for name, front in fronts.items():
            seconds, how = time_at_error(front, level)
            if seconds is None and name in extrapolate:
                seconds, how = extrapolate[name](level), "extrapolated"
            row[name] = {"seconds": seconds, "how": how}
        a = row[reference]["seconds"]
        row["ratio"] = {
            name: (row[name]["seconds"] / a if a and row[name]["seconds"] else None)
            for name in fronts
            if name != reference
        }
        rows.append(row)
    return rows


def level_cell(entry, fmt) -> str:
    """One cell of a level table: "not reached", or the time by `fmt` marked <= or ~."""
    if entry["seconds"] is None:
        return "not reached"
    mark = {"at most": "<=", "extrapolated": "~"}.get(entry["how"], "")
    return f"{mark}{fmt(entry['seconds'])}"
