"""A scene config checked against the schema table, with its defaults filled in.

`validate` checks every table and key with `schema.py`'s fields, then the
relations between keys that no single field can check (a material that an
object names exists, the camera's up is not along its view, ...). Each problem
raises one `ConfigError` naming the dotted key.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from spectralgrad.config import schema
from spectralgrad.errors import ConfigError, suggest

__all__ = ["validate"]


def validate(config: dict) -> dict:
    """The validated config: every key checked, every default filled in."""
    out = _check_tables(config)
    _check_relations(out)
    return out


def _check_tables(config: dict) -> dict[str, Any]:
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
    return out


def _check_relations(out: dict[str, Any]) -> None:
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
    _check_camera(out["camera"])
    for lname, light in out["lights"].items():
        if light["type"] == "directional" and np.linalg.norm(light["direction"]) == 0:
            raise ConfigError(f"lights.{lname}.direction", "must not be zero", light["direction"])
    for bname, beam in out["beams"].items():
        _check_beam(bname, beam)


def _check_camera(cam: dict) -> None:
    view = np.subtract(cam["look_at"], cam["position"])
    if np.linalg.norm(view) == 0:
        raise ConfigError("camera.look_at", "must differ from camera.position", cam["look_at"])
    if np.linalg.norm(np.cross(view, cam["up"])) <= 1e-9 * np.linalg.norm(view) * max(
        np.linalg.norm(cam["up"]), 1e-300
    ):
        raise ConfigError("camera.up", "must not be parallel to the view direction", cam["up"])


def _check_beam(bname: str, beam: dict) -> None:
    axis = np.subtract(beam["target"], beam["position"])
    if np.linalg.norm(axis) == 0:
        raise ConfigError(f"beams.{bname}.target", "must differ from the position", axis.tolist())
    if beam["pattern"] == "fan" and np.linalg.norm(np.cross(axis, beam["spread_direction"])) <= (
        1e-9 * np.linalg.norm(axis) * np.linalg.norm(beam["spread_direction"])
    ):
        raise ConfigError(
            f"beams.{bname}.spread_direction",
            "must not be parallel to the beam's axis (target - position)",
            beam["spread_direction"],
        )
