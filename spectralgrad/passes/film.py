"""The film, in pbrt's sense: what turns the light a camera ray carries into an image.

Three steps, in this order, and nowhere else:

1. **Response.** Light is folded with the observer into response channels
   (`materials.fold`: XYZ for CIE 1931, a camera's raw RGB, or one per bin for
   spectral output). `response` (`data["xyz_to_rgb"]`, (C, 3) or (C, C); from
   `observer.render_matrices`) takes them to the output channels: linear sRGB,
   the camera's RGB, or the bins themselves.
2. **Exposure.** The output channels times `camera.exposure`.
3. **Encoding.** For 8-bit files, the sRGB transfer curve and quantisation
   (`Film.encode`: `observer.to_uint8`, which `io.images` applies when it
   writes a PNG and the viewer when it sends a frame); EXR and NPY keep linear
   values.

The camera pass's two paths apply the response at different points (the general
path to the box-filtered image; the pinhole pass to the lit textures and
per-light colours before its gathers, so that a pixel needs no 3 x 3 product),
both through this module.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from spectralgrad.spectra.observer import to_uint8

__all__ = ["Film"]


class Film(NamedTuple):
    """The response matrix and the exposure of a render.

    - `response`: (C_out, C) response channels -> output channels.
    - `exposure`: the camera's exposure (a scalar), or None where only the
      response is needed (the lit textures do not depend on the camera).
    """

    response: jax.Array
    exposure: jax.Array | None = None

    @classmethod
    def of(cls, data, params) -> Film:
        """The film of a scene's data and parameters."""
        return cls(data["xyz_to_rgb"], params["camera"]["exposure"])

    @property
    def channels(self) -> int:
        """Output channels: 3, or one per bin."""
        return self.response.shape[0]

    def develop(self, image):
        """(H, W, C) response channels -> (H, W, C_out) output channels, exposed."""
        return jnp.einsum("ij,hwj->hwi", self.response, image) * self.exposure

    def rows(self, values):
        """(X, C) response channels -> (C_out, X) output channels, channel-major
        (not exposed: what `Lightmap.table` stores)."""
        return jnp.asarray(self.response, values.dtype) @ values.T

    def per_light(self, colours):
        """(M, L, C) per-material, per-light colours -> (M, L, C_out) output
        channels (not exposed)."""
        return jnp.einsum("rc,mlc->mlr", self.response, colours)

    def expose(self, channels):
        """Output channels (a sequence of arrays) times the exposure, as a tuple."""
        return tuple(c * self.exposure for c in channels)

    # Linear sRGB -> 8-bit sRGB (numpy, outside jit).
    encode = staticmethod(to_uint8)
