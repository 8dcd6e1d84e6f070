"""A fit's report: `result.json` and `fit.png` (drawn with matplotlib, Agg).

The figure has one row per target (target, initial, fitted, |fitted - target|)
and, below, the loss curve with one axis per stage: the stages' losses are
different quantities (pixels, cumulative sums, blurred pixels), so each has
its own log scale.
"""

from __future__ import annotations

import json
import pathlib

import jax.numpy as jnp
import numpy as np

from spectralgrad.errors import ConfigError
from spectralgrad.fit.layout import Layout, set_free
from spectralgrad.fit.result import FitResult
from spectralgrad.io import images as io
from spectralgrad.passes.compose import render_uncached
from spectralgrad.scene.structure import Scene
from spectralgrad.spectra import observer

__all__ = ["write_report", "write_json", "report_figure", "draw_report", "report_images"]


def report_images(names, scenes, images, layout: Layout, x) -> dict[str, dict[str, np.ndarray]]:
    """Per target, the `"target"`, `"initial"` and `"fitted"` images as shown."""
    out = {}
    for name, scene, image in zip(names, scenes, images):
        p0 = set_free(scene.params, layout.slots, jnp.asarray(layout.initial))
        p1 = set_free(scene.params, layout.slots, jnp.asarray(x))
        views = {"target": image, "initial": render_uncached(scene, p0)}
        views["fitted"] = render_uncached(scene, p1)
        out[name] = {k: np.asarray(_displayed(scene, v), np.float32) for k, v in views.items()}
    return out


def _displayed(scene: Scene, image) -> np.ndarray:
    """A target or render as the report shows it: spectral images in linear sRGB."""
    image = np.asarray(image, np.float64)
    if not scene.config["output"]["spectral"]:
        return image
    return observer.spectral_to_output(image, observer.CIE_1931_RESPONSE, scene.structure.grid)


def write_report(result: FitResult, directory, *, figure: bool = True) -> pathlib.Path:
    """Write `result.json` (and `fit.png`) into `directory`, atomically."""
    directory = pathlib.Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(
            str(directory), f"cannot create the output directory: {e.strerror}"
        ) from None
    path = directory / "result.json"
    write_json(path, result.to_json())
    if figure and result.images:
        from PIL import Image

        with io.atomic_write(directory / "fit.png") as tmp:
            Image.fromarray(draw_report(result)).save(tmp, format="PNG")
    return path


def write_json(path: pathlib.Path, obj) -> None:
    text = json.dumps(obj, indent=2, allow_nan=False)
    with io.atomic_write(path) as tmp:
        tmp.write_text(text + "\n", encoding="utf-8")


def report_figure(result: FitResult, dpi: int = 100):
    """The report figure (a matplotlib `Figure` on the Agg canvas).

    One row per target: target, initial, fitted and |fitted - target| (scaled
    to its own maximum, which the title gives), each exposed so that the
    target's 99th percentile is white; below, the loss of each stage on its
    own log axis against the fit's step.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = len(result.images)
    fig = Figure(figsize=(8.0, 2.1 * rows + 2.6), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(rows + 1, 1, height_ratios=[2.1] * rows + [2.6])
    for row, (name, im) in enumerate(result.images.items()):
        _draw_panels(fig.add_subfigure(grid[row]), name, im)
    _draw_losses(fig.add_subfigure(grid[rows]), result)
    return fig


def draw_report(result: FitResult, dpi: int = 100) -> np.ndarray:
    """The report figure (`report_figure`) as an RGB uint8 array."""
    fig = report_figure(result, dpi)
    fig.canvas.draw()
    return np.array(fig.canvas.buffer_rgba())[..., :3]


def _draw_panels(fig, name: str, im: dict[str, np.ndarray]) -> None:
    target = im["target"]
    scale = 1.0 / max(float(np.percentile(target, 99)), 1e-12)
    diff = np.abs(im["fitted"] - target)
    dmax = float(diff.max())
    panels = [
        (f"{name}: target", target, scale),
        ("initial", im["initial"], scale),
        ("fitted", im["fitted"], scale),
        (f"|residual| (max {dmax:.2g})", diff, 1.0 / max(dmax, 1e-30)),
    ]
    for ax, (title, image, exposure) in zip(fig.subplots(1, 4), panels):
        u8 = observer.to_uint8(np.asarray(image, np.float64) * exposure)
        ax.imshow(u8, interpolation="nearest")
        ax.set_title(title, fontsize=9)
        ax.set_axis_off()


def _draw_losses(fig, result: FitResult) -> None:
    from matplotlib.ticker import MaxNLocator

    status = "converged" if result.converged else f"not converged ({result.result})"
    fig.suptitle(f"loss (log scale), {result.steps} steps, {status}", fontsize=10)
    loss = np.asarray(result.loss_history, np.float64)
    stage_of = np.asarray(result.stage_history, int)
    count = max(len(result.stages), 1)
    axes = np.atleast_1d(fig.subplots(1, count, squeeze=False)[0])
    for k, ax in enumerate(axes):
        label = result.stages[k]["residual"] if k < len(result.stages) else "pixel"
        ax.set_title(f"stage {k + 1}: {label}", fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=7)
        steps = np.flatnonzero(stage_of == k)
        values = loss[steps] if steps.size else np.empty(0)
        ok = np.isfinite(values) & (values > 0)
        if not ok.any():
            ax.text(0.5, 0.5, "no accepted step", ha="center", va="center", transform=ax.transAxes)
            continue
        x = steps[ok] + 1
        ax.plot(x, values[ok], "o-", color="#c82828", markersize=3, linewidth=1.5)
        if x.size == 1:  # one point: whole steps either side, not a range of fractions
            ax.set_xlim(x[0] - 1, x[0] + 1)
        ax.set_yscale("log")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(True, which="major", alpha=0.3)
    axes[0].set_ylabel("loss", fontsize=8)
