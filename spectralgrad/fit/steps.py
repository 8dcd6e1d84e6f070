"""optimistix solvers run one compiled step at a time.

Solvers are optimistix's Levenberg-Marquardt (the default), Gauss-Newton,
Dogleg and BFGS, driven through their `init`/`step`/`terminate` interface so
that a fit reports progress, checkpoints and can be interrupted. A step takes
and returns the solver state as its array leaves only, so each stage's step is
compiled once; later steps, and later fits of a scene of the same structure
(another random start), reuse it.
"""

from __future__ import annotations

import collections
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from spectralgrad.errors import ConfigError, suggest
from spectralgrad.fit.spec import SOLVERS

__all__ = ["solver", "init_state", "step_state", "rebuild_state", "result_name"]


@functools.cache
def solver(name: str, rtol: float, atol: float):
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


# The static part of `_template` per problem (`_template_key`), the latest
# `_STATIC_KEPT` kept (`_keep`).
_STATIC: collections.OrderedDict = collections.OrderedDict()
_STATIC_KEPT = 16


def _template_key(solver, fn, y, args):
    """What `_template`'s static part depends on: the solver, the problem's
    static part, and the structure, shapes and dtypes of `y`'s and `args`'s
    arrays; `None` where a static part is unhashable."""
    dynamic, static = eqx.partition((solver, fn, y, args), eqx.is_array)
    leaves, treedef = jax.tree_util.tree_flatten(dynamic)
    static_leaves, static_def = jax.tree_util.tree_flatten(static)
    key = (treedef, static_def, tuple(static_leaves), tuple(str(jax.typeof(x)) for x in leaves))
    try:
        hash(key)
    except TypeError:
        return None
    return key


def _keep(key, template) -> tuple:
    """`(treedef of the array part, static part)` of `template`, kept under
    `key` (none kept for `None`), and the array part itself."""
    dynamic, static = eqx.partition(template, eqx.is_array)
    entry = (jax.tree_util.tree_structure(dynamic), static)
    if key is not None:
        _STATIC[key] = entry
        while len(_STATIC) > _STATIC_KEPT:
            _STATIC.popitem(last=False)
    return entry, dynamic


@eqx.filter_jit
def init_state(solver, fn, y, args):
    """The solver's initial state, as its array leaves only (its static part
    kept for `rebuild_state`)."""
    _, dynamic = _keep(_template_key(solver, fn, y, args), _template(solver, fn, y, args))
    return jax.tree_util.tree_leaves(dynamic)


def _loss_of(state):
    info = state.f_info
    if hasattr(info, "residual"):
        return jnp.sum(info.residual**2)
    return info.f


def rebuild_state(solver, fn, y, args, leaves):
    """The solver state from its array leaves and `_template`'s static part.

    The static part (for least squares, the linearised residual's jaxpr
    inside the Jacobian operator) is traced by `init_state` and kept
    (`_keep`): tracing it again here would linearise the whole renderer once
    more, inside the step's trace."""
    key = _template_key(solver, fn, y, args)
    if key is not None and key in _STATIC:
        _STATIC.move_to_end(key)
        entry = _STATIC[key]
    else:
        entry, _ = _keep(key, _template(solver, fn, y, args))
    treedef, static = entry
    return eqx.combine(jax.tree_util.tree_unflatten(treedef, leaves), static)


@eqx.filter_jit
def step_state(solver, fn, y, args, leaves):
    """One solver step on array leaves (the static part is rebuilt in the trace).

    Taking and returning only arrays keeps the compiled step's cache key to
    their shapes: a second step, or a fit from another start, never recompiles.

    **Returns:**

    `(y, leaves, done, result, loss)`: the last accepted point, the new state,
    whether the solver stops, optimistix's result and the loss at `y`.
    """
    state = rebuild_state(solver, fn, y, args, leaves)
    new_y, new_state, _ = solver.step(fn, y, args, {}, state, _TAGS)
    done, result = solver.terminate(fn, y, args, {}, new_state, _TAGS)
    finite = jnp.all(jnp.isfinite(y))
    result = optx.RESULTS.where(finite, result, optx.RESULTS.nonfinite)
    new_leaves = jax.tree_util.tree_leaves(eqx.filter(new_state, eqx.is_array))
    return new_y, new_leaves, done, result, _loss_of(new_state)


def result_name(result) -> tuple[str, str]:
    """optimistix's result as `(name, message)`."""
    for name, item in optx.RESULTS._name_to_item.items():
        if bool(result == item):
            message = optx.RESULTS[item]
            return name, message or "converged"
    return "unknown", str(result)
