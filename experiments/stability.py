"""Numerical stress: NaN and Inf in images and gradients, float32 against float64.

    .venv/bin/python -m experiments.stability            # the full grid (minutes)
    .venv/bin/python -m experiments.stability --quick    # one case (smoke run)
    .venv/bin/python -m experiments.stability --only critical

Each case is a small scene at an edge of the renderer's numerics: rays at
grazing incidence, at the critical angle ± 1e-6 rad, parallel to a face, through
an edge and a vertex of the prism; degenerate (zero-area) triangles; whole
scenes scaled from 1e-3 to 1e4; indices from 1.0001 to 4; Gaussian spectra from
0.1 to 500 nm wide; a camera whose rays graze the floor. Each is rendered in
float32 and float64 and differentiated with respect to the parameters listed
for it. The table counts non-finite values in the image and in the gradient
(goal: zero) and gives the image's float32 error relative to float64 (goal:
under 1e-3). It writes `experiments/out/stability.json`.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import pathlib
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

OUT = pathlib.Path(__file__).resolve().parent / "out"

# The prism of configs/prism.toml in world space (apex angle 60, sides 2).
FACE_MID = np.array([4.5, 4.28868, 5.0])
FACE_NORMAL = np.array([-math.sqrt(3) / 2, 0.5, 0.0])  # outward, left face
APEX = np.array([5.0, 5.1547, 5.0])
VERTEX = np.array([4.0, 3.42265, 4.0])


def prism_scene(**over) -> dict:
    from spectralgrad.config.paths import set_by_path

    cfg = {
        "wavelengths": {"start": 380.0, "end": 720.0, "bins": 17},
        "render": {"width": 32, "height": 32, "texel_density": 3.0, "glass_bounces": 3},
        "camera": {"position": [1.6, 6.2, 9.6], "look_at": [7.2, 3.4, 4.6], "fov": 58.0},
        "ambient": {"spectrum": "D65", "intensity": 0.07},
        "lights": {"lamp": {"position": [3.0, 9.5, 7.0], "spectrum": "D65", "intensity": 4.0}},
        "materials": {
            "glass": {
                "type": "dielectric",
                "index_model": "linear",
                "base_index": 1.5168,
                "index_coefficient": 0.5,
            },
            "wall": {"diffuse": 0.8},
        },
        "objects": {
            "room": {"type": "room", "position": [5.0, 5.0, 5.0], "material": "wall"},
            "prism": {
                "type": "prism",
                "position": [5.0, 4.0, 5.0],
                "scale": 2.0,
                "material": "glass",
            },
        },
        "beams": {
            "sun": {
                "position": [1.197, 3.132, 5.0],
                "target": [4.5, 4.289, 5.0],
                "spectrum": "D65",
                "power": 160.0,
                "pattern": "fan",
                "rays": 16,
                "spread": 4.0,
                "spread_direction": [0.0, 0.0, 1.0],
                "bounces": 4,
                "wavelength_samples": 2,
                "splat_sigma": 1.0,
            }
        },
    }
    for key, value in over.items():
        cfg = set_by_path(cfg, key, value)
    return cfg


def aimed(direction, target, back=4.0) -> dict:
    """Beam keys for a beam along `direction` that passes through `target`."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    return {
        "beams.sun.position": list(np.asarray(target) - back * d),
        "beams.sun.target": list(np.asarray(target, float)),
    }


def incidence(theta) -> np.ndarray:
    """Direction onto the prism's left face at incidence angle theta (rad)."""
    inward = -FACE_NORMAL
    c, s = math.cos(theta), math.sin(theta)
    return np.array([c * inward[0] - s * inward[1], s * inward[0] + c * inward[1], 0.0])


def scaled(cfg: dict, s: float) -> dict:
    """The same scene with every length multiplied by s (irradiance kept)."""
    cfg = copy.deepcopy(cfg)
    cfg["camera"]["position"] = [x * s for x in cfg["camera"]["position"]]
    cfg["camera"]["look_at"] = [x * s for x in cfg["camera"]["look_at"]]
    for light in cfg["lights"].values():
        light["position"] = [x * s for x in light["position"]]
        light["intensity"] *= s * s
    for obj in cfg["objects"].values():
        obj["position"] = [x * s for x in obj["position"]]
        obj["scale"] = obj.get("scale", 10.0 if obj["type"] == "room" else 1.0) * s
    for beam in cfg["beams"].values():
        beam["position"] = [x * s for x in beam["position"]]
        beam["target"] = [x * s for x in beam["target"]]
        beam["power"] *= s * s
    cfg["render"]["texel_density"] /= s
    return cfg


def cases(tmp: pathlib.Path) -> list[tuple[str, dict, list[str]]]:
    index = ["materials.glass.index_coefficient", "materials.glass.base_index"]
    out = []
    n = 1.5168
    crit = math.asin(n * math.sin(math.radians(60) - math.asin(1 / n)))
    for label, theta in [
        ("critical - 1e-6 rad", crit - 1e-6),
        ("critical + 1e-6 rad", crit + 1e-6),
    ]:
        over = {"materials.glass.index_coefficient": 0.0, **aimed(incidence(theta), FACE_MID)}
        over["beams.sun.spread"] = 1e-3
        out.append((label, prism_scene(**over), index))
    out.append(
        (
            "grazing (89.99 deg)",
            prism_scene(**aimed(incidence(math.radians(89.99)), FACE_MID)),
            index,
        )
    )
    along = np.array([0.5, math.sqrt(3) / 2, 0.0])
    out.append(("parallel to a face", prism_scene(**aimed(along, FACE_MID)), index))
    out.append(
        ("through the apex edge", prism_scene(**aimed(APEX - [1.197, 3.132, 5.0], APEX)), index)
    )
    out.append(
        ("through a vertex", prism_scene(**aimed(VERTEX - [1.197, 3.132, 4.0], VERTEX)), index)
    )
    for nb in (1.0001, 4.0):
        cfg = prism_scene(
            **{
                "materials.glass.base_index": nb,
                "materials.glass.index_coefficient": 0.0005 if nb < 1.1 else 0.5,
            }
        )
        out.append((f"index {nb:g}", cfg, index))
    for s in (1e-3, 1e4):
        out.append(
            (f"scene scale {s:g}", scaled(prism_scene(), s), index + ["lights.lamp.position"])
        )
    for w in (0.1, 500.0):
        cfg = prism_scene(
            **{
                "lights.lamp.spectrum": {
                    "type": "gaussian",
                    "center": 550.0,
                    "width": w,
                    "peak": 1.0,
                },
                "ambient.intensity": 0.0,
            }
        )
        out.append(
            (
                f"gaussian width {w:g} nm",
                cfg,
                ["lights.lamp.spectrum.center", "lights.lamp.spectrum.width"],
            )
        )
    import trimesh

    mesh = trimesh.Trimesh(
        vertices=[[4, 0.5, 4], [6, 0.5, 4], [5, 2.5, 5], [5, 0.5, 6], [5, 2.5, 5]],
        faces=[[0, 1, 2], [1, 3, 2], [3, 0, 2], [0, 2, 4]],  # the last has zero area
        process=False,
    )
    mesh.export(tmp / "degenerate.ply")
    cfg = prism_scene()
    cfg["materials"]["grey"] = {"diffuse": 0.5, "specular": 0.3}
    cfg["objects"]["tent"] = {
        "type": "mesh",
        "file": str(tmp / "degenerate.ply"),
        "material": "grey",
        "smooth": True,
    }
    out.append(("degenerate triangles", cfg, ["lights.lamp.position", "objects.tent.position"]))
    cfg = prism_scene(**{"camera.position": [0.0, 0.0, 5.0], "camera.look_at": [10.0, 0.0, 5.0]})
    out.append(("camera rays graze the floor", cfg, ["camera.fov", "lights.lamp.position"]))
    return out


def run_case(cfg: dict, paths: list[str]):
    import spectralgrad as sg

    results = {}
    for precision in ("float32", "float64"):
        c = copy.deepcopy(cfg)
        c["render"]["precision"] = precision
        scene = sg.load_scene(c)
        render = sg.make_renderer(scene)
        weights = jnp.linspace(0.5, 1.5, 3, dtype=scene.params["camera"]["fov"].dtype)

        def loss(params, render=render, weights=weights):
            return jnp.mean(render(params) * weights)

        image = np.asarray(render(scene.params), np.float64)
        grads = jax.grad(loss)(scene.params)
        g = np.concatenate(
            [np.ravel(np.asarray(sg.get_by_path(grads, p), np.float64)) for p in paths]
        )
        results[precision] = (image, g)
    (i32, g32), (i64, g64) = results["float32"], results["float64"]
    norm = np.linalg.norm(i64)
    return {
        "image_nonfinite": int((~np.isfinite(i32)).sum() + (~np.isfinite(i64)).sum()),
        "grad_nonfinite": int((~np.isfinite(g32)).sum() + (~np.isfinite(g64)).sum()),
        "f32_rel_error": float(np.linalg.norm(i32 - i64) / norm) if norm > 0 else 0.0,
        "image_mean": float(i64.mean()),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="one case only (the critical angle)")
    p.add_argument("--only", help="run the cases whose label contains this text")
    p.add_argument("--out", type=pathlib.Path, default=OUT)
    args = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        todo = cases(pathlib.Path(tmp))
        if args.only:
            todo = [c for c in todo if args.only in c[0]]
        if args.quick:
            todo = todo[:1]
        print(f"{'case':<30} {'NaN/Inf image':>13} {'NaN/Inf grad':>12} {'f32 rel err':>12}")
        for label, cfg, paths in todo:
            r = run_case(cfg, paths)
            r["case"] = label
            rows.append(r)
            print(
                f"{label:<30} {r['image_nonfinite']:>13} {r['grad_nonfinite']:>12} "
                f"{r['f32_rel_error']:>12.2e}",
                flush=True,
            )
    bad = sum(r["image_nonfinite"] + r["grad_nonfinite"] for r in rows)
    worst = max(r["f32_rel_error"] for r in rows)
    over = sum(r["f32_rel_error"] >= 1e-3 for r in rows)
    print(
        f"total: {len(rows)} cases, {bad} non-finite values, worst float32 error {worst:.2e}, "
        f"{over} cases at or above 1e-3"
    )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "stability.json").write_text(json.dumps(rows, indent=2))
    return rows


if __name__ == "__main__":
    main()
