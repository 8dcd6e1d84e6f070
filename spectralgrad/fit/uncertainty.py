"""Per-parameter standard errors of a fit.

The Gauss-Newton approximation `cov = (J^T J)^-1 s^2` of the plain pixel
residual at the solution, `s^2` its sum of squares over the degrees of
freedom. The Jacobian is read from a least-squares solver's state where one
holds it, and computed anew otherwise.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.fit import bijections
from spectralgrad.fit.residuals import Problem, operators_for
from spectralgrad.fit.spec import Stage
from spectralgrad.fit.steps import rebuild_state

__all__ = ["standard_errors", "state_jacobian"]


@eqx.filter_jit
def state_jacobian(solver, fn, y, args, leaves):
    """The residual and Jacobian (in `y`) that a least-squares solver's state
    holds for its last accepted point: the state keeps the linearised residual,
    so materialising it compiles only the tangent half of the renderer."""
    state = rebuild_state(solver, fn, y, args, leaves)
    return state.f_info.residual, state.f_info.jac.as_matrix()


@eqx.filter_jit
def _jacobian(problem: Problem, x, args):
    """The unnormalised pixel residual and its Jacobian in physical values."""
    r = problem.residual(x, args, normalise=False)
    return r, jax.jacfwd(lambda v: problem.residual(v, args, normalise=False))(x)


def _held_jacobian(layout, held):
    """The unnormalised residual and physical Jacobian held by a solver state,
    or `None` where the state holds none."""
    opt, problem, y, args, leaves = held
    r, jac_y = state_jacobian(opt, problem, y, args, leaves)
    # The state's residual is normalised and its Jacobian is in `y`.
    _, dxdy = jax.jvp(
        lambda v: bijections.to_physical(layout.transform, v), (y,), (jnp.ones_like(y),)
    )
    norm = float(args["norm"])
    r = np.asarray(r, np.float64) * norm
    jac = np.asarray(jac_y, np.float64) * norm / np.asarray(dxdy, np.float64)[None]
    if not (np.all(np.isfinite(jac)) and np.any(jac)):
        return None  # a stage that never accepted a step holds no Jacobian
    return r, jac


def standard_errors(structures, slots, layout, groups, x, ydtype, held=None) -> dict[str, Any]:
    """Standard errors `sqrt(diag((J^T J)^-1) s^2)` of the plain pixel residual.

    `held`, if given, is `(solver, problem, y, args, leaves)` of a least-squares
    stage on plain pixels whose state is at `x`: its Jacobian is read from the
    state (`state_jacobian`) instead of being computed anew.
    """
    found = None if held is None else _held_jacobian(layout, held)
    if found is None:
        problem = Problem(structures, slots, False, layout.transform)
        args = {
            "groups": groups,
            "operators": operators_for(Stage(), groups, ydtype),
            "norm": jnp.asarray(1.0),
        }
        r, jac = _jacobian(problem, jnp.asarray(x, ydtype), args)
        r, jac = np.asarray(r, np.float64), np.asarray(jac, np.float64)
    else:
        r, jac = found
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
