"""The scene description's keys: types, units, defaults and checks.

One table drives validation, the defaults, and the config reference in
docs/config.md (`python -m spectralgrad.config.schema` prints it), so the three never
disagree.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from spectralgrad.errors import ConfigError, suggest
from spectralgrad.optics.dielectric import DEFAULTS as DIELECTRIC_DEFAULTS
from spectralgrad.optics.dielectric import GLASSES, INDEX_MODELS

__all__ = [
    "Field",
    "SECTIONS",
    "NAMED_SECTIONS",
    "SUBTABLES",
    "SPECTRUM_KINDS",
    "WAVELENGTH_RANGE",
    "spectrum_keys",
    "spectrum_field",
    "check_section",
    "check_subtable",
    "check_number",
    "all_pass",
    "reference",
]

_NO_DEFAULT = object()


@dataclass(frozen=True)
class Field:
    """One key of a config table.

    - `kind`: "float", "int", "bool", "str", "vec3", "scale" (a float or a vec3),
      "spectrum", "table" (a table of strings), "choice", "auto_float" (a float
      or the string "auto"), "auto_int" (an integer or "auto"), "response" (a
      camera name or a file table, checked by `observer.load_response`),
      "subtable" (a table checked against `SUBTABLES[sub]`), or "floats" (a
      number or a list of them: a Gaussian spectrum's `center`, `width`, `peak`).
    - `low`/`high`: bounds; `open_low`/`open_high` make them strict.
    - `choices`: the allowed strings for "choice".
    """

    kind: str
    default: Any = _NO_DEFAULT
    doc: str = ""
    unit: str = ""
    low: float | None = None
    high: float | None = None
    open_low: bool = False
    open_high: bool = False
    choices: tuple[str, ...] = ()
    only_for: tuple[str, ...] = ()  # object/light types this key applies to
    sub: str = ""  # for "subtable": its key in SUBTABLES
    # How `check_number` words a bad number: "bounds" names the bound ("must be
    # >= 0"); "sign" (a spectrum's parameters) says "expected a finite number"
    # and, for a lower bound of 0, "must be positive" or "must not be negative".
    wording: str = "bounds"

    @property
    def required(self) -> bool:
        return self.default is _NO_DEFAULT


def _bound(x: float) -> str:
    """A bound as a user writes it: 1048576, not 1.04858e+06."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def check_number(value: Any, where: str, field: Field, integer: bool = False) -> float | int:
    """Validate one number against a field's type and bounds.

    The one number check of the config: sections, spectra and the API's values
    (`config/checks.py`) all go through it. Its messages follow `field.wording`.
    """
    sign = field.wording == "sign"
    number = isinstance(value, numbers.Real) if sign else isinstance(value, int | float)
    if isinstance(value, bool) or not number or (sign and not math.isfinite(value)):
        kind = "a finite number" if sign else ("an integer" if integer else "a number")
        raise ConfigError(where, f"expected {kind}", value)
    if integer and not isinstance(value, int):
        raise ConfigError(where, "expected an integer", value)
    if not math.isfinite(value):
        raise ConfigError(where, "must be finite", value)
    if field.low is not None:
        if value < field.low or (field.open_low and value == field.low):
            op = ">" if field.open_low else ">="
            if sign and field.low == 0:
                message = "must be positive" if field.open_low else "must not be negative"
            else:
                message = f"must be {op} {_bound(field.low)}"
            raise ConfigError(where, message, value)
    if field.high is not None:
        if value > field.high or (field.open_high and value == field.high):
            op = "<" if field.open_high else "<="
            raise ConfigError(where, f"must be {op} {_bound(field.high)}", value)
    return value


def all_pass(values: np.ndarray, field: Field) -> bool:
    """Whether every one of an array's numbers passes `check_number` (a vectorised
    first look: `config.checks` calls `check_number` itself only to word a failure)."""
    ok = np.isfinite(values)
    if field.low is not None:
        ok &= (values > field.low) if field.open_low else (values >= field.low)
    if field.high is not None:
        ok &= (values < field.high) if field.open_high else (values <= field.high)
    return bool(ok.all())


def _check_value(value: Any, where: str, field: Field) -> Any:
    kind = field.kind
    if kind == "float":
        return float(check_number(value, where, field))
    if kind == "auto_float":
        if value == "auto":
            return value
        if isinstance(value, str):
            raise ConfigError(where, 'expected a number or "auto"', value)
        return float(check_number(value, where, field))
    if kind == "auto_int":
        if value == "auto":
            return value
        if isinstance(value, str):
            raise ConfigError(where, 'expected a positive integer or "auto"', value)
        return int(check_number(value, where, field, integer=True))
    if kind == "subtable":
        return check_subtable(value, where, field.sub)
    if kind == "int":
        return int(check_number(value, where, field, integer=True))
    if kind == "bool":
        if not isinstance(value, bool):
            raise ConfigError(where, "expected true or false", value)
        return value
    if kind == "str":
        if not isinstance(value, str):
            raise ConfigError(where, "expected a string", value)
        return value
    if kind == "choice":
        if not isinstance(value, str) or value not in field.choices:
            hint = suggest(str(value), field.choices)
            raise ConfigError(where, f"expected one of {', '.join(field.choices)}{hint}", value)
        return value
    if kind in ("vec3", "scale"):
        if kind == "scale" and isinstance(value, int | float) and not isinstance(value, bool):
            return float(check_number(value, where, field))
        if not isinstance(value, list | tuple) or len(value) != 3:
            what = "a number or a list of 3 numbers" if kind == "scale" else "a list of 3 numbers"
            raise ConfigError(where, f"expected {what}", value)
        return [float(check_number(x, f"{where}[{i}]", field)) for i, x in enumerate(value)]
    if kind == "table":
        if not isinstance(value, dict) or not all(isinstance(v, str) for v in value.values()):
            raise ConfigError(where, "expected a table of names", value)
        return dict(value)
    if kind == "spectrum":
        return value  # parsed by spectrum.parse_spectrum, which knows the grid
    if kind == "response":
        return value  # parsed by observer.load_response, which knows the base directory
    raise AssertionError(kind)


def check_section(
    table: Any, where: str, fields: dict[str, Field], kind: str | None = None
) -> dict[str, Any]:
    """Validate a config table against its fields and fill in defaults.

    **Arguments:**

    - `table`: the parsed TOML table.
    - `where`: its dotted path, for messages.
    - `fields`: the schema of that table.
    - `kind`: the object or light type, for keys that apply to some types only.

    **Returns:**

    A new dict with every applicable key present.
    """
    if not isinstance(table, dict):
        raise ConfigError(where, "expected a table", table)
    applicable = {k: f for k, f in fields.items() if not f.only_for or kind in f.only_for}
    for key in table:
        if key not in applicable:
            if key in fields:
                raise ConfigError(f"{where}.{key}", f"does not apply to type '{kind}'")
            raise ConfigError(f"{where}.{key}", f"unknown key{suggest(key, applicable)}")
    out = {}
    for key, field in applicable.items():
        if key in table:
            out[key] = _check_value(table[key], f"{where}.{key}", field)
        elif field.required:
            raise ConfigError(f"{where}.{key}", "is required")
        else:
            out[key] = field.default
    return out


# The wavelengths a scene may span, in nm (grids, band centres, measured data).
WAVELENGTH_RANGE = (200.0, 2000.0)
_NM = {"low": WAVELENGTH_RANGE[0], "high": WAVELENGTH_RANGE[1]}

WAVELENGTHS = {
    "start": Field(
        "auto_float",
        "auto",
        'lower edge of the first bin; "auto": 360, or 300 (bins of the same width added) '
        "when a material fluoresces and a source emits below 360 nm",
        "nm",
        **_NM,
    ),
    "end": Field("float", 780.0, "upper edge of the last bin", "nm", **_NM),
    "bins": Field(
        "int",
        42,
        'number of wavelength bins (from 360 nm when start is "auto")',
        "",
        low=1,
        high=4096,
    ),
}

RENDER = {
    "width": Field("int", 640, "image width", "pixels", low=1, high=16384),
    "height": Field("int", 480, "image height", "pixels", low=1, high=16384),
    "supersampling": Field(
        "int", 1, "camera rays per pixel along each axis (n x n, box filtered)", "", low=1, high=16
    ),
    "adaptive_supersampling": Field(
        "bool",
        True,
        "supersample only pixels at geometric edges (the surface seen changes, or a vertex);"
        " others get one centre ray. Images of 65,536 pixels and up, without glass or cluster"
        " culling",
    ),
    "texel_density": Field(
        "float",
        8.0,
        "lightmap texels per world unit along a triangle's edges (objects.NAME may override)",
        "1/unit",
        low=0.0,
        high=1e6,
        open_low=True,
    ),
    "max_texture_resolution": Field(
        "int",
        512,
        "cap on one triangle's texels along an edge (objects.NAME may override)",
        "texels",
        low=2,
        high=8192,
    ),
    "shadows": Field("bool", True, "trace shadow rays for point and directional lights"),
    "pixel_shadows": Field(
        "bool",
        True,
        "the camera traces its own shadow rays at pixels whose texels disagree about a light's"
        " visibility (shadow edges exact to the pixel). Without glass or cluster culling",
    ),
    "devices": Field(
        "auto_int",
        "auto",
        'devices each pass splits its rays across (texels, camera rays, beam rays); "auto":'
        " every device of JAX's default backend. The command line shows a CPU as one device"
        " per core (SPECTRALGRAD_CPU_DEVICES overrides); the image does not depend on it",
        "",
        low=1,
        high=4096,
    ),
    "precision": Field(
        "choice",
        "float32",
        "floating-point precision of every pass",
        choices=("float32", "float64"),
    ),
    "chunk": Field(
        "int",
        65536,
        "rays traced at once, rounded up to a multiple of 512 (bounds peak memory)",
        "rays",
        low=256,
        high=1 << 24,
    ),
    "acceleration": Field(
        "choice",
        "auto",
        "ray queries: brute force over all triangles, or cluster culling (auto: clusters from "
        "ACCELERATE_ABOVE triangles, where it measured faster)",
        choices=("auto", "clusters", "none"),
    ),
    "glass_bounces": Field(
        "int",
        8,
        "dielectric surfaces a camera ray passes through before it is dropped (black;"
        " `spectralgrad info` warns where that happens)",
        "",
        low=1,
        high=64,
    ),
    "direct_light": Field(
        "choice",
        "exact",
        "how the colours of direct light (Phong lights, ambient, fluorescent re-emission under"
        " them) are folded with the observer: exact (on 1 nm cells, 360-830 nm, from 201 nm"
        " with a fluorescent material; tabulated data with colour-science's interpolant, so the"
        " bin count does not change them) or bins (on the wavelength grid's bins). Beams are"
        " traced and deposited per bin either way",
        choices=("exact", "bins"),
    ),
    "drop_dark_bins": Field(
        "bool",
        True,
        "trace each beam only in the bins its spectrum can emit into (a tabulated spectrum's "
        "bins with data <= 0 are dropped; they carry no power)",
    ),
}

CAMERA = {
    "position": Field("vec3", [0.0, 0.0, 5.0], "eye position", "world units"),
    "look_at": Field("vec3", [0.0, 0.0, 0.0], "point at the centre of the image", "world units"),
    "up": Field("vec3", [0.0, 1.0, 0.0], "up direction"),
    "fov": Field(
        "float",
        60.0,
        "vertical field of view",
        "degrees",
        low=0.0,
        high=180.0,
        open_low=True,
        open_high=True,
    ),
    "exposure": Field("float", 1.0, "multiplies the linear image", "", low=0.0),
    "response": Field(
        "response",
        "CIE 1931",
        'the channels\' spectral sensitivities: "CIE 1931" (linear sRGB), a camera of '
        'colour-science ("Nikon 5100 (NPL)", "Sigma SDMerill (NPL)": its raw linear RGB, '
        'G = 1 for a spectrum of 1), or { file = "sens.csv" } (rows wavelength, r, g, b)',
    ),
}

OUTPUT = {
    "spectral": Field(
        "bool",
        False,
        "write per-bin spectral radiance (.exr in the spectral OpenEXR layout, or .npy with "
        "X.wavelengths.npy) instead of colour; docs/spectral-output.md",
    ),
}

AMBIENT = {
    "spectrum": Field("spectrum", "D65", "spectrum of the ambient light"),
    "intensity": Field("float", 0.0, "scale of the ambient spectrum", "", low=0.0),
}

LIGHT_TYPES = ("point", "directional")
LIGHT = {
    "type": Field("choice", "point", "light type", choices=LIGHT_TYPES),
    "position": Field("vec3", _NO_DEFAULT, "light position", "world units", only_for=("point",)),
    "direction": Field(
        "vec3", _NO_DEFAULT, "direction the light travels", "", only_for=("directional",)
    ),
    "spectrum": Field("spectrum", "D65", "spectral shape"),
    "intensity": Field(
        "float",
        1.0,
        "scale: radiant intensity (point, irradiance = I cos / d^2) or irradiance (directional)",
        "",
        low=0.0,
    ),
}

MATERIAL_TYPES = ("phong", "dielectric")
_DIELECTRIC = ("dielectric",)
_D = DIELECTRIC_DEFAULTS  # the index models' defaults, in the docs below
MATERIAL = {
    "type": Field(
        "choice",
        "phong",
        "phong: lit textures; dielectric: clear glass that refracts (no texture)",
        choices=MATERIAL_TYPES,
    ),
    "diffuse": Field("spectrum", 0.8, "diffuse reflectance Kd, in [0, 1]"),
    "ambient": Field("spectrum", None, "ambient reflectance Ka (default: the diffuse one)"),
    "specular": Field("spectrum", None, "specular reflectance Ks (default: none)"),
    "shininess": Field("float", 32.0, "Phong exponent n", "", low=0.0, high=1e5, open_low=True),
    # Dielectrics (see spectralgrad/optics/dielectric.py and docs/dispersion.md). Model keys
    # default to None so that one set for another model is an error.
    "index_model": Field(
        "choice",
        "sellmeier",
        "n(λ): linear (thesis), cauchy, or sellmeier",
        choices=INDEX_MODELS,
        only_for=_DIELECTRIC,
    ),
    "base_index": Field(
        "float",
        None,
        f"linear: n at reference_wavelength (default {_D['base_index']:g})",
        "",
        low=1.0,
        only_for=_DIELECTRIC,
    ),
    "index_coefficient": Field(
        "float",
        None,
        f"linear: fall of n per µm of wavelength (default {_D['index_coefficient']:g})",
        "1/µm",
        only_for=_DIELECTRIC,
    ),
    "reference_wavelength": Field(
        "float",
        None,
        f"linear: where n = base_index (default {_D['reference_wavelength']:g}, the d line)",
        "nm",
        low=0.0,
        open_low=True,
        only_for=_DIELECTRIC,
    ),
    "cauchy_a": Field(
        "float", None, f"cauchy: A (default {_D['cauchy_a']:g})", "", only_for=_DIELECTRIC
    ),
    "cauchy_b": Field(
        "float", None, f"cauchy: B (default {_D['cauchy_b']:g})", "µm²", only_for=_DIELECTRIC
    ),
    "cauchy_c": Field(
        "float", None, f"cauchy: C (default {_D['cauchy_c']:g})", "µm⁴", only_for=_DIELECTRIC
    ),
    "glass": Field(
        "choice",
        None,
        f"sellmeier: a named glass (default {_D['glass']})",
        choices=tuple(GLASSES),
        only_for=_DIELECTRIC,
    ),
    "sellmeier_b": Field(
        "vec3", None, "sellmeier: B1, B2, B3 (instead of glass)", "", only_for=_DIELECTRIC
    ),
    "sellmeier_c": Field(
        "vec3", None, "sellmeier: C1, C2, C3 (instead of glass)", "µm²", only_for=_DIELECTRIC
    ),
    "fresnel": Field(
        "bool", True, "weight transmitted power by Fresnel's 1 - R", only_for=_DIELECTRIC
    ),
    "fluorescence": Field(
        "subtable",
        None,
        "a fluorescent material: table [materials.NAME.fluorescence] (below)",
        sub="fluorescence",
        only_for=("phong",),
    ),
}

_CENTRE = {"unit": "nm", **_NM}
_WIDTH = {"unit": "nm", "low": 0.0, "high": 1000.0, "open_low": True}
_FRACTION = {"low": 0.0, "high": 1.0}
FLUORESCENCE = {
    "excitation_center": Field(
        "float", _NO_DEFAULT, "centre of the absorption band", only_for=("gaussian",), **_CENTRE
    ),
    "excitation_width": Field(
        "float", 20.0, "standard deviation of the absorption band", only_for=("gaussian",), **_WIDTH
    ),
    "absorption": Field(
        "float", 1.0, "fraction absorbed at the band's centre", only_for=("gaussian",), **_FRACTION
    ),
    "emission_center": Field(
        "float", _NO_DEFAULT, "centre of the emission band", only_for=("gaussian",), **_CENTRE
    ),
    "emission_width": Field(
        "float", 20.0, "standard deviation of the emission band", only_for=("gaussian",), **_WIDTH
    ),
    "yield": Field(
        "float",
        1.0,
        "quantum yield: photons emitted per photon absorbed",
        only_for=("gaussian",),
        **_FRACTION,
    ),
    "file": Field(
        "str",
        _NO_DEFAULT,
        "measured excitation x emission matrix (CSV, 1/nm), relative to the config; "
        "instead of the Gaussian keys",
        only_for=("file",),
    ),
}

# The kinds a spectrum takes as a table (`{ type = "gaussian", center = 550, ... }`),
# each with its keys besides `type` and `scale`, in the order they are checked;
# `spectra/spectrum.py` parses each kind. Numbers are worded by sign ("expected a
# finite number", "must be positive"). A bare number is a constant, a bare string
# an illuminant's name. Not in the reference tables (the README describes them).
_SIGN = {"wording": "sign"}
_POSITIVE = {"low": 0.0, "open_low": True, "wording": "sign"}
SPECTRUM_KINDS: dict[str, dict[str, Field]] = {
    "constant": {"value": Field("float", _NO_DEFAULT, "the value at every wavelength", **_SIGN)},
    "gaussian": {
        "center": Field("floats", _NO_DEFAULT, "centres", "nm", **_SIGN),
        "width": Field("floats", _NO_DEFAULT, "standard deviations", "nm", **_POSITIVE),
        "peak": Field("floats", _NO_DEFAULT, "peak values", **_SIGN),
        "offset": Field("float", None, "added at every wavelength", **_SIGN),
    },
    "blackbody": {"temperature": Field("float", _NO_DEFAULT, "temperature", "K", **_POSITIVE)},
    "illuminant": {"name": Field("str", _NO_DEFAULT, "a colour-science illuminant")},
    "colorchecker": {
        "name": Field("str", _NO_DEFAULT, "a patch of the chart"),
        "chart": Field("str", None, "a colour-science ColorChecker chart"),
    },
    "csv": {"file": Field("str", _NO_DEFAULT, "rows wavelength, value; relative to the config")},
}
SPECTRUM_SCALE = Field("float", None, "multiplies the spectrum (any kind)", **_SIGN)
_SPECTRUM_NUMBER = Field("float", _NO_DEFAULT, **_SIGN)


def spectrum_keys(kind: str) -> tuple[str, ...]:
    """Every key a spectrum table of `kind` may have."""
    return ("type", *SPECTRUM_KINDS[kind], "scale")


def spectrum_field(key: str) -> Field:
    """The field of a spectrum parameter (e.g. `width`); a finite number if none has one."""
    if key == "scale":
        return SPECTRUM_SCALE
    for fields in SPECTRUM_KINDS.values():
        if key in fields:
            return fields[key]
    return _SPECTRUM_NUMBER


OBJECT_TYPES = ("room", "cube", "tetrahedron", "prism", "quad", "mesh")
OBJECT = {
    "type": Field("choice", _NO_DEFAULT, "primitive or mesh", choices=OBJECT_TYPES),
    "material": Field("str", _NO_DEFAULT, "name of a table in [materials]"),
    "face_materials": Field(
        "table",
        {},
        'material per face group, e.g. { left = "red" } (room: floor, ceiling, '
        "left, right, back, front)",
    ),
    "position": Field("vec3", [0.0, 0.0, 0.0], "translation", "world units"),
    "scale": Field(
        "scale", 1.0, "uniform or per-axis scale (room default 10)", "", low=0.0, open_low=True
    ),
    "rotation": Field("vec3", [0.0, 0.0, 0.0], "Euler angles about x, then y, then z", "degrees"),
    "smooth": Field("bool", False, "interpolate vertex normals instead of flat shading"),
    "two_sided": Field(
        "bool",
        None,
        "light and show both sides, each with its own texels (default: true for a quad and an"
        " open mesh, false for closed solids)",
    ),
    # The render's keys, checked the same way, with no default of their own.
    "texel_density": dataclasses.replace(
        RENDER["texel_density"],
        default=None,
        doc="lightmap texels per world unit on this object (default: render.texel_density)",
    ),
    "max_texture_resolution": dataclasses.replace(
        RENDER["max_texture_resolution"],
        default=None,
        doc="cap on texels along a triangle's edge on this object (default: "
        "render.max_texture_resolution)",
    ),
    "file": Field(
        "str",
        _NO_DEFAULT,
        "mesh file (OBJ, PLY, STL, GLB), relative to the config",
        only_for=("mesh",),
    ),
    "apex_angle": Field(
        "float",
        60.0,
        "apex angle of the prism's cross-section",
        "degrees",
        low=0.0,
        high=180.0,
        open_low=True,
        open_high=True,
        only_for=("prism",),
    ),
}

BEAM_PATTERNS = ("fan", "cone")
BEAM = {
    "position": Field("vec3", _NO_DEFAULT, "point the rays start from", "world units"),
    "target": Field("vec3", _NO_DEFAULT, "point the beam's axis aims at", "world units"),
    "spectrum": Field("spectrum", "D65", "spectral shape of the emitted power"),
    "power": Field("float", 1.0, "total radiant power over all rays and bins", "W", low=0.0),
    "pattern": Field(
        "choice", "fan", "fan: rays in one plane; cone: a disc of directions", choices=BEAM_PATTERNS
    ),
    "rays": Field("int", 64, "number of rays (static)", "", low=1, high=1 << 20),
    "spread": Field(
        "float", 4.0, "full angle of the fan, or of the cone", "degrees", low=0.0, high=179.0
    ),
    "spread_direction": Field(
        "vec3", [0.0, 1.0, 0.0], "fan: the direction the fan opens towards (off the axis)"
    ),
    "bounces": Field(
        "int",
        8,
        "dielectric surfaces a ray passes before it is dropped (static)",
        "",
        low=1,
        high=64,
    ),
    "wavelength_samples": Field(
        "int",
        4,
        "rays traced per bin at evenly spaced wavelengths inside it (against banding)",
        "",
        low=1,
        high=64,
    ),
    "splat_sigma": Field(
        "float",
        1.0,
        "width of the Gaussian splat kernel (cut at 3 sigma)",
        "texels",
        low=0.5,
        high=16.0,
    ),
    "median_filter": Field(
        "bool", False, "3x3 median filter over the beam's light per triangle (not in fits)"
    ),
}

# Sections holding one table; sections holding named tables.
SECTIONS: dict[str, dict[str, Field]] = {
    "wavelengths": WAVELENGTHS,
    "render": RENDER,
    "camera": CAMERA,
    "ambient": AMBIENT,
    "output": OUTPUT,
}
NAMED_SECTIONS: dict[str, dict[str, Field]] = {
    "lights": LIGHT,
    "materials": MATERIAL,
    "objects": OBJECT,
    "beams": BEAM,
}
# Tables inside a named table's table, e.g. [materials.NAME.fluorescence].
SUBTABLES: dict[str, tuple[str, dict[str, Field]]] = {
    "fluorescence": ("materials.NAME.fluorescence", FLUORESCENCE),
}


def check_subtable(table: Any, where: str, sub: str) -> dict[str, Any]:
    """Validate a sub-table (`SUBTABLES[sub]`); its kind is "file" if it names a file."""
    fields = SUBTABLES[sub][1]
    if not isinstance(table, dict):
        raise ConfigError(where, "expected a table", table)
    if sub == "fluorescence" and "file" in table:
        for key in table:
            if key != "file" and key in fields:
                raise ConfigError(
                    f"{where}.{key}", "a measured matrix (file) takes no Gaussian parameters"
                )
        return check_section(table, where, fields, "file")
    return check_section(table, where, fields, "gaussian")


def reference() -> str:
    """The config reference as Markdown tables (for docs/config.md)."""
    lines = []
    tables = [(f"[{n}]", f) for n, f in SECTIONS.items()]
    tables += [(f"[{n}.NAME]", f) for n, f in NAMED_SECTIONS.items()]
    tables += [(f"[{path}]", f) for path, f in SUBTABLES.values()]
    for header, fields in tables:
        lines += [
            f"#### `{header}`",
            "",
            "| key | type | unit | default | meaning |",
            "|---|---|---|---|---|",
        ]
        for key, f in fields.items():
            default = "required" if f.required else ("—" if f.default is None else repr(f.default))
            default = default.replace("'", '"').replace("True", "true").replace("False", "false")
            kind = f.kind if f.kind != "choice" else " / ".join(f.choices)
            doc = f.doc + (f" (only {', '.join(f.only_for)})" if f.only_for else "")
            lines.append(f"| `{key}` | {kind} | {f.unit} | `{default}` | {doc} |")
        lines.append("")
    return "\n".join(lines)


_START = "<!-- config-reference:start (generated by `make reference`) -->"
_END = "<!-- config-reference:end -->"


def update_reference(path) -> bool:
    """Rewrite the config reference block of a Markdown file; True if it changed."""
    import pathlib

    path = pathlib.Path(path)
    text = path.read_text(encoding="utf-8")
    head, rest = text.split(_START, 1)
    _, tail = rest.split(_END, 1)
    new = f"{head}{_START}\n\n{reference()}\n{_END}{tail}"
    path.write_text(new, encoding="utf-8")
    return new != text


def reference_block(path) -> str:
    """The config reference block currently in a Markdown file."""
    import pathlib

    text = pathlib.Path(path).read_text(encoding="utf-8")
    return text.split(_START, 1)[1].split(_END, 1)[0].strip()


if __name__ == "__main__":
    print(reference())
