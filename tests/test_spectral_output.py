"""Spectral images out: the per-bin fold of a spectral image is the colour image,
the spectral OpenEXR layout's channel names and attributes, the .npy pair, and
clean failures."""

from __future__ import annotations

import numpy as np
import pytest

from spectralgrad.cli.main import main
from spectralgrad.config.paths import set_by_path
from spectralgrad.io import images as io
from spectralgrad.passes.compose import render
from spectralgrad.scene.describe import describe
from spectralgrad.scene.load import load_scene
from spectralgrad.spectra import observer
from tests.helpers import floor_toml, plane_scene
from tests.test_dispersion import _beam_scene

# The colour render that a spectral image folds to exactly: the per-bin fold of
# direct light. (The default fold integrates at 1 nm, which a sum over bins does
# not reproduce; `test_exact_spectral_bins_are_bin_averages` checks its bins.)
PER_BIN_FOLD: dict = {"render.direct_light": "bins"}


def _pair(cfg):
    """The colour render and the spectral render of one scene config."""
    for key, value in PER_BIN_FOLD.items():
        cfg = set_by_path(cfg, key, value)
    colour = load_scene(cfg)
    spectral = load_scene(set_by_path(cfg, "output.spectral", True))
    return colour, np.asarray(render(colour)), spectral, np.asarray(render(spectral))


def _fold(scene, spectral):
    """Sum a spectral image against the binned CMFs (bin widths included), to linear sRGB.

    Written out here rather than through the renderer: x̄ȳz̄ bin averages from
    colour-science at 1 nm, times the bin widths, over ∫ȳ."""
    grid = scene.structure.grid
    cmfs = observer._CMFS
    wl = np.array(cmfs.wavelengths, np.float64)
    fine = np.arange(grid.start, grid.end + 1e-9, 0.01)
    rows = []
    for k in range(3):
        values = np.interp(fine, wl, cmfs.values[:, k], 0.0, 0.0)
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (values[1:] + values[:-1]) * 0.01)])
        at = np.interp(grid.edges, fine, cum)
        rows.append(np.diff(at))  # ∫ over each bin
    norm = np.trapezoid(cmfs.values[:, 1], wl)
    xyz = spectral @ (np.array(rows) / norm).T
    return xyz @ np.asarray(observer.XYZ_TO_LINEAR_SRGB).T


def test_spectral_image_folds_to_the_colour_image_with_specular_and_fluorescence():
    cfg = plane_scene(
        **{
            "render.width": 12,
            "render.height": 10,
            "materials.grey.specular": 0.3,
            "materials.grey.fluorescence": {
                "excitation_center": 420.0,
                "excitation_width": 30.0,
                "absorption": 0.8,
                "emission_center": 520.0,
                "emission_width": 30.0,
                "yield": 0.5,
            },
            "ambient.intensity": 0.2,
        }
    )
    colour, rgb, spectral, image = _pair(cfg)
    assert image.shape == (10, 12, spectral.structure.grid.bins) and rgb.shape == (10, 12, 3)
    folded = _fold(spectral, image)
    scale = np.abs(rgb).max()
    assert scale > 0.05
    np.testing.assert_allclose(folded, rgb, atol=1e-5 * scale)
    # the colour image is the same linear map of the spectral one, exactly
    exact = observer.spectral_to_output(image, observer.CIE_1931_RESPONSE, spectral.structure.grid)
    np.testing.assert_allclose(exact, rgb, rtol=1e-12, atol=1e-14)


def test_exact_spectral_bins_are_bin_averages():
    """With the exact fold each bin of a spectral image is the bin average of the
    continuous reflected spectrum: a reflectance and a light that both vary within
    a bin, against their product averaged over each bin at 0.001 nm."""
    light = {"type": "gaussian", "center": [545.0], "width": [12.0], "peak": [1.0]}
    refl = {"type": "gaussian", "center": [560.0], "width": [15.0], "peak": [0.9], "offset": 0.05}
    base = plane_scene(
        **{
            "wavelengths.bins": 12,
            "render.width": 6,
            "render.height": 5,
            "lights.lamp.spectrum": light,
            "output.spectral": True,
        }
    )
    coloured = np.asarray(render(load_scene(set_by_path(base, "materials.grey.diffuse", refl))))
    white = np.asarray(render(load_scene(set_by_path(base, "materials.grey.diffuse", 1.0))))
    grid = load_scene(base).structure.grid

    def gauss(x, c, w, p, o=0.0):
        return o + p * np.exp(-0.5 * ((x - c) / w) ** 2)

    ratio = []
    for lo, hi in zip(grid.edges[:-1], grid.edges[1:]):
        x = np.arange(lo, hi, 0.001) + 0.0005
        e = gauss(x, 545.0, 12.0, 1.0)
        ratio.append((gauss(x, 560.0, 15.0, 0.9, 0.05) * e).sum() / e.sum())
    lit = white[2, 3] > 1e-6 * white[2, 3].max()
    got = coloured[2, 3][lit] / white[2, 3][lit]
    np.testing.assert_allclose(got, np.array(ratio)[lit], rtol=3e-3)  # 1 nm cells
    # the per-bin product of bin averages misses it by more than that
    per_bin = np.asarray(
        render(
            load_scene(
                set_by_path(
                    set_by_path(base, "materials.grey.diffuse", refl), "render.direct_light", "bins"
                )
            )
        )
    )
    assert np.max(np.abs(per_bin[2, 3][lit] / white[2, 3][lit] / np.array(ratio)[lit] - 1)) > 1e-2


def test_sparse_loop_of_the_adaptive_camera_carries_any_channel_count():
    """The adaptive camera's sparse loop (`camera.shade_sparse`) with 5 channels: the
    flagged entries get the mean of their rays' values, skipped blocks zeros."""
    import jax.numpy as jnp

    from spectralgrad.passes import camera

    flag = jnp.asarray(np.arange(40) % 7 == 3)

    def positions(p):  # entry p's 2 rays at p and p + 0.5
        p = p.astype(jnp.float64)[:, None]
        return p + jnp.array([0.0, 0.5]), jnp.zeros((p.shape[0], 2))

    def shade_block(xy):
        x, _ = xy
        return tuple(x * (c + 1) for c in range(5)), None

    values, where = camera.shade_sparse(shade_block, flag, positions, 2, jnp.float64, 5)
    values, where = np.asarray(values), np.asarray(where)
    assert values.shape[1] == 5
    picked = where < 40
    np.testing.assert_array_equal(where[picked], np.flatnonzero(np.arange(40) % 7 == 3))
    expected = (where[picked] + 0.25)[:, None] * np.arange(1, 6)
    np.testing.assert_allclose(values[picked], expected)


@pytest.mark.slow
def test_spectral_image_through_glass_and_beams_folds_to_the_colour_image():
    colour, rgb, spectral, image = _pair(_beam_scene(**{"render.width": 16, "render.height": 10}))
    assert image.shape == (10, 16, 6)
    folded = _fold(spectral, image)
    np.testing.assert_allclose(folded, rgb, atol=1e-5 * np.abs(rgb).max())


@pytest.fixture(scope="module")
def small_spectral():
    scene = load_scene(
        plane_scene(**{"render.width": 6, "render.height": 4, "output.spectral": True})
    )
    return scene, np.asarray(render(scene))


def test_exr_follows_the_spectral_layout(small_spectral, tmp_path):
    import OpenEXR

    scene, image = small_spectral
    centres = scene.structure.grid.centres
    path = io.write_spectral_image(tmp_path / "s.exr", image, centres)
    with OpenEXR.File(str(path)) as f:  # its header and channels live as long as the file
        header = dict(f.header())
        channels = {name: np.array(c.pixels) for name, c in f.channels().items()}
    assert header["spectralLayoutVersion"] == "1.0"
    assert header["emissiveUnits"] == "W.m^-2.sr^-1"
    # 16 bins over 360-780 nm: centres 373.125, 399.375, ...
    assert "S0.373,125000nm" in channels and "S0.766,875000nm" in channels
    assert len(channels) == 16
    for k, wl in enumerate(centres):
        name = "S0." + f"{wl:.6f}".replace(".", ",") + "nm"
        np.testing.assert_array_equal(channels[name], image[..., k].astype(np.float32))
    back, wavelengths = io.read_spectral_image(path, "x")
    np.testing.assert_allclose(wavelengths, centres)
    np.testing.assert_array_equal(back, image.astype(np.float32))


def test_npy_round_trip(small_spectral, tmp_path):
    scene, image = small_spectral
    assert "channels: 16, spectral radiance per bin" in describe(scene)
    centres = scene.structure.grid.centres
    io.write_spectral_image(tmp_path / "s.npy", image, centres)
    assert np.load(tmp_path / "s.npy").shape == (4, 6, 16)
    np.testing.assert_array_equal(np.load(tmp_path / "s.wavelengths.npy"), centres)
    back, wavelengths = io.read_spectral_image(tmp_path / "s.npy", "x")
    np.testing.assert_array_equal(back, image.astype(np.float32))
    np.testing.assert_array_equal(wavelengths, centres)


SCENE = floor_toml(width=6, height=4, bins=16)


def _write_scene(tmp_path, extra=""):
    path = tmp_path / "scene.toml"
    path.write_text(extra + SCENE)
    return path


def _fails(capsys, *argv):
    assert main([*map(str, argv), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


def test_cli_writes_a_spectral_exr_and_refuses_png(tmp_path, capsys):
    scene = _write_scene(tmp_path)
    assert main(["render", str(scene), "-o", str(tmp_path / "s.exr"), "--spectral", "--quiet"]) == 0
    assert io.read_spectral_image(tmp_path / "s.exr", "x")[0].shape == (4, 6, 16)
    err = _fails(capsys, "render", scene, "-o", tmp_path / "s.png", "--spectral")
    assert "s.png" in err and ".png" in err
    assert not (tmp_path / "s.png").exists()
    # output.spectral in the config asks the same of the output path
    scene2 = _write_scene(tmp_path, "output.spectral = true\n")
    err = _fails(capsys, "render", scene2, "-o", tmp_path / "t.png")
    assert "t.png" in err and not (tmp_path / "t.png").exists()
