"""What a fit returns (`FitResult`)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from spectralgrad.fit.layout import fmt

__all__ = ["FitResult"]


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
        out["loss_history"] = [fmt(v) for v in self.loss_history]
        out["loss"] = fmt(self.loss)
        return out
