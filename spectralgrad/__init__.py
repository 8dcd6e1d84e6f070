"""spectralgrad: a JAX differentiable spectral renderer.

The public API:

- `load_scene(path_or_dict, overrides=None)` -> `Scene` (structure, data, params);
- `render(scene, params=None)` -> (H, W, 3) linear sRGB;
- `replace(params, "dotted.path", value)` -> new params;
- `light_scene(scene, params)` -> lit textures; `render_camera(scene, params, lit)`
  -> the camera pass over them (the two passes a frame is made of; `Tiling`, the
  camera pass's work sizes; docs/passes.md);
- `view(scene)` -> serves the scene to a browser (`spectralgrad.viewer`);
- `make_renderer(scene)` -> a jit-compiled `params -> image`;
- `trace_paths(scene)` -> every beam ray's events (what `spectralgrad trace` writes);
- `ConfigError`, raised for every problem with the input;
- `fit(scene, targets, free=[...], solver=...)` -> `FitResult`, with `Free`,
  `Target`, `Stage`, `Noise`, `load_fit_config` and `write_report`.
"""

import importlib

# Where each public name lives. They are imported on first use (PEP 562), so
# that `import spectralgrad.cli` does not import JAX: the command installs its
# Ctrl-C handler (`interrupt.py`) before JAX registers its garbage-collector
# callback, in which an interrupt would otherwise be lost.
_PUBLIC = {
    "ConfigError": "errors",
    "FitResult": "fit.result",
    "FitSpec": "fit.spec",
    "Free": "fit.spec",
    "Noise": "fit.spec",
    "Stage": "fit.spec",
    "Target": "fit.spec",
    "fit": "fit.solve",
    "load_fit_config": "fit.config",
    "write_report": "fit.report",
    "light_scene": "passes.compose",
    "lightmap_pass": "passes.compose",
    "make_renderer": "passes.compose",
    "render": "passes.compose",
    "render_camera": "passes.compose",
    "render_image": "passes.compose",
    "Tiling": "passes.tiles",
    "Scene": "scene.structure",
    "Structure": "scene.structure",
    "describe": "scene.describe",
    "get_by_path": "config.paths",
    "load_scene": "scene.load",
    "replace": "config.paths",
    "WavelengthGrid": "spectra.spectrum",
    "trace_paths": "io.beam_paths",
    "view": "viewer",
}


# `fit` names both the subpackage and the public function. Importing a package
# binds it as an attribute of its parent, which would hide the function behind
# `__getattr__`; the subpackage (its `__init__` imports nothing) is imported
# here once and that binding removed, so `spectralgrad.fit` is the function
# whatever is imported later.
importlib.import_module(".fit", __name__)
del globals()["fit"]


def __getattr__(name):
    if name in _PUBLIC:
        value = getattr(importlib.import_module(f".{_PUBLIC[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))


__all__ = [
    "ConfigError",
    "FitResult",
    "FitSpec",
    "Free",
    "Noise",
    "Stage",
    "Target",
    "fit",
    "load_fit_config",
    "write_report",
    "Scene",
    "Structure",
    "WavelengthGrid",
    "describe",
    "get_by_path",
    "light_scene",
    "lightmap_pass",
    "load_scene",
    "make_renderer",
    "render",
    "render_camera",
    "render_image",
    "replace",
    "Tiling",
    "trace_paths",
    "view",
]

__version__ = "0.1.0"
