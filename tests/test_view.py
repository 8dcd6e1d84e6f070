"""The browser viewer without a browser: camera conversion, panel, scheduler, server."""

import math
import socket
import threading
import time

import jax
import numpy as np
import pytest

import spectralgrad as sg
from spectralgrad.config import schema
from spectralgrad.passes.camera import assemble_image, generate_rays
from spectralgrad.viewer import camera as vcam
from spectralgrad.viewer import panel
from spectralgrad.viewer.worker import LatestSlot, Worker

# ----------------------------------------------------------------- camera


def _three_js_pixels(cam, points, w, h):
    """three.js's projection (OpenGL axes: -z looks, +y up), written independently:
    view matrix from the camera's world pose, perspective matrix from the vertical
    fov and the aspect, then NDC -> pixels of an image stretched over the canvas."""
    r_cv = vcam.rotation_matrix(cam.wxyz)
    r_gl = r_cv @ np.diag([1.0, -1.0, -1.0])  # OpenCV camera axes -> OpenGL camera axes
    world_to_cam = np.eye(4)
    world_to_cam[:3, :3] = r_gl.T
    world_to_cam[:3, 3] = -r_gl.T @ np.asarray(cam.position)
    f = 1 / math.tan(cam.fov / 2)
    near, far = 0.01, 100.0
    proj = np.array(
        [
            [f / cam.aspect, 0, 0, 0],
            [0, f, 0, 0],
            [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
            [0, 0, -1, 0],
        ]
    )
    hom = np.c_[points, np.ones(len(points))] @ (proj @ world_to_cam).T
    ndc = hom[:, :2] / hom[:, 3:4]
    return np.stack([(ndc[:, 0] + 1) / 2 * w, (1 - ndc[:, 1]) / 2 * h], axis=-1)


POSES = [
    ([1.6, 6.2, 9.6], [7.2, 3.4, 4.6], [0.0, 1.0, 0.0], 58.0),
    ([0.0, 7.0, 5.2], [0.0, 0.0, 0.2], [0.0, 1.0, 0.0], 42.0),
    ([3.0, -2.0, 1.0], [-1.0, 0.5, 4.0], [0.3, 0.2, 1.0], 75.0),
]
ASPECTS = [16 / 9, 4 / 3, 1.0, 0.6, 2.37]


@pytest.mark.parametrize("pose", POSES)
@pytest.mark.parametrize("aspect", ASPECTS)
def test_rendered_rays_land_where_the_browser_projects(pose, aspect):
    """The camera pass's pixel-centre rays, through the scene camera made from the
    browser's, hit the canvas where three.js's projection puts those points (0.5 px)."""
    w, h = 64, 48
    position, look_at, up, fov = pose
    wxyz, eye = vcam.browser_camera(position, look_at, up)
    cam = vcam.BrowserCamera(tuple(eye), tuple(wxyz), tuple(look_at), math.radians(fov), aspect)
    scam, crop = vcam.scene_camera(cam, w, h)
    params = {k: np.asarray(v, np.float64) for k, v in scam.items()}
    origins, dirs = generate_rays(w, h, 1, params)
    dirs = np.asarray(assemble_image(dirs, w, h, 1))  # (h, w, 3), pixel centres
    ys, xs = np.mgrid[0:h, 0:w]
    inside = (
        (xs >= crop.x0)
        & (xs < crop.x0 + crop.width)
        & (ys >= crop.y0)
        & (ys < crop.y0 + crop.height)
    )
    points = np.asarray(eye) + 3.7 * dirs[inside]
    expected = np.stack([xs[inside] + 0.5 - crop.x0, ys[inside] + 0.5 - crop.y0], axis=-1)
    got = _three_js_pixels(cam, points, crop.width, crop.height)
    assert np.max(np.abs(got - expected)) < 0.5
    # and the module's own browser model agrees with three.js's matrices
    mine = vcam.browser_pixels(cam, points, crop.width, crop.height)
    np.testing.assert_allclose(mine, got, atol=1e-9)


def test_crop_keeps_the_centre_and_the_aspect():
    for w, h in [(640, 480), (320, 240), (64, 48), (33, 17)]:
        for aspect in ASPECTS + [10.0, 0.1]:
            c = vcam.crop_for_aspect(w, h, aspect)
            assert 0 < c.width <= w and 0 < c.height <= h
            assert (w - c.width) == 2 * c.x0 and (h - c.height) == 2 * c.y0
            if 0.3 < aspect < 3:
                assert abs(c.width - aspect * c.height) / 2 <= 0.5


def test_quaternion_round_trip_and_initial_camera():
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q2 = vcam.wxyz_from_matrix(vcam.rotation_matrix(q))
        assert min(np.abs(q - q2).max(), np.abs(q + q2).max()) < 1e-12
    scene = sg.load_scene("configs/prism.toml")
    from spectralgrad.viewer.server import initial_camera

    cam = initial_camera(scene, 4 / 3)
    scam, crop = vcam.scene_camera(cam, 640, 480)
    c = scene.params["camera"]
    np.testing.assert_allclose(scam["position"], c["position"], atol=1e-6)
    np.testing.assert_allclose(scam["look_at"], c["look_at"], atol=1e-5)
    assert crop == vcam.Crop(0, 0, 640, 480)
    assert scam["fov"] == pytest.approx(float(c["fov"]), abs=1e-4)


# ------------------------------------------------------------------ panel


@pytest.mark.parametrize("config", ["prism", "room", "uv_paper"])
def test_panel_lists_every_free_parameter_inside_the_schema_bounds(config):
    scene = sg.load_scene(f"configs/{config}.toml")
    controls = panel.controls(scene)
    listed = {(c.path, c.index) for c in controls}
    for keys, leaf in jax.tree_util.tree_flatten_with_path(scene.params)[0]:
        path = ".".join(k.key for k in keys)
        if panel._owned_elsewhere(path):
            assert path.startswith("camera.") or path.endswith(".values") or ".scale" in path
            continue
        n = int(np.size(leaf))
        for i in range(n):
            assert (path, None if np.ndim(leaf) == 0 else i) in listed, path
    for c in controls:
        assert c.low <= c.value <= c.high and c.low < c.high and c.step > 0, c
        field = panel.field_of(c.path)
        if field is not None and field.low is not None:
            assert c.low > field.low if field.open_low else c.low >= field.low, c
        if field is not None and field.high is not None:
            assert c.high < field.high if field.open_high else c.high <= field.high, c
    if config == "prism":
        assert ("materials.glass.index_coefficient", None) in listed
        assert ("objects.prism.rotation", 2) in listed
    if config == "uv_paper":
        fluo = {c.path.split(".")[-1] for c in controls if ".fluorescence." in c.path}
        assert fluo == set(schema.FLUORESCENCE) - {"file"}


# --------------------------------------------------------------- scheduler


def test_the_slot_keeps_only_the_newest_request():
    slot = LatestSlot()
    for i in range(10):
        slot.post(camera=i)
    slot.post(params={"a": 1})
    req = slot.take(0)
    assert req.values == {"camera": 9, "params": {"a": 1}} and req.merged == 11
    assert slot.dropped == 9
    assert slot.take(0.01) is None


def test_the_worker_drops_stale_requests_while_it_renders():
    slot = LatestSlot()
    rendered = []
    busy = threading.Event()

    def frame(state, still):
        busy.set()
        rendered.append((state["camera"], still))
        time.sleep(0.05)

    worker = Worker(slot, frame, still_after=0.1)
    worker.start()
    slot.post(camera=0)
    busy.wait(2)
    for i in range(1, 30):  # a drag: 29 moves while the first frame renders
        slot.post(camera=i)
        time.sleep(0.003)
    deadline = time.time() + 3
    while (not rendered or rendered[-1] != (29, True)) and time.time() < deadline:
        time.sleep(0.01)
    worker.stop()
    cams = [c for c, _ in rendered]
    assert cams == sorted(cams) and cams[-1] == 29  # in order, ending at the newest
    assert len(rendered) < 10  # far fewer frames than requests
    assert rendered[-1] == (29, True) and [s for _, s in rendered].count(True) == 1


# ----------------------------------------------------------------- server


def test_the_eye_stays_inside_the_room_and_keeps_looking_at_its_target():
    """`keep_inside` against a box test written out here: an eye orbited
    through a wall of a turned, unevenly scaled room comes back inside, a
    margin short of the wall it crossed and on the line it moved along there;
    it still looks at the look-at point; an eye inside is left as it is."""
    from scipy.spatial.transform import Rotation

    angles = np.array([10.0, 35.0, -20.0])
    r = Rotation.from_euler("xyz", angles, degrees=True).as_matrix()  # Rz @ Ry @ Rx
    position, scale = np.array([5.0, 4.0, 3.0]), np.array([10.0, 6.0, 8.0])
    box = vcam.Box(position, scale, r)
    up = (0.0, 1.0, 0.0)
    look_at = position + r @ (scale * np.array([0.1, -0.1, 0.2]))
    inside_eye = position + r @ (scale * np.array([0.3, 0.2, -0.4]))
    wxyz, _ = vcam.browser_camera(inside_eye, look_at, up)
    cam = vcam.BrowserCamera(tuple(inside_eye), tuple(wxyz), tuple(look_at), 0.8, 1.5)
    assert vcam.keep_inside(cam, [box], up) is cam
    # Out through the +x side (local 0.5) by 0.3 of the side, and below the floor.
    outside = position + r @ (scale * np.array([0.8, -0.6, 0.1]))
    wxyz, _ = vcam.browser_camera(outside, look_at, up)
    kept = vcam.keep_inside(cam._replace(position=tuple(outside), wxyz=tuple(wxyz)), [box], up)
    local = r.T @ (np.asarray(kept.position) - position) / scale
    m = vcam.WALL_MARGIN
    np.testing.assert_allclose(local, [0.5 - m, -0.5 + m, 0.1], atol=1e-12)
    forward = vcam.rotation_matrix(kept.wxyz)[:, 2]
    to_target = look_at - np.asarray(kept.position)
    np.testing.assert_allclose(forward, to_target / np.linalg.norm(to_target), atol=1e-9)
    assert kept.look_at == cam.look_at and kept.fov == cam.fov
    # No room to stay in: nothing changes.
    assert vcam.keep_inside(cam._replace(position=tuple(outside)), [], up).position == tuple(
        outside
    )


def test_the_viewer_keeps_the_eye_in_the_room_the_config_camera_is_in():
    from scipy.spatial.transform import Rotation

    from spectralgrad.viewer.server import room_boxes

    turned = SMALL + [("objects.room.rotation", [4.0, -3.0, 6.0])]
    (box,) = room_boxes(sg.load_scene("configs/prism.toml", turned))
    np.testing.assert_allclose(box.position, [5.0, 5.0, 5.0])
    np.testing.assert_allclose(box.scale, [10.0, 10.0, 10.0])
    want = Rotation.from_euler("xyz", [4.0, -3.0, 6.0], degrees=True).as_matrix()
    np.testing.assert_allclose(box.rotation, want, atol=1e-6)
    # A camera outside the room (a cut-away view) is never pulled inside it.
    outside = sg.load_scene("configs/prism.toml", SMALL + [("camera.position", [5.0, 5.0, 14.0])])
    assert room_boxes(outside) == []


def test_the_tab_drops_camera_reports_until_the_browser_takes_the_given_camera(monkeypatch):
    """A new tab's browser reports viser's default pose before it takes the
    config's camera: that report and the echo of the given camera are
    dropped, the next move is rendered, and a browser that never echoes stops
    being waited for after `GIVEN_WAIT_S`."""
    import types

    from spectralgrad.viewer import server

    clock = [100.0]
    monkeypatch.setattr(server.time, "monotonic", lambda: clock[0])
    viewer = types.SimpleNamespace(rooms=[], up=(0.0, 1.0, 0.0))
    tab = server.Tab(viewer)

    def cam(position):
        return vcam.BrowserCamera(tuple(position), (1.0, 0.0, 0.0, 0.0), (5.0, 5.0, 5.0), 0.8, 1.6)

    def posted():
        request = tab.slot.take(0)
        return None if request is None else request.values["camera"].position

    given = (1.6, 6.2, 9.6)
    tab.give_camera(cam(given))
    assert posted() == given
    tab.camera_update(cam((3.0, 3.0, 3.0)))  # viser's default, sent before it took `given`
    assert posted() is None
    tab.camera_update(cam(np.float32(given).astype(float)))  # the echo, in float32
    assert posted() is None
    tab.camera_update(cam((2.0, 6.0, 9.0)))  # the user's drag
    assert posted() == (2.0, 6.0, 9.0)
    tab.give_camera(cam(given))  # a reset the browser never echoes
    assert posted() == given
    clock[0] += server.GIVEN_WAIT_S + 0.1
    tab.camera_update(cam((2.5, 6.0, 9.0)))
    assert posted() == (2.5, 6.0, 9.0)


SMALL = [("render.width", 64), ("render.height", 48)]


@pytest.fixture(scope="module")
def prism_viewer():
    from spectralgrad.viewer.server import Viewer

    scene = sg.load_scene("configs/prism.toml", SMALL + [("beams.sun.rays", 32)])
    viewer = Viewer(scene)
    viewer.warm_up()
    return viewer


def _tab(viewer, aspect=16 / 9):
    from spectralgrad.viewer.server import Tab, initial_camera

    s = Tab(viewer)
    s.worker.state["camera"] = initial_camera(viewer.scene, aspect)
    return s


def test_slider_change_renders_what_render_gives(prism_viewer, tmp_path):
    v = prism_viewer
    s = _tab(v)
    s.frame(s.worker.state, True)
    before = s.last.linear.copy()
    s.set_value("materials.glass.index_coefficient", None, 0.8)
    s.worker.state.update(s.slot.take(0).values)
    s.frame(s.worker.state, True)
    assert s.relights == 2
    ref = np.asarray(sg.render(v.scene, s.last.params))
    c = s.last.crop
    np.testing.assert_array_equal(ref[c.y0 : c.y0 + c.height, c.x0 : c.x0 + c.width], s.last.linear)
    assert float(s.last.params["materials"]["glass"]["index_coefficient"]) == pytest.approx(0.8)
    assert np.abs(s.last.linear - before).max() > 1e-3  # the rainbow moved


def test_camera_change_reuses_the_lit_textures_and_compiles_nothing(prism_viewer):
    v = prism_viewer
    s = _tab(v)
    s.frame(s.worker.state, True)
    lit, relights = s.lit, s.relights
    cam = s.worker.state["camera"]
    seen = []
    with jax.log_compiles():
        import logging

        class H(logging.Handler):
            def emit(self, record):
                seen.append(record.getMessage())

        h = H()
        logging.getLogger("jax").addHandler(h)
        try:
            for k, aspect in enumerate([16 / 9, 1.0, 0.7]):
                moved = cam._replace(
                    position=(cam.position[0] + 0.2 * k, *cam.position[1:]), aspect=aspect
                )
                s.worker.state["camera"] = moved
                s.frame(s.worker.state, False)
                assert s.last.kind == "moving" and s.last.image.shape[1] <= 32
                s.frame(s.worker.state, True)
        finally:
            logging.getLogger("jax").removeHandler(h)
    assert s.lit is lit and s.relights == relights
    assert not [m for m in seen if "Compiling" in m or "compil" in m.lower()], seen


def _render_saved(toml, tmp_path):
    from spectralgrad.cli import main as cli

    out = tmp_path / "again.npy"
    assert cli.main(["render", str(toml), "-o", str(out), "--quiet"]) == 0
    return np.load(out)


def test_saved_config_reproduces_the_frame(prism_viewer, tmp_path):
    """`spectralgrad render` of the saved config gives the frame exactly."""
    v = prism_viewer
    s = _tab(v, aspect=1.5)
    s.set_value("materials.glass.index_coefficient", None, 0.65)
    s.set_value("lights.lamp.intensity", None, 6.0)
    s.worker.state.update(s.slot.take(0).values)
    cam = s.worker.state["camera"]
    s.worker.state["camera"] = cam._replace(fov=cam.fov * 0.9, position=(1.0, 6.0, 9.0))
    png, toml = s.save(tmp_path)
    assert png.exists() and toml.exists() and "index_coefficient = 0.649999" in toml.read_text()
    again = _render_saved(toml, tmp_path)
    c = s.last.crop
    assert c.width < 64
    np.testing.assert_array_equal(
        again[c.y0 : c.y0 + c.height, c.x0 : c.x0 + c.width], s.last.linear
    )

    # An object's move is saved too (a reload lays its texels out anew from its
    # new world position, a new structure: not rendered here, it would compile).
    s.set_value("objects.prism.rotation", 2, 3.0)
    s.worker.state.update(s.slot.take(0).values)
    _, toml = s.save(tmp_path)
    again = sg.load_scene(toml)
    assert float(again.params["objects"]["prism"]["rotation"][2]) == 3.0


def test_server_starts_on_a_free_port_and_takes_the_next_when_taken(prism_viewer):
    from spectralgrad.viewer.server import Viewer

    v = Viewer(prism_viewer.scene)
    port = v.start("127.0.0.1", 0)
    try:
        assert port > 0
        with socket.socket() as busy:
            busy.bind(("127.0.0.1", 0))
            taken = busy.getsockname()[1]
            w = Viewer(prism_viewer.scene)
            got = w.start("127.0.0.1", taken)
            w.stop()
            assert got != taken and taken < got < taken + 20
    finally:
        v.stop()


@pytest.mark.parametrize(
    "args, message",
    [
        (["configs/nope.toml"], "no such config file"),
        (["configs/prism.toml", "--set", "camera.fov=500"], "camera.fov"),
        (["configs/prism.toml", "--port", "70000"], "--port"),
    ],
)
def test_view_bad_input_exits_2_with_one_line_before_serving(args, message, capsys):
    from spectralgrad.cli import main as cli

    assert cli.main(["view", *args]) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "viewer at" not in out


@pytest.mark.parametrize("dropped", [False, True])
def test_ctrl_c_exits_130_without_a_traceback(prism_viewer, monkeypatch, capsys, dropped):
    """A SIGINT while serving stops the server: exit 130, one line, no traceback.
    Also when Python dropped the interrupt's exception (`dropped`: as when the
    handler runs inside a garbage-collector callback), which the serving loop
    finds in the interrupt record. (In-process, on the prism the fixture
    compiled: the warm-up is then instant.)"""
    import signal

    from spectralgrad.cli import interrupt
    from spectralgrad.cli import main as cli

    real_sleep = time.sleep
    polls, caught = [], []

    def sleep(seconds):
        if seconds == cli.SERVE_POLL_S:  # the serving loop
            polls.append(True)
            assert len(polls) < 40, (
                "the serving loop went on after the interrupt",
                signal.getsignal(signal.SIGINT),
                interrupt._state,
            )
            if len(polls) == 1:
                try:
                    signal.raise_signal(signal.SIGINT)
                except KeyboardInterrupt:
                    if not dropped:
                        raise
                    caught.append(True)  # dropped, as an unraisable exception is
        real_sleep(min(seconds, 0.01))

    monkeypatch.setattr(cli.time, "sleep", sleep)
    args = ["view", "configs/prism.toml", "--port", "0"]
    for key, value in SMALL + [("beams.sun.rays", 32)]:
        args += ["--set", f"{key}={value}"]
    # SIGINT at the disposition a terminal gives: a run started in the
    # background by a shell without job control ignores it, and the command
    # line then installs no handler (`cli.interrupt.install`).
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        code = cli.main(args)
    finally:
        signal.signal(signal.SIGINT, old)
    assert code == 130
    out, err = capsys.readouterr()
    assert polls and "viewer at http://127.0.0.1:" in out
    assert err.strip() == "spectralgrad: interrupted"
    assert caught == ([True] if dropped else [])


def test_bench_viewer_smoke(capsys):
    """experiments/bench_viewer.py runs and reports no compile after the warm-up.
    (Here, not in test_view_browser.py: that module's browser is open for all of it,
    and playwright's sync API does not nest.)"""
    pytest.importorskip("playwright")
    from spectralgrad.viewer import browser

    if browser.chromium_path() is None:
        pytest.skip("no chromium: apt-get install chromium (never `playwright install`)")
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "bench_viewer.py"
    spec = importlib.util.spec_from_file_location("bench_viewer", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    args = ["configs/prism.toml", "--moves", "3", "--slider-moves", "1"]
    for key, value in SMALL + [("beams.sun.rays", 32)]:
        args += ["--set", f"{key}={value}"]
    (row,) = module.main(args)
    assert len(row["camera_move_ms"]) == 3 and len(row["relight_ms"]) == 1
    assert row["compiles_after_warm_up"] == []
    assert "| configs/prism.toml |" in capsys.readouterr().out
