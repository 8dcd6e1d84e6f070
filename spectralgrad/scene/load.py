"""A scene: static structure, constant data, and a pytree of parameters.

`load_scene` turns a config (a TOML file or a dict) into a `Scene`:

- `structure` (`Structure`, frozen and hashable): everything that decides the
  shapes of arrays and which passes run (wavelength grid, resolutions, triangle
  and texel counts, light kinds, which spectra are which kind). Compiled
  functions take it as a static argument; it is never traced.
- `data` (a dict of arrays): constants computed once at load time (local
  triangles, texture layout, colour matching functions). Traced, never
  differentiated.
- `params` (a nested dict of arrays mirroring the config's dotted paths):
  everything a user may change or fit. Changing a value never recompiles.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import pathlib
import tomllib
import warnings
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from spectralgrad.config import schema
from spectralgrad.errors import ConfigError, suggest
from spectralgrad.geometry.mesh import is_closed, load_mesh, primitive
from spectralgrad.geometry.texture import (
    TexelBudgetError,
    canonical_vertex_order,
    surface_ids,
    texture_layout,
)
from spectralgrad.geometry.transforms import transform
from spectralgrad.optics import dielectric
from spectralgrad.passes.beams import OpticsStructure, beam_params, dark_bins
from spectralgrad.rays import accel
from spectralgrad.spectra import direct, fluorescence, observer
from spectralgrad.spectra.spectrum import (
    SpectrumSpec,
    WavelengthGrid,
    evaluate_spectrum,
    parse_spectrum,
)

__all__ = [
    "Scene",
    "Structure",
    "load_config",
    "load_scene",
    "set_by_path",
    "get_by_path",
    "replace",
    "parse_assignment",
]


# Images smaller than this (pixels) skip the camera's sparse loop (adaptive
# supersampling): below it, compiling it costs more than it saves (a 128 x 128
# fit compiled its camera pass about twice as fast without the two such loops
# of commit 63f9828).
SPARSE_CAMERA_FROM = 256 * 256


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
    # (an image of at least SPARSE_CAMERA_FROM pixels), decided at load.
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
    # render.pixel_shadows (see `pixel_shadows`).
    pixel_shadows_requested: bool = False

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

    def passes(self) -> list[tuple[str, bool, str]]:
        """Each pass with whether it runs and why (what `spectralgrad info` shows)."""
        lights = self.light_count
        out = [
            (
                "lightmap: ambient + diffuse",
                True,
                f"{self.texel_count} texels, {lights} light{'' if lights == 1 else 's'}",
            ),
            (
                "shadow rays",
                self.shadows and lights > 0,
                "render.shadows = false"
                if not self.shadows
                else ("no point or directional light" if lights == 0 else self._shadow_line()),
            ),
            (
                "specular",
                self.any_specular and lights > 0,
                "no material has a specular term"
                if not self.any_specular
                else ("no light" if lights == 0 else self._specular_line()),
            ),
            ("camera", True, self._camera_line()),
            self.optics.pass_line(self.grid.bins),
            self._fluorescence_pass(),
        ]
        return out

    def _shadow_line(self) -> str:
        line = f"{self.light_count} per texel"
        if self.pixel_shadows:
            return line + ", and per camera ray at shadow-edge pixels (render.pixel_shadows)"
        if self.pixel_shadows_requested and not self.pinhole_camera:
            return line + " (render.pixel_shadows: not with glass or cluster culling)"
        return line

    def _specular_line(self) -> str:
        if not self.specular_split:
            return "per pixel"
        names = [m for m, h in zip(self.material_names, self.material_has_specular) if h]
        return f"per pixel, only in the tiles of rays that see {', '.join(names)}"

    def _camera_line(self) -> str:
        size, n = f"{self.width}x{self.height}", self.supersampling**2
        if self.adaptive_supersampling:
            return f"{size}, 1 ray/pixel, {n} at geometric edges (adaptive supersampling)"
        return f"{size}, {n} ray{'' if n == 1 else 's'}/pixel"

    def _fluorescence_pass(self) -> tuple[str, bool, str]:
        kinds = dict(zip(self.material_names, self.material_fluorescence))
        if not self.fluorescent_materials:
            return ("fluorescence", False, "no fluorescent material")
        parts = []
        for label, kind in (("low rank, O(N)", "gaussian"), ("measured matrix", "dense")):
            names = [m for m in self.fluorescent_materials if kinds[m] == kind]
            if names:
                parts.append(f"{', '.join(names)} ({label})")
        return ("fluorescence", True, "; ".join(parts) + ", folded once per parameter change")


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


# --------------------------------------------------------------------------- paths


def get_by_path(tree: dict, path: str):
    """The value at a dotted path in a nested dict; `ConfigError` if absent."""
    node = tree
    parts = path.split(".")
    for i, key in enumerate(parts):
        if not isinstance(node, dict) or key not in node:
            here = ".".join(parts[:i])
            valid = list(node) if isinstance(node, dict) else []
            where = ".".join(parts[: i + 1])
            msg = "no such parameter" + suggest(key, valid)
            if here and not valid:
                msg = f"'{here}' has no sub-keys"
            raise ConfigError(where, msg)
        node = node[key]
    return node


def replace(params: dict, path: str, value) -> dict:
    """A copy of `params` with the leaf at the dotted `path` replaced.

    Nothing is mutated: the dicts along the path are copied, the other leaves
    are shared. The new value takes the old leaf's dtype and must have its shape
    (a scalar is broadcast).

    **Arguments:**

    - `params`: a scene's parameter pytree.
    - `path`: e.g. `"lights.lamp.position"`.
    - `value`: an array-like.

    **Returns:**

    The new pytree.
    """
    old = get_by_path(params, path)
    if isinstance(old, dict):
        raise ConfigError(path, f"is a group of parameters ({', '.join(old)}), not one")
    if isinstance(value, jax.core.Tracer):
        new = jnp.broadcast_to(value.astype(old.dtype), old.shape)
    else:
        new = jnp.asarray(value, dtype=old.dtype)
        if new.shape != old.shape:
            if new.ndim == 0:
                new = jnp.broadcast_to(new, old.shape)
            else:
                raise ConfigError(path, f"expected shape {old.shape}", np.asarray(value).tolist())
    parts = path.split(".")

    def rebuild(node, i):
        out = dict(node)
        out[parts[i]] = new if i == len(parts) - 1 else rebuild(node[parts[i]], i + 1)
        return out

    return rebuild(params, 0)


def set_by_path(config: dict, path: str, value) -> dict:
    """A deep copy of a raw config with the key at a dotted path set (for `--set`)."""
    out = copy.deepcopy(config)
    node = out
    parts = path.split(".")
    for i, key in enumerate(parts[:-1]):
        nxt = node.get(key)
        if nxt is None:
            nxt = node[key] = {}
        elif not isinstance(nxt, dict):
            if key == "spectrum" or parts[i - 1 : i] == ["spectrum"]:
                nxt = node[key] = {}
            else:
                raise ConfigError(".".join(parts[: i + 1]), "is a value, not a table", nxt)
        node = nxt
    node[parts[-1]] = value
    return out


def parse_assignment(text: str) -> tuple[str, Any]:
    """Parse `KEY=VALUE` with the value read as TOML (a bare word is a string).

    A value that starts as TOML does (a bracket, a brace, a quote, a digit or a
    sign) must parse as TOML: `[2,8,` is an error, not the string "[2,8,".
    """
    if "=" not in text:
        raise ConfigError("--set", "expected KEY=VALUE", text)
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError("--set", "expected a dotted key before '='", text)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError as e:
        value = raw.strip()
        if not value:
            raise ConfigError(key, "has no value", text) from None
        if value[0] in "[{\"'+-0123456789":
            reason = str(e).split(" (at ")[0]
            raise ConfigError(
                f"--set {key}", f"the value is not valid TOML ({reason})", value
            ) from None
    return key, value


# --------------------------------------------------------------------------- loading


def load_config(source) -> tuple[dict, pathlib.Path]:
    """Read a TOML file (or take a dict) and return it with its base directory."""
    if isinstance(source, dict):
        return copy.deepcopy(source), pathlib.Path.cwd()
    path = pathlib.Path(source)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(str(path), "no such config file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(str(path), f"cannot read the config: {e}") from None
    try:
        config = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(path), f"invalid TOML: {e}") from None
    return config, path.resolve().parent


# Keys that only a fit config has (fitting.load_fit_config reads them).
FIT_CONFIG_KEYS = ("scene", "targets", "free", "solver", "stages", "noise")


def _check_not_a_fit_config(config: dict, source) -> None:
    """A fit config given where a scene is expected gets a message saying so."""
    found = [k for k in FIT_CONFIG_KEYS if k in config]
    if found:
        where = "the config" if isinstance(source, dict) else str(source)
        keys = ", ".join(found)
        raise ConfigError(
            where,
            f"is a fit config (it has {keys}), not a scene; run it with `spectralgrad fit`, "
            "or give render/info/trace the scene config it names",
        )


def _validate(config: dict) -> dict:
    top = set(schema.SECTIONS) | set(schema.NAMED_SECTIONS)
    for key in config:
        if key not in top:
            raise ConfigError(key, f"unknown section{suggest(key, top)}")
    out: dict[str, Any] = {}
    for name, fields in schema.SECTIONS.items():
        out[name] = schema.check_section(config.get(name, {}), name, fields)
    for name, fields in schema.NAMED_SECTIONS.items():
        tables = config.get(name, {})
        if not isinstance(tables, dict):
            raise ConfigError(name, "expected tables [" + name + ".NAME]", tables)
        out[name] = {}
        for item, table in tables.items():
            kind = None
            if isinstance(table, dict) and "type" in fields:
                kind = table.get("type", fields["type"].default)
                schema._check_value(kind, f"{name}.{item}.type", fields["type"])
            checked = schema.check_section(table, f"{name}.{item}", fields, kind)
            if name == "objects" and kind == "room" and "scale" not in table:
                checked["scale"] = 10.0
            out[name][item] = checked
    w = out["wavelengths"]
    if w["start"] != "auto" and w["end"] <= w["start"]:
        raise ConfigError(
            "wavelengths.end", f"must be above wavelengths.start ({w['start']:g})", w["end"]
        )
    if not out["objects"]:
        raise ConfigError("objects", "the scene has no objects")
    for oname, obj in out["objects"].items():
        for key, mname in [("material", obj["material"])] + [
            (f"face_materials.{g}", m) for g, m in obj["face_materials"].items()
        ]:
            if mname not in out["materials"]:
                raise ConfigError(
                    f"objects.{oname}.{key}",
                    f"no such material{suggest(mname, out['materials'])}",
                    mname,
                )
    cam = out["camera"]
    view = np.subtract(cam["look_at"], cam["position"])
    if np.linalg.norm(view) == 0:
        raise ConfigError("camera.look_at", "must differ from camera.position", cam["look_at"])
    if np.linalg.norm(np.cross(view, cam["up"])) <= 1e-9 * np.linalg.norm(view) * max(
        np.linalg.norm(cam["up"]), 1e-300
    ):
        raise ConfigError("camera.up", "must not be parallel to the view direction", cam["up"])
    for lname, light in out["lights"].items():
        if light["type"] == "directional" and np.linalg.norm(light["direction"]) == 0:
            raise ConfigError(f"lights.{lname}.direction", "must not be zero", light["direction"])
    for bname, beam in out["beams"].items():
        axis = np.subtract(beam["target"], beam["position"])
        if np.linalg.norm(axis) == 0:
            raise ConfigError(
                f"beams.{bname}.target", "must differ from the position", axis.tolist()
            )
        if beam["pattern"] == "fan" and np.linalg.norm(
            np.cross(axis, beam["spread_direction"])
        ) <= (1e-9 * np.linalg.norm(axis) * np.linalg.norm(beam["spread_direction"])):
            raise ConfigError(
                f"beams.{bname}.spread_direction",
                "must not be parallel to the beam's axis (target - position)",
                beam["spread_direction"],
            )
    return out


def load_scene(source, overrides: list[tuple[str, Any]] | None = None) -> Scene:
    """Load and validate a scene.

    **Arguments:**

    - `source`: a path to a TOML config, or a dict of the same shape.
    - `overrides`: `(dotted key, value)` pairs applied to the config before it is
      validated (what `--set` does).

    **Returns:**

    A `Scene`. Every problem raises `ConfigError` naming the key or file.
    """
    raw, base_dir = load_config(source)
    _check_not_a_fit_config(raw, source)
    for key, value in overrides or []:
        raw = set_by_path(raw, key, value)
    cfg = _validate(raw)
    if cfg["render"]["precision"] == "float64":
        jax.config.update("jax_enable_x64", True)
    dtype = np.dtype(cfg["render"]["precision"])
    fluorescent = [m for m, mat in cfg["materials"].items() if mat.get("fluorescence")]
    sources = [("ambient.spectrum", cfg["ambient"]["spectrum"], cfg["ambient"]["intensity"])]
    sources += [
        (f"lights.{n}.spectrum", light["spectrum"], light["intensity"])
        for n, light in cfg["lights"].items()
    ]
    sources += [
        (f"beams.{n}.spectrum", beam["spectrum"], beam["power"]) for n, beam in cfg["beams"].items()
    ]
    grid, grid_note = fluorescence.choose_grid(cfg["wavelengths"], sources, fluorescent, base_dir)

    params: dict[str, Any] = {}
    spectra: list[tuple[str, SpectrumSpec]] = []
    tabulated: list[tuple[str, Any, np.ndarray]] = []  # for the exact fold

    def spectrum(value, where):
        spec, leaves = parse_spectrum(value, where, base_dir, grid)
        spectra.append((where, spec))
        if spec.kind == "tabulated":
            tabulated.append((where, value, leaves["values"]))
        return leaves

    def vec(x):
        return np.asarray(x, dtype=np.float64)

    cam = cfg["camera"]
    params["camera"] = {k: vec(cam[k]) for k in ("position", "look_at", "up", "fov", "exposure")}
    params["ambient"] = {
        "spectrum": spectrum(cfg["ambient"]["spectrum"], "ambient.spectrum"),
        "intensity": vec(cfg["ambient"]["intensity"]),
    }
    params["lights"] = {}
    for name, light in cfg["lights"].items():
        key = "position" if light["type"] == "point" else "direction"
        params["lights"][name] = {
            key: vec(light[key]),
            "spectrum": spectrum(light["spectrum"], f"lights.{name}.spectrum"),
            "intensity": vec(light["intensity"]),
        }
    params["materials"] = {}
    for name, mat in cfg["materials"].items():
        entry = {"diffuse": spectrum(mat["diffuse"], f"materials.{name}.diffuse")}
        for term in ("ambient", "specular"):
            if mat[term] is not None:
                entry[term] = spectrum(mat[term], f"materials.{name}.{term}")
        entry["shininess"] = vec(mat["shininess"])
        if mat["type"] == "dielectric":
            entry.update(dielectric.material_params(mat, f"materials.{name}"))
            dielectric.check_index(mat["index_model"], entry, f"materials.{name}", grid.edges)
        fluo = mat.get("fluorescence")
        if fluo is not None and "file" not in fluo:
            entry["fluorescence"] = {k: vec(fluo[k]) for k in fluorescence.GAUSSIAN_KEYS}
        params["materials"][name] = entry
    params["beams"] = {}
    beam_dark, beam_bins = [], []
    for name, beam in cfg["beams"].items():
        params["beams"][name] = beam_params(beam) | {
            "spectrum": spectrum(beam["spectrum"], f"beams.{name}.spectrum")
        }
        dark = dark_bins(spectra[-1][1], params["beams"][name]["spectrum"])
        beam_dark.append(len(dark))
        drop = set(dark) if cfg["render"]["drop_dark_bins"] else set()
        beam_bins.append(tuple(i for i in range(grid.bins) if i not in drop))

    # Geometry: local triangles per object, in canonical vertex order.
    material_index = {m: i for i, m in enumerate(cfg["materials"])}
    tris, normals, tri_material, slices, surfaces = [], [], [], [], []
    r = cfg["render"]
    tri_density, tri_max_res, two_sided = [], [], []
    params["objects"] = {}
    start = 0
    for name, obj in cfg["objects"].items():
        where = f"objects.{name}"
        if obj["type"] == "mesh":
            path = (base_dir / obj["file"]).resolve()
            mesh = load_mesh(path, f"{where}.file")
        else:
            opts = {"apex_angle": obj["apex_angle"]} if obj["type"] == "prism" else {}
            mesh = primitive(obj["type"], opts, where)
        groups = set(mesh.face_groups)
        for g in obj["face_materials"]:
            if g not in groups:
                raise ConfigError(
                    f"{where}.face_materials.{g}", f"no such face group{suggest(g, sorted(groups))}"
                )
        local = mesh.vertices[mesh.faces]
        vn = mesh.vertex_normals[mesh.faces]
        params["objects"][name] = {
            "position": vec(obj["position"]),
            "scale": vec(obj["scale"]),
            "rotation": vec(obj["rotation"]),
        }
        world = np.asarray(
            transform(
                local.reshape(-1, 3), vec(obj["position"]), vec(obj["scale"]), vec(obj["rotation"])
            )
        ).reshape(-1, 3, 3)
        _check_extent(world, where, dtype)
        order = canonical_vertex_order(world)
        rows = np.arange(len(local))[:, None]
        tris.append((local[rows, order], world[rows, order]))
        normals.append(vn[rows, order])
        for group in mesh.face_groups:
            m = obj["face_materials"].get(group, obj["material"])
            tri_material.append(material_index[m])
            surfaces.append(f"{name}.{group}")
        slices.append((start, start + len(local)))
        start += len(local)
        two = obj["two_sided"]
        if two is None:
            two = obj["type"] == "quad" or (obj["type"] == "mesh" and not is_closed(mesh))
        two_sided.append(bool(two))
        density, cap = _texel_settings(r, obj)
        tri_density.append(np.full(len(local), density))
        tri_max_res.append(np.full(len(local), cap))

    local_tris = np.concatenate([t[0] for t in tris])
    world_tris = np.concatenate([t[1] for t in tris])
    if not np.all(np.isfinite(world_tris)):
        raise ConfigError("objects", "a transform makes vertices non-finite")
    # Glass has no texture (the camera refracts through it): its triangles get
    # the least a layout allows, 2 x 2 texels, which nothing reads.
    glass_material = np.asarray([m["type"] == "dielectric" for m in cfg["materials"].values()])
    glass_tri = glass_material[np.asarray(tri_material, np.int64)]
    try:
        layout = texture_layout(
            world_tris,
            np.concatenate(tri_density),
            np.where(glass_tri, 2, np.concatenate(tri_max_res)),
            max_texels=machine_memory_bytes() // (2 * LAYOUT_BYTES_PER_TEXEL),
        )
    except TexelBudgetError as e:
        need = e.count * LAYOUT_BYTES_PER_TEXEL
        raise ConfigError(
            "render.texel_density",
            f"the lightmap would need {e.count:,} texels, about {_gib(need)} to lay out, more "
            f"than half this machine's {_gib(machine_memory_bytes())}; lower texel_density or "
            "max_texture_resolution (render or objects.NAME)",
        ) from None
    extent = float(np.linalg.norm(np.ptp(world_tris.reshape(-1, 3), axis=0)))
    extent = max(extent, float(np.max(np.abs(world_tris))), 1e-30)

    accelerate = r["acceleration"] == "clusters" or (
        r["acceleration"] == "auto" and len(world_tris) >= accel.ACCELERATE_ABOVE
    )
    # The observer or camera (3, N) and its output matrix; spectral output: identities.
    response = observer.load_response(cfg["camera"]["response"], base_dir)
    fold_matrix, to_output = observer.render_matrices(response, grid, cfg["output"]["spectral"])
    tri_object = np.concatenate([np.full(b - a, k) for k, (a, b) in enumerate(slices)])
    surface = surface_ids(local_tris, tri_object * len(material_index) + np.asarray(tri_material))
    data = {
        "surface": surface,
        "local_tris": local_tris.astype(dtype),
        "local_normals": np.concatenate(normals).astype(dtype),
        "tri_material": np.asarray(tri_material, np.int32),
        "res_s": layout.res_s.astype(np.int32),
        "res_t": layout.res_t.astype(np.int32),
        "offset": layout.offset.astype(np.int32),
        "texel_tri": layout.texel_tri.astype(np.int32),
        "texel_st": np.stack([layout.texel_s, layout.texel_t], axis=-1).astype(dtype),
        "cmf": fold_matrix.astype(dtype),
        "edges": grid.edges.astype(dtype),
        "xyz_to_rgb": np.asarray(to_output, dtype),
    }
    if any(two_sided):
        tri_two = np.concatenate([np.full(b - a, t) for t, (a, b) in zip(two_sided, slices)])
        data.update(two_sided_layout(layout, tri_two, dtype))
    if accelerate:
        data["clusters"] = accel.build_clusters(world_tris)
    for name, mat in cfg["materials"].items():
        if mat.get("fluorescence") and "file" in mat["fluorescence"]:
            measured = fluorescence.read_matrix_csv(base_dir / mat["fluorescence"]["file"])
            matrix = fluorescence.resample_matrix(*measured, grid)
            data[f"reradiation.{name}"] = matrix.astype(dtype)
    fine = None
    if r["direct_light"] == "exact":
        fine = direct.fine_grid(bool(fluorescent))
        raw = [(w, direct.tabulated_data(v, base_dir), b) for w, v, b in tabulated]
        fine_fold = observer.fine_matrix(response, grid, fine, cfg["output"]["spectral"])
        data.update(direct.fine_data(grid, fine, fine_fold, raw, dtype))
        for name, mat in cfg["materials"].items():
            if mat.get("fluorescence") and "file" in mat["fluorescence"]:
                measured = fluorescence.read_matrix_csv(base_dir / mat["fluorescence"]["file"])
                matrix = fluorescence.resample_matrix(*measured, fine)
                data[f"fine.reradiation.{name}"] = matrix.astype(dtype)
    optics = OpticsStructure(
        index_models=tuple(
            m["index_model"] if m["type"] == "dielectric" else None
            for m in cfg["materials"].values()
        ),
        fresnel=tuple(m.get("fresnel", True) for m in cfg["materials"].values()),
        beam_names=tuple(cfg["beams"]),
        beam_patterns=tuple(b["pattern"] for b in cfg["beams"].values()),
        beam_rays=tuple(b["rays"] for b in cfg["beams"].values()),
        beam_bounces=tuple(b["bounces"] for b in cfg["beams"].values()),
        beam_samples=tuple(b["wavelength_samples"] for b in cfg["beams"].values()),
        beam_sigma=tuple(b["splat_sigma"] for b in cfg["beams"].values()),
        beam_median=tuple(b["median_filter"] for b in cfg["beams"].values()),
        beam_bins=tuple(beam_bins),
        beam_dark=tuple(beam_dark),
        glass_bounces=r["glass_bounces"],
    )
    pinhole = bool(not accelerate and not optics.any_dielectric)  # camera._pinhole_pass
    structure = Structure(
        grid=grid,
        width=r["width"],
        height=r["height"],
        supersampling=r["supersampling"],
        shadows=r["shadows"],
        dtype=r["precision"],
        chunk=-(-r["chunk"] // accel.PACKET_SIZE) * accel.PACKET_SIZE,
        accelerate=accelerate,
        ray_eps=1e-5 * extent if dtype == np.float64 else 1e-4 * extent,
        light_names=tuple(cfg["lights"]),
        light_kinds=tuple(light["type"] for light in cfg["lights"].values()),
        material_names=tuple(cfg["materials"]),
        material_has_ambient=tuple("ambient" in params["materials"][m] for m in cfg["materials"]),
        material_has_specular=tuple("specular" in params["materials"][m] for m in cfg["materials"]),
        object_names=tuple(cfg["objects"]),
        object_slices=tuple(slices),
        object_smooth=tuple(o["smooth"] for o in cfg["objects"].values()),
        triangle_count=int(len(local_tris)),
        texel_count=int(data["texel_tri"].shape[0]),
        spectra=tuple(spectra),
        optics=optics,
        material_fluorescence=tuple(
            ""
            if not mat.get("fluorescence")
            else ("dense" if "file" in mat["fluorescence"] else "gaussian")
            for mat in cfg["materials"].values()
        ),
        grid_note=grid_note,
        pinhole_camera=pinhole,
        sparse_camera=pinhole and r["width"] * r["height"] >= SPARSE_CAMERA_FROM,
        adaptive_requested=r["adaptive_supersampling"],
        direct_light=r["direct_light"],
        fine_grid=fine,
        object_two_sided=tuple(two_sided),
        pixel_shadows_requested=r["pixel_shadows"],
    )
    _check_range(params, dtype)
    params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), params)
    data = {k: jnp.asarray(v) for k, v in data.items()}
    scene = Scene(structure, data, params, cfg, base_dir, tuple(surfaces))
    _check_reflectances(scene)
    _check_measured_fluorescence(scene)
    from spectralgrad.scene.diagnostics import (
        source_warnings,  # deferred: diagnostics imports the passes
    )

    for category, message in source_warnings(scene):
        warnings.warn(message, category, stacklevel=2)
    return scene


def _check_extent(world: np.ndarray, where: str, dtype: np.dtype) -> None:
    """An object's world vertices must be finite, and small enough that squared
    distances between them stay inside the render's precision."""
    with np.errstate(all="ignore"):
        reach = float(np.max(np.abs(world.astype(np.float64))))
    limit = float(np.sqrt(np.finfo(dtype).max)) / 16
    if not math.isfinite(reach) or reach > limit:
        raise ConfigError(
            where,
            f"its vertices reach {reach:.3g} world units, beyond the {limit:.1g} that "
            f"{dtype.name} ray tracing holds; lower its position or scale, or set "
            'render.precision = "float64"',
        )


def _check_range(params: dict, dtype: np.dtype, prefix: str = "") -> None:
    """Every value must survive the cast to the render's precision (float32 ends
    near 3.4e38; beyond it a value would become infinite)."""
    top = np.finfo(dtype).max
    for key, value in params.items():
        path = f"{prefix}.{key}" if prefix else key
        if isinstance(value, dict):
            _check_range(value, dtype, path)
            continue
        big = np.abs(np.asarray(value, np.float64)) > top
        if big.any():
            raise ConfigError(
                path,
                f"is beyond {dtype.name}'s range (about {top:.3g}); set render.precision "
                '= "float64" or use smaller units',
                np.asarray(value, np.float64).reshape(-1)[np.argmax(big.reshape(-1))],
            )


def two_sided_layout(layout, tri_two: np.ndarray, dtype) -> dict[str, np.ndarray]:
    """Texels for the back sides of the triangles flagged in `tri_two` (T,) bool.

    Each such triangle gets a copy of its texel grid after all front texels
    (`layout.count` on); the lightmap pass lights a copy with the normal
    reversed, and the camera reads it where it sees the triangle from behind.

    **Returns:** the data arrays that replace `texel_tri` and `texel_st` (front
    texels, then the copies) and add `two_sided` (T,) bool, `back_offset` (T,)
    (a triangle's first back texel; its front offset if it has none),
    `texel_back` (X,) bool and `texel_base` (X,): the first texel of the grid a
    texel belongs to.
    """
    counts = layout.res_s.astype(np.int64) * layout.res_t
    copied = np.where(tri_two, counts, 0)
    back_offset = np.where(tri_two, layout.count + np.cumsum(copied) - copied, layout.offset)
    if back_offset.max(initial=0) + counts.max(initial=0) > np.iinfo(np.int32).max:
        raise ConfigError("objects", "two-sided texels need more than int32 can index")
    front = np.arange(layout.count)
    back = front[tri_two[layout.texel_tri]]
    texel_tri = np.concatenate([layout.texel_tri, layout.texel_tri[back]])
    texel_s = np.concatenate([layout.texel_s, layout.texel_s[back]])
    texel_t = np.concatenate([layout.texel_t, layout.texel_t[back]])
    is_back = np.arange(len(texel_tri)) >= layout.count
    base = np.where(is_back, back_offset[texel_tri], layout.offset[texel_tri])
    return {
        "texel_tri": texel_tri.astype(np.int32),
        "texel_st": np.stack([texel_s, texel_t], axis=-1).astype(dtype),
        "two_sided": tri_two.astype(bool),
        "back_offset": back_offset.astype(np.int32),
        "texel_back": is_back,
        "texel_base": base.astype(np.int32),
    }


def _check_reflectances(scene: Scene) -> None:
    """Reflectances must lie in [0, 1]: a surface may not reflect more than it receives."""
    for name in scene.structure.material_names:
        for term in ("diffuse", "ambient", "specular"):
            path = f"materials.{name}.{term}"
            if path not in dict(scene.structure.spectra):
                continue
            values = np.asarray(
                evaluate_spectrum(
                    scene.structure.spectrum_spec(path),
                    get_by_path(scene.params, path),
                    scene.data["edges"],
                )
            )
            if values.min() < 0 or values.max() > 1 + 1e-6:
                raise ConfigError(
                    path,
                    "a reflectance must lie in [0, 1]",
                    values.max() if values.max() > 1 else values.min(),
                )


def _check_measured_fluorescence(scene: Scene) -> None:
    """A measured matrix plus the reflectance may not return more photons than arrive."""
    s = scene.structure
    for name, kind in zip(s.material_names, s.material_fluorescence):
        if kind != "dense":
            continue
        path = f"materials.{name}.diffuse"
        kd = np.asarray(
            evaluate_spectrum(s.spectrum_spec(path), get_by_path(scene.params, path), s.grid.edges)
        )
        emitted = fluorescence.photon_fractions(scene.data[f"reradiation.{name}"], s.grid.edges)
        total = kd + emitted
        if total.max() > 1 + 1e-6:
            j = int(np.argmax(total))
            raise ConfigError(
                f"materials.{name}.fluorescence.file",
                f"reflects and emits more photons than it receives at {s.grid.centres[j]:g} nm "
                f"(diffuse {kd[j]:.4g} + emitted {emitted[j]:.4g} > 1)",
                scene.config["materials"][name]["fluorescence"]["file"],
            )


# Bytes per texel that loading a scene allocates for its layout (texel_tri,
# texel_st and their temporaries: int32, 2 x float64, int64 and float64 pairs).
LAYOUT_BYTES_PER_TEXEL = 64


def _gib(n: int) -> str:
    return f"{n / 2**30:.1f} GiB" if n >= 2**30 else f"{n / 2**20:.0f} MiB"


def machine_memory_bytes() -> int:
    """The memory a scene may use: physical memory, or a cgroup's limit, or
    `$SPECTRALGRAD_MAX_MEMORY` (in GiB), whichever is least."""
    limit = os.environ.get("SPECTRALGRAD_MAX_MEMORY", "")
    try:
        cap = int(float(limit) * 2**30) if limit else 1 << 62
    except ValueError:
        raise ConfigError("SPECTRALGRAD_MAX_MEMORY", "expected a number of GiB", limit) from None
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 1 << 62
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            text = pathlib.Path(path).read_text().strip()
        except OSError:
            continue
        if text.isdigit():
            total = min(total, int(text))
    return int(min(total, cap))


def check_memory(structure: Structure) -> None:
    """Refuse a render whose estimated peak memory exceeds the machine's."""
    peak, have = estimated_peak_bytes(structure), machine_memory_bytes()
    if peak > have:
        raise ConfigError(
            "render",
            f"the estimated peak memory of this scene, {_gib(peak)}, is more than this "
            f"machine's {_gib(have)}; lower render.width, render.height, "
            "render.supersampling, texel_density, wavelengths.bins or a beam's rays",
        )


def estimated_peak_bytes(structure: Structure) -> int:
    """A rough upper estimate of peak memory of one render (for `info`)."""
    item = np.dtype(structure.dtype).itemsize
    n, lights = structure.grid.bins, structure.light_count
    texels = structure.texel_count
    pixels = structure.width * structure.height * structure.supersampling**2
    rays = min(pixels, structure.chunk)
    lightmap = texels * (3 + lights + 16) * item + min(texels, structure.chunk) * 24 * item
    camera = pixels * 6 * item + rays * (40 + 8 * lights) * item
    spectra = (len(structure.material_names) * 3 + lights + 1) * n * item
    tris = structure.triangle_count * 30 * item
    o = structure.optics
    beams = sum(  # each ray-wavelength's state through its bounces, and its splat
        r * s * len(o.traced_bins(b, n)) * (bounces + 4) * 16 * item
        for b, (r, s, bounces) in enumerate(zip(o.beam_rays, o.beam_samples, o.beam_bounces))
    )
    return int(lightmap + camera + spectra + tris + beams + 64 * 2**20)


def _texel_settings(render: dict, obj: dict) -> tuple[float, int]:
    """An object's texel density and cap: its own, or else the render's."""
    return tuple(
        render[key] if obj[key] is None else obj[key]
        for key in ("texel_density", "max_texture_resolution")
    )


def _object_texel_lines(scene: Scene) -> list[str]:
    """One line per object: its texels and the density and cap that sized them."""
    render, s = scene.config["render"], scene.structure
    lines = []
    glass = {m for m, kind in zip(s.material_names, s.optics.index_models) if kind is not None}
    for name, count in scene.object_texel_counts().items():
        obj = scene.config["objects"][name]
        if {obj["material"], *obj["face_materials"].values()} <= glass:
            lines.append(f"  {name}: none (glass has no texture)")
            continue
        density, cap = _texel_settings(render, obj)
        lines.append(f"  {name}: {count} ({density:g} per unit, at most {cap} per edge)")
    return lines


def _channels_line(scene: Scene) -> str:
    """What the image's channels hold: spectra per bin, or a response's RGB."""
    if scene.config["output"]["spectral"]:
        return f"channels: {scene.structure.grid.bins}, spectral radiance per bin"
    response = scene.config["camera"]["response"]
    if response == observer.CIE_1931:
        return "channels: linear sRGB (CIE 1931 observer)"
    name = response if isinstance(response, str) else response.get("file")
    return f"channels: raw linear RGB of camera response {name}"


def describe(scene: Scene) -> str:
    """The scene's structure as text (what `spectralgrad info` prints)."""
    s = scene.structure
    g = s.grid
    lines = [
        f"triangles: {s.triangle_count} in {len(s.object_names)} objects "
        f"({', '.join(s.object_names)})",
        f"texels: {s.texel_count}",
        *_object_texel_lines(scene),
        f"wavelength bins: {g.bins} ({g.start:g}-{g.end:g} nm, {(g.end - g.start) / g.bins:g} nm"
        " each)" + (f"; {s.grid_note}" if s.grid_note else ""),
        f"lights: {s.light_count}"
        + (
            " (" + ", ".join(f"{n}: {k}" for n, k in zip(s.light_names, s.light_kinds)) + ")"
            if s.light_count
            else ""
        ),
        f"materials: {len(s.material_names)} ({', '.join(s.material_names)})",
        f"image: {s.width}x{s.height}, supersampling {s.supersampling}, {s.dtype}",
        _channels_line(scene),
        "ray queries: "
        + (
            f"cluster culling ({accel.CLUSTER_SIZE} triangles per cluster)"
            if s.accelerate
            else "brute force"
        ),
        "passes:",
    ]
    for name, runs, why in s.passes():
        lines.append(f"  {'run ' if runs else 'skip'}  {name}: {why}")
        if runs and name.startswith("beam pass"):
            lines += [f"          {line}" for line in s.optics.bin_lines(g.bins)]
    peak = estimated_peak_bytes(s)
    line = f"estimated peak memory: {peak / 2**20:.0f} MiB"
    if peak > machine_memory_bytes():
        line += f" (more than this machine's {_gib(machine_memory_bytes())}: render refuses it)"
    lines.append(line)
    return "\n".join(lines)
