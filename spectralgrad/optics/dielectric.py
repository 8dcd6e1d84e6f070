"""Dielectrics: index models `n(λ)`, vector Snell refraction, Fresnel, total internal reflection.

Three index models, chosen per material (the choice is static, the coefficients
are parameters):

- `linear`, the thesis's model: `n(λ) = base_index − index_coefficient · (λ − λ_ref)`,
  with `λ` and the reference wavelength `λ_ref` in nm and the coefficient per µm
  (`(λ − λ_ref) / 1000`); `λ_ref` defaults to the helium d line, 587.56 nm, so
  `base_index` is the usual `n_d`. N-BK7 is close to `n_d = 1.5168` with a
  coefficient of 0.049 /µm between the F and C lines; a coefficient of 0.5 /µm or
  more exaggerates the rainbow for teaching.
- `cauchy`: `n(λ) = A + B / λ² + C / λ⁴`, `λ` in µm (B in µm², C in µm⁴), as in
  glass catalogues and LuxCoreRender's `cauchyb`.
- `sellmeier`: `n²(λ) = 1 + Σᵢ Bᵢ λ² / (λ² − Cᵢ)`, `λ` in µm, `Cᵢ` in µm², with the
  named glasses of `GLASSES`.

Interfaces: a ray meeting a dielectric's surface from the side its geometric
normal points to enters the body (air to glass), otherwise it leaves it (glass
to air): the normal is flipped to face the incoming ray and the relative index
`n1 / n2` is inverted. Bodies are surrounded by air (`n = 1`); dielectrics do not
nest. Every square root and division that a ray can make singular (grazing
incidence, the critical angle, a ray parallel to a face) uses the double-`where`
pattern, so neither value nor gradient is ever NaN or infinite.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from spectralgrad.errors import ConfigError, suggest

__all__ = [
    "GLASSES",
    "INDEX_MODELS",
    "DEFAULTS",
    "index_of_refraction",
    "index_table",
    "material_params",
    "check_index",
    "Interaction",
    "interact",
    "fresnel_reflectance",
    "reflect",
]

INDEX_MODELS = ("linear", "cauchy", "sellmeier")

# Sellmeier coefficients (B1, B2, B3), (C1, C2, C3) in µm², wavelength in µm.
# - N-BK7 and N-SF11: SCHOTT optical glass data sheets (SCHOTT AG, "Optical Glass -
#   Data Sheets", 2017 edition; also in the SCHOTT glass catalogue AGF file). Data
#   sheet indices: N-BK7 n_F = 1.52238, n_d = 1.51680, n_C = 1.51432; N-SF11
#   n_d = 1.78472.
# - Fused silica: I. H. Malitson, "Interspecimen comparison of the refractive index
#   of fused silica", J. Opt. Soc. Am. 55, 1205-1209 (1965), 0.21-3.71 µm; his C
#   values are squares of the resonance wavelengths 0.0684043, 0.1162414 and
#   9.896161 µm. n_d = 1.45846.
GLASSES: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "N-BK7": (
        (1.03961212, 0.231792344, 1.01046945),
        (0.00600069867, 0.0200179144, 103.560653),
    ),
    "fused silica": (
        (0.6961663, 0.4079426, 0.8974794),
        (0.0684043**2, 0.1162414**2, 9.896161**2),
    ),
    "N-SF11": (
        (1.73759695, 0.313747346, 1.89878101),
        (0.013188707, 0.0623068142, 155.23629),
    ),
}

# Defaults of the model keys (the schema gives `None` so that a key set for the
# wrong model can be told from a default).
DEFAULTS = {
    "base_index": 1.5168,
    "index_coefficient": 0.049,
    "reference_wavelength": 587.56,
    "cauchy_a": 1.5046,
    "cauchy_b": 0.0042,
    "cauchy_c": 0.0,
    "glass": "N-BK7",
}
_MODEL_KEYS = {
    "linear": ("base_index", "index_coefficient", "reference_wavelength"),
    "cauchy": ("cauchy_a", "cauchy_b", "cauchy_c"),
    "sellmeier": ("glass", "sellmeier_b", "sellmeier_c"),
}


def _where_safe(ok, x, fill):
    """`x` where `ok`, else `fill`, for an input to a singular function (double where)."""
    x = jnp.asarray(x)
    return jnp.where(ok, x, jnp.asarray(fill, x.dtype))


def index_of_refraction(model: str, params, wavelengths):
    """The index of refraction of a material at wavelengths (nm); pure and jit-safe.

    **Arguments:**

    - `model`: one of `INDEX_MODELS` (static).
    - `params`: the material's parameters (`material_params`' keys for that model).
    - `wavelengths`: (...) wavelengths in nm.

    **Returns:**

    (...) indices, in the dtype of `wavelengths`. A Sellmeier term at its
    resonance and a negative `n²` give 1 (never NaN); `check_index` rejects such
    models at load time.
    """
    wavelengths = jnp.asarray(wavelengths)
    dtype = wavelengths.dtype
    if model == "linear":
        base = jnp.asarray(params["base_index"], dtype)
        coef = jnp.asarray(params["index_coefficient"], dtype)
        ref = jnp.asarray(params["reference_wavelength"], dtype)
        return base - coef * (wavelengths - ref) / 1000
    x2 = (wavelengths / 1000) ** 2
    if model == "cauchy":
        a, b, c = (jnp.asarray(params[k], dtype) for k in ("cauchy_a", "cauchy_b", "cauchy_c"))
        return a + b / x2 + c / x2**2
    if model == "sellmeier":
        b = jnp.asarray(params["sellmeier_b"], dtype)
        c = jnp.asarray(params["sellmeier_c"], dtype)
        den = x2[..., None] - c
        ok = jnp.abs(den) > jnp.finfo(dtype).tiny
        n2 = 1 + jnp.sum(jnp.where(ok, b * x2[..., None] / _where_safe(ok, den, 1), 0), axis=-1)
        pos = n2 > 0
        return jnp.where(pos, jnp.sqrt(_where_safe(pos, n2, 1)), 1)
    raise ValueError(f"unknown index model {model!r}")


def index_table(structure, params, wavelengths):
    """Each material's index at each wavelength: (M, W); 1 for non-dielectrics.

    **Arguments:**

    - `structure`: the scene structure (its `optics.index_models`, one per material,
      `None` for a non-dielectric).
    - `params`: the scene's parameters.
    - `wavelengths`: (W,) in nm.
    """
    rows = []
    for name, model in zip(structure.material_names, structure.optics.index_models):
        if model is None:
            rows.append(jnp.ones_like(wavelengths))
        else:
            rows.append(index_of_refraction(model, params["materials"][name], wavelengths))
    return jnp.stack(rows)


def material_params(mat: dict, where: str) -> dict[str, np.ndarray]:
    """The index-model parameters of a validated dielectric material table.

    **Arguments:**

    - `mat`: the material's table as `schema.check_section` returns it.
    - `where`: its dotted path, e.g. `materials.glass`.

    **Returns:**

    The model's parameters as float64 arrays. Raises `ConfigError` for a key that
    belongs to another model, or an unknown glass.
    """
    model = mat["index_model"]
    for other, keys in _MODEL_KEYS.items():
        if other == model:
            continue
        for key in keys:
            if mat.get(key) is not None:
                raise ConfigError(
                    f"{where}.{key}",
                    f"applies to index_model = '{other}', not '{model}'",
                    mat[key],
                )

    def get(key):
        value = mat.get(key)
        return DEFAULTS[key] if value is None else value

    if model == "sellmeier":
        glass = mat.get("glass")
        given = [k for k in ("sellmeier_b", "sellmeier_c") if mat.get(k) is not None]
        if given and glass is not None:
            raise ConfigError(f"{where}.{given[0]}", "give either glass or sellmeier_b and _c")
        if given and len(given) < 2:
            missing = ({"sellmeier_b", "sellmeier_c"} - set(given)).pop()
            raise ConfigError(f"{where}.{missing}", f"is required with {given[0]}")
        if given:
            b, c = mat["sellmeier_b"], mat["sellmeier_c"]
        else:
            glass = DEFAULTS["glass"] if glass is None else glass
            if glass not in GLASSES:
                raise ConfigError(
                    f"{where}.glass",
                    f"unknown glass (one of {', '.join(GLASSES)}){suggest(glass, GLASSES)}",
                    glass,
                )
            b, c = GLASSES[glass]
        return {"sellmeier_b": np.asarray(b, np.float64), "sellmeier_c": np.asarray(c, np.float64)}
    return {key: np.asarray(float(get(key)), np.float64) for key in _MODEL_KEYS[model]}


def check_index(model: str, params: dict, where: str, wavelengths: np.ndarray) -> None:
    """Reject an index model that is not a finite `n > 0` over the wavelength grid."""
    wl = np.asarray(wavelengths, np.float64)
    wl = np.union1d(wl, np.linspace(wl.min(), wl.max(), 1 + int(np.ptp(wl))))
    x2 = (wl / 1000) ** 2
    if model == "sellmeier":  # a resonance inside the range: n goes through infinity
        for ci in np.asarray(params["sellmeier_c"]):
            if x2.min() <= ci <= x2.max():
                raise ConfigError(
                    f"{where}.index_model",
                    f"has a resonance at {1000 * np.sqrt(ci):g} nm, inside the wavelength range",
                )
    with np.errstate(all="ignore"):
        if model == "sellmeier":
            b, c = params["sellmeier_b"], params["sellmeier_c"]
            n2 = 1 + np.sum(b * x2[:, None] / (x2[:, None] - c), axis=1)
            n = np.sqrt(np.where(n2 > 0, n2, np.nan))
        else:
            n = np.asarray(index_of_refraction(model, params, wl))
    bad = ~(np.isfinite(n) & (n > 0))
    if bad.any():
        k = int(np.argmax(bad))
        raise ConfigError(
            f"{where}.index_model",
            f"gives no finite positive index at {wl[k]:g} nm (outside the model's range)",
            float(n[k]) if np.isfinite(n[k]) else str(n[k]),
        )


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def fresnel_reflectance(n1, n2, cos_i, cos_t):
    """Unpolarised Fresnel reflectance `(R_s + R_p) / 2` of a refracting interface.

    **Arguments:**

    - `n1`, `n2`: (...) indices on the incident and transmitted sides.
    - `cos_i`, `cos_t`: (...) cosines of the incident and refracted angles (>= 0).

    **Returns:**

    (...) reflectance in [0, 1]; 1 where both cosines are zero (grazing at the
    critical angle), finite in value and gradient everywhere.
    """
    a_s, b_s = n1 * cos_i, n2 * cos_t
    a_p, b_p = n2 * cos_i, n1 * cos_t
    ok_s, ok_p = (a_s + b_s) > 0, (a_p + b_p) > 0
    rs = jnp.where(ok_s, (a_s - b_s) / _where_safe(ok_s, a_s + b_s, 1), 1)
    rp = jnp.where(ok_p, (a_p - b_p) / _where_safe(ok_p, a_p + b_p, 1), 1)
    return 0.5 * (rs * rs + rp * rp)


def reflect(direction, normal):
    """Mirror `direction` about the plane with unit `normal` (either orientation)."""
    return direction - 2 * _dot(direction, normal)[..., None] * normal


class Interaction(NamedTuple):
    """What happens to rays meeting a dielectric's surface.

    - `direction`: (..., 3) the direction that goes on: refracted, or reflected at
      total internal reflection.
    - `reflected`: (..., 3) the mirror direction (the Fresnel-reflected branch).
    - `transmittance`: (...) the fraction of power that goes on along `direction`
      (`1 − R` when refracting, 1 at total internal reflection; 1 without Fresnel).
    - `reflectance`: (...) Fresnel `R` (1 at total internal reflection).
    - `tir`: (...) bool, total internal reflection.
    - `entering`: (...) bool, the ray enters the body (meets the outer side).
    - `n1`, `n2`: (...) indices on the incoming and the far side.
    - `normal`: (...,3) the surface normal flipped to face the incoming ray.
    """

    direction: object
    reflected: object
    transmittance: object
    reflectance: object
    tir: object
    entering: object
    n1: object
    n2: object
    normal: object


def interact(direction, normal, n_body, fresnel=True) -> Interaction:
    """Refract (vector Snell) or totally reflect rays at a dielectric's surface.

    Snell's law in vector form: with the unit normal `N` facing the incoming unit
    direction `d` (`cos θ1 = −d·N ≥ 0`) and `η = n1 / n2`,
    `t = η d + (η cos θ1 − cos θ2) N` with `cos θ2 = sqrt(1 − η² (1 − cos² θ1))`;
    where the root's argument is not positive, the ray is totally internally
    reflected, `r = d + 2 cos θ1 N`.

    **Arguments:**

    - `direction`: (..., 3) unit incoming directions.
    - `normal`: (..., 3) unit outward geometric normals of the body's surface.
    - `n_body`: (...) the body's index at each ray's wavelength (outside is air, 1).
    - `fresnel`: bool or (...) bool array: weight by the Fresnel transmittance.

    **Returns:**

    An `Interaction`.
    """
    dtype = direction.dtype
    cos = _dot(direction, normal)
    entering = cos < 0
    nf = jnp.where(entering[..., None], normal, -normal)
    cos_i = jnp.abs(cos)
    one = jnp.ones_like(n_body)
    n1 = jnp.where(entering, one, n_body)
    n2 = jnp.where(entering, n_body, one)
    eta = n1 / n2
    k = 1 - eta * eta * (1 - cos_i * cos_i)
    # At and past the critical angle (k <= eps^2 so that d sqrt(k)/dk stays finite).
    tiny = jnp.asarray(jnp.finfo(dtype).eps, dtype) ** 2
    ok = k > tiny
    cos_t = jnp.where(ok, jnp.sqrt(_where_safe(ok, k, 1)), 0)
    refracted = eta[..., None] * direction + (eta * cos_i - cos_t)[..., None] * nf
    mirrored = direction + 2 * cos_i[..., None] * nf
    r = jnp.where(ok, fresnel_reflectance(n1, n2, cos_i, cos_t), 1)
    use = jnp.asarray(fresnel)
    t = jnp.where(ok, jnp.where(use, 1 - r, 1), 1)
    r = jnp.where(use, r, jnp.where(ok, 0, 1))
    return Interaction(
        direction=jnp.where(ok[..., None], refracted, mirrored),
        reflected=mirrored,
        transmittance=t,
        reflectance=r,
        tir=~ok,
        entering=entering,
        n1=n1,
        n2=n2,
        normal=nf,
    )
