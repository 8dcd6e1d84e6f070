"""The observer: from binned spectra to CIE XYZ, linear sRGB and 8-bit sRGB.

This is the only module that converts colour. Spectra are bin averages on a
`WavelengthGrid`; `cmf_matrix(grid) @ spectrum` gives CIE 1931 XYZ normalised so
that a spectrum equal to 1 everywhere has `Y = 1`.
"""

from __future__ import annotations

import functools
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.config import schema
from spectralgrad.errors import ConfigError
from spectralgrad.spectra.spectrum import WavelengthGrid, bin_tabulated
from spectralgrad.spectra.tables import colour, data_lines, read_text

__all__ = [
    "CMFS_NAME",
    "Y_NORM",
    "XYZ_TO_LINEAR_SRGB",
    "LINEAR_SRGB_TO_XYZ",
    "cmf_matrix",
    "xyz_to_linear_srgb",
    "linear_srgb_to_xyz",
    "encode_srgb",
    "decode_srgb",
    "to_uint8",
    "delta_e_2000",
    "CIE_1931",
    "Response",
    "camera_names",
    "load_response",
    "read_response_csv",
    "render_matrices",
    "spectral_to_output",
    "fine_matrix",
]

CMFS_NAME = "CIE 1931 2 Degree Standard Observer"
_CMFS = colour.MSDS_CMFS[CMFS_NAME]
_CMF_WAVELENGTHS = np.array(_CMFS.wavelengths, dtype=np.float64)
_CMF_VALUES = np.array(_CMFS.values, dtype=np.float64)  # (n, 3)
Y_NORM = float(np.trapezoid(_CMF_VALUES[:, 1], _CMF_WAVELENGTHS))
"""∫ȳ dλ over the whole tabulated CMF range (360-830 nm, 1 nm, linear interpolant)."""

_SRGB = colour.RGB_COLOURSPACES["sRGB"]
XYZ_TO_LINEAR_SRGB = np.array(_SRGB.matrix_XYZ_to_RGB, dtype=np.float64)
"""colour-science's sRGB matrix from XYZ (D65 white, Y = 1) to linear sRGB."""
LINEAR_SRGB_TO_XYZ = np.linalg.inv(XYZ_TO_LINEAR_SRGB)
"""The exact inverse of `XYZ_TO_LINEAR_SRGB`."""
for _matrix in (XYZ_TO_LINEAR_SRGB, LINEAR_SRGB_TO_XYZ):
    _matrix.flags.writeable = False


@functools.lru_cache(maxsize=32)
def _cmf_matrix(grid: WavelengthGrid) -> np.ndarray:
    rows = [bin_tabulated(_CMF_WAVELENGTHS, _CMF_VALUES[:, k], grid) for k in range(3)]
    return np.stack(rows) * grid.widths / Y_NORM


def cmf_matrix(grid: WavelengthGrid) -> np.ndarray:
    """The matrix that takes binned spectra to CIE 1931 XYZ.

    Each colour matching function is averaged over each bin (exactly, for its
    linear interpolant), multiplied by the bin width and divided by `Y_NORM`, so
    `cmf_matrix(grid) @ s` is `(∫ s x̄ dλ, ∫ s ȳ dλ, ∫ s z̄ dλ) / ∫ ȳ dλ` for a
    spectrum `s` that is constant within each bin. Bins outside 360-830 nm get 0.

    **Arguments:**

    - `grid`: the wavelength grid.

    **Returns:**

    A float64 array of shape `(3, bins)`.
    """
    return _cmf_matrix(grid).copy()


def _as_float(x) -> jnp.ndarray:
    x = jnp.asarray(x)
    return x if jnp.issubdtype(x.dtype, jnp.floating) else x.astype(jnp.result_type(float))


def xyz_to_linear_srgb(xyz) -> jnp.ndarray:
    """Convert CIE XYZ (white Y = 1) to linear sRGB, without clipping.

    **Arguments:**

    - `xyz`: an array of shape `(..., 3)`, numpy or jax.

    **Returns:**

    A jax array of shape `(..., 3)` in the input's floating dtype.
    """
    xyz = _as_float(xyz)
    return xyz @ jnp.asarray(XYZ_TO_LINEAR_SRGB, xyz.dtype).T


def linear_srgb_to_xyz(rgb) -> jnp.ndarray:
    """Convert linear sRGB to CIE XYZ; the exact inverse of `xyz_to_linear_srgb`.

    **Arguments:**

    - `rgb`: an array of shape `(..., 3)`, numpy or jax.

    **Returns:**

    A jax array of shape `(..., 3)` in the input's floating dtype.
    """
    rgb = _as_float(rgb)
    return rgb @ jnp.asarray(LINEAR_SRGB_TO_XYZ, rgb.dtype).T


def encode_srgb(linear) -> jnp.ndarray:
    """Apply the sRGB transfer curve (IEC 61966-2-1) to linear values.

    The input is clipped to `[0, 1]` first. The gradient is finite everywhere.

    **Arguments:**

    - `linear`: linear sRGB values, any shape.

    **Returns:**

    The encoded values in `[0, 1]`, same shape and floating dtype.
    """
    x = jnp.clip(_as_float(linear), 0.0, 1.0)
    power = x > 0.0031308
    safe = jnp.where(power, x, 1.0)
    return jnp.where(power, 1.055 * safe ** (1.0 / 2.4) - 0.055, 12.92 * x)


def decode_srgb(encoded) -> jnp.ndarray:
    """Invert `encode_srgb`: the sRGB transfer curve back to linear values.

    The input is clipped to `[0, 1]` first.

    **Arguments:**

    - `encoded`: encoded sRGB values, any shape.

    **Returns:**

    The linear values in `[0, 1]`, same shape and floating dtype.
    """
    v = jnp.clip(_as_float(encoded), 0.0, 1.0)
    return jnp.where(v > 0.04045, ((v + 0.055) / 1.055) ** 2.4, v / 12.92)


# One program per image shape for `to_uint8`: eagerly, each operation of
# `encode_srgb` compiles one of its own, on every image a new process writes.
_encode_srgb_jit = jax.jit(encode_srgb)


def to_uint8(linear_rgb) -> np.ndarray:
    """Encode linear sRGB to 8-bit sRGB for an image file.

    **Arguments:**

    - `linear_rgb`: linear sRGB values, any shape (usually `(H, W, 3)`).

    **Returns:**

    A numpy `uint8` array of the same shape: `round(255 * encode_srgb(linear))`.
    """
    encoded = np.asarray(_encode_srgb_jit(linear_rgb), dtype=np.float64)
    return np.rint(encoded * 255.0).astype(np.uint8)


def delta_e_2000(xyz_a, xyz_b, white_xyz) -> np.ndarray:
    """The CIEDE2000 colour difference of two XYZ colours under a given white.

    Both colours are scaled by the white's `Y` and converted to CIELAB with the
    white's chromaticity as the reference illuminant (colour-science), then
    compared with `colour.delta_E(..., method="CIE 2000")`. For tests and
    experiments; not differentiable.

    **Arguments:**

    - `xyz_a`, `xyz_b`: XYZ arrays of shape `(..., 3)`.
    - `white_xyz`: the XYZ of the reference white, shape `(3,)`.

    **Returns:**

    A numpy array of shape `(...)`.
    """
    white = np.asarray(white_xyz, dtype=np.float64)
    white_xy = colour.XYZ_to_xy(white)
    lab_a = colour.XYZ_to_Lab(np.asarray(xyz_a, dtype=np.float64) / white[1], white_xy)
    lab_b = colour.XYZ_to_Lab(np.asarray(xyz_b, dtype=np.float64) / white[1], white_xy)
    return np.asarray(colour.delta_E(lab_a, lab_b, method="CIE 2000"))


# ------------------------------------------------------------------ camera responses

CIE_1931 = "CIE 1931"
"""The default `camera.response`: the CIE 1931 observer, images in linear sRGB."""


class Response:
    """The spectral response of the image's three channels, and their output space.

    A response gives three sensitivity curves at any wavelengths
    (`sensitivities`), their bin-integrated matrix on a grid (`matrix`, what
    the renderer folds spectra with), and the (3, 3) matrix from the
    response's space to the image's channels (`to_output`). For `CIE 1931`
    the curves are the colour matching functions over `Y_NORM`, `matrix` is
    `cmf_matrix` and `to_output` is `XYZ_TO_LINEAR_SRGB`. For a camera they
    are its red, green and blue sensitivities over `norm` (the integral of
    the green one, so a spectrum equal to 1 everywhere gives G = 1 and exposure
    keeps its meaning), and `to_output` is the identity: the image holds the
    camera's raw linear RGB.

    The tabulated samples define a piecewise-linear function, zero outside
    their range. Two responses are equal when their names are.
    """

    def __init__(self, name: str, wavelengths, values, norm: float, to_output, raw: bool):
        self.name = name
        self.wavelengths = np.array(wavelengths, np.float64)
        self.values = np.array(values, np.float64)  # (n, 3)
        self.norm = float(norm)
        self.to_output = np.array(to_output, np.float64)
        self.raw = raw
        for a in (self.wavelengths, self.values, self.to_output):
            a.flags.writeable = False

    def __repr__(self) -> str:
        return f"Response({self.name!r})"

    def __eq__(self, other) -> bool:
        return isinstance(other, Response) and other.name == self.name

    def __hash__(self) -> int:
        return hash(self.name)

    def sensitivities(self, wavelengths) -> np.ndarray:
        """(3, K): the three curves at `wavelengths` (nm), over `norm`; 0 outside the data."""
        wl = np.asarray(wavelengths, np.float64)
        rows = [np.interp(wl, self.wavelengths, self.values[:, k], 0.0, 0.0) for k in range(3)]
        return np.stack(rows) / self.norm

    def matrix(self, grid: WavelengthGrid) -> np.ndarray:
        """(3, N): each curve's bin average times the bin width, over `norm`.

        `matrix(grid) @ s` integrates a binned spectrum `s` against the curves.
        For `CIE 1931` this is `cmf_matrix(grid)`, bit for bit.
        """
        if self.name == CIE_1931:
            return cmf_matrix(grid)
        rows = [bin_tabulated(self.wavelengths, self.values[:, k], grid) for k in range(3)]
        return np.stack(rows) * grid.widths / self.norm


CIE_1931_RESPONSE = Response(
    CIE_1931, _CMF_WAVELENGTHS, _CMF_VALUES, Y_NORM, XYZ_TO_LINEAR_SRGB, False
)


def camera_names() -> list[str]:
    """The names `camera.response` takes: `CIE 1931` and colour-science's cameras."""
    return [CIE_1931, *colour.MSDS_CAMERA_SENSITIVITIES]


def _camera(wavelengths, values, name: str, where: str, value) -> Response:
    norm = float(np.trapezoid(values[:, 1], wavelengths))
    if not norm > 0:
        raise ConfigError(where, "the green sensitivity integrates to 0", value)
    return Response(name, wavelengths, values, norm, np.eye(3), True)


def read_response_csv(path, where: str) -> tuple[np.ndarray, np.ndarray]:
    """Read camera sensitivities from a CSV file: rows `wavelength, r, g, b`.

    A first row that is not numbers is a header and is skipped, as are blank
    lines and lines starting with `#`. Wavelengths (nm) must strictly increase
    and lie in 200-2000 nm; sensitivities must be finite and non-negative.

    **Returns:** `(wavelengths (n,), values (n, 3))`, float64.
    """
    name = str(path)
    text = read_text(path, where, "no such sensitivity file", f"cannot read {name}", name)
    rows = []
    for k, (number, line, cells) in enumerate(data_lines(text)):
        try:
            values = [float(c) for c in cells]
        except ValueError:
            if k == 0:
                continue  # a header
            raise ConfigError(where, f"{name}:{number}: expected numbers", line) from None
        if len(values) != 4:
            raise ConfigError(
                where, f"{name}:{number}: expected 4 columns: wavelength, r, g, b", line
            )
        rows.append(values)
    if len(rows) < 2:
        raise ConfigError(
            where, f"{name} needs at least two rows of wavelength, r, g, b", len(rows)
        )
    data = np.array(rows, np.float64)
    if not np.all(np.isfinite(data)):
        raise ConfigError(where, f"{name}: values must be finite")
    wl, values = data[:, 0], data[:, 1:]
    if np.any(np.diff(wl) <= 0):
        raise ConfigError(where, f"{name}: wavelengths must strictly increase")
    low, high = schema.WAVELENGTH_RANGE
    if wl[0] < low or wl[-1] > high:
        raise ConfigError(
            where, f"{name}: wavelengths must lie in {low:g}-{high:g} nm", [wl[0], wl[-1]]
        )
    if np.any(values < 0):
        raise ConfigError(where, f"{name}: sensitivities must not be negative", float(values.min()))
    return wl, values


def load_response(value, base_dir=None, where: str = "camera.response") -> Response:
    """The `Response` a `camera.response` value names.

    **Arguments:**

    - `value`: `"CIE 1931"`, a name from `camera_names()` (matched exactly or
      case-insensitively), or `{ file = "sens.csv" }` (see `read_response_csv`).
    - `base_dir`: the directory a file is relative to.
    - `where`: the config key for errors.
    """
    if isinstance(value, str):
        names = camera_names()
        match = [n for n in names if n == value] or [
            n for n in names if n.casefold() == value.casefold()
        ]
        if len(match) != 1:
            raise ConfigError(where, f"unknown camera response; known: {', '.join(names)}", value)
        name = match[0]
        if name == CIE_1931:
            return CIE_1931_RESPONSE
        msds = colour.MSDS_CAMERA_SENSITIVITIES[name]
        wl = np.array(msds.wavelengths, np.float64)
        return _camera(wl, np.array(msds.values, np.float64), name, where, value)
    if isinstance(value, dict):
        if set(value) != {"file"} or not isinstance(value["file"], str):
            raise ConfigError(where, 'expected a camera name or { file = "sens.csv" }', value)
        path = pathlib.Path(base_dir or ".") / value["file"]
        wl, values = read_response_csv(path, f"{where}.file")
        return _camera(wl, values, f"file:{path.resolve()}", f"{where}.file", value["file"])
    raise ConfigError(where, 'expected a camera name or { file = "sens.csv" }', value)


def render_matrices(response: Response, grid: WavelengthGrid, spectral: bool = False):
    """What the renderer folds spectra with, and what takes that to the image.

    **Returns:** `(fold, to_output)`: for colour images `response.matrix(grid)`
    (3, N) and `response.to_output` (3, 3); for spectral images the (N, N)
    identity twice, so the lit textures and the image hold each bin's
    average spectral radiance.
    """
    if spectral:
        eye = np.eye(grid.bins)
        return eye, eye
    return response.matrix(grid), response.to_output


def fine_matrix(
    response: Response, grid: WavelengthGrid, fine: WavelengthGrid, spectral: bool = False
) -> np.ndarray:
    """What the exact fold of direct light folds 1 nm cells with.

    For colour images, `(3, K)`: the response's curves at the cells' centres
    times the cells' widths, so that `fine_matrix(...) @ s` integrates a
    spectrum `s` sampled at the cells against the curves. For spectral images,
    `(N, K)`: each cell's overlap with each bin over the bin's width, so that
    the product is each bin's average of `s` (the exact bin average of the
    continuous spectrum where `s` is constant per cell).

    **Arguments:**

    - `response`: the image's response (`load_response`).
    - `grid`: the render's wavelength grid (its bins, for spectral images).
    - `fine`: the fold's grid of cells.
    - `spectral`: whether the image holds spectral radiance per bin.
    """
    if not spectral:
        return response.sensitivities(fine.centres) * fine.widths
    lo = np.maximum(fine.edges[None, :-1], grid.edges[:-1, None])
    hi = np.minimum(fine.edges[None, 1:], grid.edges[1:, None])
    return np.maximum(hi - lo, 0.0) / grid.widths[:, None]


def spectral_to_output(spectral, response: Response, grid: WavelengthGrid) -> np.ndarray:
    """(..., 3): a spectral image (..., N) on `grid` folded to the response's output."""
    m = response.to_output @ response.matrix(grid)
    return np.asarray(spectral, np.float64) @ m.T
