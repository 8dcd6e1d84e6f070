"""Fitting scene parameters to images: residuals, transforms, optimistix solvers.

A fit recovers the values of some *free parameters*, named by their dotted
paths (`lights.lamp.spectrum.center`, `materials.paper.diffuse.value`, an element
`objects.cube.position[1]`), from one or more *targets*: a scene variant (the
same scene under another light, say) with the image it should render, either
read from a file or rendered from ground-truth values (a synthetic target,
optionally with seeded Gaussian noise).

- The solver works in an unconstrained space (`transforms`): every step of it
  maps to a scene whose free parameters lie inside their bounds.
- The residual is render minus target over all targets, normalised so that its
  sum of squares is the relative squared error `sum (r - t)^2 / sum t^2`.
  A fit runs one or more *stages*, each with its own residual: plain pixels,
  cumulative sums along an image axis (which widens the basin of a positional
  target such as a rainbow: a shifted pattern still overlaps the target's
  running total), or Gaussian-blurred pixels (coarse to fine). Each stage
  starts from where the previous one ended.
- Solvers are optimistix's Levenberg-Marquardt (the default), Gauss-Newton,
  Dogleg and BFGS, run one step at a time through their `init`/`step`/
  `terminate` interface, so a fit reports progress, checkpoints and can be
  interrupted. Each stage's step is compiled once; later steps, and later fits
  of a scene of the same structure (another random start), reuse it.
- The result holds the recovered, initial and true values, the loss history,
  whether and why the solver stopped, the wall time, and a per-parameter
  standard error from the Gauss-Newton approximation `cov = (J^T J)^-1 s^2` of
  the plain pixel residual at the solution (`s^2` its sum of squares over the
  degrees of freedom).

`fit(scene, targets, free=...)` is the Python entry point; `load_fit_config`
reads a fit config (`configs/fit_*.toml`) and `write_report` writes
`result.json` and `fit.png`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import pathlib
import time
from collections.abc import Callable, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from spectralgrad.config.paths import get_by_path, replace
from spectralgrad.errors import ConfigError, suggest
from spectralgrad.fit import bijections as transforms
from spectralgrad.io import images as io
from spectralgrad.passes.compose import render_image, render_uncached
from spectralgrad.scene.load import load_config, load_scene
from spectralgrad.scene.structure import Scene
from spectralgrad.spectra import observer

__all__ = [
    "Free",
    "Target",
    "Stage",
    "Noise",
    "FitResult",
    "FitSpec",
    "SOLVERS",
    "fit",
    "load_fit_config",
    "read_target_image",
    "read_target",
    "check_target_wavelengths",
    "write_report",
    "draw_report",
]

SOLVERS = ("levenberg_marquardt", "gauss_newton", "dogleg", "bfgs")
RESIDUALS = ("pixel", "cumsum", "blur")


# --------------------------------------------------------------------------- inputs


@dataclasses.dataclass(frozen=True)
class Free:
    """A free parameter.

    **Arguments:**

    - `path`: dotted parameter path, optionally with an element index
      (`lights.lamp.position[1]`).
    - `initial`: the starting value (a number, or one per element); default the
      scene's value.
    - `bounds`: `(low, high)`, each a number or one per element (`-inf`/`inf` for
      none); default the parameter's physical domain (`transforms.DOMAINS`).
    - `truth`: the true value, for synthetic targets and error reports; default
      the scene's value.
    - `scale`: the typical size of a step for a half- or unbounded parameter.
    - `tolerance`: the absolute error that counts as recovered (reports and the
      recovery experiment); default `1e-3` of the truth's magnitude.
    """

    path: str
    initial: Any = None
    bounds: Any = None
    truth: Any = None
    scale: Any = None
    tolerance: Any = None


@dataclasses.dataclass(frozen=True)
class Target:
    """One image to fit.

    **Arguments:**

    - `image`: an `(H, W, 3)` linear sRGB array, or `None` for a synthetic target
      rendered from the free parameters' true values.
    - `scene`: the scene variant it shows (default: the base scene of the fit).
    - `name`: a label for reports.
    - `weight`: a factor on its residuals' squares.
    """

    image: Any = None
    scene: Scene | None = None
    name: str = ""
    weight: float = 1.0


@dataclasses.dataclass(frozen=True)
class Stage:
    """One residual of a fit (see the module docstring).

    - `residual`: `"pixel"`, `"cumsum"` (with `axis` `"x"`, `"y"`, `"both"` (the
      two concatenated) or `"xy"` (along x, then y: the integral image)) or
      `"blur"` (with `sigma` in pixels).
    - `max_steps`: this stage's step limit (default the fit's).
    """

    residual: str = "pixel"
    axis: str = "x"
    sigma: float = 0.0
    max_steps: int | None = None

    def label(self) -> str:
        if self.residual == "cumsum":
            return f"cumsum {self.axis}"
        if self.residual == "blur":
            return f"blur {self.sigma:g}px"
        return "pixel"


@dataclasses.dataclass(frozen=True)
class Noise:
    """Gaussian noise added to synthetic targets: `sigma` absolute, or `relative`
    to each target's RMS; drawn from `numpy.random.default_rng(seed)`."""

    sigma: float = 0.0
    relative: float = 0.0
    seed: int = 0


def _check_stage(stage: Stage, where: str) -> Stage:
    if stage.residual not in RESIDUALS:
        raise ConfigError(
            f"{where}.residual",
            f"expected one of {', '.join(RESIDUALS)}{suggest(str(stage.residual), RESIDUALS)}",
            stage.residual,
        )
    if stage.residual == "cumsum" and stage.axis not in ("x", "y", "both", "xy"):
        raise ConfigError(f"{where}.axis", "expected x, y, both or xy", stage.axis)
    if stage.residual == "blur" and not (
        isinstance(stage.sigma, int | float) and math.isfinite(stage.sigma) and stage.sigma > 0
    ):
        raise ConfigError(f"{where}.sigma", "a blur needs a positive sigma in pixels", stage.sigma)
    if stage.max_steps is not None and (
        not isinstance(stage.max_steps, int) or stage.max_steps < 1
    ):
        raise ConfigError(f"{where}.max_steps", "expected a positive integer", stage.max_steps)
    return stage


# --------------------------------------------------------------------------- free layout


@dataclasses.dataclass(frozen=True)
class _Slot:
    """Where one free parameter lives: in the params and in the flat vector."""

    name: str  # as the user wrote it
    path: str  # without the index
    index: tuple[int, ...] | None
    shape: tuple[int, ...]  # of the free value
    offset: int

    @property
    def size(self) -> int:
        return int(np.prod(self.shape, dtype=int))


def _parse_path(text: str, where: str) -> tuple[str, tuple[int, ...] | None]:
    if not isinstance(text, str) or not text:
        raise ConfigError(where, "expected a dotted parameter path", text)
    if "[" not in text:
        return text, None
    base, rest = text.split("[", 1)
    if not rest.endswith("]"):
        raise ConfigError(where, "expected PATH[i] or PATH[i, j]", text)
    try:
        index = tuple(int(p) for p in rest[:-1].split(","))
    except ValueError:
        raise ConfigError(where, "an element index must be integers", text) from None
    return base, index


def _leaf(params, slot_path: str, name: str):
    try:
        leaf = get_by_path(params, slot_path)
    except ConfigError as e:
        raise ConfigError(f"free parameter {e.where}", e.message) from None
    if isinstance(leaf, dict):
        raise ConfigError(
            f"free parameter {name}", f"is a group of parameters ({', '.join(leaf)}), not one"
        )
    return leaf


def _element(leaf, index, name):
    if index is None:
        return np.asarray(leaf)
    try:
        return np.asarray(leaf)[index]
    except IndexError:
        raise ConfigError(
            f"free parameter {name}", f"index out of range for shape {tuple(leaf.shape)}"
        ) from None


def _as_array(value, shape, where, what) -> np.ndarray:
    try:
        a = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise ConfigError(
            where, f"expected a number or a list of numbers for {what}", value
        ) from None
    if a.shape != shape:
        try:
            a = np.broadcast_to(a, shape).copy()
        except ValueError:
            raise ConfigError(where, f"{what} needs shape {shape}", value) from None
    return a


def _fmt(a) -> Any:
    a = np.asarray(a, np.float64)
    if a.ndim == 0:
        v = float(a)
        return v if math.isfinite(v) else None
    return [_fmt(x) for x in a]


@dataclasses.dataclass
class _Layout:
    slots: tuple[_Slot, ...]
    low: np.ndarray
    high: np.ndarray
    initial: np.ndarray
    truth: np.ndarray
    tolerance: np.ndarray
    transform: transforms.Transform

    @property
    def size(self) -> int:
        return len(self.initial)

    def split(self, x) -> dict[str, Any]:
        x = np.asarray(x, np.float64)
        return {s.name: _fmt(x[s.offset : s.offset + s.size].reshape(s.shape)) for s in self.slots}


def _resolve_free(free: Sequence[Free], scenes: Sequence[Scene]) -> _Layout:
    """Check the free parameters against every target's scene; choose transforms."""
    if not free:
        raise ConfigError("free", "a fit needs at least one free parameter")
    base = scenes[0]
    slots, lows, highs, inits, truths, tols, scales, olo, ohi = ([] for _ in range(9))
    seen: set[str] = set()
    offset = 0
    for i, f in enumerate(free):
        where = f"free[{i}]"
        path, index = _parse_path(f.path, f"{where}.path")
        if f.path in seen:
            raise ConfigError(f"{where}.path", "is listed twice", f.path)
        seen.add(f.path)
        leaves = [_leaf(s.params, path, f.path) for s in scenes]
        values = [_element(leaf, index, f.path) for leaf in leaves]
        shape = values[0].shape
        for v in values[1:]:
            if v.shape != shape:
                raise ConfigError(
                    f"free parameter {f.path}",
                    f"has shape {v.shape} in one target's scene and {shape} in another",
                )
        where_path = f"free parameter {f.path}"
        domain = transforms.domain_of(path)
        dlo, dhi = domain.resolve(base.structure.grid)
        if f.bounds is None:
            lo = np.full(shape, dlo)
            hi = np.full(shape, dhi)
        else:
            b = f.bounds
            if not isinstance(b, list | tuple) or len(b) != 2:
                raise ConfigError(where_path, "bounds: expected [low, high]", b)
            lo = _as_array(b[0], shape, where_path, "the low bound")
            hi = _as_array(b[1], shape, where_path, "the high bound")
            if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
                raise ConfigError(where_path, "bounds must not be NaN", _fmt(b))
            if np.any(lo >= hi):
                raise ConfigError(
                    where_path,
                    "bounds are empty (low must be below high)",
                    [_fmt(lo), _fmt(hi)],
                )
            bad_lo = (lo < dlo) | (domain.open_low & (lo <= dlo))
            bad_hi = (hi > dhi) | (domain.open_high & (hi >= dhi))
            if np.any(bad_lo) or np.any(bad_hi):
                opening = "(" if domain.open_low else "["
                closing = ")" if domain.open_high else "]"
                lim = f"{opening}{dlo:g}, {dhi:g}{closing}"
                raise ConfigError(
                    where_path,
                    f"bounds leave the physical range {lim} of {domain.what}",
                    [_fmt(lo), _fmt(hi)],
                )
        init = (
            values[0]
            if f.initial is None
            else _as_array(f.initial, shape, where_path, "the initial value")
        )
        if not np.all(np.isfinite(init)):
            raise ConfigError(where_path, "initial value must be finite", _fmt(init))
        if np.any(init < lo) or np.any(init > hi):
            raise ConfigError(
                where_path,
                f"initial value is outside its bounds [{_fmt(lo)}, {_fmt(hi)}]",
                _fmt(init),
            )
        closed_lo = np.isfinite(lo) & (init <= lo)
        closed_hi = np.isfinite(hi) & (init >= hi)
        if np.any(closed_lo | closed_hi):
            raise ConfigError(
                where_path,
                f"initial value must lie strictly inside its bounds [{_fmt(lo)}, {_fmt(hi)}] "
                "(a bound is reached only in the limit)",
                _fmt(init),
            )
        truth = (
            values[0]
            if f.truth is None
            else _as_array(f.truth, shape, where_path, "the true value")
        )
        if f.tolerance is None:
            mag = np.where(
                np.abs(truth) > 0, np.abs(truth), np.where(np.isfinite(hi - lo), hi - lo, 1.0)
            )
            tol = 1e-3 * mag
        else:
            tol = _as_array(f.tolerance, shape, where_path, "the tolerance")
        scale = None if f.scale is None else _as_array(f.scale, shape, where_path, "the scale")
        if scale is not None and not np.all((scale > 0) & np.isfinite(scale)):
            raise ConfigError(where_path, "scale must be positive", _fmt(scale))
        slot = _Slot(f.path, path, index, tuple(shape), offset)
        offset += slot.size
        slots.append(slot)
        lows.append(lo.ravel())
        highs.append(hi.ravel())
        inits.append(np.asarray(init, np.float64).ravel())
        truths.append(np.asarray(truth, np.float64).ravel())
        tols.append(tol.ravel())
        scales.append(None if scale is None else scale.ravel())
        olo.append(np.full(slot.size, domain.open_low & (lo.ravel() <= dlo)))
        ohi.append(np.full(slot.size, domain.open_high & (hi.ravel() >= dhi)))
    low, high, initial = np.concatenate(lows), np.concatenate(highs), np.concatenate(inits)
    scale = None
    if any(s is not None for s in scales):
        default = transforms.make_transform(low, high, initial).scale
        parts = [
            np.asarray(default)[sl.offset : sl.offset + sl.size] if s is None else s
            for sl, s in zip(slots, scales)
        ]
        scale = np.concatenate(parts)
    t = transforms.make_transform(
        low, high, initial, scale, np.concatenate(olo), np.concatenate(ohi)
    )
    return _Layout(
        tuple(slots), low, high, initial, np.concatenate(truths), np.concatenate(tols), t
    )


def _lit_beams(slots: tuple[_Slot, ...]) -> tuple[str, ...]:
    """Beams whose free spectrum parameters may light a bin that was dark at load time.

    A dark bin (`beams.dark_bins`) has tabulated data `<= 0`, so a free `scale`
    (non-negative in a fit) keeps it dark; any other free key of a beam's
    spectrum (its `values`) may not, and that beam is traced in every bin.
    """
    out = []
    for slot in slots:
        parts = slot.path.split(".")
        if len(parts) == 4 and parts[0] == "beams" and parts[2] == "spectrum":
            if parts[3] != "scale" and parts[1] not in out:
                out.append(parts[1])
    return tuple(out)


def _set_free(params, slots: tuple[_Slot, ...], x):
    """Params with the free parameters' values taken from the flat vector `x`."""
    for s in slots:
        value = x[s.offset : s.offset + s.size].reshape(s.shape)
        if s.index is not None:
            leaf = get_by_path(params, s.path)
            value = leaf.at[s.index].set(value.astype(leaf.dtype))
        params = replace(params, s.path, value)
    return params


# --------------------------------------------------------------------------- residuals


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


class _Problem(eqx.Module):
    """The residual of one stage as a pytree: static structure, array transforms.

    Called as `problem(y, args)` by optimistix with `y` unconstrained; `args`
    holds the targets, their scenes' data and params, the stage's linear maps
    (`stage_operators`, per group) and the normalisation. Equal problems (same
    structures and number of stage parts) share compiled steps.
    """

    structures: tuple = eqx.field(static=True)
    slots: tuple = eqx.field(static=True)
    scalar: bool = eqx.field(static=True)
    transform: transforms.Transform

    def residual(self, x, args, normalise: bool = True):
        """Residuals of physical values `x` (flat), in `x`'s dtype."""
        out = []
        for structure, (data, params, target, weight), ops in zip(
            self.structures, args["groups"], args["operators"]
        ):

            def one(d, p, structure=structure):
                return render_image(structure, d, _set_free(p, self.slots, x))

            # The variants one after another (`lax.map`, not `vmap`): under vmap
            # the renderer's `lax.cond`s (glass bounces only some rays need)
            # become selects that run every branch, 3x slower on the prism.
            images = jax.lax.map(lambda dp, one=one: one(*dp), (data, params))
            diff = (images - target) * jnp.sqrt(weight).astype(images.dtype)[:, None, None, None]
            out.append(apply_operators(ops, diff).reshape(-1))
        r = jnp.concatenate(out).astype(x.dtype)
        return r / args["norm"].astype(x.dtype) if normalise else r

    def __call__(self, y, args):
        r = self.residual(transforms.to_physical(self.transform, y), args)
        if self.scalar:
            return jnp.sum(r * r), None
        return r, None


@functools.cache
def _solver(name: str, rtol: float, atol: float):
    """One solver object per setting, so compiled steps are shared between fits."""
    if name == "levenberg_marquardt":
        return optx.LevenbergMarquardt(rtol=rtol, atol=atol)
    if name == "gauss_newton":
        return optx.GaussNewton(rtol=rtol, atol=atol)
    if name == "dogleg":
        return optx.Dogleg(rtol=rtol, atol=atol)
    if name == "bfgs":
        return optx.BFGS(rtol=rtol, atol=atol)
    raise ConfigError(
        "solver", f"expected one of {', '.join(SOLVERS)}{suggest(name, SOLVERS)}", name
    )


_TAGS: frozenset = frozenset()


def _template(solver, fn, y, args):
    f_struct, aux_struct = jax.eval_shape(fn, y, args)
    return solver.init(fn, y, args, {}, f_struct, aux_struct, _TAGS)


@eqx.filter_jit
def _init_state(solver, fn, y, args):
    """The solver's initial state, as its array leaves only."""
    return jax.tree_util.tree_leaves(eqx.filter(_template(solver, fn, y, args), eqx.is_array))


def _loss_of(state):
    info = state.f_info
    if hasattr(info, "residual"):
        return jnp.sum(info.residual**2)
    return info.f


def _rebuild_state(solver, fn, y, args, leaves):
    """The solver state from its array leaves, the static part traced anew
    from `_template` (inside a jit, so it costs nothing at run time)."""
    dynamic, static = eqx.partition(_template(solver, fn, y, args), eqx.is_array)
    treedef = jax.tree_util.tree_structure(dynamic)
    return eqx.combine(jax.tree_util.tree_unflatten(treedef, leaves), static)


@eqx.filter_jit
def _step_state(solver, fn, y, args, leaves):
    """One solver step on array leaves (the static part is rebuilt in the trace).

    Taking and returning only arrays keeps the compiled step's cache key to
    their shapes: a second step, or a fit from another start, never recompiles.

    **Returns:**

    `(y, leaves, done, result, loss)`: the last accepted point, the new state,
    whether the solver stops, optimistix's result and the loss at `y`.
    """
    state = _rebuild_state(solver, fn, y, args, leaves)
    new_y, new_state, _ = solver.step(fn, y, args, {}, state, _TAGS)
    done, result = solver.terminate(fn, y, args, {}, new_state, _TAGS)
    finite = jnp.all(jnp.isfinite(y))
    result = optx.RESULTS.where(finite, result, optx.RESULTS.nonfinite)
    new_leaves = jax.tree_util.tree_leaves(eqx.filter(new_state, eqx.is_array))
    return new_y, new_leaves, done, result, _loss_of(new_state)


@eqx.filter_jit
def _state_jacobian(solver, fn, y, args, leaves):
    """The residual and Jacobian (in `y`) that a least-squares solver's state
    holds for its last accepted point: the state keeps the linearised residual,
    so materialising it compiles only the tangent half of the renderer."""
    state = _rebuild_state(solver, fn, y, args, leaves)
    return state.f_info.residual, state.f_info.jac.as_matrix()


@eqx.filter_jit
def _jacobian(problem: _Problem, x, args):
    """The unnormalised pixel residual and its Jacobian in physical values."""
    r = problem.residual(x, args, normalise=False)
    return r, jax.jacfwd(lambda v: problem.residual(v, args, normalise=False))(x)


def _operators(stage: Stage, groups, dtype) -> tuple:
    """`stage_operators` for each group's target size, as arrays."""
    return tuple(
        tuple(
            (jnp.asarray(ay, dtype), jnp.asarray(ax, dtype))
            for ay, ax in stage_operators(stage, *g[2].shape[-3:-1])
        )
        for g in groups
    )


def _result_name(result) -> tuple[str, str]:
    for name, item in optx.RESULTS._name_to_item.items():
        if bool(result == item):
            message = optx.RESULTS[item]
            return name, message or "converged"
    return "unknown", str(result)


# --------------------------------------------------------------------------- the result


@dataclasses.dataclass
class FitResult:
    """What a fit recovered, how well, how fast, and whether it converged.

    Values are keyed by the free parameters' names (as given); a value is a float
    or a list of floats. `images` holds, per target, the `"target"`, `"initial"`
    and `"fitted"` renders (linear sRGB) for the report figure; `to_json()` is
    everything else.
    """

    parameters: list[str]
    initial: dict[str, Any]
    values: dict[str, Any]
    truth: dict[str, Any]
    error: dict[str, Any]
    tolerance: dict[str, Any]
    within_tolerance: bool
    uncertainty: dict[str, Any] | None
    bounds: dict[str, Any]
    converged: bool
    result: str
    message: str
    interrupted: bool
    steps: int
    loss: float
    loss_history: list[float]
    stage_history: list[int]
    stages: list[dict[str, Any]]
    solver: str
    wall_time: float
    first_step_time: float
    targets: list[str]
    noise: dict[str, Any] | None
    images: dict[str, dict[str, np.ndarray]] = dataclasses.field(repr=False, default_factory=dict)
    x: np.ndarray | None = dataclasses.field(repr=False, default=None)

    def to_json(self) -> dict[str, Any]:
        out = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("images", "x")}
        out["loss_history"] = [_fmt(v) for v in self.loss_history]
        out["loss"] = _fmt(self.loss)
        return out


# --------------------------------------------------------------------------- fitting


def _target_images(targets, scenes, layout, noise: Noise | None):
    """Each target's image (synthetic ones rendered from the truth, plus noise)."""
    rng = np.random.default_rng(noise.seed if noise else 0)
    images = []
    for i, (t, scene) in enumerate(zip(targets, scenes)):
        name = t.name or f"target {i}"
        s = scene.structure
        if t.image is None:
            params = _set_free(scene.params, layout.slots, jnp.asarray(layout.truth))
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
            if image.shape[:2] != (s.height, s.width):
                raise ConfigError(
                    f"target '{name}'",
                    f"is {image.shape[1]}x{image.shape[0]} but its scene renders "
                    f"{s.width}x{s.height} (set render.width and render.height to match)",
                )
            bad = ~np.isfinite(image)
            if bad.any():
                raise ConfigError(
                    f"target '{name}'", f"has {int(bad.sum())} NaN or infinite values"
                )
        images.append(image)
    return images


def _shapes(tree):
    return jax.tree_util.tree_structure(tree), tuple(
        (x.shape, x.dtype) for x in jax.tree_util.tree_leaves(tree)
    )


def _groups(scenes, images, weights):
    """Targets whose scenes share a structure, stacked for one vmapped render."""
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


def fit(
    scene: Scene,
    targets: Sequence[Target] | None = None,
    free: Sequence[Free | str] = (),
    *,
    solver: str = "levenberg_marquardt",
    stages: Sequence[Stage] | None = None,
    rtol: float = 1e-6,
    atol: float = 1e-9,
    max_steps: int = 100,
    patience: int = 5,
    ftol: float = 1e-4,
    noise: Noise | None = None,
    uncertainty: bool = True,
    callback: Callable[[dict[str, Any]], None] | None = None,
) -> FitResult:
    """Recover free parameters of a scene from target images.

    **Arguments:**

    - `scene`: the base scene (a `Scene`); targets without a scene of their own
      show it.
    - `targets`: `Target`s (default: one synthetic target of `scene`).
    - `free`: `Free` parameters, or bare dotted paths.
    - `solver`: one of `SOLVERS`.
    - `stages`: `Stage`s run in order (default: one plain pixel stage).
    - `rtol`, `atol`: optimistix's termination tolerances (on the unconstrained
      values and on the normalised residuals).
    - `max_steps`: the step limit of each stage.
    - `patience`, `ftol`: a stage also ends, as converged, after `patience`
      steps in a row that lower its best loss by less than the fraction
      `ftol`. optimistix's Cauchy test compares every residual to `rtol`, and
      at the float32 loss floor the residuals are rounding noise, so without
      this a fit that has reached the truth runs to `max_steps`.
    - `noise`: `Noise` added to synthetic targets.
    - `uncertainty`: whether to compute the Gauss-Newton standard errors.
    - `callback`: called after every step with a dict (`stage`, `step`, `loss`,
      `values` so far); raising `KeyboardInterrupt` in it stops the fit
      like Ctrl-C.

    **Returns:**

    A `FitResult`. Bad input raises `ConfigError`; a solver that does not
    converge returns `converged=False` with the reason and its best point; an
    interrupt returns what the fit had reached, with `interrupted=True`.
    """
    start = time.perf_counter()
    targets = list(targets) if targets is not None else [Target(name="synthetic")]
    if not targets:
        raise ConfigError("targets", "a fit needs at least one target")
    free = [Free(f) if isinstance(f, str) else f for f in free]
    stages = [Stage()] if stages is None else list(stages)
    if not stages:
        raise ConfigError("stages", "a fit needs at least one stage")
    for i, st in enumerate(stages):
        _check_stage(st, f"stages[{i}]")
    if solver not in SOLVERS:
        raise ConfigError(
            "solver", f"expected one of {', '.join(SOLVERS)}{suggest(str(solver), SOLVERS)}", solver
        )
    if not isinstance(max_steps, int) or max_steps < 1:
        raise ConfigError("max_steps", "expected a positive integer", max_steps)
    if not isinstance(patience, int) or patience < 1:
        raise ConfigError("patience", "expected a positive integer", patience)
    if not (isinstance(ftol, (int, float)) and 0.0 <= ftol < 1.0):
        raise ConfigError("ftol", "expected a number in [0, 1)", ftol)
    scenes = [t.scene or scene for t in targets]
    names = [t.name or f"target {i}" for i, t in enumerate(targets)]
    layout = _resolve_free(free, scenes)
    lit = _lit_beams(layout.slots)
    if lit:
        scenes = [s.keep_dark_bins(lit) for s in scenes]
    images = _target_images(targets, scenes, layout, noise)
    structures, groups, _ = _groups(scenes, images, [float(t.weight) for t in targets])
    slots = layout.slots

    use64 = bool(jax.config.read("jax_enable_x64"))
    ydtype = jnp.float64 if use64 else jnp.float32
    y = jnp.asarray(transforms.to_unconstrained(layout.transform, layout.initial), ydtype)
    best_y = y
    held = None
    history: list[float] = []
    stage_of: list[int] = []
    stage_reports: list[dict[str, Any]] = []
    interrupted = False
    name, message, converged = "successful", "not started", False
    first_step_time = float("nan")
    opt = _solver(solver, float(rtol), float(atol))
    total_steps = 0

    def physical(yv):
        return np.asarray(transforms.to_physical(layout.transform, jnp.asarray(yv, ydtype)))

    try:
        for k, st in enumerate(stages):
            problem = _Problem(structures, slots, solver == "bfgs", layout.transform)
            operators = _operators(st, groups, ydtype)
            norm2 = sum(
                float(jnp.sum(g[3][:, None, None, None] * apply_operators(ops, g[2]) ** 2))
                for g, ops in zip(groups, operators)
            )
            args = {
                "groups": groups,
                "operators": operators,
                "norm": jnp.asarray(math.sqrt(max(norm2, 1e-300))),
            }
            report = {"residual": st.label(), "steps": 0, "loss": None}
            stage_reports.append(report)
            result = optx.RESULTS.nonlinear_max_steps_reached
            done = stalled = False
            stage_best, stall = math.inf, 0
            # A least-squares state on plain pixels holds the Jacobian the
            # uncertainty needs; other stages' states do not.
            reusable = solver != "bfgs" and st.residual == "pixel"
            held = None
            leaves = _init_state(opt, problem, y, args)
            for step in range(st.max_steps or max_steps):
                t0 = time.perf_counter()
                new_y, leaves, done, result, loss = _step_state(opt, problem, y, args, leaves)
                done, loss = bool(done), float(loss)
                if total_steps == 0:
                    first_step_time = time.perf_counter() - t0
                total_steps += 1
                report["steps"] = step + 1
                # `new_y` is the last accepted point and `loss` its loss.
                if math.isfinite(loss) and bool(jnp.all(jnp.isfinite(new_y))):
                    best_y = new_y
                    held = (opt, problem, new_y, args, leaves) if reusable else None
                    history.append(loss)
                    stage_of.append(k)
                    report["loss"] = loss
                    if loss < stage_best * (1.0 - ftol):
                        stage_best, stall = loss, 0
                    else:
                        stall += 1
                y = new_y
                failed = not bool(result == optx.RESULTS.successful)
                if not (failed or done) and stall >= patience:
                    done = stalled = True
                if callback is not None:
                    callback(_progress(k, total_steps, history, layout, physical(best_y)))
                if failed or done:
                    break
            if bool(result == optx.RESULTS.successful) and not done:
                result = optx.RESULTS.nonlinear_max_steps_reached
            name, message = _result_name(result)
            if stalled:
                message = f"the loss fell by less than {ftol:g} of itself in {patience} steps"
            converged = name == "successful"
            report.update(result=name, message=message, converged=converged)
            # The next stage starts from this one's best point, even after a failure.
            y = best_y
    except KeyboardInterrupt:
        interrupted = True
        name, message, converged = "interrupted", "interrupted before the solver finished", False

    x = physical(best_y)
    unc, images_out = None, {}
    try:
        if uncertainty and not interrupted:
            unc = _uncertainty(structures, slots, layout, groups, x, ydtype, held)
        images_out = _report_images(names, scenes, images, layout, x)
    except KeyboardInterrupt:  # a second Ctrl-C: give up the extras, keep the numbers
        pass
    truth = layout.split(layout.truth)
    err = x - layout.truth
    return FitResult(
        parameters=[s.name for s in slots],
        initial=layout.split(layout.initial),
        values=layout.split(x),
        truth=truth,
        error=layout.split(err),
        tolerance=layout.split(layout.tolerance),
        within_tolerance=bool(np.all(np.abs(err) <= layout.tolerance)),
        uncertainty=unc,
        bounds={
            s.name: [
                _fmt(layout.low[s.offset : s.offset + s.size].reshape(s.shape)),
                _fmt(layout.high[s.offset : s.offset + s.size].reshape(s.shape)),
            ]
            for s in slots
        },
        converged=bool(converged),
        result=name,
        message=message,
        interrupted=interrupted,
        steps=total_steps,
        loss=history[-1] if history else float("nan"),
        loss_history=history,
        stage_history=stage_of,
        stages=stage_reports,
        solver=solver,
        wall_time=time.perf_counter() - start,
        first_step_time=first_step_time,
        targets=names,
        noise=dataclasses.asdict(noise) if noise else None,
        images=images_out,
        x=x,
    )


def _progress(stage, step, history, layout, x) -> dict[str, Any]:
    return {
        "stage": stage,
        "step": step,
        "loss": history[-1] if history else float("nan"),
        "values": layout.split(x),
    }


def _uncertainty(structures, slots, layout, groups, x, ydtype, held=None) -> dict[str, Any]:
    """Standard errors `sqrt(diag((J^T J)^-1) s^2)` of the plain pixel residual.

    `held`, if given, is `(solver, problem, y, args, leaves)` of a least-squares
    stage on plain pixels whose state is at `x`: its Jacobian is read from the
    state (`_state_jacobian`) instead of being computed anew.
    """
    jac = None
    if held is not None:
        opt, problem, y, args, leaves = held
        r, jac_y = _state_jacobian(opt, problem, y, args, leaves)
        # The state's residual is normalised and its Jacobian is in `y`.
        _, dxdy = jax.jvp(
            lambda v: transforms.to_physical(layout.transform, v), (y,), (jnp.ones_like(y),)
        )
        norm = float(args["norm"])
        r = np.asarray(r, np.float64) * norm
        jac = np.asarray(jac_y, np.float64) * norm / np.asarray(dxdy, np.float64)[None]
        if not (np.all(np.isfinite(jac)) and np.any(jac)):
            jac = None  # a stage that never accepted a step holds no Jacobian
    if jac is None:
        problem = _Problem(structures, slots, False, layout.transform)
        args = {
            "groups": groups,
            "operators": _operators(Stage(), groups, ydtype),
            "norm": jnp.asarray(1.0),
        }
        r, jac = _jacobian(problem, jnp.asarray(x, ydtype), args)
        r, jac = np.asarray(r, np.float64), np.asarray(jac, np.float64)
    m, n = jac.shape
    dof = max(m - n, 1)
    s2 = float(r @ r) / dof
    jtj = jac.T @ jac
    out = np.full(n, np.nan)
    if np.all(np.isfinite(jtj)):
        # Scale to unit diagonal so that the condition number means something.
        d = np.sqrt(np.diag(jtj))
        ok = d > 0
        if ok.all():
            corr = jtj / np.outer(d, d)
            if np.linalg.cond(corr) < 1e12:
                cov = np.linalg.inv(corr) / np.outer(d, d) * s2
                out = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return layout.split(out)


def _report_images(names, scenes, images, layout, x) -> dict[str, dict[str, np.ndarray]]:
    out = {}
    for name, scene, image in zip(names, scenes, images):
        p0 = _set_free(scene.params, layout.slots, jnp.asarray(layout.initial))
        p1 = _set_free(scene.params, layout.slots, jnp.asarray(x))
        views = {"target": image, "initial": render_uncached(scene, p0)}
        views["fitted"] = render_uncached(scene, p1)
        out[name] = {k: np.asarray(_displayed(scene, v), np.float32) for k, v in views.items()}
    return out


def _displayed(scene: Scene, image) -> np.ndarray:
    """A target or render as the report shows it: spectral images in linear sRGB."""
    image = np.asarray(image, np.float64)
    if not scene.config["output"]["spectral"]:
        return image
    return observer.spectral_to_output(image, observer.CIE_1931_RESPONSE, scene.structure.grid)


# --------------------------------------------------------------------------- fit configs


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


@dataclasses.dataclass
class FitSpec:
    """A parsed fit config: everything `fit` takes, with its scenes loaded."""

    scene: Scene
    targets: list[Target]
    free: list[Free]
    solver: str
    rtol: float
    atol: float
    max_steps: int
    patience: int
    ftol: float
    stages: list[Stage]
    noise: Noise | None
    source: pathlib.Path | None

    def run(self, **overrides) -> FitResult:
        """`fit` with this spec's arguments; keywords override them."""
        kw = dict(
            solver=self.solver,
            stages=self.stages,
            rtol=self.rtol,
            atol=self.atol,
            max_steps=self.max_steps,
            patience=self.patience,
            ftol=self.ftol,
            noise=self.noise,
        )
        kw.update(overrides)
        free = kw.pop("free", self.free)
        return fit(self.scene, self.targets, free, **kw)

    def with_initial(self, initial: dict[str, Any]) -> FitSpec:
        """The spec with other initial values, keyed by free parameter name."""
        free = [dataclasses.replace(f, initial=initial.get(f.path, f.initial)) for f in self.free]
        return dataclasses.replace(self, free=free)


_TOP = {"scene", "set", "targets", "free", "solver", "noise", "stages"}
_TARGET = {"name", "image", "set", "weight"}
_FREE = {"path", "initial", "bounds", "truth", "scale", "tolerance"}
_SOLVER = {"name", "rtol", "atol", "max_steps", "patience", "ftol"}
_NOISE = {"sigma", "relative", "seed"}
_STAGE = {"residual", "axis", "sigma", "max_steps"}


def _check_not_a_scene(cfg: dict, source) -> None:
    """A scene config given where a fit config is expected gets a message saying so."""
    from spectralgrad.config import schema

    sections = [k for k in cfg if k in schema.SECTIONS or k in schema.NAMED_SECTIONS]
    if sections and "scene" not in cfg:
        where = "the fit config" if isinstance(source, dict) else str(source)
        raise ConfigError(
            where,
            f"is a scene config (it has [{'], ['.join(sections[:3])}]), not a fit config; "
            "render it with `spectralgrad render`, or fit it from a fit config that names it "
            '(scene = "...", [[targets]], [free]; see configs/fit_*.toml)',
        )


def _check_keys(table, where: str, valid: set[str]) -> dict:
    if not isinstance(table, dict):
        raise ConfigError(where, "expected a table", table)
    for key in table:
        if key not in valid:
            raise ConfigError(
                f"{where}.{key}" if where else key, f"unknown key{suggest(key, valid)}"
            )
    return table


def _tables(value, where: str) -> list[dict]:
    if isinstance(value, dict):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise ConfigError(where, f"expected [[{where}]] tables", value)
    return value


def _number(table, key, where, default, positive=False, integer=False):
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{where}.{key}", "expected a finite number", value)
    if integer and not isinstance(value, int):
        raise ConfigError(f"{where}.{key}", "expected an integer", value)
    if positive and value <= 0:
        raise ConfigError(f"{where}.{key}", "must be positive", value)
    if value < 0:
        raise ConfigError(f"{where}.{key}", "must not be negative", value)
    return value


def flatten_overrides(table: dict, prefix: str = "") -> list[tuple[str, Any]]:
    """`(dotted key, value)` pairs of a `set` table.

    Nested tables are walked (TOML writes `a.b = 1` as `{a = {b = 1}}`), except
    a table with a `type` (a spectrum, a light, an object), which replaces the
    value at its key whole.
    """
    out = []
    for key, value in table.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict) and "type" not in value and value:
            out += flatten_overrides(value, path + ".")
        else:
            out.append((path, value))
    return out


def load_fit_config(source, scene_overrides: Sequence[tuple[str, Any]] = ()) -> FitSpec:
    """Read a fit config (a TOML path or a dict) and load its scenes.

    **Arguments:**

    - `source`: the fit config; its `scene` and images are relative to it.
    - `scene_overrides`: `(dotted key, value)` pairs applied to the scene of every
      target before its own `set` (what `spectralgrad fit --set` does).

    **Returns:**

    A `FitSpec`. Every problem raises `ConfigError` naming the key or file.
    """
    cfg, base_dir = load_config(source)
    _check_not_a_scene(cfg, source)
    _check_keys(cfg, "", _TOP)
    if "scene" not in cfg:
        raise ConfigError("scene", "is required (the scene config, relative to the fit config)")
    scene_ref = cfg["scene"]
    if not isinstance(scene_ref, str | dict):
        raise ConfigError("scene", "expected a path to a scene config", scene_ref)
    scene_path = base_dir / scene_ref if isinstance(scene_ref, str) else scene_ref
    if isinstance(scene_ref, str) and not scene_path.is_file():
        raise ConfigError("scene", "no such scene config", str(scene_path))
    common = flatten_overrides(_check_keys(cfg.get("set", {}), "set", set(cfg.get("set", {}))))
    common = list(scene_overrides) + common

    def load(overrides):
        return load_scene(scene_path, overrides)

    base = load(common)
    targets = []
    for i, t in enumerate(_tables(cfg.get("targets", []), "targets")):
        where = f"targets[{i}]"
        _check_keys(t, where, _TARGET)
        name = t.get("name", f"target {i}")
        if not isinstance(name, str):
            raise ConfigError(f"{where}.name", "expected a string", name)
        over = t.get("set", {})
        if not isinstance(over, dict):
            raise ConfigError(f"{where}.set", "expected a table of dotted keys", over)
        scene = load(common + flatten_overrides(over)) if over else base
        image = None
        if "image" in t:
            if not isinstance(t["image"], str):
                raise ConfigError(f"{where}.image", "expected an image path", t["image"])
            image, spectral = read_target(base_dir / t["image"], f"{where}.image")
            if spectral is not None:  # compared bin by bin: the scene renders spectra
                scene = load(common + flatten_overrides(over) + [("output.spectral", True)])
                check_target_wavelengths(spectral, scene, f"{where}.image", t["image"])
            elif scene.config["output"]["spectral"]:
                raise ConfigError(
                    f"{where}.image",
                    f"{t['image']} is not a spectral image, but the target's scene sets "
                    "output.spectral (an .exr with S0.<wavelength>nm channels, or an .npy "
                    "with X.wavelengths.npy beside it)",
                )
            s = scene.structure
            if image.shape[:2] != (s.height, s.width):
                raise ConfigError(
                    f"{where}.image",
                    f"{t['image']} is {image.shape[1]}x{image.shape[0]} but the scene renders "
                    f"{s.width}x{s.height} (set render.width and render.height to match)",
                )
            bad = ~np.isfinite(image)
            if bad.any():
                raise ConfigError(
                    f"{where}.image", f"{t['image']} has {int(bad.sum())} NaN or infinite values"
                )
        weight = _number(t, "weight", where, 1.0, positive=True)
        targets.append(Target(image=image, scene=scene, name=name, weight=float(weight)))
    if not targets:
        raise ConfigError("targets", "a fit needs at least one [[targets]] table")
    free = []
    for i, f in enumerate(_tables(cfg.get("free", []), "free")):
        where = f"free[{i}]"
        _check_keys(f, where, _FREE)
        if "path" not in f:
            raise ConfigError(f"{where}.path", "is required (a dotted parameter path)")
        free.append(Free(**{k: f[k] for k in _FREE if k in f}))
    if not free:
        raise ConfigError("free", "a fit needs at least one [[free]] parameter")
    sol = _check_keys(cfg.get("solver", {}), "solver", _SOLVER)
    solver = sol.get("name", "levenberg_marquardt")
    if solver not in SOLVERS:
        raise ConfigError(
            "solver.name",
            f"expected one of {', '.join(SOLVERS)}{suggest(str(solver), SOLVERS)}",
            solver,
        )
    rtol = float(_number(sol, "rtol", "solver", 1e-6))
    atol = float(_number(sol, "atol", "solver", 1e-9))
    max_steps = int(_number(sol, "max_steps", "solver", 100, positive=True, integer=True))
    patience = int(_number(sol, "patience", "solver", 5, positive=True, integer=True))
    ftol = float(_number(sol, "ftol", "solver", 1e-4))
    if not 0.0 <= ftol < 1.0:
        raise ConfigError("solver.ftol", "expected a number in [0, 1)", ftol)
    noise = None
    if "noise" in cfg:
        n = _check_keys(cfg["noise"], "noise", _NOISE)
        noise = Noise(
            sigma=float(_number(n, "sigma", "noise", 0.0)),
            relative=float(_number(n, "relative", "noise", 0.0)),
            seed=int(_number(n, "seed", "noise", 0, integer=True)),
        )
        if noise.sigma and noise.relative:
            raise ConfigError("noise", "give sigma or relative, not both")
    stages = []
    for i, st in enumerate(_tables(cfg.get("stages", [{"residual": "pixel"}]), "stages")):
        where = f"stages[{i}]"
        _check_keys(st, where, _STAGE)
        stage = Stage(
            residual=st.get("residual", "pixel"),
            axis=st.get("axis", "x"),
            sigma=st.get("sigma", 0.0),
            max_steps=st.get("max_steps"),
        )
        stages.append(_check_stage(stage, where))
    path = None if isinstance(source, dict) else pathlib.Path(source)
    return FitSpec(
        base, targets, free, solver, rtol, atol, max_steps, patience, ftol, stages, noise, path
    )


# --------------------------------------------------------------------------- reports


def write_report(result: FitResult, directory, *, figure: bool = True) -> pathlib.Path:
    """Write `result.json` (and `fit.png`) into `directory`, atomically."""
    directory = pathlib.Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(
            str(directory), f"cannot create the output directory: {e.strerror}"
        ) from None
    path = directory / "result.json"
    write_json(path, result.to_json())
    if figure and result.images:
        from PIL import Image

        with io.atomic_write(directory / "fit.png") as tmp:
            Image.fromarray(draw_report(result)).save(tmp, format="PNG")
    return path


def write_json(path: pathlib.Path, obj) -> None:
    text = json.dumps(obj, indent=2, allow_nan=False)
    with io.atomic_write(path) as tmp:
        tmp.write_text(text + "\n", encoding="utf-8")


def _panel(image: np.ndarray, scale: float, size: int) -> np.ndarray:
    from PIL import Image

    u8 = observer.to_uint8(np.asarray(image, np.float64) * scale)
    h, w = u8.shape[:2]
    factor = max(1, size // max(h, w))
    return np.asarray(Image.fromarray(u8, "RGB").resize((w * factor, h * factor), Image.NEAREST))


def draw_report(result: FitResult, size: int = 160) -> np.ndarray:
    """The report figure as an RGB uint8 array.

    One row per target: target, initial, fitted and |fitted - target| (scaled
    to its own maximum, which the label gives), each exposed so that the
    target's 99th percentile is white; below, the loss curve on a log scale
    with the stages marked.
    """
    from PIL import Image, ImageDraw

    rows = []
    labels = []
    for name, im in result.images.items():
        target = im["target"]
        scale = 1.0 / max(float(np.percentile(target, 99)), 1e-12)
        diff = np.abs(im["fitted"] - target)
        dmax = float(diff.max())
        panels = [
            _panel(target, scale, size),
            _panel(im["initial"], scale, size),
            _panel(im["fitted"], scale, size),
            _panel(diff, 1.0 / max(dmax, 1e-30), size),
        ]
        rows.append(panels)
        labels.append((name, dmax))
    ph, pw = rows[0][0].shape[:2]
    pad, head = 8, 18
    width = 4 * pw + 5 * pad
    curve_h = 180
    height = len(rows) * (ph + head + pad) + curve_h + 3 * pad
    canvas = Image.new("RGB", (width, height), (255, 255, 255))
    draw = ImageDraw.Draw(canvas)
    ypos = pad
    for (name, dmax), panels in zip(labels, rows):
        titles = [f"{name}: target", "initial", "fitted", f"|residual| (max {dmax:.2g})"]
        for j, (panel, title) in enumerate(zip(panels, titles)):
            x = pad + j * (pw + pad)
            draw.text((x, ypos), title, fill=(0, 0, 0))
            canvas.paste(Image.fromarray(panel), (x, ypos + head))
        ypos += ph + head + pad
    _draw_curve(draw, result, (pad, ypos + pad, width - pad, height - pad))
    return np.asarray(canvas)


def _draw_curve(draw, result: FitResult, box) -> None:
    x0, y0, x1, y1 = box
    left, bottom = x0 + 60, y1 - 16
    draw.rectangle((left, y0, x1, bottom), outline=(0, 0, 0))
    status = "converged" if result.converged else f"not converged ({result.result})"
    draw.text(
        (left + 4, y0 + 2), f"loss (log scale), {result.steps} steps, {status}", fill=(0, 0, 0)
    )
    loss = np.asarray(result.loss_history, np.float64)
    ok = np.isfinite(loss) & (loss > 0)
    if not ok.any():
        return
    logs = np.log10(np.where(ok, loss, np.nan))
    lo, hi = np.nanmin(logs), np.nanmax(logs)
    if hi - lo < 1e-9:
        lo, hi = lo - 0.5, hi + 0.5
    n = len(loss)
    top = y0 + 16

    def px(i, v):
        fx = left + (i / max(n - 1, 1)) * (x1 - left)
        fy = bottom - (v - lo) / (hi - lo) * (bottom - top)
        return fx, fy

    stages = result.stage_history
    for i in range(1, n):
        if stages[i] != stages[i - 1]:
            x, _ = px(i, lo)
            for yy in range(int(top), int(bottom), 6):
                draw.line((x, yy, x, yy + 3), fill=(150, 150, 150))
    points = [px(i, v) for i, v in enumerate(logs) if np.isfinite(v)]
    if len(points) > 1:
        draw.line(points, fill=(200, 40, 40), width=2)
    for x, y in points:
        draw.ellipse((x - 2, y - 2, x + 2, y + 2), fill=(200, 40, 40))
    draw.text((x0, top - 4), f"{10**hi:.1e}", fill=(0, 0, 0))
    draw.text((x0, bottom - 10), f"{10**lo:.1e}", fill=(0, 0, 0))
    draw.text((left, bottom + 2), "1", fill=(0, 0, 0))
    draw.text((x1 - 20, bottom + 2), f"{n}", fill=(0, 0, 0))
