"""Loading a scene: a config (a TOML file or a dict) into a `Scene`.

`load_scene` runs a few named steps, in this order:

1. `_read`: read the TOML, apply `--set` overrides, validate with the schema
   (`config/validate.py`);
2. `choose_grid` (`spectra/fluorescence.py`): the wavelength grid;
3. `_params`: the parameters of the camera, lights, materials and beams, each
   spectrum parsed onto the grid;
4. `_objects`: every object's triangles, in canonical vertex order, and its
   transform's parameters;
5. `_data`: the constant arrays (texture layout, colour matching, clusters,
   measured fluorescence, the exact fold's fine grid);
6. `_structure`: the static `Structure` (`scene/structure.py`);
7. `_finish`: the range and physical checks (`scene/checks.py`) and the
   warnings of `scene/diagnostics.py`.
"""

from __future__ import annotations

import copy
import pathlib
import tomllib
import warnings
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

from spectralgrad.config.paths import set_by_path
from spectralgrad.config.validate import validate
from spectralgrad.errors import ConfigError, suggest
from spectralgrad.geometry.mesh import is_closed, is_closed_solid, load_mesh, primitive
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
from spectralgrad.scene import checks
from spectralgrad.scene.structure import Scene, Structure
from spectralgrad.spectra import direct, fluorescence, observer
from spectralgrad.spectra.spectrum import SpectrumSpec, WavelengthGrid, parse_spectrum

__all__ = ["load_config", "load_scene", "texel_settings", "two_sided_layout"]


# Images smaller than this (pixels) skip the camera's sparse loop (adaptive
# supersampling): below it, compiling it costs more than it saves (a 128 x 128
# fit compiled its camera pass about twice as fast without the two such loops
# of commit 63f9828).
SPARSE_CAMERA_FROM = 256 * 256


def uses_sparse_camera(pinhole: bool, width: int, height: int) -> bool:
    """Whether a camera pass of this size runs its sparse loops (`Structure.sparse_camera`)."""
    return pinhole and width * height >= SPARSE_CAMERA_FROM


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


# Keys that only a fit config has (`fit.solve.load_fit_config` reads them).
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


def load_scene(source, overrides: list[tuple[str, Any]] | None = None) -> Scene:
    """Load and validate a scene.

    **Arguments:**

    - `source`: a path to a TOML config, or a dict of the same shape.
    - `overrides`: `(dotted key, value)` pairs applied to the config before it is
      validated (what `--set` does).

    **Returns:**

    A `Scene`. Every problem raises `ConfigError` naming the key or file.
    """
    cfg, base_dir = _read(source, overrides)
    if cfg["render"]["precision"] == "float64":
        jax.config.update("jax_enable_x64", True)
    dtype = np.dtype(cfg["render"]["precision"])
    grid, grid_note = _choose_grid(cfg, base_dir)
    spectra = _Spectra(base_dir, grid)
    params, beam_dark, beam_bins = _params(cfg, spectra)
    objects = _objects(cfg, base_dir, dtype)
    params["objects"] = objects.params
    data, response = _data(cfg, base_dir, objects, grid, dtype)
    fine = None
    if cfg["render"]["direct_light"] == "exact":
        fine = direct.fine_grid(any(m.get("fluorescence") for m in cfg["materials"].values()))
        raw = [(w, direct.tabulated_data(v, base_dir), b) for w, v, b in spectra.tabulated]
        fine_fold = observer.fine_matrix(response, grid, fine, cfg["output"]["spectral"])
        data.update(direct.fine_data(grid, fine, fine_fold, raw, dtype))
        data.update(_measured_matrices(cfg, base_dir, fine, dtype, "fine.reradiation"))
    optics = _optics(cfg, beam_bins, beam_dark)
    structure = _structure(cfg, params, data, objects, optics, spectra, grid_note, fine)
    return _finish(structure, data, params, cfg, base_dir, objects.surfaces)


def _read(source, overrides) -> tuple[dict, pathlib.Path]:
    """The validated config, with `overrides` applied, and its base directory."""
    raw, base_dir = load_config(source)
    _check_not_a_fit_config(raw, source)
    for key, value in overrides or []:
        raw = set_by_path(raw, key, value)
    return validate(raw), base_dir


def _choose_grid(cfg: dict, base_dir: pathlib.Path) -> tuple[WavelengthGrid, str]:
    """The wavelength grid, from `[wavelengths]` and what the sources emit."""
    fluorescent = [m for m, mat in cfg["materials"].items() if mat.get("fluorescence")]
    sources = [("ambient.spectrum", cfg["ambient"]["spectrum"], cfg["ambient"]["intensity"])]
    sources += [
        (f"lights.{n}.spectrum", light["spectrum"], light["intensity"])
        for n, light in cfg["lights"].items()
    ]
    sources += [
        (f"beams.{n}.spectrum", beam["spectrum"], beam["power"]) for n, beam in cfg["beams"].items()
    ]
    return fluorescence.choose_grid(cfg["wavelengths"], sources, fluorescent, base_dir)


class _Spectra:
    """Parses a scene's spectra onto its grid and keeps what the structure needs:
    each spectrum's spec by dotted path, and the tabulated ones' raw values (for
    the exact fold)."""

    def __init__(self, base_dir: pathlib.Path, grid: WavelengthGrid):
        self.base_dir, self.grid = base_dir, grid
        self.specs: list[tuple[str, SpectrumSpec]] = []
        self.tabulated: list[tuple[str, Any, np.ndarray]] = []

    def __call__(self, value, where: str) -> dict[str, np.ndarray]:
        spec, leaves = parse_spectrum(value, where, self.base_dir, self.grid)
        self.specs.append((where, spec))
        if spec.kind == "tabulated":
            self.tabulated.append((where, value, leaves["values"]))
        return leaves


def _vec(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def _params(cfg: dict, spectrum: _Spectra) -> tuple[dict[str, Any], list[int], list[tuple]]:
    """The parameters of the camera, ambient light, lights, materials and beams;
    per beam, its count of dark bins and the bins it is traced in."""
    params: dict[str, Any] = {}
    cam = cfg["camera"]
    params["camera"] = {k: _vec(cam[k]) for k in ("position", "look_at", "up", "fov", "exposure")}
    params["ambient"] = {
        "spectrum": spectrum(cfg["ambient"]["spectrum"], "ambient.spectrum"),
        "intensity": _vec(cfg["ambient"]["intensity"]),
    }
    params["lights"] = {}
    for name, light in cfg["lights"].items():
        key = "position" if light["type"] == "point" else "direction"
        params["lights"][name] = {
            key: _vec(light[key]),
            "spectrum": spectrum(light["spectrum"], f"lights.{name}.spectrum"),
            "intensity": _vec(light["intensity"]),
        }
    params["materials"] = {
        name: _material_params(name, mat, spectrum) for name, mat in cfg["materials"].items()
    }
    params["beams"] = {}
    beam_dark, beam_bins = [], []
    bins = spectrum.grid.bins
    for name, beam in cfg["beams"].items():
        params["beams"][name] = beam_params(beam) | {
            "spectrum": spectrum(beam["spectrum"], f"beams.{name}.spectrum")
        }
        dark = dark_bins(spectrum.specs[-1][1], params["beams"][name]["spectrum"])
        beam_dark.append(len(dark))
        drop = set(dark) if cfg["render"]["drop_dark_bins"] else set()
        beam_bins.append(tuple(i for i in range(bins) if i not in drop))
    return params, beam_dark, beam_bins


def _material_params(name: str, mat: dict, spectrum: _Spectra) -> dict[str, Any]:
    """One `[materials.NAME]` table's parameters."""
    entry = {"diffuse": spectrum(mat["diffuse"], f"materials.{name}.diffuse")}
    for term in ("ambient", "specular"):
        if mat[term] is not None:
            entry[term] = spectrum(mat[term], f"materials.{name}.{term}")
    entry["shininess"] = _vec(mat["shininess"])
    if mat["type"] == "dielectric":
        entry.update(dielectric.material_params(mat, f"materials.{name}"))
        dielectric.check_index(mat["index_model"], entry, f"materials.{name}", spectrum.grid.edges)
    fluo = mat.get("fluorescence")
    if fluo is not None and "file" not in fluo:
        entry["fluorescence"] = {k: _vec(fluo[k]) for k in fluorescence.GAUSSIAN_KEYS}
    return entry


@dataclass
class _Objects:
    """Every object's triangles, concatenated in config order."""

    params: dict[str, Any]
    local_tris: np.ndarray  # (T, 3, 3), canonical vertex order
    world_tris: np.ndarray  # (T, 3, 3)
    normals: np.ndarray  # (T, 3, 3) vertex normals
    tri_material: list[int]
    material_index: dict[str, int]
    slices: list[tuple[int, int]]
    surfaces: list[str]
    density: np.ndarray  # (T,) texels per unit
    max_res: np.ndarray  # (T,) texels per edge at most
    two_sided: list[bool]
    closed: list[bool]


# One compiled program per mesh size: `transform` run eagerly compiles each of
# its operations on its own, about a second for the room's five objects.
_place = jax.jit(transform)


def _objects(cfg: dict, base_dir: pathlib.Path, dtype: np.dtype) -> _Objects:
    """Local triangles per object, in canonical vertex order, and their transforms."""
    material_index = {m: i for i, m in enumerate(cfg["materials"])}
    tris, normals, tri_material, slices, surfaces = [], [], [], [], []
    tri_density, tri_max_res, two_sided, closed = [], [], [], []
    params = {}
    start = 0
    for name, obj in cfg["objects"].items():
        where = f"objects.{name}"
        mesh = _mesh(obj, base_dir, where)
        local = mesh.vertices[mesh.faces]
        vn = mesh.vertex_normals[mesh.faces]
        params[name] = {k: _vec(obj[k]) for k in ("position", "scale", "rotation")}
        world = np.asarray(
            _place(
                local.reshape(-1, 3),
                _vec(obj["position"]),
                _vec(obj["scale"]),
                _vec(obj["rotation"]),
            )
        ).reshape(-1, 3, 3)
        checks.check_extent(world, where, dtype)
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
        closed.append(is_closed_solid(mesh))
        density, cap = texel_settings(cfg["render"], obj)
        tri_density.append(np.full(len(local), density))
        tri_max_res.append(np.full(len(local), cap))
    world_tris = np.concatenate([t[1] for t in tris])
    if not np.all(np.isfinite(world_tris)):
        raise ConfigError("objects", "a transform makes vertices non-finite")
    return _Objects(
        params=params,
        local_tris=np.concatenate([t[0] for t in tris]),
        world_tris=world_tris,
        normals=np.concatenate(normals),
        tri_material=tri_material,
        material_index=material_index,
        slices=slices,
        surfaces=surfaces,
        density=np.concatenate(tri_density),
        max_res=np.concatenate(tri_max_res),
        two_sided=two_sided,
        closed=closed,
    )


def _mesh(obj: dict, base_dir: pathlib.Path, where: str):
    """An object's mesh, a file's or a primitive's; its face groups checked."""
    if obj["type"] == "mesh":
        mesh = load_mesh((base_dir / obj["file"]).resolve(), f"{where}.file")
    else:
        opts = {"apex_angle": obj["apex_angle"]} if obj["type"] == "prism" else {}
        mesh = primitive(obj["type"], opts, where)
    groups = set(mesh.face_groups)
    for g in obj["face_materials"]:
        if g not in groups:
            raise ConfigError(
                f"{where}.face_materials.{g}", f"no such face group{suggest(g, sorted(groups))}"
            )
    return mesh


def texel_settings(render: dict, obj: dict) -> tuple[float, int]:
    """An object's texel density and cap: its own, or else the render's."""
    return tuple(
        render[key] if obj[key] is None else obj[key]
        for key in ("texel_density", "max_texture_resolution")
    )


def _layout(cfg: dict, objects: _Objects):
    """The lightmap's texture layout, within half the machine's memory.

    Glass has no texture (the camera refracts through it): its triangles get
    the least a layout allows, 2 x 2 texels, which nothing reads.
    """
    glass_material = np.asarray([m["type"] == "dielectric" for m in cfg["materials"].values()])
    glass_tri = glass_material[np.asarray(objects.tri_material, np.int64)]
    per_texel = checks.LAYOUT_BYTES_PER_TEXEL
    try:
        return texture_layout(
            objects.world_tris,
            objects.density,
            np.where(glass_tri, 2, objects.max_res),
            max_texels=checks.machine_memory_bytes() // (2 * per_texel),
        )
    except TexelBudgetError as e:
        need = e.count * per_texel
        raise ConfigError(
            "render.texel_density",
            f"the lightmap would need {e.count:,} texels, about {checks.gib(need)} to lay out, "
            f"more than half this machine's {checks.gib(checks.machine_memory_bytes())}; lower "
            "texel_density or max_texture_resolution (render or objects.NAME)",
        ) from None


def _accelerate(cfg: dict, objects: _Objects) -> bool:
    """Whether ray queries use cluster culling (`render.acceleration`)."""
    mode = cfg["render"]["acceleration"]
    return mode == "clusters" or (
        mode == "auto" and len(objects.world_tris) >= accel.ACCELERATE_ABOVE
    )


def _data(cfg: dict, base_dir: pathlib.Path, objects: _Objects, grid: WavelengthGrid, dtype):
    """The constant arrays on the grid, and the observer or camera response."""
    layout = _layout(cfg, objects)
    # The observer or camera (3, N) and its output matrix; spectral output: identities.
    response = observer.load_response(cfg["camera"]["response"], base_dir)
    fold_matrix, to_output = observer.render_matrices(response, grid, cfg["output"]["spectral"])
    slices, tri_material = objects.slices, np.asarray(objects.tri_material)
    tri_object = np.concatenate([np.full(b - a, k) for k, (a, b) in enumerate(slices)])
    surface = surface_ids(
        objects.local_tris, tri_object * len(objects.material_index) + tri_material
    )
    data = {
        "surface": surface,
        "local_tris": objects.local_tris.astype(dtype),
        "local_normals": objects.normals.astype(dtype),
        "tri_material": np.asarray(objects.tri_material, np.int32),
        "res_s": layout.res_s.astype(np.int32),
        "res_t": layout.res_t.astype(np.int32),
        "offset": layout.offset.astype(np.int32),
        "texel_tri": layout.texel_tri.astype(np.int32),
        "texel_st": np.stack([layout.texel_s, layout.texel_t], axis=-1).astype(dtype),
        "cmf": fold_matrix.astype(dtype),
        "edges": grid.edges.astype(dtype),
        "xyz_to_rgb": np.asarray(to_output, dtype),
    }
    if any(objects.two_sided):
        tri_two = np.concatenate(
            [np.full(b - a, t) for t, (a, b) in zip(objects.two_sided, slices)]
        )
        data.update(two_sided_layout(layout, tri_two, dtype))
    if _accelerate(cfg, objects):
        data["clusters"] = accel.build_clusters(objects.world_tris)
    data.update(_measured_matrices(cfg, base_dir, grid, dtype, "reradiation"))
    return data, response


def _measured_matrices(cfg: dict, base_dir, grid: WavelengthGrid, dtype, prefix: str) -> dict:
    """Each measured fluorescence matrix resampled onto `grid`, keyed `PREFIX.NAME`."""
    out = {}
    for name, mat in cfg["materials"].items():
        if mat.get("fluorescence") and "file" in mat["fluorescence"]:
            measured = fluorescence.read_matrix_csv(base_dir / mat["fluorescence"]["file"])
            matrix = fluorescence.resample_matrix(*measured, grid)
            out[f"{prefix}.{name}"] = matrix.astype(dtype)
    return out


def _optics(cfg: dict, beam_bins: list[tuple], beam_dark: list[int]) -> OpticsStructure:
    """The static part of the dielectrics and beams."""
    materials, beams = cfg["materials"].values(), cfg["beams"].values()
    return OpticsStructure(
        index_models=tuple(
            m["index_model"] if m["type"] == "dielectric" else None for m in materials
        ),
        fresnel=tuple(m.get("fresnel", True) for m in materials),
        beam_names=tuple(cfg["beams"]),
        beam_patterns=tuple(b["pattern"] for b in beams),
        beam_rays=tuple(b["rays"] for b in beams),
        beam_bounces=tuple(b["bounces"] for b in beams),
        beam_samples=tuple(b["wavelength_samples"] for b in beams),
        beam_sigma=tuple(b["splat_sigma"] for b in beams),
        beam_median=tuple(b["median_filter"] for b in beams),
        beam_bins=tuple(beam_bins),
        beam_dark=tuple(beam_dark),
        glass_bounces=cfg["render"]["glass_bounces"],
    )


def _extent(world_tris: np.ndarray) -> float:
    """The scene's size: its bounding box's diagonal, or its farthest coordinate."""
    extent = float(np.linalg.norm(np.ptp(world_tris.reshape(-1, 3), axis=0)))
    return max(extent, float(np.max(np.abs(world_tris))), 1e-30)


def _structure(cfg, params, data, objects, optics, spectra, grid_note, fine) -> Structure:
    """The static structure of the loaded scene."""
    r, materials = cfg["render"], cfg["materials"]
    accelerate = _accelerate(cfg, objects)
    pinhole = bool(not accelerate and not optics.any_dielectric)  # camera._pinhole_pass
    extent = _extent(objects.world_tris)
    return Structure(
        grid=spectra.grid,
        width=r["width"],
        height=r["height"],
        supersampling=r["supersampling"],
        shadows=r["shadows"],
        dtype=r["precision"],
        chunk=-(-r["chunk"] // accel.PACKET_SIZE) * accel.PACKET_SIZE,
        accelerate=accelerate,
        ray_eps=1e-5 * extent if r["precision"] == "float64" else 1e-4 * extent,
        light_names=tuple(cfg["lights"]),
        light_kinds=tuple(light["type"] for light in cfg["lights"].values()),
        material_names=tuple(materials),
        material_has_ambient=tuple("ambient" in params["materials"][m] for m in materials),
        material_has_specular=tuple("specular" in params["materials"][m] for m in materials),
        object_names=tuple(cfg["objects"]),
        object_slices=tuple(objects.slices),
        object_smooth=tuple(o["smooth"] for o in cfg["objects"].values()),
        triangle_count=int(len(objects.local_tris)),
        texel_count=int(data["texel_tri"].shape[0]),
        spectra=tuple(spectra.specs),
        optics=optics,
        material_fluorescence=tuple(
            ""
            if not m.get("fluorescence")
            else ("dense" if "file" in m["fluorescence"] else "gaussian")
            for m in materials.values()
        ),
        grid_note=grid_note,
        pinhole_camera=pinhole,
        sparse_camera=uses_sparse_camera(pinhole, r["width"], r["height"]),
        adaptive_requested=r["adaptive_supersampling"],
        direct_light=r["direct_light"],
        fine_grid=fine,
        object_two_sided=tuple(objects.two_sided),
        object_closed=tuple(objects.closed),
        pixel_shadows_requested=r["pixel_shadows"],
        devices=resolve_devices(r["devices"]),
    )


def resolve_devices(value) -> int:
    """`render.devices` as a count: "auto" is every device of JAX's default
    backend (after `jax.distributed.initialize`, every process's)."""
    available = jax.device_count()
    if value == "auto":
        return available
    if value > available:
        platform = jax.default_backend()
        raise ConfigError(
            "render.devices",
            f"{available} {platform} device{'s' if available > 1 else ''} available"
            + (
                " (SPECTRALGRAD_CPU_DEVICES sets how many the command line shows)"
                if platform == "cpu"
                else ""
            ),
            value,
        )
    return int(value)


def _finish(structure, data, params, cfg, base_dir, surfaces) -> Scene:
    """The scene, its values cast to the render's precision and checked."""
    dtype = np.dtype(structure.dtype)
    checks.check_range(params, dtype)
    # Cast on the host and put on the device: `jnp.asarray` compiles a program
    # per shape and dtype (tens of ms each, every load).
    params = jax.tree_util.tree_map(lambda x: jax.device_put(np.asarray(x, dtype)), params)
    data = {k: jax.device_put(np.asarray(v)) for k, v in data.items()}
    scene = Scene(structure, data, params, cfg, base_dir, tuple(surfaces))
    checks.check_reflectances(scene)
    checks.check_measured_fluorescence(scene)
    from spectralgrad.scene.diagnostics import (
        source_warnings,  # deferred: diagnostics imports the passes
    )

    for category, message in source_warnings(scene):
        warnings.warn(message, category, stacklevel=3)
    return scene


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
