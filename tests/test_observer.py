"""Tests for spectralgrad.spectra.observer against colour-science at 1 nm."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spectralgrad.spectra.observer import (
    LINEAR_SRGB_TO_XYZ,
    XYZ_TO_LINEAR_SRGB,
    Y_NORM,
    cmf_matrix,
    decode_srgb,
    delta_e_2000,
    encode_srgb,
    linear_srgb_to_xyz,
    to_uint8,
    xyz_to_linear_srgb,
)
from spectralgrad.spectra.spectrum import (
    WavelengthGrid,
    bin_tabulated,
    colorchecker_names,
    colorchecker_reflectance,
    named_illuminant,
)

from .helpers import quiet_colour

colour = quiet_colour()

CMFS = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
SHAPE_1NM = colour.SpectralShape(360, 830, 1)
ZERO_OUTSIDE = {"method": "Constant", "left": 0, "right": 0}


def _at_1nm(sd):
    """Linear interpolation to 1 nm, zero outside the data (as `bin_tabulated` assumes)."""
    return sd.copy().align(
        SHAPE_1NM, interpolator=colour.LinearInterpolator, extrapolator_kwargs=ZERO_OUTSIDE
    )


@pytest.fixture(scope="module")
def reference():
    """colour-science XYZ (Y of D65 = 1) of the 24 Ohta patches under D65, and D65 itself."""
    d65 = _at_1nm(colour.SDS_ILLUMINANTS["D65"])
    patches = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"]
    white = colour.sd_to_XYZ(colour.sd_ones(SHAPE_1NM), CMFS, d65, method="Integration")
    xyz = np.array(
        [colour.sd_to_XYZ(_at_1nm(sd), CMFS, d65, method="Integration") for sd in patches.values()]
    )
    return xyz / white[1], white / white[1]


def _ours(grid):
    cmf = cmf_matrix(grid)
    d65 = bin_tabulated(*named_illuminant("D65"), grid)
    white = cmf @ d65
    xyz = np.array(
        [
            cmf @ (d65 * bin_tabulated(*colorchecker_reflectance(n), grid))
            for n in colorchecker_names()
        ]
    )
    return xyz / white[1], white / white[1]


def test_cmf_matrix_normalisation():
    grid = WavelengthGrid(360.0, 830.0, 47)
    cmf = cmf_matrix(grid)
    assert cmf.shape == (3, 47) and cmf.dtype == np.float64
    np.testing.assert_allclose(cmf[1].sum(), 1.0, rtol=1e-12)  # a spectrum of ones has Y = 1
    np.testing.assert_allclose(
        Y_NORM, np.trapezoid(CMFS.values[:, 1], CMFS.wavelengths), rtol=1e-12
    )
    assert cmf_matrix(WavelengthGrid()).shape == (3, 42)
    cmf[:] = 0  # a copy: the cache is not affected
    assert cmf_matrix(grid).sum() > 0


def test_cmf_matrix_1nm_matches_colour(reference):
    xyz_ref, white_ref = reference
    xyz, white = _ours(WavelengthGrid(360.0, 830.0, 470))
    np.testing.assert_allclose(white, white_ref, rtol=2e-5)
    np.testing.assert_allclose(xyz, xyz_ref, rtol=1e-3, atol=1e-4 * xyz_ref.max())


def _delta_e(grid, reference):
    xyz_ref, white_ref = reference
    xyz, _ = _ours(grid)
    return delta_e_2000(xyz, xyz_ref, white_ref)


def test_delta_e_2000_at_default_grid(reference):
    de = _delta_e(WavelengthGrid(), reference)
    assert de.shape == (24,)
    assert de.mean() < 0.2 and de.max() < 1.0


def test_delta_e_falls_with_bins(reference):
    means = [_delta_e(WavelengthGrid(360.0, 780.0, n), reference).mean() for n in (21, 42, 84)]
    assert means[0] > means[1] > means[2]


def test_delta_e_2000_helper():
    white = np.array([0.95047, 1.0, 1.08883])
    a = np.array([[0.2, 0.3, 0.1], [0.5, 0.5, 0.5]])
    np.testing.assert_allclose(delta_e_2000(a, a, white), 0.0, atol=1e-12)
    de = delta_e_2000(a, a * [1.02, 1.0, 1.0], white)
    assert np.all(de > 0.1)
    np.testing.assert_allclose(delta_e_2000(10 * a, 10 * a * [1.02, 1, 1], 10 * white), de)


def test_xyz_to_linear_srgb_matches_colour():
    xyz = np.random.default_rng(0).uniform(0.0, 1.0, (4, 5, 3))
    ref = colour.XYZ_to_sRGB(xyz, apply_cctf_encoding=False)
    with jax.enable_x64(True):
        got = xyz_to_linear_srgb(xyz)
        assert got.shape == (4, 5, 3) and got.dtype == jnp.float64
        np.testing.assert_allclose(np.asarray(got), ref, rtol=1e-12, atol=1e-12)
        back = linear_srgb_to_xyz(got)
        np.testing.assert_allclose(np.asarray(back), xyz, rtol=1e-12, atol=1e-12)
    got32 = xyz_to_linear_srgb(xyz.astype(np.float32))
    assert got32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(got32), ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(XYZ_TO_LINEAR_SRGB @ LINEAR_SRGB_TO_XYZ, np.eye(3), atol=1e-14)


def test_conversions_under_jit():
    f = jax.jit(lambda x: encode_srgb(xyz_to_linear_srgb(linear_srgb_to_xyz(x))))
    x = jnp.full((2, 3), 0.5, jnp.float32)
    np.testing.assert_allclose(np.asarray(f(x)), np.asarray(encode_srgb(x)), rtol=1e-5)


def test_d65_white_is_equal_rgb():
    white_xyz = colour.xy_to_XYZ(colour.RGB_COLOURSPACES["sRGB"].whitepoint)
    with jax.enable_x64(True):
        np.testing.assert_allclose(np.asarray(xyz_to_linear_srgb(white_xyz)), 1.0, atol=2e-4)
        for grid in (WavelengthGrid(), WavelengthGrid(360.0, 830.0, 94)):
            white = cmf_matrix(grid) @ bin_tabulated(*named_illuminant("D65"), grid)
            rgb = np.asarray(xyz_to_linear_srgb(white / white[1]))
            np.testing.assert_allclose(rgb / rgb.mean(), 1.0, atol=2e-3)


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.floats(-2, 2), min_size=3, max_size=3),
    st.lists(st.floats(-2, 2), min_size=3, max_size=3),
    st.floats(-3, 3),
    st.floats(-3, 3),
)
def test_colour_matrices_are_linear(x, y, a, b):
    x, y = np.array(x), np.array(y)
    with jax.enable_x64(True):
        for f in (xyz_to_linear_srgb, linear_srgb_to_xyz):
            lhs = np.asarray(f(a * x + b * y))
            rhs = a * np.asarray(f(x)) + b * np.asarray(f(y))
            np.testing.assert_allclose(lhs, rhs, atol=1e-12)


def test_encode_decode_match_colour():
    v = np.concatenate([np.linspace(0.0, 1.0, 1001), [0.0031308, 0.04045, 1e-6]])
    with jax.enable_x64(True):
        np.testing.assert_allclose(
            np.asarray(encode_srgb(v)), colour.cctf_encoding(v, function="sRGB"), atol=1e-12
        )
        # colour switches branch at 12.92 * 0.0031308 = 0.0404499..., IEC at 0.04045
        np.testing.assert_allclose(
            np.asarray(decode_srgb(v)), colour.cctf_decoding(v, function="sRGB"), atol=1e-8
        )
        np.testing.assert_allclose(np.asarray(decode_srgb(encode_srgb(v))), v, atol=1e-12)
    np.testing.assert_allclose(
        np.asarray(encode_srgb(np.array([-1.0, 2.0]))), [0.0, 1.0], atol=1e-7
    )


def test_encode_gradient_is_finite():
    g = jax.jit(jax.vmap(jax.grad(encode_srgb)))(jnp.array([-1.0, 0.0, 1e-30, 0.5, 1.0, 3.0]))
    assert np.all(np.isfinite(np.asarray(g)))


def test_to_uint8():
    linear = np.array([[-1.0, 0.0, 0.2], [0.5, 1.0, 7.0]])
    got = to_uint8(linear)
    assert got.dtype == np.uint8 and got.shape == (2, 3)
    expected = np.round(255 * colour.cctf_encoding(np.clip(linear, 0, 1), function="sRGB"))
    np.testing.assert_array_equal(got, expected.astype(np.uint8))
