"""optimistix solvers run one compiled step at a time.

Solvers are optimistix's Levenberg-Marquardt (the default), Gauss-Newton,
Dogleg and BFGS, driven through their `init`/`step`/`terminate` interface so
that a fit reports progress, checkpoints and can be interrupted. A step takes
and returns the solver state as its array leaves only, so each stage's step is
compiled once; later steps, and later fits of a scene of the same structure
(another random start), reuse it.
"""

from __future__ import annotations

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


@eqx.filter_jit
def init_state(solver, fn, y, args):
    """The solver's initial state, as its array leaves only."""
    return jax.tree_util.tree_leaves(eqx.filter(_template(solver, fn, y, args), eqx.is_array))


def _loss_of(state):
    info = state.f_info
    if hasattr(info, "residual"):
        return jnp.sum(info.residual**2)
    return info.f


def rebuild_state(solver, fn, y, args, leaves):
    """The solver state from its array leaves, the static part traced anew
    from `_template` (inside a jit, so it costs nothing at run time)."""
    dynamic, static = eqx.partition(_template(solver, fn, y, args), eqx.is_array)
    treedef = jax.tree_util.tree_structure(dynamic)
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
