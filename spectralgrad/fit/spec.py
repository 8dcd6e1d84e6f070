"""What a fit is given: free parameters, targets, residual stages, noise, and the
parsed fit config that holds them all (`FitSpec`)."""

from __future__ import annotations

import dataclasses
import math
import pathlib
from typing import TYPE_CHECKING, Any

from spectralgrad.errors import ConfigError, suggest
from spectralgrad.scene.structure import Scene

if TYPE_CHECKING:
    from spectralgrad.fit.result import FitResult

__all__ = ["Free", "Target", "Stage", "Noise", "FitSpec", "SOLVERS", "RESIDUALS", "check_stage"]

SOLVERS = ("levenberg_marquardt", "gauss_newton", "dogleg", "bfgs")
RESIDUALS = ("pixel", "cumsum", "blur")


@dataclasses.dataclass(frozen=True)
class Free:
    """A free parameter.

    **Arguments:**

    - `path`: dotted parameter path, optionally with an element index
      (`lights.lamp.position[1]`).
    - `initial`: the starting value (a number, or one per element); default the
      scene's value.
    - `bounds`: `(low, high)`, each a number or one per element (`-inf`/`inf` for
      none); default the parameter's physical domain (`bijections.domain_of`).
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
    """One residual of a fit (see `residuals`).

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


def check_stage(stage: Stage, where: str) -> Stage:
    """The stage, if its residual and that residual's settings are valid."""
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
        from spectralgrad.fit.solve import fit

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
