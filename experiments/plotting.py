"""Small PNG plots drawn with PIL (matplotlib is not a dependency).

Used by the experiments for log-log time-against-error charts and image strips.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np
from PIL import Image, ImageDraw, ImageFont

__all__ = ["loglog_plot", "image_strip"]

COLOURS = [
    (31, 119, 180),
    (214, 39, 40),
    (44, 160, 44),
    (148, 103, 189),
    (255, 127, 14),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
]


def _decades(lo: float, hi: float) -> list[float]:
    a, b = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
    return [10.0**k for k in range(a, b + 1)]


def loglog_plot(
    path,
    series: dict[str, list[tuple[float, float]]],
    xlabel: str,
    ylabel: str,
    title: str = "",
    highlight: dict[str, list[tuple[float, float]]] | None = None,
    size=(720, 480),
) -> pathlib.Path:
    """Scatter/line series on log-log axes; `highlight` series are drawn as a thick line."""
    w, h = size
    left, right, top, bottom = 80, 170, 40, 60
    img = Image.new("RGB", size, "white")
    draw = ImageDraw.Draw(img)
    font = ImageFont.load_default()
    pts = [p for s in series.values() for p in s if p[0] > 0 and p[1] > 0]
    xs, ys = [p[0] for p in pts], [p[1] for p in pts]
    x0, x1 = math.log10(min(xs)) - 0.1, math.log10(max(xs)) + 0.1
    y0, y1 = math.log10(min(ys)) - 0.1, math.log10(max(ys)) + 0.1

    def to_px(x, y):
        px = left + (math.log10(x) - x0) / (x1 - x0) * (w - left - right)
        py = h - bottom - (math.log10(y) - y0) / (y1 - y0) * (h - top - bottom)
        return px, py

    draw.rectangle([left, top, w - right, h - bottom], outline="black")
    for v in _decades(10**x0, 10**x1):
        if 10**x0 <= v <= 10**x1:
            px, _ = to_px(v, 10**y0)
            draw.line([px, top, px, h - bottom], fill=(225, 225, 225))
            draw.text((px - 12, h - bottom + 6), f"{v:g}", fill="black", font=font)
    for v in _decades(10**y0, 10**y1):
        if 10**y0 <= v <= 10**y1:
            _, py = to_px(10**x0, v)
            draw.line([left, py, w - right, py], fill=(225, 225, 225))
            draw.text((8, py - 6), f"{v:g}", fill="black", font=font)
    for i, (name, s) in enumerate(series.items()):
        c = COLOURS[i % len(COLOURS)]
        s = [p for p in s if p[0] > 0 and p[1] > 0]
        for x, y in s:
            px, py = to_px(x, y)
            draw.ellipse([px - 3, py - 3, px + 3, py + 3], fill=c)
        ly = top + 14 * i
        draw.rectangle([w - right + 10, ly + 2, w - right + 18, ly + 10], fill=c)
        draw.text((w - right + 22, ly), name, fill="black", font=font)
    for name, s in (highlight or {}).items():
        s = sorted(p for p in s if p[0] > 0 and p[1] > 0)
        if len(s) > 1:
            draw.line([to_px(x, y) for x, y in s], fill="black", width=2)
        ly = top + 14 * (len(series) + 1)
        draw.line([w - right + 10, ly + 6, w - right + 18, ly + 6], fill="black", width=2)
        draw.text((w - right + 22, ly), name, fill="black", font=font)
    draw.text((left + (w - left - right) // 2 - 40, h - 24), xlabel, fill="black", font=font)
    draw.text((8, 12), ylabel, fill="black", font=font)
    if title:
        draw.text((left, 12), title, fill="black", font=font)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)
    return path


def image_strip(path, images: list[np.ndarray], labels: list[str]) -> pathlib.Path:
    """Linear sRGB images side by side (sRGB encoded), each with a label."""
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
