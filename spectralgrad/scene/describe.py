"""What `spectralgrad info` prints: a scene's structure as text.

A describer reads the static structure (and the validated config, for the
settings that sized the textures) and says, line by line, what the scene holds
and which passes run and why. The structures themselves carry no text.
"""

from __future__ import annotations

from spectralgrad.passes.beams import OpticsStructure
from spectralgrad.rays import accel
from spectralgrad.scene.checks import estimated_peak_bytes, gib, machine_memory_bytes
from spectralgrad.scene.load import texel_settings
from spectralgrad.scene.structure import Scene, Structure
from spectralgrad.spectra import observer

__all__ = ["describe", "passes"]


def _plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def passes(structure: Structure) -> list[tuple[str, bool, str]]:
    """Each pass with whether it runs and why (what `spectralgrad info` shows)."""
    s, lights = structure, structure.light_count
    return [
        (
            "lightmap: ambient + diffuse",
            True,
            f"{s.texel_count} texels, {_plural(lights, 'light')}",
        ),
        (
            "shadow rays",
            s.shadows and lights > 0,
            "render.shadows = false"
            if not s.shadows
            else ("no point or directional light" if lights == 0 else _shadow_line(s)),
        ),
        (
            "specular",
            s.any_specular and lights > 0,
            "no material has a specular term"
            if not s.any_specular
            else ("no light" if lights == 0 else _specular_line(s)),
        ),
        ("camera", True, _camera_line(s)),
        _beam_pass(s.optics, s.grid.bins),
        _fluorescence_pass(s),
    ]


def _shadow_line(s: Structure) -> str:
    line = f"{s.light_count} per texel"
    if s.pixel_shadows:
        return line + ", and per camera ray at shadow-edge pixels (render.pixel_shadows)"
    if s.pixel_shadows_requested and not s.pinhole_camera:
        return line + " (render.pixel_shadows: not with glass or cluster culling)"
    return line


def _specular_line(s: Structure) -> str:
    if not s.specular_split:
        return "per pixel"
    names = [m for m, h in zip(s.material_names, s.material_has_specular) if h]
    return f"per pixel, only in the tiles of rays that see {', '.join(names)}"


def _camera_line(s: Structure) -> str:
    size, n = f"{s.width}x{s.height}", s.supersampling**2
    if s.adaptive_supersampling:
        return f"{size}, 1 ray/pixel, {n} at geometric edges (adaptive supersampling)"
    return f"{size}, {n} ray{'' if n == 1 else 's'}/pixel"


def _beam_pass(o: OpticsStructure, bins: int) -> tuple[str, bool, str]:
    if not o.beam_pass:
        why = {
            (False, False): "no dielectric material and no beam source",
            (True, False): "no beam source",
            (False, True): "no dielectric material",
        }[(o.any_dielectric, bool(o.beam_names))]
        return ("beam pass (dispersion)", False, why)
    rays = sum(
        r * s * len(o.traced_bins(b, bins))
        for b, (r, s) in enumerate(zip(o.beam_rays, o.beam_samples))
    )
    return (
        "beam pass (dispersion)",
        True,
        f"{_plural(len(o.beam_names), 'beam')}, {rays} ray-wavelengths, "
        f"up to {max(o.beam_bounces)} dielectric surfaces",
    )


def _beam_bin_lines(o: OpticsStructure, bins: int) -> list[str]:
    """Per beam, how many bins it is traced in and why."""
    out = []
    for b, name in enumerate(o.beam_names):
        traced = len(o.traced_bins(b, bins))
        dark = o.beam_dark[b] if o.beam_dark else 0
        line = f"beam {name}: {traced} of {bins} bins"
        if traced < bins:
            line += f" ({bins - traced} dark, dropped)"
        elif dark:
            line += f" ({dark} dark, traced anyway)"
        out.append(line)
    return out


def _fluorescence_pass(s: Structure) -> tuple[str, bool, str]:
    kinds = dict(zip(s.material_names, s.material_fluorescence))
    if not s.fluorescent_materials:
        return ("fluorescence", False, "no fluorescent material")
    parts = []
    for label, kind in (("low rank, O(N)", "gaussian"), ("measured matrix", "dense")):
        names = [m for m in s.fluorescent_materials if kinds[m] == kind]
        if names:
            parts.append(f"{', '.join(names)} ({label})")
    return ("fluorescence", True, "; ".join(parts) + ", folded once per parameter change")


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
        density, cap = texel_settings(render, obj)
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


def _lights_line(s: Structure) -> str:
    if not s.light_count:
        return f"lights: {s.light_count}"
    kinds = ", ".join(f"{n}: {k}" for n, k in zip(s.light_names, s.light_kinds))
    return f"lights: {s.light_count} ({kinds})"


def _memory_line(s: Structure) -> str:
    peak = estimated_peak_bytes(s)
    line = f"estimated peak memory: {peak / 2**20:.0f} MiB"
    if peak > machine_memory_bytes():
        line += f" (more than this machine's {gib(machine_memory_bytes())}: render refuses it)"
    return line


def describe(scene: Scene) -> str:
    """The scene's structure as text (what `spectralgrad info` prints)."""
    s = scene.structure
    g = s.grid
    queries = (
        f"cluster culling ({accel.CLUSTER_SIZE} triangles per cluster)"
        if s.accelerate
        else "brute force"
    )
    lines = [
        f"triangles: {s.triangle_count} in {_plural(len(s.object_names), 'object')} "
        f"({', '.join(s.object_names)})",
        f"texels: {s.texel_count}",
        *_object_texel_lines(scene),
        f"wavelength bins: {g.bins} ({g.start:g}-{g.end:g} nm, {(g.end - g.start) / g.bins:g} nm"
        " each)" + (f"; {s.grid_note}" if s.grid_note else ""),
        _lights_line(s),
        f"materials: {len(s.material_names)} ({', '.join(s.material_names)})",
        f"image: {s.width}x{s.height}, supersampling {s.supersampling}, {s.dtype}",
        f"devices: {s.devices} (render.devices = {scene.config['render']['devices']})",
        _channels_line(scene),
        f"ray queries: {queries}",
        "passes:",
    ]
    for name, runs, why in passes(s):
        lines.append(f"  {'run ' if runs else 'skip'}  {name}: {why}")
        if runs and name.startswith("beam pass"):
            lines += [f"          {line}" for line in _beam_bin_lines(s.optics, g.bins)]
    lines.append(_memory_line(s))
    return "\n".join(lines)
