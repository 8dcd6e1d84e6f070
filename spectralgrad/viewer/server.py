"""The viewer's server: viser, one `Tab` (panel, camera, worker) per browser tab.

Threads: viser's callbacks only read the browser's state and post it into the
tab's `LatestSlot`; the tab's `Worker` thread is the only one that calls JAX for
it. The passes are compiled before the URL is printed (`Viewer.warm_up`): the
lightmap pass and the camera pass at both frame sizes (`camera.frame_sizes`),
so neither dragging nor a slider compiles anything.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import threading
import time
from typing import Any

import numpy as np

from spectralgrad.config.paths import replace
from spectralgrad.errors import ConfigError
from spectralgrad.optics import dielectric
from spectralgrad.passes.compose import light_scene, render_camera
from spectralgrad.scene.load import uses_sparse_camera
from spectralgrad.scene.structure import Scene
from spectralgrad.spectra import observer

from . import camera as vcam
from . import panel
from .worker import LatestSlot, Worker

__all__ = ["Viewer", "view", "sized_scene", "config_with_params", "to_toml"]

JPEG_MOVING = 75
JPEG_STILL = 95


def sized_scene(scene: Scene, width: int, height: int, supersampling: int) -> Scene:
    """The scene rendered at another image size (same data and params; another compile)."""
    s = scene.structure
    structure = dataclasses.replace(
        s,
        width=width,
        height=height,
        supersampling=supersampling,
        sparse_camera=uses_sparse_camera(s.pinhole_camera, width, height),
    )
    return scene.with_structure(structure)


def _camera_snapshot(cam) -> vcam.BrowserCamera:
    return vcam.BrowserCamera(
        tuple(float(x) for x in cam.position),
        tuple(float(x) for x in cam.wxyz),
        tuple(float(x) for x in cam.look_at),
        float(cam.fov),
        float(cam.aspect),
    )


def room_boxes(scene: Scene) -> list[vcam.Box]:
    """The `room` objects whose inside the config's camera is in: the viewer
    keeps the eye inside them (`camera.keep_inside`)."""
    from spectralgrad.geometry.transforms import rotation_matrix

    eye = np.asarray(scene.params["camera"]["position"], np.float64)
    boxes = []
    for name, obj in scene.config["objects"].items():
        if obj["type"] != "room":
            continue
        p = {k: np.asarray(v, np.float64) for k, v in scene.params["objects"][name].items()}
        box = vcam.Box(
            p["position"],
            np.broadcast_to(p["scale"], (3,)).astype(np.float64),
            np.asarray(rotation_matrix(p["rotation"]), np.float64),
        )
        if box.contains(eye):
            boxes.append(box)
    return boxes


def initial_camera(scene: Scene, aspect: float) -> vcam.BrowserCamera:
    """The browser camera of the config's camera (vertical fov kept)."""
    c = {k: np.asarray(v, np.float64) for k, v in scene.params["camera"].items()}
    wxyz, eye = vcam.browser_camera(c["position"], c["look_at"], c["up"])
    return vcam.BrowserCamera(
        tuple(eye), tuple(wxyz), tuple(c["look_at"]), math.radians(float(c["fov"])), aspect
    )


class Frame:
    """The last frame a tab sent: what `save` writes and tests compare."""

    def __init__(self, image, linear, params, crop, kind, camera):
        self.image = image  # (h, w, 3) uint8, what the browser got
        self.linear = linear  # (h, w, 3) float32 linear sRGB, the same pixels
        self.params = params  # the parameter pytree rendered (camera included)
        self.crop = crop
        self.kind = kind  # "moving" or "still"
        self.camera = camera  # the BrowserCamera it was rendered for


# How long a tab drops the browser's camera reports after the server set its
# camera, waiting for the report of that camera (a round trip to the browser).
GIVEN_WAIT_S = 2.0


class Tab:
    """One browser tab: its parameters, lit textures, panel and worker."""

    def __init__(self, viewer: Viewer, client=None):
        self.viewer = viewer
        self.client = client
        self.slot = LatestSlot()
        self.overrides: dict[str, np.ndarray] = {}
        self.lit = None
        self.lit_key = None
        self.last: Frame | None = None
        self.frame_ms = math.nan
        self.relight_ms = math.nan
        self.relights = 0
        self.camera_frames = 0
        self.sent: list[tuple[float, str, tuple[int, int]]] = []  # (time, kind, size)
        # (wall-clock start, wall-clock end after the send was queued, kind, relit)
        self.timings: list[tuple[float, float, str, bool]] = []
        self.saved: list[pathlib.Path] = []
        self.error = ""
        self.handles: dict[tuple[str, int | None], Any] = {}
        self.status = None
        # The camera the server last gave the browser, until the browser
        # reports it (`camera_update`), with the time it waits for that.
        self._given: tuple[np.ndarray, float] | None = None
        self.worker = Worker(self.slot, self.frame, on_error=self._error, command=self.command)

    # ---- called from viser's threads: no JAX here
    def set_value(self, path: str, index: int | None, value: float) -> None:
        base = self.overrides.get(path)
        if base is None:
            base = np.array(self.viewer.initial[path], np.float64)
        base = np.array(base, np.float64)
        if index is None:
            base = np.asarray(value, np.float64)
        else:
            base.reshape(-1)[index] = value
        self.overrides[path] = base
        self.slot.post(params=dict(self.overrides))

    def give_camera(self, cam: vcam.BrowserCamera) -> None:
        """Set the browser's camera to `cam` (a new tab's first view, a reset)
        and render it; the browser's reports are dropped until it reports
        `cam` back (`camera_update`)."""
        self._given = (np.asarray(cam.position, np.float64), time.monotonic() + GIVEN_WAIT_S)
        if self.client is not None:
            camera = self.client.camera
            with self.client.atomic():
                camera.position = cam.position
                camera.look_at = cam.look_at
                camera.fov = cam.fov
        self.set_camera(cam, still=True)

    def camera_update(self, cam: vcam.BrowserCamera) -> None:
        """The browser's camera moved. Reports sent before the browser took the
        camera the server gave it (viser's default pose of a new tab, the
        dragged pose before a reset) are stale and dropped, and so is the
        report of the given camera itself (already rendered): without that, a
        new tab renders viser's default view between two of the config's."""
        if self._given is not None:
            position, until = self._given
            if np.allclose(cam.position, position, rtol=0, atol=1e-4 * (1 + np.abs(position))):
                self._given = None
                return
            if time.monotonic() < until:
                return
            self._given = None
        self.set_camera(cam)

    def set_camera(self, cam: vcam.BrowserCamera, still: bool = False) -> None:
        kept = vcam.keep_inside(cam, self.viewer.rooms, self.viewer.up)
        if kept is not cam and self.client is not None:
            # The browser's camera goes where the frame is rendered from, so
            # that its next move starts there.
            self.client.camera.position = kept.position
        self.slot.post(camera=kept, still=still)

    # ---- the worker's thread
    def params_of(self, overrides: dict) -> dict:
        params = self.viewer.scene.params
        for path, value in overrides.items():
            params = replace(params, path, value)
        return params

    def _check(self, params) -> None:
        s = self.viewer.scene.structure
        for name, model in zip(s.material_names, s.optics.index_models):
            if model is not None:
                entry = {
                    k: np.asarray(v)
                    for k, v in params["materials"][name].items()
                    if not isinstance(v, dict)
                }
                dielectric.check_index(model, entry, f"materials.{name}", s.grid.edges)

    def frame(self, state: dict, still: bool) -> None:
        t0, wall0 = time.perf_counter(), time.time()
        relit = False
        overrides = state.get("params", {})
        key = tuple(sorted((p, np.asarray(v).tobytes()) for p, v in overrides.items()))
        params = self.params_of(overrides)
        if self.lit is None or key != self.lit_key:
            self._check(params)
            lit = light_scene(self.viewer.scene, params)
            lit.xyz.block_until_ready()
            self.lit, self.lit_key = lit, key
            self.relights += 1
            relit = True
            self.relight_ms = (time.perf_counter() - t0) * 1000
            self.viewer.update_plots(self, params)
        kind = "still" if still else "moving"
        sized = self.viewer.scenes[kind]
        w, h = sized.structure.width, sized.structure.height
        cam = state["camera"]
        scam, crop = vcam.scene_camera(cam, w, h)
        for k in ("position", "look_at", "up", "fov"):
            params = replace(params, f"camera.{k}", scam[k])
        full = render_camera(sized, params, self.lit)
        rows, cols = slice(crop.y0, crop.y0 + crop.height), slice(crop.x0, crop.x0 + crop.width)
        # Encoded at the render's size (compiled at warm-up), then cropped: a crop's
        # shape changes with the window's, and an eager op on a new shape compiles.
        image = observer.to_uint8(full)[rows, cols]
        linear = np.asarray(full)[rows, cols]
        self.camera_frames += 1
        if self.client is not None:
            quality = JPEG_STILL if still else JPEG_MOVING
            self.client.scene.set_background_image(image, format="jpeg", jpeg_quality=quality)
        self.last = Frame(image, linear, params, crop, kind, cam)
        self.frame_ms = (time.perf_counter() - t0) * 1000
        self.sent.append((time.perf_counter(), kind, (crop.width, crop.height)))
        self.timings.append((wall0, time.time(), kind, relit))
        self.error = ""
        self.show_status()

    def command(self, name: str, value) -> None:
        if name == "do_save":
            self.save(value)

    def save(self, directory=None) -> tuple[pathlib.Path, pathlib.Path]:
        """Render the still frame now and write it (PNG) and its parameters (TOML)."""
        if self.worker.state.get("camera") is None:
            raise ConfigError("view", "no frame to save yet")
        self.frame(self.worker.state, True)
        directory = pathlib.Path(directory or self.viewer.out_dir)
        directory.mkdir(parents=True, exist_ok=True)
        stem = directory / time.strftime("view-%Y%m%d-%H%M%S")
        n = 0
        while stem.with_suffix(".toml").exists() or stem.with_suffix(".png").exists():
            n += 1
            stem = directory / (time.strftime("view-%Y%m%d-%H%M%S") + f"-{n}")
        from PIL import Image

        from spectralgrad.io.images import atomic_write

        png, toml = stem.with_suffix(".png"), stem.with_suffix(".toml")
        with atomic_write(png) as tmp:
            Image.fromarray(self.last.image, "RGB").save(tmp, format="PNG")
        crop = self.last.crop
        head = (
            "# Saved by `spectralgrad view`: `spectralgrad render` of this config gives the\n"
            f"# viewer's frame as its centre {crop.width} x {crop.height} pixels (offset "
            f"x = {crop.x0}, y = {crop.y0}).\n"
        )
        text = head + to_toml(config_with_params(self.viewer.scene, self.last.params))
        with atomic_write(toml) as tmp:
            tmp.write_text(text, encoding="utf-8")
        self.saved += [png, toml]
        self.show_status(f"saved {png} and {toml}")
        return png, toml

    def _error(self, e: BaseException) -> None:
        self.error = str(e) if isinstance(e, ConfigError) else f"{type(e).__name__}: {e}"
        self.show_status()

    def show_status(self, note: str = "") -> None:
        if self.status is None:
            return
        lines = [
            f"frame: {self.frame_ms:.0f} ms · relight: {self.relight_ms:.0f} ms",
        ]
        if self.error:
            lines.append(f"**error:** {self.error}")
        if note:
            lines.append(note)
        self.status.content = "  \n".join(lines)


class Viewer:
    """A scene served to browsers (see `view`).

    **Arguments:**

    - `scene`: the `Scene`.
    - `out_dir`: where the save buttons write.
    """

    def __init__(self, scene: Scene, out_dir="out/view"):
        self.scene = scene
        self.out_dir = pathlib.Path(out_dir)
        s = scene.structure
        self.sizes = vcam.frame_sizes(s.width, s.height, s.supersampling)
        self.scenes = {
            kind: (
                scene if size == (s.width, s.height, s.supersampling) else sized_scene(scene, *size)
            )
            for kind, size in self.sizes.items()
        }
        self.controls = panel.controls(scene)
        self.initial = {
            c.path: np.asarray(_get(scene.params, c.path), np.float64) for c in self.controls
        }
        # Computed here, from the arrays: viser's threads never call JAX.
        self.curves = _curves(scene, scene.params)
        self.first_camera = initial_camera(scene, s.width / s.height)
        self.up = tuple(float(x) for x in np.asarray(scene.params["camera"]["up"]))
        self.rooms = room_boxes(scene)
        self.tabs: dict[int, Tab] = {}
        self.server = None
        self._lock = threading.Lock()

    def warm_up(self) -> float:
        """Compile every pass the viewer runs (before any client connects); seconds taken."""
        t0 = time.perf_counter()
        lit = light_scene(self.scene, self.scene.params)
        for sized in self.scenes.values():
            observer.to_uint8(render_camera(sized, self.scene.params, lit))
        return time.perf_counter() - t0

    # ---------------------------------------------------------------- server
    def start(self, host: str = "127.0.0.1", port: int = 8080):
        """Start viser on `host:port` (the next free port if taken); returns the port."""
        import viser

        self.server = _start_viser(viser, host, port)
        self.server.gui.configure_theme(control_width="large")
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        return self.server.get_port()

    def stop(self) -> None:
        for tab in list(self.tabs.values()):
            tab.worker.stop()
        if self.server is not None:
            import contextlib
            import io

            with contextlib.redirect_stdout(io.StringIO()):  # viser's "Server stopped"
                self.server.stop()

    def _connect(self, client) -> None:
        tab = Tab(self, client)
        with self._lock:
            self.tabs[client.client_id] = tab
        self._build_panel(tab)
        tab.worker.start()
        cam = client.camera
        cam.up_direction = self.up
        cam.on_update(lambda c: tab.camera_update(_camera_snapshot(c)))
        tab.give_camera(self.first_camera._replace(aspect=float(cam.aspect)))

    def _disconnect(self, client) -> None:
        with self._lock:
            tab = self.tabs.pop(client.client_id, None)
        if tab is not None:
            tab.worker.stop()

    def _build_panel(self, tab: Tab) -> None:
        gui = tab.client.gui
        tab.status = gui.add_markdown("warming up…")
        save_png = gui.add_button("Save image and config")
        reset = gui.add_button("Reset to the config")
        save_png.on_click(lambda _: tab.slot.post(do_save=None))
        reset.on_click(lambda _: self._reset(tab))
        self.plots = {}
        folders: dict[str, Any] = {}
        for c in self.controls:
            if c.group not in folders:
                folders[c.group] = gui.add_folder(c.group, expand_by_default=False)
                if c.group.startswith("materials.") and _is_sellmeier(self.scene, c.group):
                    with folders[c.group]:
                        self._glass_dropdown(tab, c.group)
            with folders[c.group]:
                h = gui.add_slider(c.label, c.low, c.high, c.step, c.value)
            h.on_update(lambda e, c=c: tab.set_value(c.path, c.index, float(e.target.value)))
            tab.handles[(c.path, c.index)] = h
        self._add_plots(tab)

    def _glass_dropdown(self, tab: Tab, group: str) -> None:
        gui = tab.client.gui
        glass = self.scene.config["materials"][group.split(".")[1]].get("glass") or "N-BK7"
        d = gui.add_dropdown("glass", panel.GLASS_CHOICES, initial_value=glass)

        def pick(_):
            b, c = dielectric.GLASSES[d.value]
            for path, values in ((f"{group}.sellmeier_b", b), (f"{group}.sellmeier_c", c)):
                for i, v in enumerate(values):
                    h = tab.handles.get((path, i))
                    if h is not None:
                        h.value = float(v)  # fires set_value

        d.on_update(pick)

    def _reset(self, tab: Tab) -> None:
        for c in self.controls:
            tab.handles[(c.path, c.index)].value = c.value
        tab.overrides.clear()
        tab.slot.post(params={})
        tab.give_camera(self.first_camera._replace(aspect=float(tab.client.camera.aspect)))

    # ----------------------------------------------------------------- plots
    def _add_plots(self, tab: Tab) -> None:
        tab.plots = {}
        gui = tab.client.gui
        folder = gui.add_folder("plots", expand_by_default=False)
        grid = self.scene.structure.grid
        x = _centres(grid)
        with folder:
            for where, y in self.curves.items():
                tab.plots[where] = gui.add_uplot(
                    data=(x, y),
                    series=({"label": "nm"}, {"label": where, "stroke": "#e8590c", "width": 2}),
                    title=where,
                    aspect=2.0,
                )

    def update_plots(self, tab: Tab, params) -> None:
        plots = getattr(tab, "plots", None)
        if not plots:
            return
        grid = self.scene.structure.grid
        x = np.asarray(_centres(grid), np.float64)
        for where, y in _curves(self.scene, params).items():
            if where in plots:
                plots[where].data = (x, y)


def _centres(grid) -> np.ndarray:
    e = np.asarray(grid.edges, np.float64)
    return (e[1:] + e[:-1]) / 2


def _curves(scene: Scene, params) -> dict[str, np.ndarray]:
    """The plotted curves: light and beam spectra, n(λ) of glasses, fluorescence bands."""
    from spectralgrad.spectra.spectrum import evaluate_spectrum

    s = scene.structure
    edges = np.asarray(s.grid.edges, np.float64)
    x = _centres(s.grid)
    out = {}
    for where, spec in s.spectra:
        if where.startswith(("lights.", "beams.")):
            leaves = get = _get(params, where)
            get = {k: np.asarray(v, np.float64) for k, v in leaves.items()}
            out[where] = np.asarray(evaluate_spectrum(spec, get, edges), np.float64)
    for name, model in zip(s.material_names, s.optics.index_models):
        if model is not None:
            entry = {
                k: np.asarray(v, np.float64)
                for k, v in params["materials"][name].items()
                if not isinstance(v, dict)
            }
            n = dielectric.index_of_refraction(model, entry, x)
            out[f"materials.{name} n(λ)"] = np.asarray(n, np.float64)
    for name in s.fluorescent_materials:
        f = params["materials"][name].get("fluorescence")
        if f is None:
            continue
        f = {k: float(np.asarray(v)) for k, v in f.items()}
        ex = f["absorption"] * np.exp(
            -0.5 * ((x - f["excitation_center"]) / f["excitation_width"]) ** 2
        )
        out[f"materials.{name} excitation"] = ex
        em = np.exp(-0.5 * ((x - f["emission_center"]) / f["emission_width"]) ** 2)
        out[f"materials.{name} emission"] = f["yield"] * em / max(em.max(), 1e-30)
    return out


def _get(tree, path):
    for k in path.split("."):
        tree = tree[k]
    return tree


def _is_sellmeier(scene: Scene, group: str) -> bool:
    s = scene.structure
    name = group.split(".")[1]
    if name not in s.material_names:
        return False
    return s.optics.index_models[s.material_names.index(name)] == "sellmeier"


def _start_viser(viser, host: str, port: int):
    """A ViserServer on the first free port from `port` (port 0: any free one)."""
    import socket

    for candidate in [port] if port == 0 else range(port, port + 20):
        if candidate:
            with socket.socket() as s:
                try:
                    s.bind((host, candidate))
                except OSError:
                    continue
        import contextlib
        import io

        with contextlib.redirect_stdout(io.StringIO()):  # viser's banner: the URL is ours
            return viser.ViserServer(host=host, port=candidate, verbose=False)
    raise ConfigError("--port", f"ports {port} to {port + 19} are all in use", port)


# ------------------------------------------------------------------ saving


def config_with_params(scene: Scene, params) -> dict:
    """The scene's config with every panel and camera parameter set to `params`' values.

    Relative file paths become absolute, so the config may be saved anywhere.
    """
    import copy

    cfg = copy.deepcopy(scene.config)
    paths = [c.path for c in panel.controls(scene)] + [
        f"camera.{k}" for k in ("position", "look_at", "up", "fov", "exposure")
    ]
    for path in dict.fromkeys(paths):
        value = np.asarray(_get(params, path))
        _set_config(cfg, path, value)
    for obj in cfg["objects"].values():
        if obj.get("file"):
            obj["file"] = str((scene.base_dir / obj["file"]).resolve())
    for mat in cfg["materials"].values():
        f = mat.get("fluorescence")
        if isinstance(f, dict) and f.get("file"):
            f["file"] = str((scene.base_dir / f["file"]).resolve())
    return cfg


def _plain(value: np.ndarray):
    v = value.astype(np.float64)
    return float(v) if v.ndim == 0 else [float(x) for x in v.reshape(-1)]


def _set_config(cfg: dict, path: str, value: np.ndarray) -> None:
    parts = path.split(".")
    node = cfg
    for key in parts[:-2]:
        node = node[key]
    parent, leaf = parts[-2], parts[-1]
    if parts[-2] in ("sellmeier_b", "sellmeier_c"):  # never: they are leaves
        pass
    if leaf in ("sellmeier_b", "sellmeier_c"):
        node[parent].pop("glass", None)
    target = node[parent]
    if not isinstance(target, dict):  # a constant spectrum: the number itself
        node[parent] = _plain(value)
        return
    if leaf == "value" and set(target) <= {"type", "value"}:
        target["value"] = _plain(value)
        return
    target[leaf] = _plain(value)


def to_toml(cfg: dict) -> str:
    """A validated config as TOML (None values left out)."""
    lines: list[str] = []
    top = {k: v for k, v in cfg.items() if not isinstance(v, dict) and v is not None}
    for k, v in top.items():
        lines.append(f"{_key(k)} = {_value(v)}")

    def table(prefix: str, node: dict):
        scalars = {k: v for k, v in node.items() if v is not None and not _is_table(v)}
        subs = {k: v for k, v in node.items() if _is_table(v)}
        lines.append("")
        lines.append(f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{_key(k)} = {_value(v)}")
        for k, v in subs.items():
            table(f"{prefix}.{_key(k)}", v)

    for section, node in cfg.items():
        if isinstance(node, dict):
            if section in ("lights", "materials", "objects", "beams"):
                for name, item in node.items():
                    table(f"{section}.{_key(name)}", item)
            else:
                table(_key(section), node)
    return "\n".join(lines).lstrip("\n") + "\n"


def _is_table(v) -> bool:
    # Sub-tables written as [a.b.c]: fluorescence only; spectra stay inline.
    return (
        isinstance(v, dict)
        and "excitation_center" in v
        or (isinstance(v, dict) and set(v) == {"file"})
    )


def _key(k: str) -> str:
    import re

    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else '"' + k.replace('"', '\\"') + '"'


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v) or math.isinf(v):
            raise ConfigError("view", "cannot save a non-finite value", v)
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return (
            "{ "
            + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items() if x is not None)
            + " }"
        )
    if isinstance(v, np.generic):
        return _value(v.item())
    raise TypeError(type(v))


# ------------------------------------------------------------------ entry point


def view(
    scene: Scene,
    host: str = "127.0.0.1",
    port: int = 8080,
    out_dir="out/view",
    block: bool = True,
    log=print,
) -> Viewer:
    """Serve a scene to a browser: orbit, zoom and a panel of its parameters.

    Compiles the passes first (a minute for a big scene), then starts viser on
    `host:port` (the next free port if that one is taken) and prints the URL.
    `host="0.0.0.0"` serves every network the machine is on: the caller's choice.

    **Arguments:**

    - `scene`: a `Scene` from `load_scene`.
    - `host`, `port`: where to listen.
    - `out_dir`: where the save button writes its PNG and TOML.
    - `block`: serve until interrupted (Ctrl-C); False returns the running viewer.
    - `log`: where the progress lines go.

    **Returns:**

    The `Viewer` (call `stop()` on it when `block` is False).
    """
    viewer = Viewer(scene, out_dir)
    log("spectralgrad: warming up (compiling the passes)…")
    seconds = viewer.warm_up()
    used = viewer.start(host, port)
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
    note = "" if used == port or port == 0 else f" (port {port} is in use)"
    log(f"spectralgrad: compiled in {seconds:.1f} s; viewer at http://{shown}:{used}{note}")
    if not block:
        return viewer
    try:
        while True:
            time.sleep(3600)
    finally:
        viewer.stop()
