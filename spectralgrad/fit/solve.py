"""The solve loop: a fit runs its stages in order, each stage one step at a time.

A fit recovers the values of some *free parameters*, named by their dotted
paths (`lights.lamp.spectrum.center`, `materials.paper.diffuse.value`, an element
`objects.cube.position[1]`), from one or more *targets*: a scene variant (the
same scene under another light, say) with the image it should render, either
read from a file or rendered from ground-truth values (a synthetic target,
optionally with seeded Gaussian noise).

- The solver works in an unconstrained space (`bijections`): every step of it
  maps to a scene whose free parameters lie inside their bounds (`layout`).
- A fit runs one or more *stages*, each with its own residual (`residuals`);
  each stage starts from where the previous one ended (`run_stage`).
- Solver steps are compiled once per stage and reused (`steps`).
- The result holds the recovered, initial and true values, the loss history,
  whether and why the solver stopped, the wall time, and a per-parameter
  standard error (`uncertainty`).

`fit(scene, targets, free=...)` is the Python entry point; `config.load_fit_config`
reads a fit config (`configs/fit_*.toml`) and `report.write_report` writes
`result.json` and `fit.png`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from spectralgrad.errors import ConfigError, suggest
from spectralgrad.fit import bijections, steps
from spectralgrad.fit.layout import Layout, fmt, lit_beams, resolve_free
from spectralgrad.fit.report import report_images
from spectralgrad.fit.residuals import Problem, apply_operators, group_targets, operators_for
from spectralgrad.fit.result import FitResult
from spectralgrad.fit.spec import SOLVERS, Free, Noise, Stage, Target, check_stage
from spectralgrad.fit.targets import target_images
from spectralgrad.fit.uncertainty import standard_errors
from spectralgrad.passes.devices import replicated
from spectralgrad.scene.structure import Scene

__all__ = ["fit", "run_stage"]


def _check_arguments(targets, stages, solver, max_steps, patience, ftol) -> None:
    if not targets:
        raise ConfigError("targets", "a fit needs at least one target")
    if not stages:
        raise ConfigError("stages", "a fit needs at least one stage")
    for i, st in enumerate(stages):
        check_stage(st, f"stages[{i}]")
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


@dataclasses.dataclass
class _Run:
    """What a fit carries from step to step and from stage to stage."""

    layout: Layout
    structures: tuple
    groups: list
    solver: str
    opt: Any
    ydtype: Any
    max_steps: int
    patience: int
    ftol: float
    callback: Callable[[dict[str, Any]], None] | None
    y: Any = None
    best_y: Any = None
    held: tuple | None = None  # a least-squares state whose Jacobian the uncertainty reuses
    history: list[float] = dataclasses.field(default_factory=list)
    stage_of: list[int] = dataclasses.field(default_factory=list)
    stages: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    total_steps: int = 0
    first_step_time: float = float("nan")
    name: str = "successful"
    message: str = "not started"
    converged: bool = False

    def physical(self, yv) -> np.ndarray:
        return np.asarray(
            bijections.to_physical(self.layout.transform, jnp.asarray(yv, self.ydtype))
        )


def _stage_args(run: _Run, stage: Stage) -> dict[str, Any]:
    """The residual's data for one stage: targets, linear maps, normalisation."""
    operators = operators_for(stage, run.groups, run.ydtype)
    norm2 = sum(
        float(jnp.sum(g[3][:, None, None, None] * apply_operators(ops, g[2]) ** 2))
        for g, ops in zip(run.groups, operators)
    )
    return {
        "groups": run.groups,
        "operators": operators,
        "norm": jnp.asarray(math.sqrt(max(norm2, 1e-300))),
    }


def run_stage(run: _Run, k: int, stage: Stage) -> None:
    """One stage of a fit: solver steps from `run.y` until it converges, stalls,
    fails or reaches its step limit; `run.y` ends at its best point."""
    problem = Problem(run.structures, run.layout.slots, run.solver == "bfgs", run.layout.transform)
    args = _stage_args(run, stage)
    report = {"residual": stage.label(), "steps": 0, "loss": None}
    run.stages.append(report)
    result = optx.RESULTS.nonlinear_max_steps_reached
    done = stalled = False
    stage_best, stall = math.inf, 0
    # A least-squares state on plain pixels holds the Jacobian the
    # uncertainty needs; other stages' states do not.
    reusable = run.solver != "bfgs" and stage.residual == "pixel"
    run.held = None
    # The point and the state in one layout on every step (`replicated`): on
    # several devices XLA lays out `init_state`'s and `step_state`'s outputs
    # differently, and fed back as they came they compiled the step up to
    # three times a fit (`configs/fit_dispersion.toml` on two CPU devices: 28,
    # 31 and 40 s where one compile serves both stages). The state is small
    # (its Jacobian is 0.4 MB for that fit), so gathering it costs little.
    devices = max(s.devices for s in run.structures)
    y = replicated(run.y, devices)
    leaves = replicated(steps.init_state(run.opt, problem, y, args), devices)
    for step in range(stage.max_steps or run.max_steps):
        t0 = time.perf_counter()
        new_y, leaves, done, result, loss = steps.step_state(run.opt, problem, y, args, leaves)
        leaves = replicated(leaves, devices)
        done, loss = bool(done), float(loss)
        if run.total_steps == 0:
            run.first_step_time = time.perf_counter() - t0
        run.total_steps += 1
        report["steps"] = step + 1
        # `new_y` is the last accepted point and `loss` its loss.
        if math.isfinite(loss) and bool(jnp.all(jnp.isfinite(new_y))):
            run.best_y = new_y
            run.held = (run.opt, problem, new_y, args, leaves) if reusable else None
            run.history.append(loss)
            run.stage_of.append(k)
            report["loss"] = loss
            if loss < stage_best * (1.0 - run.ftol):
                stage_best, stall = loss, 0
            else:
                stall += 1
        y = replicated(new_y, devices)
        failed = not bool(result == optx.RESULTS.successful)
        if not (failed or done) and stall >= run.patience:
            done = stalled = True
        if run.callback is not None:
            x = run.physical(run.best_y)
            run.callback(_progress(k, run.total_steps, run.history, run.layout, x))
        if failed or done:
            break
    if bool(result == optx.RESULTS.successful) and not done:
        result = optx.RESULTS.nonlinear_max_steps_reached
    run.name, run.message = steps.result_name(result)
    if stalled:
        run.message = f"the loss fell by less than {run.ftol:g} of itself in {run.patience} steps"
    run.converged = run.name == "successful"
    report.update(result=run.name, message=run.message, converged=run.converged)
    # The next stage starts from this one's best point, even after a failure.
    run.y = run.best_y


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
    free = [Free(f) if isinstance(f, str) else f for f in free]
    stages = [Stage()] if stages is None else list(stages)
    _check_arguments(targets, stages, solver, max_steps, patience, ftol)
    names = [t.name or f"target {i}" for i, t in enumerate(targets)]
    scenes, layout, images = _prepare(scene, targets, free, noise)
    structures, groups, _ = group_targets(scenes, images, [float(t.weight) for t in targets])
    use64 = bool(jax.config.read("jax_enable_x64"))
    ydtype = jnp.float64 if use64 else jnp.float32
    run = _Run(
        layout,
        structures,
        groups,
        solver,
        steps.solver(solver, float(rtol), float(atol)),
        ydtype,
        max_steps,
        patience,
        ftol,
        callback,
    )
    run.y = run.best_y = jnp.asarray(
        bijections.to_unconstrained(layout.transform, layout.initial), ydtype
    )
    interrupted = False
    try:
        for k, st in enumerate(stages):
            run_stage(run, k, st)
    except KeyboardInterrupt:
        interrupted = True
        run.name, run.message = "interrupted", "interrupted before the solver finished"
        run.converged = False

    x = run.physical(run.best_y)
    unc, images_out = None, {}
    try:
        if uncertainty and not interrupted:
            unc = standard_errors(structures, layout.slots, layout, groups, x, ydtype, run.held)
        images_out = report_images(names, scenes, images, layout, x)
    except KeyboardInterrupt:  # a second Ctrl-C: give up the extras, keep the numbers
        pass
    return _result(run, x, unc, images_out, names, noise, interrupted, start)


def _prepare(scene: Scene, targets: list[Target], free: list[Free], noise: Noise | None):
    """Each target's scene, the free parameters' layout, and the target images."""
    scenes = [t.scene or scene for t in targets]
    layout = resolve_free(free, scenes)
    lit = lit_beams(layout.slots)
    if lit:
        scenes = [s.keep_dark_bins(lit) for s in scenes]
    return scenes, layout, target_images(targets, scenes, layout, noise)


def _result(run: _Run, x, unc, images, names, noise, interrupted, start) -> FitResult:
    layout = run.layout
    err = x - layout.truth
    return FitResult(
        parameters=[s.name for s in layout.slots],
        initial=layout.split(layout.initial),
        values=layout.split(x),
        truth=layout.split(layout.truth),
        error=layout.split(err),
        tolerance=layout.split(layout.tolerance),
        within_tolerance=bool(np.all(np.abs(err) <= layout.tolerance)),
        uncertainty=unc,
        bounds={
            s.name: [
                fmt(layout.low[s.offset : s.offset + s.size].reshape(s.shape)),
                fmt(layout.high[s.offset : s.offset + s.size].reshape(s.shape)),
            ]
            for s in layout.slots
        },
        converged=bool(run.converged),
        result=run.name,
        message=run.message,
        interrupted=interrupted,
        steps=run.total_steps,
        loss=run.history[-1] if run.history else float("nan"),
        loss_history=run.history,
        stage_history=run.stage_of,
        stages=run.stages,
        solver=run.solver,
        wall_time=time.perf_counter() - start,
        first_step_time=run.first_step_time,
        targets=names,
        noise=dataclasses.asdict(noise) if noise else None,
        images=images,
        x=x,
    )


def _progress(stage, step, history, layout, x) -> dict[str, Any]:
    return {
        "stage": stage,
        "step": step,
        "loss": history[-1] if history else float("nan"),
        "values": layout.split(x),
    }
