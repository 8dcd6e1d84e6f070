"""Physical checks on a loaded scene, and the memory it may take.

`load_scene` runs them; `config.checks.check_params` runs the reflectance and
fluorescence checks again on values given through the Python API, and the
command line refuses a render with `check_memory`.
"""

from __future__ import annotations

import math
import os
import pathlib
from collections.abc import Sequence

import numpy as np

from spectralgrad.config.paths import get_by_path
from spectralgrad.errors import ConfigError
from spectralgrad.scene.structure import Scene, Structure
from spectralgrad.spectra import fluorescence
from spectralgrad.spectra.spectrum import evaluate_spectra

__all__ = [
    "check_extent",
    "check_range",
    "check_reflectances",
    "check_measured_fluorescence",
    "machine_memory_bytes",
    "check_memory",
    "check_fit_memory",
    "estimated_peak_bytes",
    "estimated_fit_bytes",
]


def check_extent(world: np.ndarray, where: str, dtype: np.dtype) -> None:
    """An object's world vertices must be finite, and small enough that squared
    distances between them stay inside the render's precision."""
    with np.errstate(all="ignore"):
        reach = float(np.max(np.abs(world.astype(np.float64))))
    limit = float(np.sqrt(np.finfo(dtype).max)) / 16
    if not math.isfinite(reach) or reach > limit:
        raise ConfigError(
            where,
            f"its vertices reach {reach:.3g} world units, beyond the {limit:.1g} that "
            f"{dtype.name} ray tracing holds; lower its position or scale, or set "
            'render.precision = "float64"',
        )


def check_range(params: dict, dtype: np.dtype, prefix: str = "") -> None:
    """Every value must survive the cast to the render's precision (float32 ends
    near 3.4e38; beyond it a value would become infinite)."""
    top = np.finfo(dtype).max
    for key, value in params.items():
        path = f"{prefix}.{key}" if prefix else key
        if isinstance(value, dict):
            check_range(value, dtype, path)
            continue
        big = np.abs(np.asarray(value, np.float64)) > top
        if big.any():
            raise ConfigError(
                path,
                f"is beyond {dtype.name}'s range (about {top:.3g}); set render.precision "
                '= "float64" or use smaller units',
                np.asarray(value, np.float64).reshape(-1)[np.argmax(big.reshape(-1))],
            )


def check_reflectances(scene: Scene) -> None:
    """Reflectances must lie in [0, 1]: a surface may not reflect more than it receives."""
    spectra = dict(scene.structure.spectra)
    paths = [
        f"materials.{name}.{term}"
        for name in scene.structure.material_names
        for term in ("diffuse", "ambient", "specular")
        if f"materials.{name}.{term}" in spectra
    ]
    specs = tuple(spectra[path] for path in paths)
    params = [get_by_path(scene.params, path) for path in paths]
    for path, values in zip(paths, evaluate_spectra(specs, params, scene.data["edges"])):
        values = np.asarray(values)
        if values.min() < 0 or values.max() > 1 + 1e-6:
            raise ConfigError(
                path,
                "a reflectance must lie in [0, 1]",
                values.max() if values.max() > 1 else values.min(),
            )


def check_measured_fluorescence(scene: Scene) -> None:
    """A measured matrix plus the reflectance may not return more photons than arrive."""
    s = scene.structure
    for name, kind in zip(s.material_names, s.material_fluorescence):
        if kind != "dense":
            continue
        path = f"materials.{name}.diffuse"
        spec, params = s.spectrum_spec(path), get_by_path(scene.params, path)
        kd = np.asarray(evaluate_spectra((spec,), [params], s.grid.edges)[0])
        emitted = fluorescence.photon_fractions(scene.data[f"reradiation.{name}"], s.grid.edges)
        total = kd + emitted
        if total.max() > 1 + 1e-6:
            j = int(np.argmax(total))
            raise ConfigError(
                f"materials.{name}.fluorescence.file",
                f"reflects and emits more photons than it receives at {s.grid.centres[j]:g} nm "
                f"(diffuse {kd[j]:.4g} + emitted {emitted[j]:.4g} > 1)",
                scene.config["materials"][name]["fluorescence"]["file"],
            )


# Bytes per texel that loading a scene allocates for its layout (texel_tri,
# texel_st and their temporaries: int32, 2 x float64, int64 and float64 pairs).
LAYOUT_BYTES_PER_TEXEL = 64


def gib(n: int) -> str:
    return f"{n / 2**30:.1f} GiB" if n >= 2**30 else f"{n / 2**20:.0f} MiB"


def machine_memory_bytes() -> int:
    """The memory a scene may use: physical memory, or a cgroup's limit, or
    `$SPECTRALGRAD_MAX_MEMORY` (in GiB), whichever is least."""
    limit = os.environ.get("SPECTRALGRAD_MAX_MEMORY", "")
    try:
        cap = int(float(limit) * 2**30) if limit else 1 << 62
    except ValueError:
        raise ConfigError("SPECTRALGRAD_MAX_MEMORY", "expected a number of GiB", limit) from None
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 1 << 62
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = pathlib.Path(path).read_text().strip()
        except OSError:
            continue
        if text.isdigit():
            total = min(total, int(text))
    return int(min(total, cap))


def check_memory(structure: Structure) -> None:
    """Refuse a render whose estimated peak memory exceeds the machine's."""
    _refuse(estimated_peak_bytes(structure), "the estimated peak memory of this scene")


def check_fit_memory(structures: Sequence[Structure]) -> None:
    """Refuse a fit whose estimated peak memory (`estimated_fit_bytes`)
    exceeds the machine's."""
    _refuse(estimated_fit_bytes(structures), "the estimated peak memory of this fit")


def _refuse(peak: int, what: str) -> None:
    have = machine_memory_bytes()
    if peak > have:
        raise ConfigError(
            "render",
            f"{what}, {gib(peak)}, is more than this machine's {gib(have)}; lower "
            "render.width, render.height, render.supersampling, texel_density, "
            "wavelengths.bins, a beam's rays or render.devices (each device holds a "
            "copy of the lit textures)",
        )


# The estimate's parts, checked with `python -m experiments.bench_memory`
# (2026-12-18, 2-core Xeon, the persistent XLA cache off): a render's peak RSS
# is 520 MiB for the smallest scenes (Python, JAX and XLA, and compiling the
# passes) and up to about 1 GiB where its programs are large (fluorescence,
# exact direct light), and grows with the lit textures (the room at 40 texels
# per unit: 1351 MiB) faster than with the camera's rays (3840 x 2160: 1816
# MiB). With these parts every case there is estimated above its peak, by
# 1.24x (fluorescence, the room at 640 x 480 and 1920 x 1080) to 1.97x.
# Each device past the first holds its own copy of the passes' replicated
# arrays (`passes.devices`): with SPECTRALGRAD_CPU_DEVICES=1, 4, 8 and 16 the
# room at 40 texels per unit peaked at 1165, 1774, 2580 and 4153 MiB (about
# 1.1x its lit textures' arrays per device), the room at 1010 to 1306 MiB, the
# prism at 669 to 1123 MiB and the smallest scene at 517 to 537 MiB; with
# `DEVICE_TEXEL_FACTOR` and `DEVICE_BYTES` each is estimated above its peak
# by 1.24x to 1.98x.
RUNTIME_BYTES = 1 << 30
TEXEL_FACTOR = 4
CAMERA_FACTOR = 2
DEVICE_TEXEL_FACTOR = 1.25
DEVICE_BYTES = 4 << 20


def estimated_peak_bytes(structure: Structure) -> int:
    """A rough upper estimate of the peak memory of one render from the
    command line (for `info` and `check_memory`): the runtime and compiling
    (`RUNTIME_BYTES`), then the passes' arrays, each by a factor measured
    against real renders (`experiments/bench_memory.py`), then each device
    past the first (`structure.devices`)."""
    item = np.dtype(structure.dtype).itemsize
    n, lights = structure.grid.bins, structure.light_count
    texels = structure.texel_count
    pixels = structure.width * structure.height * structure.supersampling**2
    rays = min(pixels, structure.chunk)
    lightmap = texels * (3 + lights + 16) * item + min(texels, structure.chunk) * 24 * item
    camera = pixels * 6 * item + rays * (40 + 8 * lights) * item
    spectra = (len(structure.material_names) * 3 + lights + 1) * n * item
    tris = structure.triangle_count * 30 * item
    o = structure.optics
    beams = sum(  # each ray-wavelength's state through its bounces, and its splat
        r * s * len(o.traced_bins(b, n)) * (bounces + 4) * 16 * item
        for b, (r, s, bounces) in enumerate(zip(o.beam_rays, o.beam_samples, o.beam_bounces))
    )
    arrays = TEXEL_FACTOR * lightmap + CAMERA_FACTOR * (camera + spectra + tris + beams)
    devices = (structure.devices - 1) * (DEVICE_TEXEL_FACTOR * lightmap + DEVICE_BYTES)
    return int(arrays + devices + RUNTIME_BYTES)


# A fit renders every target in one residual program and differentiates it,
# and its peak is reached while XLA compiles the solver's programs (as a
# gradient's is: docs/gradients.md, "Where the peak is"), so it follows the
# programs' size more than the arrays': `python -m experiments.bench_memory
# --fit` (2026-12-18, 2-core Xeon, 2 CPU devices) measured fit_dispersion (the
# prism's beams through Levenberg-Marquardt's forward Jacobian, two stages)
# at 3371 to 3454 MiB, and at 3276 MiB with a quarter of its texels
# (`--set render.texel_density=10`); a fit of the room's lamp intensity at
# 640 x 480 at 2183 MiB; the other fit configs at 981 to 1316 MiB. The
# floors of compiling: `FIT_RUNTIME_BYTES` where a target has beams or a
# camera that sees glass (the general camera path), whose programs are the
# large ones; `FIT_PINHOLE_RUNTIME_BYTES` where every target is a pinhole
# render without beams. The arrays count as in `estimated_peak_bytes`,
# `GRADIENT_FACTOR` times. Each case there is estimated above its peak, by
# 1.15x (the room's lamp: 2518 MiB against 2183) to 2.1x; on a 2-core EPYC
# (2026-12-25), whose peaks are lower, by 1.50x (the room's lamp) to 2.74x
# (fit_highlight).
FIT_RUNTIME_BYTES = 7 << 29  # 3.5 GiB
FIT_PINHOLE_RUNTIME_BYTES = 1 << 31  # 2 GiB
GRADIENT_FACTOR = 3


def estimated_fit_bytes(structures: Sequence[Structure]) -> int:
    """A rough upper estimate of the peak memory of a fit whose targets'
    scenes have these structures: a floor of compiling (`FIT_RUNTIME_BYTES`,
    or `FIT_PINHOLE_RUNTIME_BYTES` where every target is a pinhole render
    without beams), plus `GRADIENT_FACTOR` times every target's arrays
    (`estimated_peak_bytes` less its runtime)."""
    arrays = sum(estimated_peak_bytes(s) - RUNTIME_BYTES for s in structures)
    small = all(s.pinhole_camera and not s.optics.beam_rays for s in structures)
    floor = FIT_PINHOLE_RUNTIME_BYTES if small else FIT_RUNTIME_BYTES
    return int(floor + GRADIENT_FACTOR * arrays)
