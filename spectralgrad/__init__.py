"""spectralgrad: a JAX differentiable spectral renderer.

The public API:

- `load_scene(path_or_dict, overrides=None)` -> `Scene` (structure, data, params);
- `render(scene, params=None)` -> (H, W, 3) linear sRGB;
- `replace(params, "dotted.path", value)` -> new params;
- `make_renderer(scene)` -> a jit-compiled `params -> image`;
- `trace_paths(scene)` -> every beam ray's events (what `spectralgrad trace` writes);
- `ConfigError`, raised for every problem with the input.
"""

from .errors import ConfigError
from .renderer import lightmap_pass, make_renderer, render, render_image
from .scene import Scene, Structure, describe, get_by_path, load_scene, replace
from .spectrum import WavelengthGrid
from .trace import trace_paths

__all__ = [
    "ConfigError",
    "Scene",
    "Structure",
    "WavelengthGrid",
    "describe",
    "get_by_path",
    "lightmap_pass",
    "load_scene",
    "make_renderer",
    "render",
    "render_image",
    "replace",
    "trace_paths",
]

__version__ = "0.1.0"
