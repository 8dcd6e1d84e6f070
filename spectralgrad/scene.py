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
import pathlib
import tomllib
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from . import accel, dielectric, fluorescence, geometry, observer, schema
from .beams import OpticsStructure, beam_params, dark_bins
from .errors import ConfigError, suggest
from .spectrum import SpectrumSpec, WavelengthGrid, evaluate_spectrum, parse_spectrum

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
# fit compiled its camera pass about twice as fast without the fourth
# session's two such loops).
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
            ("lightmap: ambient + diffuse", True, f"{self.texel_count} texels, {lights} lights"),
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
        return f"{size}, {n} rays/pixel"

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
    """Parse `KEY=VALUE` with the value read as TOML (a bare word is a string)."""
    if "=" not in text:
        raise ConfigError("--set", "expected KEY=VALUE", text)
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError("--set", "expected a dotted key before '='", text)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
        if not value:
            raise ConfigError(key, "has no value", text) from None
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

    def spectrum(value, where):
        spec, leaves = parse_spectrum(value, where, base_dir, grid)
        spectra.append((where, spec))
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
    tri_density, tri_max_res = [], []
    params["objects"] = {}
    start = 0
    for name, obj in cfg["objects"].items():
        where = f"objects.{name}"
        if obj["type"] == "mesh":
            path = (base_dir / obj["file"]).resolve()
            mesh = geometry.load_mesh(path, f"{where}.file")
        else:
            opts = {"apex_angle": obj["apex_angle"]} if obj["type"] == "prism" else {}
            mesh = geometry.primitive(obj["type"], opts, where)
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
            geometry.transform(
                local.reshape(-1, 3), vec(obj["position"]), vec(obj["scale"]), vec(obj["rotation"])
            )
        ).reshape(-1, 3, 3)
        order = geometry.canonical_vertex_order(world)
        rows = np.arange(len(local))[:, None]
        tris.append((local[rows, order], world[rows, order]))
        normals.append(vn[rows, order])
        for group in mesh.face_groups:
            m = obj["face_materials"].get(group, obj["material"])
            tri_material.append(material_index[m])
            surfaces.append(f"{name}.{group}")
        slices.append((start, start + len(local)))
        start += len(local)
        density, cap = _texel_settings(r, obj)
        tri_density.append(np.full(len(local), density))
        tri_max_res.append(np.full(len(local), cap))

    local_tris = np.concatenate([t[0] for t in tris])
    world_tris = np.concatenate([t[1] for t in tris])
    if not np.all(np.isfinite(world_tris)):
        raise ConfigError("objects", "a transform makes vertices non-finite")
    layout = geometry.texture_layout(
        world_tris, np.concatenate(tri_density), np.concatenate(tri_max_res)
    )
    extent = float(np.linalg.norm(np.ptp(world_tris.reshape(-1, 3), axis=0)))
    extent = max(extent, float(np.max(np.abs(world_tris))), 1e-30)

    accelerate = r["acceleration"] == "clusters" or (
        r["acceleration"] == "auto" and len(world_tris) >= accel.ACCELERATE_ABOVE
    )
    tri_object = np.concatenate([np.full(b - a, k) for k, (a, b) in enumerate(slices)])
    surface = geometry.surface_ids(
        local_tris, tri_object * len(material_index) + np.asarray(tri_material)
    )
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
        "cmf": observer.cmf_matrix(grid).astype(dtype),
        "edges": grid.edges.astype(dtype),
        "xyz_to_rgb": np.asarray(observer.XYZ_TO_LINEAR_SRGB, dtype),
    }
    if accelerate:
        data["clusters"] = accel.build_clusters(world_tris)
    for name, mat in cfg["materials"].items():
        if mat.get("fluorescence") and "file" in mat["fluorescence"]:
            measured = fluorescence.read_matrix_csv(base_dir / mat["fluorescence"]["file"])
            matrix = fluorescence.resample_matrix(*measured, grid)
            data[f"reradiation.{name}"] = matrix.astype(dtype)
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
        texel_count=int(layout.count),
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
        pixel_shadows_requested=r["pixel_shadows"],
    )
    params = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), params)
    data = {k: jnp.asarray(v) for k, v in data.items()}
    scene = Scene(structure, data, params, cfg, base_dir, tuple(surfaces))
    _check_reflectances(scene)
    _check_measured_fluorescence(scene)
    return scene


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
                    float(values.max() if values.max() > 1 else values.min()),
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
    return int(lightmap + camera + spectra + tris + 64 * 2**20)


def _texel_settings(render: dict, obj: dict) -> tuple[float, int]:
    """An object's texel density and cap: its own, or else the render's."""
    return tuple(
        render[key] if obj[key] is None else obj[key]
        for key in ("texel_density", "max_texture_resolution")
    )


def _object_texel_lines(scene: Scene) -> list[str]:
    """One line per object: its texels and the density and cap that sized them."""
    render = scene.config["render"]
    lines = []
    for name, count in scene.object_texel_counts().items():
        density, cap = _texel_settings(render, scene.config["objects"][name])
        lines.append(f"  {name}: {count} ({density:g} per unit, at most {cap} per edge)")
    return lines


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
    lines.append(f"estimated peak memory: {peak / 2**20:.0f} MiB")
    return "\n".join(lines)
