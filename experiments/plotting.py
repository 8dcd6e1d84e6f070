"""The experiments' figures: log-log time-against-error plots (matplotlib) and image strips.

Plots are drawn headless with matplotlib's Agg backend and saved as PNG.
"""

from __future__ import annotations

import pathlib

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image, ImageDraw, ImageFont  # noqa: E402

__all__ = ["loglog_plot", "image_strip", "save"]

Points = list[tuple[float, float]]


def _positive(points) -> Points:
    return [(x, y) for x, y in points if x > 0 and y > 0]


class _TickLabels(matplotlib.ticker.LogFormatter):
    """Log-axis tick labels written by `fmt` (a function of the value), thinned as matplotlib's."""

    def __init__(self, fmt, minor=False):
        super().__init__(labelOnlyBase=not minor)
        self.fmt = fmt

    def _num_to_string(self, x, vmin, vmax):
        return self.fmt(x)


def save(fig, path) -> pathlib.Path:
    """Write a figure as PNG (creating its folder) and close it."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def loglog_plot(
    path,
    series: dict[str, Points],
    xlabel: str,
    ylabel: str,
    title: str = "",
    highlight: dict[str, Points] | None = None,
    *,
    lines: dict[str, Points] | None = None,
    colours: dict[str, str] | None = None,
    point_labels: dict[str, list[str]] | None = None,
    hlines: list[tuple[float, str, str]] = (),
    xformat=None,
    yformat=None,
    size=(7.2, 4.8),
) -> pathlib.Path:
    """Points of each series on log-log axes, with lines through some of them.

    **Arguments:**

    - `series`: name -> points `(x, y)`, drawn as markers; non-positive points are
      dropped.
    - `highlight`: name -> points drawn as one thick black line (sorted by x).
    - `lines`: series name -> points drawn as a line in that series' colour
      (a Pareto front, say).
    - `colours`: series name -> a matplotlib colour.
    - `point_labels`: series name -> one text per point, written beside it.
    - `hlines`: `(y, style, label)` horizontal lines across the plot (style
      "dashed" or "solid"; an empty label draws none).
    - `xformat`, `yformat`: functions of a tick value to its label.

    **Returns:**

    The path written.
    """
    fig, ax = plt.subplots(figsize=size, layout="constrained")
    colours = colours or {}
    for name, pts in series.items():
        pts = _positive(pts)
        if not pts:
            continue
        xs, ys = zip(*pts)
        mark = ax.scatter(xs, ys, s=18, label=name, color=colours.get(name), zorder=3)
        colour = mark.get_facecolor()[0]
        line = _positive((lines or {}).get(name, []))
        if len(line) > 1:
            ax.plot(*zip(*line), color=colour, lw=1.5, zorder=2)
        for (x, y), text in zip(pts, (point_labels or {}).get(name, [])):
            ax.annotate(
                text, (x, y), xytext=(4, 4), textcoords="offset points", fontsize=7, color=colour
            )
    for name, pts in (highlight or {}).items():
        pts = sorted(_positive(pts))
        if len(pts) > 1:
            ax.plot(*zip(*pts), color="black", lw=2, label=name, zorder=2)
    for y, style, label in hlines:
        ax.axhline(y, color="grey", lw=0.8, ls=style, zorder=1)
        if label:
            ax.annotate(
                label,
                (1, y),
                xycoords=("axes fraction", "data"),
                xytext=(-4, 2),
                textcoords="offset points",
                ha="right",
                fontsize=8,
                color="grey",
            )
    ax.set_xscale("log")
    ax.set_yscale("log")
    for axis, fmt in ((ax.xaxis, xformat), (ax.yaxis, yformat)):
        axis.set_major_formatter(_TickLabels(fmt or "{:g}".format))
        axis.set_minor_formatter(_TickLabels(fmt or "{:g}".format, minor=True))
    ax.grid(True, which="major", color="0.88")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8, loc="best")
    return save(fig, path)


def image_strip(path, images: list[np.ndarray], labels: list[str]) -> pathlib.Path:
    """Linear sRGB images side by side (sRGB encoded, pixel for pixel), each with a label."""
    from spectralgrad.spectra.observer import to_uint8

    tiles = [Image.fromarray(to_uint8(np.asarray(im, np.float32))) for im in images]
    h = max(t.height for t in tiles) + 18
    strip = Image.new("RGB", (sum(t.width for t in tiles) + 4 * (len(tiles) - 1), h), "white")
    draw = ImageDraw.Draw(strip)
    x = 0
    for tile, label in zip(tiles, labels):
        strip.paste(tile, (x, 18))
        draw.text((x + 2, 2), label, fill="black", font=ImageFont.load_default())
        x += tile.width + 4
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    strip.save(path)
    return path
