"""The observer: from binned spectra to CIE XYZ, linear sRGB and 8-bit sRGB.

This is the only module that converts colour. Spectra are bin averages on a
`WavelengthGrid`; `cmf_matrix(grid) @ spectrum` gives CIE 1931 XYZ normalised so
that a spectrum equal to 1 everywhere has `Y = 1`.
"""

from __future__ import annotations

import functools
import warnings

import jax.numpy as jnp
import numpy as np

from .spectrum import WavelengthGrid, bin_tabulated

with warnings.catch_warnings():
    # colour-science warns at import time about optional dependencies (matplotlib)
    # that spectralgrad does not use.
    warnings.filterwarnings("ignore", module=r"colour(\.|$)")
    import colour

__all__ = [
    "CMFS_NAME",
    "Y_NORM",
    "XYZ_TO_LINEAR_SRGB",
    "LINEAR_SRGB_TO_XYZ",
    "cmf_matrix",
    "matching_functions",
    "xyz_to_linear_srgb",
    "linear_srgb_to_xyz",
    "encode_srgb",
    "decode_srgb",
    "to_uint8",
    "delta_e_2000",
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


def matching_functions(wavelengths) -> np.ndarray:
    """The observer's colour matching functions at given wavelengths, per nm.

    The CIE 1931 functions are interpolated linearly in colour-science's 1 nm
    table (zero outside 360-830 nm) and divided by `Y_NORM`, the normalisation
    of `cmf_matrix`: with weights `w` of a quadrature in nm,
    `(matching_functions(λ) * w) @ s(λ)` is the XYZ of the spectrum `s`, and a
    spectrum equal to 1 everywhere has `Y = 1`. At whole nanometres these are
    the table's own values, so 1 nm weights give colour-science's `Integration`.
    The fine fold of direct light (`direct`) takes its observer from here.

    **Arguments:**

    - `wavelengths`: sample wavelengths in nm, shape `(K,)`.

    **Returns:**

    A float64 array of shape `(3, K)`.
    """
    wl = np.asarray(wavelengths, dtype=np.float64)
    rows = [
        np.interp(wl, _CMF_WAVELENGTHS, _CMF_VALUES[:, k], left=0.0, right=0.0) for k in range(3)
    ]
    return np.stack(rows) / Y_NORM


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


def to_uint8(linear_rgb) -> np.ndarray:
    """Encode linear sRGB to 8-bit sRGB for an image file.

    **Arguments:**

    - `linear_rgb`: linear sRGB values, any shape (usually `(H, W, 3)`).

    **Returns:**

    A numpy `uint8` array of the same shape: `round(255 * encode_srgb(linear))`.
    """
    encoded = np.asarray(encode_srgb(linear_rgb), dtype=np.float64)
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
