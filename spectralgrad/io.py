"""Writing images: PNG (sRGB, 8-bit), EXR and NPY (linear sRGB, float32).

Every file is written to a temporary file in the target directory and renamed
into place, so a failed or interrupted write never leaves a partial output.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import tempfile

import numpy as np

from . import interrupt, observer
from .errors import ConfigError

__all__ = [
    "IMAGE_FORMATS",
    "check_output_path",
    "check_writable",
    "atomic_write",
    "write_image",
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
