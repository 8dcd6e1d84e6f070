"""Rigid placement of local geometry in the world, and the normals and areas of triangles.

Placement (position, scale, rotation) is applied in JAX at render time, because it is
a fittable parameter. Every JAX function here returns the floating dtype of its main
input (`float32` stays `float32` when x64 is enabled); other arguments are cast to
that dtype. `normalise` is the one NaN-safe unit-vector function of the package.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import dtypes

from spectralgrad.errors import ConfigError

__all__ = [
    "as_float",
    "face_areas",
    "face_normals",
    "normalise",
    "rotation_matrix",
    "transform",
    "transform_normals",
    "validate_scale",
]


def validate_scale(value: object, where: str) -> np.ndarray:
    """Check a configured scale: one positive number or three.

    A negative (or zero) component would turn the surface inside out: the winding,
    hence the lit side, flips. So scales must be strictly positive.

    **Arguments:**

    - `value`: a number or a sequence of three numbers.
    - `where`: the config key, for errors.

    **Returns:**

    The scale as a `(3,)` float64 array. Raises `ConfigError` otherwise.
    """
    try:
        if isinstance(value, bool | str) or (
            isinstance(value, list | tuple) and any(isinstance(x, bool | str) for x in value)
        ):
            raise TypeError
        scale = np.broadcast_to(np.asarray(value, dtype=np.float64), (3,)).copy()
    except (TypeError, ValueError):
        raise ConfigError(
            where, "scale must be a number or a list of three numbers", value
        ) from None
    if not (np.isfinite(scale).all() and (scale > 0).all()):
        raise ConfigError(where, "scale must be finite and positive", value)
    return scale


def as_float(x) -> jnp.ndarray:
    """`x` as a JAX array of its floating dtype, or of the default float for integers."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(dtypes.canonicalize_dtype(float))
    return x


def normalise(v: jnp.ndarray) -> jnp.ndarray:
    """Unit vectors along the last axis; zero (with zero gradient) for zero vectors.

    **Arguments:**

    - `v`: `(..., 3)` vectors.

    **Returns:**

    The `(..., 3)` unit vectors, in the dtype of `v`; never NaN, in value or gradient.
    """
    sq = jnp.sum(v * v, axis=-1, keepdims=True)
    ok = sq > jnp.finfo(v.dtype).tiny
    return jnp.where(ok, v / jnp.sqrt(jnp.where(ok, sq, 1)), 0)


def rotation_matrix(angles_deg) -> jnp.ndarray:
    """Rotation matrix from Euler angles in degrees about the fixed x, y and z axes.

    The rotation about x is applied first, then y, then z: `R = Rz @ Ry @ Rx` (scipy's
    extrinsic `"xyz"`). Differentiable everywhere.

    **Arguments:**

    - `angles_deg`: `(..., 3)` angles about x, y and z in degrees.

    **Returns:**

    The `(..., 3, 3)` rotation matrices, in the dtype of `angles_deg`.
    """
    angles = jnp.deg2rad(as_float(angles_deg))
    c, s = jnp.cos(angles), jnp.sin(angles)
    one, zero = jnp.ones_like(c[..., 0]), jnp.zeros_like(c[..., 0])

    def matrix(*rows):
        return jnp.stack([jnp.stack(row, axis=-1) for row in rows], axis=-2)

    rx = matrix((one, zero, zero), (zero, c[..., 0], -s[..., 0]), (zero, s[..., 0], c[..., 0]))
    ry = matrix((c[..., 1], zero, s[..., 1]), (zero, one, zero), (-s[..., 1], zero, c[..., 1]))
    rz = matrix((c[..., 2], -s[..., 2], zero), (s[..., 2], c[..., 2], zero), (zero, zero, one))
    return rz @ ry @ rx


def transform(vertices, position, scale, rotation_deg) -> jnp.ndarray:
    """Place local points in the world: `R @ (scale * v) + position`.

    **Arguments:**

    - `vertices`: `(..., 3)` local positions.
    - `position`: `(3,)` translation.
    - `scale`: a scalar or a `(3,)` per-axis scale (see `validate_scale`).
    - `rotation_deg`: `(3,)` Euler angles in degrees, as for `rotation_matrix`.

    **Returns:**

    The `(..., 3)` world positions, in the dtype of `vertices`.
    """
    v = as_float(vertices)
    r = rotation_matrix(jnp.asarray(rotation_deg, dtype=v.dtype))
    scaled = v * jnp.asarray(scale, dtype=v.dtype)
    return scaled @ r.T + jnp.asarray(position, dtype=v.dtype)


def transform_normals(normals, scale, rotation_deg) -> jnp.ndarray:
    """Carry shading normals through `transform`, renormalised.

    Uses the cofactor matrix `R @ diag(sy sz, sx sz, sx sy)`, the inverse transpose
    times the determinant: it keeps normals perpendicular to transformed surfaces
    under non-uniform scale, stays finite when a scale is zero, and transforms
    normals exactly as the cross product of transformed edges does, so shading and
    geometric normals always agree. Under a negative scale both flip with the winding
    (the surface turns inside out), which is why `validate_scale` forbids it. Zero
    results give zero vectors with zero gradient, never NaN.

    **Arguments:**

    - `normals`: `(..., 3)` local normals.
    - `scale`: a scalar or a `(3,)` per-axis scale.
    - `rotation_deg`: `(3,)` Euler angles in degrees.

    **Returns:**

    The `(..., 3)` unit world normals, in the dtype of `normals`.
    """
    n = as_float(normals)
    s = jnp.broadcast_to(jnp.asarray(scale, dtype=n.dtype), (3,))
    cofactor = jnp.stack([s[1] * s[2], s[0] * s[2], s[0] * s[1]])
    r = rotation_matrix(jnp.asarray(rotation_deg, dtype=n.dtype))
    return normalise((n * cofactor) @ r.T)


def _cross(tri: jnp.ndarray) -> jnp.ndarray:
    tri = as_float(tri)
    return jnp.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :])


def face_normals(tri) -> jnp.ndarray:
    """Unit geometric normals `normalise((b - a) × (c - a))`.

    **Arguments:**

    - `tri`: `(..., 3, 3)` triangle corners `a`, `b`, `c`.

    **Returns:**

    The `(..., 3)` normals; zero vectors, with zero gradient, for zero-area triangles.
    """
    return normalise(_cross(tri))


def face_areas(tri) -> jnp.ndarray:
    """Triangle areas, with a finite (zero) gradient at zero area.

    **Arguments:**

    - `tri`: `(..., 3, 3)` triangle corners.

    **Returns:**

    The `(...)` areas.
    """
    cross = _cross(tri)
    sq = jnp.sum(cross * cross, axis=-1)
    ok = sq > 0
    return jnp.where(ok, 0.5 * jnp.sqrt(jnp.where(ok, sq, 1)), 0)
