"""The viewer end to end in a real browser: Debian's chromium driven by playwright.

Skips where there is no chromium (`apt-get install chromium`; `.ci/run` installs
it). One browser and one viewer for the whole module; the scene is the prism at
64 x 48 pixels, the size `test_view.py` compiles too.
"""

import time

import numpy as np
import pytest

import spectralgrad as sg
from spectralgrad.viewer import browser
from spectralgrad.viewer.camera import WALL_MARGIN

pytest.importorskip("playwright", reason="pip install playwright (requirements.lock)")
if browser.chromium_path() is None:
    pytest.skip(
        "no chromium: apt-get install chromium (never `playwright install`)",
        allow_module_level=True,
    )

SMALL = [("render.width", 64), ("render.height", 48), ("beams.sun.rays", 32)]


def _wait(predicate, timeout=60.0, what="condition"):
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = predicate()
        if value is not None and value is not False:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    from spectralgrad.viewer.server import view

    scene = sg.load_scene("configs/prism.toml", SMALL)
    out = tmp_path_factory.mktemp("view")
    viewer = view(scene, port=0, out_dir=out, block=False, log=lambda m: None)
    url = f"http://127.0.0.1:{viewer.server.get_port()}"
    try:
        with browser.open_page(url, 800, 500) as page:
            tab = _wait(lambda: next(iter(viewer.tabs.values()), None), what="a tab's view")
            yield viewer, tab, page
    finally:
        viewer.stop()


def _still(tab, after: float):
    """The first still frame sent after `after` (perf_counter)."""
    return _wait(
        lambda: (
            tab.last
            if tab.last is not None
            and tab.last.kind == "still"
            and tab.sent
            and tab.sent[-1][0] > after
            and tab.sent[-1][1] == "still"
            else None
        ),
        what="a still frame",
    )


def _page_shows(page, image):
    """The newest image the page loaded becomes the frame the server sent (JPEG, q 95)."""

    def shows():
        _, shown = browser.shown_images(page)
        newest = shown[-1] if shown else None
        return (
            newest is not None
            and newest.shape == image.shape
            and np.abs(newest.astype(int) - image.astype(int)).mean() < 3
        )

    _wait(shows, timeout=20, what="the page to show the frame the server sent")


def _slider(page, label):
    """The slider of the panel row labelled `label` (viser: `<label for=ID>`)."""
    target = page.locator("label", has_text=label).first.get_attribute("for")
    return page.locator(f"[id='{target}'] [role=slider]")


def test_first_frame_then_a_drag_renders_a_new_camera(live):
    viewer, tab, page = live
    first = _still(tab, 0.0)
    assert first.image.shape == (40, 64, 3)  # 64 x 48 cropped to the page's 800 x 500
    _page_shows(page, first.image)
    before_cam, t0 = first.camera, time.perf_counter()
    moving_before = sum(1 for _, kind, _ in tab.sent if kind == "moving")
    page.mouse.move(200, 250)
    page.mouse.down()
    page.mouse.move(280, 230, steps=8)
    page.mouse.up()
    last = _still(tab, t0)
    assert np.linalg.norm(np.subtract(last.camera.position, before_cam.position)) > 0.1
    assert sum(1 for _, kind, _ in tab.sent if kind == "moving") > moving_before
    _page_shows(page, last.image)
    # This drag orbits the eye through the room's wall (x = -0.47 without
    # `camera.keep_inside`); the frame and the browser's camera stay inside.
    (room,) = viewer.rooms
    assert room.contains(last.camera.position, 0.99 * WALL_MARGIN)
    assert room.contains(tab.client.camera.position, 0.99 * WALL_MARGIN)


def test_keyboard_on_the_index_coefficient_moves_the_rainbow(live):
    """End on the focused slider: the coefficient goes to the slider's top and the
    next frame's rainbow moved. (viser's keyboard camera controls take the arrow
    keys even on a slider, so the test uses End, which they leave alone.)"""
    viewer, tab, page = live
    t0 = time.perf_counter()
    page.get_by_text("Reset to the config", exact=True).click()  # the view with the rainbow
    _still(tab, t0)
    page.get_by_text("materials.glass", exact=True).click()
    slider = _slider(page, "index_coefficient")
    assert float(slider.get_attribute("aria-valuenow")) == pytest.approx(0.5)
    top = float(slider.get_attribute("aria-valuemax"))
    relights, t0 = tab.relights, time.perf_counter()
    slider.focus()
    page.keyboard.press("End")
    after = _wait(
        lambda: (
            tab.last
            if tab.relights > relights and tab.last.kind == "still" and tab.sent[-1][0] > t0
            else None
        ),
        what="the relit still frame",
    )
    k = float(after.params["materials"]["glass"]["index_coefficient"])
    assert k == pytest.approx(top, abs=1e-6) and top > 1.0
    assert float(slider.get_attribute("aria-valuenow")) == pytest.approx(k)
    old = sg.replace(after.params, "materials.glass.index_coefficient", 0.5)
    c = after.crop
    unchanged = np.asarray(sg.render(viewer.scene, old))[
        c.y0 : c.y0 + c.height, c.x0 : c.x0 + c.width
    ]
    assert np.abs(after.linear - unchanged).max() > 0.02
    _page_shows(page, after.image)


def test_the_saved_config_reproduces_the_last_frame(live, tmp_path):
    from spectralgrad.cli import main as cli

    viewer, tab, page = live
    # The config's view: xdist may have run another of this module's tests
    # on this worker first, and a drag there orbits the camera out of the
    # room (its walls then fill the frame from behind: a `BackFaceWarning`).
    t0 = time.perf_counter()
    page.get_by_text("Reset to the config", exact=True).click()
    _still(tab, t0)
    n = len(tab.saved)
    page.get_by_text("Save image and config", exact=True).click()
    _wait(lambda: len(tab.saved) >= n + 2, what="the saved files")
    png, toml = tab.saved[-2:]
    out = tmp_path / "again.npy"
    assert cli.main(["render", str(toml), "-o", str(out), "--quiet"]) == 0
    again, c = np.load(out), tab.last.crop
    np.testing.assert_array_equal(
        again[c.y0 : c.y0 + c.height, c.x0 : c.x0 + c.width], tab.last.linear
    )


def test_a_second_tab_gets_its_own_camera_and_worker(live):
    viewer, tab, page = live
    url = page.url
    other = page.context.new_page()
    try:
        other.goto(url)
        second = _wait(
            lambda: next((s for s in viewer.tabs.values() if s is not tab), None),
            what="a second tab",
        )
        first2 = _still(second, 0.0).camera
        assert second.worker is not tab.worker and second.slot is not tab.slot
        before, t0 = tab.last.camera, time.perf_counter()
        other.mouse.move(300, 250)
        other.mouse.down()
        other.mouse.move(200, 260, steps=6)
        other.mouse.up()
        moved = _still(second, t0)
        assert moved.camera.position != first2.position
        assert tab.last.camera == before  # the first tab's camera did not follow
    finally:
        other.close()
    _wait(lambda: len(viewer.tabs) == 1 or None, 20, "the tab to close")
    assert tab.worker.is_alive()
