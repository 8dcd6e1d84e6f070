"""A fit's target images: read from files (colour or spectral) or rendered from
the truth (synthetic, optionally with seeded noise), and checked against the
scenes they show."""

from __future__ import annotations

import pathlib

import jax.numpy as jnp
import numpy as np

from spectralgrad.errors import ConfigError
from spectralgrad.fit.layout import Layout, set_free
from spectralgrad.fit.spec import Noise, Target
from spectralgrad.io import images as io
from spectralgrad.passes.compose import render_uncached
from spectralgrad.scene.structure import Scene
from spectralgrad.spectra import observer

__all__ = [
    "target_images",
    "check_image",
    "read_target_image",
    "read_target",
    "check_target_wavelengths",
]


def check_image(image: np.ndarray, scene: Scene, where: str, subject: str, its: str) -> None:
    """A target image must have its scene's size and only finite values.

    `subject` starts the message (a file name and a space, or nothing) and
    `its` names the scene ("its scene", "the scene").
    """
    s = scene.structure
    if image.shape[:2] != (s.height, s.width):
        raise ConfigError(
            where,
            f"{subject}is {image.shape[1]}x{image.shape[0]} but {its} renders "
            f"{s.width}x{s.height} (set render.width and render.height to match)",
        )
    bad = ~np.isfinite(image)
    if bad.any():
        raise ConfigError(where, f"{subject}has {int(bad.sum())} NaN or infinite values")


def target_images(
    targets: list[Target], scenes: list[Scene], layout: Layout, noise: Noise | None
) -> list[np.ndarray]:
    """Each target's image (synthetic ones rendered from the truth, plus noise)."""
    rng = np.random.default_rng(noise.seed if noise else 0)
    images = []
    for i, (t, scene) in enumerate(zip(targets, scenes)):
        name = t.name or f"target {i}"
        if t.image is None:
            params = set_free(scene.params, layout.slots, jnp.asarray(layout.truth))
            image = np.asarray(render_uncached(scene, params), np.float64)
            if noise and (noise.sigma or noise.relative):
                sigma = noise.sigma or noise.relative * float(np.sqrt(np.mean(image**2)))
                image = image + rng.normal(0.0, sigma, image.shape)
        else:
            image = np.asarray(t.image, np.float64)
            channels = scene.data["xyz_to_rgb"].shape[0]  # 3, or one per bin (spectral)
            if image.ndim != 3 or image.shape[-1] != channels:
                raise ConfigError(
                    f"target '{name}'", f"expected an (H, W, {channels}) image", image.shape
                )
            check_image(image, scene, f"target '{name}'", "", "its scene")
        images.append(image)
    return images


def read_target_image(path: pathlib.Path, where: str) -> np.ndarray:
    """A target image as linear sRGB float64: `.npy`, `.exr`, or `.png` (decoded from sRGB)."""
    suffix = path.suffix.lower()
    if suffix not in io.IMAGE_FORMATS:
        raise ConfigError(
            where, f"unknown image format; use one of {', '.join(io.IMAGE_FORMATS)}", str(path)
        )
    if not path.is_file():
        raise ConfigError(where, "no such image file", str(path))
    try:
        if suffix == ".npy":
            image = np.load(path, allow_pickle=False)
        elif suffix == ".png":
            from PIL import Image

            with Image.open(path) as im:
                encoded = np.asarray(im.convert("RGB"), np.float64) / 255.0
            image = np.asarray(observer.decode_srgb(encoded), np.float64)
        else:
            import OpenEXR

            with OpenEXR.File(str(path)) as f:
                channels = f.channels()
                if "RGB" in channels:
                    image = np.asarray(channels["RGB"].pixels)
                else:
                    image = np.stack([np.asarray(channels[c].pixels) for c in "RGB"], axis=-1)
    except ConfigError:
        raise
    except Exception as e:  # a corrupt or unreadable file
        raise ConfigError(where, f"cannot read the image: {e}", str(path)) from None
    image = np.asarray(image, np.float64)
    if image.ndim != 3 or image.shape[-1] not in (3, 4):
        raise ConfigError(where, "expected an (H, W, 3) image", list(image.shape))
    return image[..., :3]


def read_target(path: pathlib.Path, where: str) -> tuple[np.ndarray, np.ndarray | None]:
    """A target image and, for a spectral one, its wavelengths (nm).

    A spectral image is an `.exr` with emissive `S0.<wavelength>nm` channels
    (the spectral OpenEXR layout) or an `.npy` with `X.wavelengths.npy` beside
    it (`io.write_spectral_image`); anything else is a colour image
    (`read_target_image`): linear sRGB, or a camera's raw RGB when the
    target's scene names its `camera.response`.
    """
    if path.suffix.lower() in io.SPECTRAL_FORMATS and path.is_file():
        found = io.read_spectral_image(path, where)
        if found is not None:
            return found
        if path.suffix.lower() == ".npy":
            image = np.load(path, allow_pickle=False)
            if image.ndim == 3 and image.shape[-1] not in (3, 4):
                raise ConfigError(
                    where,
                    f"{path.name} has {image.shape[-1]} channels: a colour image has 3, a "
                    f"spectral one needs its wavelengths in {io.wavelengths_path(path).name}",
                    list(image.shape),
                )
    return read_target_image(path, where), None


def check_target_wavelengths(wavelengths, scene: Scene, where: str, name: str) -> None:
    """A spectral target's wavelengths must be the bin centres of its scene's grid.

    Bin values are bin averages; averages over other bins cannot be had from
    them without knowing the spectrum inside each bin, so a spectral target is
    never resampled: it is rendered (or measured) on the fit's bins.
    """
    grid = scene.structure.grid
    centres = grid.centres
    wavelengths = np.asarray(wavelengths, np.float64)
    if wavelengths.shape == centres.shape and np.allclose(wavelengths, centres, rtol=0, atol=1e-4):
        return
    have = f"{wavelengths.size} wavelengths"
    if wavelengths.size:
        have += f" ({wavelengths[0]:g}-{wavelengths[-1]:g} nm)"
    raise ConfigError(
        where,
        f"{name} has {have} but the fit's scene has {grid.bins} bins with centres "
        f"{centres[0]:g}-{centres[-1]:g} nm; a spectral target is compared bin by bin, so "
        "render it on the same [wavelengths] (start, end, bins)",
    )
