"""Writing images: PNG (sRGB, 8-bit), EXR and NPY (linear, float32), spectral EXR and NPY.

Every file is written to a temporary file in the target directory and renamed
into place, so a failed or interrupted write never leaves a partial output.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile

import numpy as np

from spectralgrad.cli import interrupt
from spectralgrad.errors import ConfigError
from spectralgrad.spectra import observer

__all__ = [
    "IMAGE_FORMATS",
    "SPECTRAL_FORMATS",
    "check_output_path",
    "check_spectral_path",
    "check_writable",
    "atomic_write",
    "write_image",
    "write_spectral_image",
    "read_spectral_image",
    "spectral_channel_name",
    "wavelengths_path",
]

IMAGE_FORMATS = (".png", ".exr", ".npy")


def check_output_path(path, formats=IMAGE_FORMATS) -> pathlib.Path:
    """Fail early, before any work, if an output path cannot be written.

    The extension must be known, the parent folder must exist (it is never
    created) and a file must be creatable in it: a probe file is made there and
    removed at once, which also catches folders such as `/proc` that pass
    `os.access` but take no new files.
    """
    path = pathlib.Path(path)
    if formats and path.suffix.lower() not in formats:
        raise ConfigError(
            str(path), f"unknown output format; use one of {', '.join(formats)}", path.suffix
        )
    parent = path.parent if str(path.parent) else pathlib.Path(".")
    if path.is_dir():
        raise ConfigError(str(path), "is a directory")
    if parent.exists() and not parent.is_dir():
        raise ConfigError(str(path), f"{parent} is not a directory")
    if not parent.exists():
        raise ConfigError(str(path), f"the output folder {parent} does not exist")
    check_writable(parent, str(path))
    return path


def check_writable(folder, where: str) -> None:
    """Raise `ConfigError` unless a new file can be created in `folder`."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".spectralgrad-probe.", dir=folder)
    except OSError as e:
        raise ConfigError(where, f"cannot write in {folder}: {e.strerror or e}") from None
    os.close(fd)
    os.unlink(probe)


@contextlib.contextmanager
def atomic_write(path):
    """Yield a temporary path beside `path`; rename it into place on success."""
    path = pathlib.Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent or ".")
    os.close(fd)
    try:
        yield pathlib.Path(tmp)
        # mkstemp makes the file private (0600); give it the mode a plain
        # open() would have, as the user's umask allows.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        interrupt.check()  # an interrupt swallowed on the way leaves no output
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _write_exr(path: pathlib.Path, rgb: np.ndarray) -> None:
    import OpenEXR

    channels = {"RGB": np.ascontiguousarray(rgb, dtype=np.float32)}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, channels) as f:
        f.write(str(path))


def write_image(path, rgb) -> pathlib.Path:
    """Write a linear sRGB (H, W, 3) image; the format follows the extension."""
    from PIL import Image

    path = check_output_path(path)
    rgb = np.asarray(rgb, dtype=np.float32)
    suffix = path.suffix.lower()
    try:
        with atomic_write(path) as tmp:
            if suffix == ".png":
                Image.fromarray(observer.to_uint8(rgb), "RGB").save(tmp, format="PNG")
            elif suffix == ".npy":
                with open(tmp, "wb") as f:
                    np.save(f, rgb)
            else:
                _write_exr(tmp, rgb)
    except OSError as e:
        raise ConfigError(str(path), f"cannot write: {e.strerror or e}") from None
    return path


# ------------------------------------------------------------------ spectral images

SPECTRAL_FORMATS = (".exr", ".npy")
SPECTRAL_LAYOUT_VERSION = "1.0"
"""`spectralLayoutVersion` of Fichet et al., "An OpenEXR Layout for Spectral Images" (JCGT 2021)."""
EMISSIVE_UNITS = "W.m^-2.sr^-1"
"""`emissiveUnits` written (the layout's radiance unit; values are per nm, see docs)."""


def spectral_channel_name(wavelength: float) -> str:
    """The layout's emissive channel for a wavelength: `S0.555,000000nm` (comma decimal)."""
    return "S0." + f"{float(wavelength):.6f}".replace(".", ",") + "nm"


def parse_spectral_channel(name: str) -> float | None:
    """The wavelength (nm) of an emissive `S0.<wavelength>nm` channel, else `None`."""
    if not (name.startswith("S0.") and name.endswith("nm")):
        return None
    try:
        return float(name[3:-2].replace(",", "."))
    except ValueError:
        return None


def wavelengths_path(path) -> pathlib.Path:
    """Where the wavelengths of a spectral `X.npy` lie: `X.wavelengths.npy`."""
    path = pathlib.Path(path)
    return path.with_name(path.stem + ".wavelengths.npy")


def check_spectral_path(path) -> pathlib.Path:
    """`check_output_path` for spectral images (.exr or .npy only)."""
    path = pathlib.Path(path)
    if path.suffix.lower() not in SPECTRAL_FORMATS:
        raise ConfigError(
            str(path),
            "a spectral image is written as .exr (spectral OpenEXR layout) or .npy "
            "(with X.wavelengths.npy)",
            path.suffix,
        )
    return check_output_path(path, SPECTRAL_FORMATS)


def write_spectral_image(path, image, wavelengths) -> pathlib.Path:
    """Write an (H, W, N) spectral image, float32, with its bin centres (nm).

    `.exr`: one channel per bin, `S0.<wavelength>nm`, with the
    `spectralLayoutVersion` and `emissiveUnits` attributes of the spectral
    OpenEXR layout. `.npy`: the (H, W, N) array, and the (N,) float64
    wavelengths in `X.wavelengths.npy` beside it (both written atomically).
    """
    path = check_spectral_path(path)
    image = np.asarray(image, np.float32)
    wavelengths = np.asarray(wavelengths, np.float64)
    if image.ndim != 3 or image.shape[-1] != wavelengths.shape[0]:
        raise ValueError(f"an (H, W, {wavelengths.shape[0]}) image expected, got {image.shape}")
    try:
        if path.suffix.lower() == ".npy":
            with atomic_write(path) as tmp, atomic_write(wavelengths_path(path)) as tmp_wl:
                with open(tmp, "wb") as f:
                    np.save(f, image)
                with open(tmp_wl, "wb") as f:
                    np.save(f, wavelengths)
        else:
            import OpenEXR

            channels = {
                spectral_channel_name(wl): np.ascontiguousarray(image[..., k])
                for k, wl in enumerate(wavelengths)
            }
            header = {
                "compression": OpenEXR.ZIP_COMPRESSION,
                "type": OpenEXR.scanlineimage,
                "spectralLayoutVersion": SPECTRAL_LAYOUT_VERSION,
                "emissiveUnits": EMISSIVE_UNITS,
            }
            with atomic_write(path) as tmp, OpenEXR.File(header, channels) as f:
                f.write(str(tmp))
    except OSError as e:
        raise ConfigError(str(path), f"cannot write: {e.strerror or e}") from None
    return path


def read_spectral_image(path, where: str) -> tuple[np.ndarray, np.ndarray] | None:
    """An (H, W, N) spectral image and its (N,) wavelengths, or `None` if `path`
    is not a spectral image (an EXR without `S0.*nm` channels, an `.npy`
    without `X.wavelengths.npy`). Errors name `where` and the file."""
    path = pathlib.Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            wl_path = wavelengths_path(path)
            if not wl_path.is_file():
                return None
            image = np.load(path, allow_pickle=False)
            wavelengths = np.load(wl_path, allow_pickle=False)
        elif suffix == ".exr":
            import OpenEXR

            with OpenEXR.File(str(path)) as f:
                channels = f.channels()
                found = [(parse_spectral_channel(n), n) for n in channels]
                found = sorted((wl, n) for wl, n in found if wl is not None)
                if not found:
                    return None
                image = np.stack([np.asarray(channels[n].pixels) for _, n in found], axis=-1)
                wavelengths = np.array([wl for wl, _ in found])
        else:
            return None
    except Exception as e:  # a corrupt or unreadable file
        raise ConfigError(where, f"cannot read the spectral image: {e}", str(path)) from None
    image = np.asarray(image, np.float64)
    wavelengths = np.asarray(wavelengths, np.float64)
    if wavelengths.ndim != 1 or image.ndim != 3 or image.shape[-1] != wavelengths.shape[0]:
        raise ConfigError(
            where,
            f"{path.name} is not an (H, W, N) image with N wavelengths in "
            f"{wavelengths_path(path).name}",
            [list(image.shape), list(wavelengths.shape)],
        )
    return image, wavelengths
