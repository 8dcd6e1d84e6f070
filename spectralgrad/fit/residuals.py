"""The residual of a fit stage: render minus target, through the stage's linear map.

The residual is render minus target over all targets, normalised so that its
sum of squares is the relative squared error `sum (r - t)^2 / sum t^2`. Each
stage has its own residual: plain pixels, cumulative sums along an image axis
(which widens the basin of a positional target such as a rainbow: a shifted
pattern still overlaps the target's running total), or Gaussian-blurred pixels
(coarse to fine).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.fit import bijections
from spectralgrad.fit.layout import set_free
from spectralgrad.fit.spec import Stage
from spectralgrad.passes.compose import render_image

__all__ = [
    "stage_operators",
    "apply_operators",
    "apply_stage",
    "operators_for",
    "group_targets",
    "Problem",
]


def _blur_matrix(n: int, sigma: float) -> np.ndarray:
    """(n, n) Gaussian blur along one axis, zero outside the image."""
    i = np.arange(n)
    k = np.exp(-0.5 * ((i[:, None] - i[None, :]) / sigma) ** 2)
    return k / k.sum(axis=1, keepdims=True)


def stage_operators(stage: Stage, h: int, w: int) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """The stage as separable linear maps: pairs `(A_y, A_x)`, `(h, h)` and
    `(w, w)`, each applied as `A_y @ image @ A_x^T` per channel; the residual is
    the parts concatenated (two for cumsum along `both`, else one).

    As matrices rather than code the stages are data: every stage of a fit
    with the same number of parts runs the same compiled step.
    """
    eye_h, eye_w = np.eye(h), np.eye(w)
    tri_h, tri_w = np.tril(np.ones((h, h))), np.tril(np.ones((w, w)))
    if stage.residual == "pixel":
        return ((eye_h, eye_w),)
    if stage.residual == "blur":
        return ((_blur_matrix(h, stage.sigma), _blur_matrix(w, stage.sigma)),)
    if stage.axis == "xy":  # the integral image: a 2-D cumulative distribution
        return ((tri_h / h, tri_w / w),)
    parts = []
    if stage.axis in ("x", "both"):
        parts.append((eye_h, tri_w / w))
    if stage.axis in ("y", "both"):
        parts.append((tri_h / h, eye_w))
    return tuple(parts)


def apply_operators(operators, images):
    """`(..., H, W, 3)` images through `stage_operators`' maps, flattened per
    image and concatenated (pure)."""
    parts = []
    for ay, ax in operators:
        ay, ax = jnp.asarray(ay, images.dtype), jnp.asarray(ax, images.dtype)
        out = jnp.einsum("ij,...jkc,lk->...ilc", ay, images, ax, precision="highest")
        parts.append(out.reshape(out.shape[:-3] + (-1,)))
    return parts[0] if len(parts) == 1 else jnp.concatenate(parts, axis=-1)


def apply_stage(stage: Stage, images):
    """The stage's linear transform of `(..., H, W, 3)` images (pure)."""
    if stage.residual == "pixel":
        return images
    return apply_operators(stage_operators(stage, images.shape[-3], images.shape[-2]), images)


def operators_for(stage: Stage, groups, dtype) -> tuple:
    """`stage_operators` for each group's target size, as arrays."""
    return tuple(
        tuple(
            (jnp.asarray(ay, dtype), jnp.asarray(ax, dtype))
            for ay, ax in stage_operators(stage, *g[2].shape[-3:-1])
        )
        for g in groups
    )


def _shapes(tree):
    return jax.tree_util.tree_structure(tree), tuple(
        (x.shape, x.dtype) for x in jax.tree_util.tree_leaves(tree)
    )


def group_targets(scenes, images, weights):
    """Targets whose scenes share a structure, stacked for one vmapped render.

    **Returns:**

    `(structures, groups, members)`: a structure per group; per group the
    stacked `(data, params, target, weight)`; and the targets' indices in it.
    """
    keys, members = [], []
    for i, s in enumerate(scenes):
        key = (s.structure, _shapes(s.data), _shapes(s.params))
        if key in keys:
            members[keys.index(key)].append(i)
        else:
            keys.append(key)
            members.append([i])
    structures, groups = [], []
    for key, idx in zip(keys, members):
        dtype = np.dtype(key[0].dtype)

        def stack(*xs):
            return jnp.stack([jnp.asarray(x) for x in xs])

        data = jax.tree_util.tree_map(stack, *[scenes[i].data for i in idx])
        params = jax.tree_util.tree_map(stack, *[scenes[i].params for i in idx])
        target = jnp.asarray(np.stack([images[i] for i in idx]), dtype)
        weight = jnp.asarray([weights[i] for i in idx], dtype)
        structures.append(key[0])
        groups.append((data, params, target, weight))
    return tuple(structures), groups, members


class Problem(eqx.Module):
    """The residual of one stage as a pytree: static structure, array transforms.

    Called as `problem(y, args)` by optimistix with `y` unconstrained; `args`
    holds the targets, their scenes' data and params, the stage's linear maps
    (`stage_operators`, per group) and the normalisation. Equal problems (same
    structures and number of stage parts) share compiled steps.
    """

    structures: tuple = eqx.field(static=True)
    slots: tuple = eqx.field(static=True)
    scalar: bool = eqx.field(static=True)
    transform: bijections.Transform

    def residual(self, x, args, normalise: bool = True):
        """Residuals of physical values `x` (flat), in `x`'s dtype."""
        out = []
        for structure, (data, params, target, weight), ops in zip(
            self.structures, args["groups"], args["operators"]
        ):

            def one(d, p, structure=structure):
                return render_image(structure, d, set_free(p, self.slots, x))

            # The variants one after another (`lax.map`, not `vmap`): under vmap
            # the renderer's `lax.cond`s (glass bounces only some rays need)
            # become selects that run every branch, 3x slower on the prism.
            # A group of one variant (most fits) renders it directly: a loop
            # of one iteration is linearised, partially evaluated and
            # transposed as a loop, which made tracing a fit's step 20 % and
            # compiling it 30 % slower (configs/fit_dispersion.toml, one CPU
            # device: 10.8 and 19.4 s against 8.7 and 13.8 s).
            if target.shape[0] == 1:
                first = jax.tree_util.tree_map(lambda a: a[0], (data, params))
                images = one(*first)[None]
            else:
                images = jax.lax.map(lambda dp, one=one: one(*dp), (data, params))
            diff = (images - target) * jnp.sqrt(weight).astype(images.dtype)[:, None, None, None]
            out.append(apply_operators(ops, diff).reshape(-1))
        r = jnp.concatenate(out).astype(x.dtype)
        return r / args["norm"].astype(x.dtype) if normalise else r

    def __call__(self, y, args):
        r = self.residual(bijections.to_physical(self.transform, y), args)
        if self.scalar:
            return jnp.sum(r * r), None
        return r, None
