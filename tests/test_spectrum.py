"""Tests for spectralgrad.spectra.spectrum against independent references.

References are colour-science data, scipy constants and fine numerical
quadrature. Tests that need float64 in jax enable it locally, so they pass
whether or not x64 is enabled globally.
"""

import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.constants
import scipy.integrate
from scipy.special import erfc as sp_erfc

from spectralgrad.errors import ConfigError
from spectralgrad.spectra.spectrum import (
    SpectrumSpec,
    WavelengthGrid,
    bin_tabulated,
    blackbody_bins,
    colorchecker_names,
    colorchecker_reflectance,
    evaluate_spectrum,
    gaussian_bins,
    illuminant_names,
    named_illuminant,
    parse_spectrum,
    read_spectrum_csv,
)

from .helpers import central_difference, quiet_colour

colour = quiet_colour()

GRID = WavelengthGrid()
_gaussian = jax.jit(gaussian_bins)  # one compilation instead of many eager ops
_blackbody = jax.jit(blackbody_bins)
F64 = np.float64
F32 = np.float32


def x64():
    return jax.enable_x64(True)


# ----------------------------------------------------------------------- grid


def test_grid_defaults():
    assert GRID.edges.shape == (43,) and GRID.edges[0] == 360.0 and GRID.edges[-1] == 780.0
    np.testing.assert_allclose(GRID.widths, 10.0)
    np.testing.assert_allclose(GRID.centres, np.arange(365.0, 780.0, 10.0))
    assert GRID.edges.dtype == np.float64
    assert hash(WavelengthGrid(360, 780, 42)) == hash(GRID)
    assert WavelengthGrid(360, 780, 42) == GRID


@pytest.mark.parametrize(
    "kwargs",
    [
        {"start": 500.0, "end": 500.0},
        {"start": 600.0, "end": 500.0},
        {"bins": 0},
        {"bins": 2.5},
        {"bins": True},
        {"start": math.nan},
        {"end": math.inf},
        {"start": 150.0},
        {"end": 2500.0},
        {"start": "360"},
    ],
)
def test_grid_errors(kwargs):
    with pytest.raises(ConfigError) as info:
        WavelengthGrid(**kwargs)
    assert info.value.where == "wavelengths"


# ---------------------------------------------------------------- bin_tabulated


def _exact_piecewise_linear_average(x, y, edges):
    """Trapezoid over every knot and edge, so it is exact for the linear interpolant."""
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        a, b = max(lo, x[0]), min(hi, x[-1])
        if b <= a:
            out.append(0.0)
            continue
        pts = np.unique(np.concatenate([[a, b], x[(x > a) & (x < b)]]))
        out.append(np.trapezoid(np.interp(pts, x, y), pts) / (hi - lo))
    return np.array(out)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bin_tabulated_random(seed):
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(370.0, 770.0, 37))
    y = rng.normal(size=37)
    got = bin_tabulated(x, y, GRID)
    np.testing.assert_allclose(got, _exact_piecewise_linear_average(x, y, GRID.edges), atol=1e-12)
    # and against a fine, knot-unaware trapezoid of np.interp (zero outside the data)
    fine = np.linspace(360.0, 780.0, 420_001)
    f = np.where((fine >= x[0]) & (fine <= x[-1]), np.interp(fine, x, y), 0.0)
    ref = [
        np.trapezoid(f[i * 10_000 : (i + 1) * 10_000 + 1], fine[i * 10_000 : (i + 1) * 10_000 + 1])
        / 10.0
        for i in range(42)
    ]
    np.testing.assert_allclose(got, ref, atol=1e-4)


def test_bin_tabulated_zero_outside_range():
    got = bin_tabulated([400.0, 500.0], [1.0, 1.0], GRID)
    assert np.all(got[GRID.edges[1:] <= 400.0] == 0.0)
    assert np.all(got[GRID.edges[:-1] >= 500.0] == 0.0)
    np.testing.assert_allclose(got[(GRID.edges[:-1] >= 400) & (GRID.edges[1:] <= 500)], 1.0)
    half = bin_tabulated([395.0, 500.0], [1.0, 1.0], GRID)
    np.testing.assert_allclose(half[3], 0.5)  # bin 390-400 is half covered


def test_bin_tabulated_linear_is_centre_value():
    x = np.linspace(300.0, 800.0, 11)
    y = 0.3 + 0.002 * x
    np.testing.assert_allclose(bin_tabulated(x, y, GRID), 0.3 + 0.002 * GRID.centres, rtol=1e-13)
    edges = np.array([361.3, 402.0, 402.5, 777.7])
    centres = 0.5 * (edges[1:] + edges[:-1])
    np.testing.assert_allclose(bin_tabulated(x, y, edges), 0.3 + 0.002 * centres, rtol=1e-13)


# ---------------------------------------------------------------- gaussian_bins


def _fine_gaussian_average(center, width, peak, edges, step=1e-3):
    out = np.zeros(len(edges) - 1)
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        lam = np.linspace(lo, hi, int(round((hi - lo) / step)) + 1)
        total = sum(
            p * np.exp(-((lam - c) ** 2) / (2 * w * w))
            for c, w, p in zip(center, width, peak, strict=True)
        )
        out[i] = np.trapezoid(total, lam) / (hi - lo)
    return out


@pytest.mark.parametrize(
    "center,width,peak",
    [
        ([450.0, 600.0], [20.0, 30.0], [1.0, 0.5]),  # ordinary
        ([550.0], [300.0], [2.0]),  # wide
        ([503.3, 611.0], [0.4, 1.5], [1.0, 3.0]),  # narrow compared with a bin
    ],
)
def test_gaussian_bins_vs_fine_quadrature(center, width, peak):
    edges = WavelengthGrid(400.0, 700.0, 30).edges
    ref = _fine_gaussian_average(center, width, peak, edges)
    with x64():
        got = _gaussian(np.array(center), np.array(width), np.array(peak), edges)
        assert got.dtype == jnp.float64
    np.testing.assert_allclose(np.asarray(got), ref, rtol=1e-6, atol=1e-12 * max(peak))
    got32 = _gaussian(
        np.array(center, F32), np.array(width, F32), np.array(peak, F32), edges.astype(F32)
    )
    assert got32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(got32), ref, rtol=1e-4, atol=1e-6 * max(peak))


def test_gaussian_bins_total_area():
    center, width, peak = np.array([480.0, 560.0, 590.0]), np.array([5.0, 17.0, 22.0]), np.ones(3)
    with x64():
        got = _gaussian(center, width, peak, GRID.edges)
    total = float(np.sum(np.asarray(got) * GRID.widths))
    np.testing.assert_allclose(total, np.sum(peak * width * math.sqrt(2 * math.pi)), rtol=1e-12)


def test_gaussian_bins_scalars_and_delta_limit():
    with x64():
        got = np.asarray(_gaussian(503.0, 1e-4, 2.0, GRID.edges))
    expected = np.zeros(42)
    expected[14] = 2.0 * 1e-4 * math.sqrt(2 * math.pi) / 10.0  # bin 500-510
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("dtype", [F32, F64])
def test_gaussian_bins_finite_values_and_gradients(dtype):
    # very narrow, very wide, far tails on both sides, zero and negative widths
    center = np.array([500.3, 500.0, 1900.0, 100.0, 505.0, 505.0], dtype)
    width = np.array([1e-4, 1e4, 1.0, 2.0, 0.0, -3.0], dtype)
    with jax.enable_x64(dtype == F64):
        edges = GRID.edges.astype(dtype)

        def loss(c, w, p):
            return jnp.sum(gaussian_bins(c, w, p, edges) ** 2)

        values = jax.jit(jax.vmap(lambda c, w: gaussian_bins(c, w, dtype(1.0), edges)))(
            center, width
        )
        grads = jax.jit(jax.vmap(jax.grad(loss, argnums=(0, 1, 2)), in_axes=(0, 0, None)))(
            center, width, dtype(1.0)
        )
        assert values.dtype == dtype
        assert np.all(np.isfinite(np.asarray(values)))
        assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)


def test_gaussian_bins_far_tail_accuracy():
    # 9-13 standard deviations out, where erf(b) - erf(a) would cancel to 0
    edges = np.array([590.0, 600.0, 610.0, 620.0, 630.0])
    c, w = 500.0, 10.0
    a, b = (edges[:-1] - c) / (math.sqrt(2) * w), (edges[1:] - c) / (math.sqrt(2) * w)
    ref = w * math.sqrt(math.pi / 2) * (sp_erfc(a) - sp_erfc(b)) / 10.0
    with x64():
        got = np.asarray(_gaussian(c, w, 1.0, edges))
        mirrored = np.asarray(_gaussian(1000.0 - c, w, 1.0, 1000.0 - edges[::-1]))[::-1]
    np.testing.assert_allclose(got, ref, rtol=1e-10)
    np.testing.assert_allclose(mirrored, ref, rtol=1e-10)
    assert np.all(got > 0)


def test_gaussian_bins_gradient_vs_central_differences():
    edges = WavelengthGrid(400.0, 700.0, 15).edges
    weights = np.linspace(0.5, 1.5, 15)
    x0 = np.array([523.0, 611.0, 18.0, 7.0, 1.0, 0.6])

    @jax.jit
    def loss(x):
        return jnp.sum(weights * gaussian_bins(x[:2], x[2:4], x[4:], edges) ** 2)

    with x64():
        grad = np.asarray(jax.grad(loss)(jnp.asarray(x0)))
        numeric = central_difference(loss, x0, 1e-6 * np.maximum(1.0, np.abs(x0)))
    np.testing.assert_allclose(grad, numeric, rtol=1e-6, atol=1e-9)


# ---------------------------------------------------------------- blackbody


@pytest.mark.parametrize("temperature", [1500.0, 3000.0, 6500.0, 20000.0])
def test_blackbody_vs_colour_planck_law(temperature):
    c2 = scipy.constants.h * scipy.constants.c / scipy.constants.k
    lam = np.linspace(360.0, 780.0, 42 * 100 + 1)
    radiance = colour.colorimetry.planck_law(lam * 1e-9, temperature, c2=c2)
    ref_560 = colour.colorimetry.planck_law(560e-9, temperature, c2=c2)
    ref = np.array(
        [
            scipy.integrate.simpson(
                radiance[i * 100 : i * 100 + 101], x=lam[i * 100 : i * 100 + 101]
            )
            / 10.0
            for i in range(42)
        ]
    )
    with x64():
        got = np.asarray(_blackbody(F64(temperature), GRID.edges))
    np.testing.assert_allclose(got, ref / ref_560, rtol=1e-6)
    got32 = _blackbody(F32(temperature), GRID.edges)
    assert got32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(got32), ref / ref_560, rtol=2e-5)


def test_blackbody_narrow_bin_is_one_at_560():
    with x64():
        got = _blackbody(F64(4000.0), np.array([559.999, 560.001]))
    np.testing.assert_allclose(np.asarray(got), 1.0, rtol=1e-9)


def test_blackbody_gradient():
    with x64():

        def f(t):
            return jnp.sum(_blackbody(t, GRID.edges) * np.linspace(0.0, 1.0, 42))

        t0, h = 3200.0, 1e-3
        numeric = (float(f(F64(t0 + h))) - float(f(F64(t0 - h)))) / (2 * h)
        np.testing.assert_allclose(float(jax.grad(f)(F64(t0))), numeric, rtol=1e-6)


@pytest.mark.parametrize("dtype", [F32, F64])
def test_blackbody_extreme_temperatures_finite(dtype):
    temperatures = np.array([20.0, 0.0, -100.0, 1e6], dtype)
    with jax.enable_x64(dtype == F64):
        f = jax.value_and_grad(lambda t: jnp.sum(blackbody_bins(t, GRID.edges)))
        values, grads = jax.jit(jax.vmap(f))(temperatures)
        assert np.all(np.isfinite(np.asarray(values))) and np.all(np.isfinite(np.asarray(grads)))


# ------------------------------------------------------------- named data


@pytest.mark.parametrize("name", ["D65", "A", "FL2", "LED-B1", "FL11"])
def test_named_illuminant_is_one_at_560(name):
    wavelengths, values = named_illuminant(name)
    sd = colour.SDS_ILLUMINANTS[name]
    np.testing.assert_array_equal(wavelengths, sd.wavelengths)
    np.testing.assert_allclose(np.interp(560.0, wavelengths, values), 1.0, rtol=1e-12)
    np.testing.assert_allclose(values * sd[560.0], sd.values, rtol=1e-12)
    assert name in illuminant_names()


def test_named_illuminant_case_insensitive():
    np.testing.assert_array_equal(named_illuminant("d65")[1], named_illuminant("D65")[1])


def test_named_illuminant_unknown_suggests():
    with pytest.raises(ConfigError) as info:
        named_illuminant("LED-B7", where="lights.sun.spectrum")
    assert info.value.where == "lights.sun.spectrum"
    assert "did you mean 'LED-B" in str(info.value)


def test_colorchecker_reflectance():
    wavelengths, values = colorchecker_reflectance("dark skin")
    sd = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"]["dark skin"]
    np.testing.assert_array_equal(wavelengths, sd.wavelengths)
    np.testing.assert_array_equal(values, sd.values)
    assert len(colorchecker_names()) == 24
    assert "dark skin" in colorchecker_names("BabelColor Average")
    _, babel = colorchecker_reflectance("dark skin", chart="BabelColor Average")
    assert babel.shape != values.shape or not np.array_equal(babel, values)


def test_colorchecker_unknown_patch_and_chart():
    with pytest.raises(ConfigError, match="did you mean 'dark skin'") as info:
        colorchecker_reflectance("dark skn", where="materials.a.reflectance")
    assert info.value.where == "materials.a.reflectance.name"
    with pytest.raises(ConfigError, match="did you mean 'ColorChecker N Ohta'") as info:
        colorchecker_reflectance("dark skin", chart="ColorChecker N Ota")
    assert info.value.where == "colorchecker.chart"


# ------------------------------------------------------------------ CSV


def _write(tmp_path: pathlib.Path, text: str, name: str = "s.csv") -> pathlib.Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_read_spectrum_csv(tmp_path):
    path = _write(tmp_path, "wavelength_nm, value\n400,0.1\n\n# comment\n500, 0.5\n600,0.9\n")
    wavelengths, values = read_spectrum_csv(path)
    np.testing.assert_array_equal(wavelengths, [400.0, 500.0, 600.0])
    np.testing.assert_array_equal(values, [0.1, 0.5, 0.9])
    wavelengths, _ = read_spectrum_csv(_write(tmp_path, "400,1\n410,2\n", "noheader.csv"))
    np.testing.assert_array_equal(wavelengths, [400.0, 410.0])


@pytest.mark.parametrize(
    "text,where_suffix,fragment",
    [
        ("nm,value\n400,1\n410,x\n", ":3", "two comma-separated numbers"),
        ("400,1\n410,2,3\n", ":2", "two comma-separated numbers"),
        ("400,1\nabc,def\n", ":2", "two comma-separated numbers"),
        ("400,1\n410,nan\n", ":2", "finite"),
        ("nm,value\n400,1\n", "", "at least two rows"),
        ("", "", "at least two rows"),
        ("400,1\n410,2\n410,3\n", "", "strictly increase"),
    ],
)
def test_read_spectrum_csv_errors(tmp_path, text, where_suffix, fragment):
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=fragment) as info:
        read_spectrum_csv(path)
    assert info.value.where == str(path) + where_suffix


def test_read_spectrum_csv_missing(tmp_path):
    with pytest.raises(ConfigError, match="not found") as info:
        read_spectrum_csv(tmp_path / "nope.csv")
    assert info.value.where == str(tmp_path / "nope.csv")


# ---------------------------------------------------------- parse / evaluate


def parse(value, base_dir=pathlib.Path("."), grid=GRID):
    return parse_spectrum(value, "materials.wall.reflectance", base_dir, grid)


def test_parse_number_and_constant_table():
    spec, params = parse(0.8)
    assert spec == SpectrumSpec("constant", "constant")
    assert params["value"].dtype == np.float64 and params["value"] == 0.8
    spec, params = parse({"type": "constant", "value": 2, "scale": 0.25})
    assert spec.kind == "constant" and set(params) == {"value", "scale"}
    np.testing.assert_allclose(np.asarray(evaluate_spectrum(spec, params, GRID.edges)), 0.5)
    hash(spec)


def test_parse_illuminant_string_and_table():
    spec, params = parse("D65")
    assert spec == SpectrumSpec("tabulated", "D65")
    np.testing.assert_array_equal(params["values"], bin_tabulated(*named_illuminant("D65"), GRID))
    spec2, params2 = parse({"type": "illuminant", "name": "D65", "scale": 2.0})
    assert spec2 == spec
    out = evaluate_spectrum(spec2, params2, GRID.edges)
    np.testing.assert_allclose(np.asarray(out), 2 * params["values"], rtol=1e-6)


def test_parse_gaussian_broadcasts():
    spec, params = parse({"type": "gaussian", "center": [450, 600], "width": 20, "peak": [1, 0.5]})
    assert spec == SpectrumSpec("gaussian", "gaussian(2)")
    np.testing.assert_array_equal(params["width"], [20.0, 20.0])
    assert all(v.dtype == np.float64 and v.shape == (2,) for v in params.values())
    spec, params = parse({"type": "gaussian", "center": 500, "width": 10, "peak": 1, "offset": 0.1})
    assert params["center"].shape == (1,)
    with x64():
        out = evaluate_spectrum(spec, params, GRID.edges)
        ref = gaussian_bins(500.0, 10.0, 1.0, GRID.edges) + 0.1
    np.testing.assert_allclose(np.asarray(out), np.asarray(ref), rtol=1e-12)


def test_parse_blackbody_and_colorchecker():
    spec, params = parse({"type": "blackbody", "temperature": 3000})
    assert spec.kind == "blackbody" and params["temperature"] == 3000.0
    spec, params = parse({"type": "colorchecker", "name": "dark skin"})
    assert spec == SpectrumSpec("tabulated", "colorchecker:dark skin")
    np.testing.assert_array_equal(
        params["values"], bin_tabulated(*colorchecker_reflectance("dark skin"), GRID)
    )
    _, babel = parse({"type": "colorchecker", "name": "dark skin", "chart": "BabelColor Average"})
    assert not np.array_equal(babel["values"], params["values"])


def test_parse_csv_relative_to_base_dir(tmp_path):
    (tmp_path / "data").mkdir()
    _write(tmp_path / "data", "nm,v\n300,0.5\n900,0.5\n", "flat.csv")
    spec, params = parse({"type": "csv", "file": "data/flat.csv"}, base_dir=tmp_path)
    assert spec == SpectrumSpec("tabulated", "csv:data/flat.csv")
    np.testing.assert_allclose(params["values"], 0.5)


@pytest.mark.parametrize(
    "value,where,fragment",
    [
        ({"type": "gausian", "center": 1}, "x.type", "did you mean 'gaussian'"),
        ({"center": 1}, "x", "missing 'type'"),
        ({"type": 3}, "x.type", "unknown spectrum type"),
        ({"type": "gaussian", "center": 1, "widht": 2, "peak": 1}, "x.widht", "'width'"),
        ({"type": "constant", "value": 1, "scael": 2}, "x.scael", "did you mean 'scale'"),
        ({"type": "gaussian", "center": 500, "peak": 1}, "x.width", "missing"),
        ({"type": "gaussian", "center": "500", "width": 1, "peak": 1}, "x.center", "number"),
        ({"type": "gaussian", "center": [1, "a"], "width": 1, "peak": 1}, "x.center", "number"),
        ({"type": "gaussian", "center": [], "width": 1, "peak": 1}, "x.center", "non-empty"),
        ({"type": "gaussian", "center": [1, 2], "width": [1, 2, 3], "peak": 1}, "x.center", "3"),
        ({"type": "gaussian", "center": 500, "width": -5, "peak": 1}, "x.width", "positive"),
        ({"type": "gaussian", "center": 500, "width": 0, "peak": 1}, "x.width", "positive"),
        ({"type": "blackbody", "temperature": 0}, "x.temperature", "positive"),
        ({"type": "blackbody", "temperature": "hot"}, "x.temperature", "number"),
        ({"type": "blackbody", "temperature": math.inf}, "x.temperature", "finite"),
        ({"type": "constant", "value": True}, "x.value", "number"),
        ({"type": "constant", "value": 1, "scale": math.nan}, "x.scale", "finite"),
        ({"type": "illuminant", "name": "D56"}, "x.name", "did you mean"),
        ({"type": "colorchecker", "name": "foilage"}, "x.name", "did you mean 'foliage'"),
        ({"type": "csv", "file": 3}, "x.file", "path"),
        ("D6", "x", "did you mean"),
        (math.nan, "x", "finite"),
        (True, "x", "expected a number"),
        ([0.5], "x", "expected a number"),
    ],
)
def test_parse_errors(value, where, fragment):
    with pytest.raises(ConfigError, match=fragment) as info:
        parse_spectrum(value, "x", pathlib.Path("."), GRID)
    assert info.value.where == where


def test_parse_csv_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="not found") as info:
        parse({"type": "csv", "file": "missing.csv"}, base_dir=tmp_path)
    assert info.value.where == str(tmp_path / "missing.csv")
    _write(tmp_path, "400,1\n410,oops\n", "bad.csv")
    with pytest.raises(ConfigError) as info:
        parse({"type": "csv", "file": "bad.csv"}, base_dir=tmp_path)
    assert info.value.where == f"{tmp_path / 'bad.csv'}:2"


@pytest.mark.parametrize("dtype", [F32, F64])
@pytest.mark.parametrize(
    "value",
    [
        0.8,
        "A",
        {"type": "gaussian", "center": [450, 600], "width": [20, 30], "peak": [1, 0.5]},
        {"type": "blackbody", "temperature": 3000, "scale": 0.5},
    ],
)
def test_evaluate_under_jit_keeps_dtype(dtype, value):
    spec, params = parse(value)
    with jax.enable_x64(dtype == F64):
        leaves = {k: jnp.asarray(v, dtype) for k, v in params.items()}
        out = jax.jit(evaluate_spectrum, static_argnums=0)(spec, leaves, GRID.edges)
        grads = jax.jit(jax.grad(lambda p: jnp.sum(evaluate_spectrum(spec, p, GRID.edges))))(leaves)
    assert out.shape == (42,) and out.dtype == dtype
    assert np.all(np.isfinite(np.asarray(out)))
    assert all(g.dtype == dtype and np.all(np.isfinite(np.asarray(g))) for g in grads.values())
