"""A scene: static structure, constant data, and a pytree of parameters.

`load_scene` (`scene/load.py`) turns a config into a `Scene`:

- `structure` (`Structure`, frozen and hashable): everything that decides the
  shapes of arrays and which passes run (wavelength grid, resolutions, triangle
  and texel counts, light kinds, which spectra are which kind). Compiled
  functions take it as a static argument; it is never traced.
- `data` (a dict of arrays): constants computed once at load time (local
  triangles, texture layout, colour matching functions). Traced, never
  differentiated.
- `params` (a nested dict of arrays mirroring the config's dotted paths):
  everything a user may change or fit. Changing a value never recompiles.

What `spectralgrad info` prints about them is built in `scene/describe.py`.
"""

from __future__ import annotations

import dataclasses
import pathlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from spectralgrad.config.paths import replace
from spectralgrad.passes.beams import OpticsStructure
from spectralgrad.spectra.spectrum import SpectrumSpec, WavelengthGrid

__all__ = ["Scene", "Structure"]


@dataclass(frozen=True)
class Structure:
    """The static part of a scene: hashable, decided at load time, never traced."""

    grid: WavelengthGrid
    width: int
    height: int
    supersampling: int
    shadows: bool
    dtype: str
    chunk: int
    accelerate: bool
    ray_eps: float
    light_names: tuple[str, ...]
    light_kinds: tuple[str, ...]
    material_names: tuple[str, ...]
    material_has_ambient: tuple[bool, ...]
    material_has_specular: tuple[bool, ...]
    object_names: tuple[str, ...]
    object_slices: tuple[tuple[int, int], ...]
    object_smooth: tuple[bool, ...]
    triangle_count: int
    texel_count: int
    spectra: tuple[tuple[str, SpectrumSpec], ...]
    optics: OpticsStructure = OpticsStructure()  # dielectrics and beams
    # Per material: "" (not fluorescent), "gaussian" (low rank) or "dense" (measured).
    material_fluorescence: tuple[str, ...] = ()
    grid_note: str = ""
    # Whether the camera pass is the pinhole pass (camera._pinhole_pass: no
    # glass, no cluster culling), and whether it may use its sparse loop too
    # (an image of at least `load.SPARSE_CAMERA_FROM` pixels), decided at load.
    # `adaptive_requested` is render.adaptive_supersampling.
    pinhole_camera: bool = False
    sparse_camera: bool = False
    adaptive_requested: bool = False
    # render.direct_light, and for "exact" the 1 nm grid of the fold (direct.fine_grid).
    direct_light: str = "bins"
    fine_grid: WavelengthGrid | None = None
    # Per object, objects.NAME.two_sided: its triangles have a second set of
    # texels for their back side (`two_sided_layout`).
    object_two_sided: tuple[bool, ...] = ()
    # Per object, whether its mesh is a closed, consistently wound solid
    # (`mesh.is_closed_solid`): its faces turned away from a light outside it
    # need no shadow rays (`raycast.shadow_candidates`).
    object_closed: tuple[bool, ...] = ()
    # render.pixel_shadows (see `pixel_shadows`).
    pixel_shadows_requested: bool = False
    # render.devices, resolved: the devices each pass splits its rays across
    # (`passes.devices`).
    devices: int = 1

    @property
    def light_count(self) -> int:
        return len(self.light_names)

    @property
    def adaptive_supersampling(self) -> bool:
        """The camera supersamples only pixels at geometric edges."""
        return self.sparse_camera and self.adaptive_requested and self.supersampling > 1

    @property
    def pixel_shadows(self) -> bool:
        """The pinhole camera pass traces its own shadow rays at shadow-edge
        pixels (`camera._pinhole_pass`), and the lightmap keeps what it needs."""
        return (
            self.pixel_shadows_requested
            and self.pinhole_camera
            and self.shadows
            and self.light_count > 0
        )

    @property
    def specular_split(self) -> bool:
        """The pinhole camera pass evaluates specular only in the tiles of rays
        that see a material with a specular term."""
        has = self.material_has_specular
        return self.pinhole_camera and self.light_count > 0 and any(has) and not all(has)

    @property
    def any_specular(self) -> bool:
        return any(self.material_has_specular)

    @property
    def any_two_sided(self) -> bool:
        return any(self.object_two_sided)

    @property
    def any_smooth(self) -> bool:
        return any(self.object_smooth)

    @property
    def fluorescent_materials(self) -> tuple[str, ...]:
        return tuple(m for m, f in zip(self.material_names, self.material_fluorescence) if f)

    def spectrum_spec(self, path: str) -> SpectrumSpec:
        return dict(self.spectra)[path]


@dataclass(eq=False)
class Scene:
    """A loaded scene (see the module docstring)."""

    structure: Structure
    data: dict[str, Any]
    params: dict[str, Any]
    config: dict[str, Any]
    base_dir: pathlib.Path
    surface_names: tuple[str, ...]
    _cache: dict = field(default_factory=dict, repr=False)

    def with_params(self, params) -> Scene:
        """A scene that shares structure and data but has other parameter values."""
        return Scene(
            self.structure, self.data, params, self.config, self.base_dir, self.surface_names
        )

    def with_structure(self, structure: Structure) -> Scene:
        """A scene that shares data and parameters but has another structure
        (another image size, other loops: another compile)."""
        return Scene(
            structure, self.data, self.params, self.config, self.base_dir, self.surface_names
        )

    def replace(self, path: str, value) -> Scene:
        """A scene whose parameter at the dotted `path` has a new value."""
        return self.with_params(replace(self.params, path, value))

    def object_texel_counts(self) -> dict[str, int]:
        """Lightmap texels per object, in config order; they sum to `texel_count`."""
        counts = np.asarray(self.data["res_s"], np.int64) * np.asarray(self.data["res_t"])
        if "two_sided" in self.data:  # a back-side grid too
            counts = counts * (1 + np.asarray(self.data["two_sided"], np.int64))
        return {
            name: int(counts[a:b].sum())
            for name, (a, b) in zip(self.structure.object_names, self.structure.object_slices)
        }

    def keep_dark_bins(self, beams=None) -> Scene:
        """A scene whose beams (all, or those named) are traced in every bin.

        For parameter values that may light a bin that was dark at load time
        (`fit` uses it for a beam whose spectrum data is free). Returns this
        scene when nothing changes.

        **Arguments:**

        - `beams`: beam names (default: every beam).
        """
        o = self.structure.optics
        n = self.structure.grid.bins
        keep = set(o.beam_names if beams is None else beams)
        bins = tuple(
            tuple(range(n)) if name in keep else o.traced_bins(b, n)
            for b, name in enumerate(o.beam_names)
        )
        if bins == tuple(o.traced_bins(b, n) for b in range(len(o.beam_names))):
            return self
        optics = dataclasses.replace(o, beam_bins=bins)
        structure = dataclasses.replace(self.structure, optics=optics)
        return Scene(
            structure, self.data, self.params, self.config, self.base_dir, self.surface_names
        )
