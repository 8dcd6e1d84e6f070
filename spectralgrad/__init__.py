"""spectralgrad: a JAX differentiable spectral renderer.

The public API:

- `load_scene(path_or_dict, overrides=None)` -> `Scene` (structure, data, params);
- `render(scene, params=None)` -> (H, W, 3) linear sRGB;
- `replace(params, "dotted.path", value)` -> new params;
- `light_scene(scene, params)` -> lit textures; `render_camera(scene, params, lit)`
  -> the camera pass over them (the two passes a frame is made of);
- `view(scene)` -> serves the scene to a browser (`spectralgrad.viewer`);
- `make_renderer(scene)` -> a jit-compiled `params -> image`;
- `trace_paths(scene)` -> every beam ray's events (what `spectralgrad trace` writes);
- `ConfigError`, raised for every problem with the input;
- `fit(scene, targets, free=[...], solver=...)` -> `FitResult`, with `Free`,
  `Target`, `Stage`, `Noise`, `load_fit_config` and `write_report`.
"""

from .errors import ConfigError
from .fitting import (
    FitResult,
    FitSpec,
    Free,
    Noise,
    Stage,
    Target,
    fit,
    load_fit_config,
    write_report,
)
from .renderer import (
    light_scene,
    lightmap_pass,
    make_renderer,
    render,
    render_camera,
    render_image,
)
from .scene import Scene, Structure, describe, get_by_path, load_scene, replace
from .spectrum import WavelengthGrid
from .trace import trace_paths
from .viewer import view  # the function; the subpackage is `spectralgrad.viewer`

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
    "trace_paths",
    "view",
]

__version__ = "0.1.0"
