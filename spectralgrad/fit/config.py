"""The fit config's keys (a table of `schema.Field`s, as the scene config's) and
`load_fit_config`, which reads a fit config and loads its scenes.

A fit config names its scene (`scene = "room.toml"`), optional overrides of it
(`[set]`), the targets (`[[targets]]`, each a scene variant with an image or a
synthetic one), the free parameters (`[[free]]`), the solver (`[solver]`),
noise for synthetic targets (`[noise]`) and the residual stages
(`[[stages]]`). Every key is declared below once, with its type, default and
bounds; unknown keys and misspellings get the scene config's messages.
"""

from __future__ import annotations

import math
import pathlib
from collections.abc import Sequence
from typing import Any

from spectralgrad.config import schema
from spectralgrad.config.schema import Field
from spectralgrad.errors import ConfigError, suggest
from spectralgrad.fit.spec import (
    RESIDUALS,
    SOLVERS,
    FitSpec,
    Free,
    Noise,
    Stage,
    Target,
    check_stage,
)
from spectralgrad.fit.targets import check_image, check_target_wavelengths, read_target
from spectralgrad.scene.load import load_config, load_scene

__all__ = [
    "FIT",
    "TARGET",
    "FREE",
    "SOLVER",
    "NOISE",
    "STAGE",
    "load_fit_config",
    "flatten_overrides",
]

_NUMBERS = "a number or one per element"
FIT = {
    "scene": Field("scene", doc="the scene config, relative to the fit config"),
    "set": Field("table", {}, "dotted keys set in the scene of every target"),
    "targets": Field("tables", [], "[[targets]] tables (below)"),
    "free": Field("tables", [], "[[free]] tables (below)"),
    "solver": Field("subtable", {}, "table [solver] (below)", sub="solver"),
    "noise": Field("subtable", None, "table [noise] (below)", sub="noise"),
    "stages": Field("tables", [{"residual": "pixel"}], "[[stages]] tables (below)"),
}
TARGET = {
    "name": Field("str", None, "a label for reports (default: target I)"),
    "image": Field(
        "image", None, "the image to fit, relative to the fit config (default: synthetic)"
    ),
    "set": Field("overrides", {}, "dotted keys set in this target's scene"),
    "weight": Field("float", 1.0, "a factor on its residuals' squares", low=0.0, open_low=True),
}
FREE = {
    "path": Field("str", doc="dotted parameter path, optionally with an element index"),
    "initial": Field("values", None, f"the start ({_NUMBERS}; default the scene's value)"),
    "bounds": Field("values", None, "[low, high] (default: the parameter's physical domain)"),
    "truth": Field("values", None, f"the true value ({_NUMBERS}; default the scene's value)"),
    "scale": Field("values", None, "typical step of a half- or unbounded parameter"),
    "tolerance": Field("values", None, "the absolute error that counts as recovered"),
}
SOLVER = {
    "name": Field("choice", "levenberg_marquardt", "the optimistix solver", choices=SOLVERS),
    "rtol": Field("float", 1e-6, "termination tolerance on the unconstrained values", low=0.0),
    "atol": Field("float", 1e-9, "termination tolerance on the normalised residuals", low=0.0),
    "max_steps": Field("int", 100, "step limit of each stage", low=0, open_low=True),
    "patience": Field(
        "int", 5, "steps in a row that may lower the loss by less than ftol", low=0, open_low=True
    ),
    "ftol": Field(
        "float", 1e-4, "fraction of the loss a step must gain", low=0.0, high=1.0, open_high=True
    ),
}
NOISE = {
    "sigma": Field("float", 0.0, "Gaussian noise on synthetic targets, absolute", low=0.0),
    "relative": Field("float", 0.0, "or relative to each target's RMS", low=0.0),
    "seed": Field("int", 0, "seed of numpy.random.default_rng", low=0),
}
# Checked together by `spec.check_stage` (an axis matters only to cumsum).
STAGE = {
    "residual": Field("stage", "pixel", "the residual", choices=RESIDUALS),
    "axis": Field("stage", "x", "cumsum: x, y, both or xy"),
    "sigma": Field("stage", 0.0, "blur: the Gaussian's sigma", "pixels"),
    "max_steps": Field("stage", None, "this stage's step limit (default: the solver's)"),
}
_SUBTABLES = {"solver": SOLVER, "noise": NOISE}


def _check_number(value: Any, where: str, field: Field) -> float | int:
    """A fit config's number: finite, inside the field's bounds (every number of a
    fit config has a lower bound of 0, which the messages name as such)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(where, "expected a finite number", value)
    if field.kind == "int" and not isinstance(value, int):
        raise ConfigError(where, "expected an integer", value)
    if field.open_low and value <= field.low:
        raise ConfigError(where, "must be positive", value)
    if value < field.low:
        raise ConfigError(where, "must not be negative", value)
    value = int(value) if field.kind == "int" else float(value)
    if field.high is not None and (value > field.high or field.open_high and value == field.high):
        closing = ")" if field.open_high else "]"
        span = f"[{field.low:g}, {field.high:g}{closing}"
        raise ConfigError(where, f"expected a number in {span}", value)
    return value


def _check_value(value: Any, where: str, field: Field) -> Any:
    kind = field.kind
    if kind in ("float", "int"):
        return _check_number(value, where, field)
    if kind == "str" and not isinstance(value, str):
        raise ConfigError(where, "expected a string", value)
    if kind == "image" and not isinstance(value, str):
        raise ConfigError(where, "expected an image path", value)
    if kind == "scene" and not isinstance(value, str | dict):
        raise ConfigError(where, "expected a path to a scene config", value)
    if kind == "table" and not isinstance(value, dict):
        raise ConfigError(where, "expected a table", value)
    if kind == "overrides" and not isinstance(value, dict):
        raise ConfigError(where, "expected a table of dotted keys", value)
    if kind == "choice" and value not in field.choices:
        hint = suggest(str(value), field.choices)
        raise ConfigError(where, f"expected one of {', '.join(field.choices)}{hint}", value)
    if kind == "tables":
        return _tables(value, where)
    if kind == "subtable":
        return _Table(value, where, _SUBTABLES[field.sub])
    return value


class _Table:
    """A fit config table whose keys are checked against its fields at once and
    whose values are checked when read (so that problems are reported in the
    order the config is loaded); a missing key reads as its default."""

    def __init__(self, table: Any, where: str, fields: dict[str, Field]):
        if not isinstance(table, dict):
            raise ConfigError(where, "expected a table", table)
        for key in table:
            if key not in fields:
                raise ConfigError(self._at(where, key), f"unknown key{suggest(key, fields)}")
        self.table, self.where, self.fields = table, where, fields

    @staticmethod
    def _at(where: str, key: str) -> str:
        return f"{where}.{key}" if where else key

    def __contains__(self, key: str) -> bool:
        return key in self.table

    def __getitem__(self, key: str) -> Any:
        field = self.fields[key]
        if key in self.table:
            return _check_value(self.table[key], self._at(self.where, key), field)
        if field.required:
            return None
        if field.kind == "subtable" and field.default is not None:
            return _Table(field.default, self._at(self.where, key), _SUBTABLES[field.sub])
        return field.default


def _tables(value, where: str) -> list[dict]:
    if isinstance(value, dict):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise ConfigError(where, f"expected [[{where}]] tables", value)
    return value


def _check_not_a_scene(cfg: dict, source) -> None:
    """A scene config given where a fit config is expected gets a message saying so."""
    sections = [k for k in cfg if k in schema.SECTIONS or k in schema.NAMED_SECTIONS]
    if sections and "scene" not in cfg:
        where = "the fit config" if isinstance(source, dict) else str(source)
        raise ConfigError(
            where,
            f"is a scene config (it has [{'], ['.join(sections[:3])}]), not a fit config; "
            "render it with `spectralgrad render`, or fit it from a fit config that names it "
            '(scene = "...", [[targets]], [free]; see configs/fit_*.toml)',
        )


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


def _scene_path(cfg: _Table, base_dir: pathlib.Path):
    scene_ref = cfg["scene"]
    if scene_ref is None:
        raise ConfigError("scene", "is required (the scene config, relative to the fit config)")
    if not isinstance(scene_ref, str):
        return scene_ref
    scene_path = base_dir / scene_ref
    if not scene_path.is_file():
        raise ConfigError("scene", "no such scene config", str(scene_path))
    return scene_path


def _target(table: Any, i: int, load, common, base, base_dir: pathlib.Path) -> Target:
    """One `[[targets]]` table: its scene variant and its image, checked."""
    where = f"targets[{i}]"
    t = _Table(table, where, TARGET)
    name = f"target {i}" if "name" not in t else t["name"]
    over = t["set"]
    scene = load(common + flatten_overrides(over)) if over else base
    image = None
    if "image" in t:
        file = t["image"]
        image, spectral = read_target(base_dir / file, f"{where}.image")
        if spectral is not None:  # compared bin by bin: the scene renders spectra
            scene = load(common + flatten_overrides(over) + [("output.spectral", True)])
            check_target_wavelengths(spectral, scene, f"{where}.image", file)
        elif scene.config["output"]["spectral"]:
            raise ConfigError(
                f"{where}.image",
                f"{file} is not a spectral image, but the target's scene sets "
                "output.spectral (an .exr with S0.<wavelength>nm channels, or an .npy "
                "with X.wavelengths.npy beside it)",
            )
        check_image(image, scene, f"{where}.image", f"{file} ", "the scene")
    return Target(image=image, scene=scene, name=name, weight=t["weight"])


def _free(table: Any, i: int) -> Free:
    where = f"free[{i}]"
    f = _Table(table, where, FREE)
    if "path" not in f:
        raise ConfigError(f"{where}.path", "is required (a dotted parameter path)")
    return Free(**{k: f.table[k] for k in FREE if k in f})


def _noise(n: _Table | None) -> Noise | None:
    if n is None:
        return None
    noise = Noise(sigma=n["sigma"], relative=n["relative"], seed=n["seed"])
    if noise.sigma and noise.relative:
        raise ConfigError("noise", "give sigma or relative, not both")
    return noise


def _stage(table: Any, i: int) -> Stage:
    st = _Table(table, f"stages[{i}]", STAGE)
    stage = Stage(st["residual"], st["axis"], st["sigma"], st["max_steps"])
    return check_stage(stage, f"stages[{i}]")


def load_fit_config(source, scene_overrides: Sequence[tuple[str, Any]] = ()) -> FitSpec:
    """Read a fit config (a TOML path or a dict) and load its scenes.

    **Arguments:**

    - `source`: the fit config; its `scene` and images are relative to it.
    - `scene_overrides`: `(dotted key, value)` pairs applied to the scene of every
      target before its own `set` (what `spectralgrad fit --set` does).

    **Returns:**

    A `FitSpec`. Every problem raises `ConfigError` naming the key or file.
    """
    raw, base_dir = load_config(source)
    _check_not_a_scene(raw, source)
    cfg = _Table(raw, "", FIT)
    scene_path = _scene_path(cfg, base_dir)
    common = list(scene_overrides) + flatten_overrides(cfg["set"])

    def load(overrides):
        return load_scene(scene_path, overrides)

    base = load(common)
    targets = [_target(t, i, load, common, base, base_dir) for i, t in enumerate(cfg["targets"])]
    if not targets:
        raise ConfigError("targets", "a fit needs at least one [[targets]] table")
    free = [_free(f, i) for i, f in enumerate(cfg["free"])]
    if not free:
        raise ConfigError("free", "a fit needs at least one [[free]] parameter")
    sol = cfg["solver"]
    solver = [sol[k] for k in ("name", "rtol", "atol", "max_steps", "patience", "ftol")]
    noise = _noise(cfg["noise"])
    stages = [_stage(st, i) for i, st in enumerate(cfg["stages"])]
    path = None if isinstance(source, dict) else pathlib.Path(source)
    return FitSpec(base, targets, free, *solver, stages, noise, path)
