"""The viewer's latencies in a real browser, and the compiles after its warm-up.

    .venv/bin/python -m experiments.bench_viewer configs/room.toml configs/prism.toml

Per scene: starts the viewer (warm-up compiles), opens it in headless Chromium
(800 x 600, the aspect of a 640 x 480 render), then

- a scripted drag: camera poses posted one after another, as viser's callback
  posts them; each latency runs from the post to the moment the page turns the
  frame into a texture URL (render + encode + send + decode);
- the still frame: from the start of the full-size render (`STILL_AFTER`
  seconds after the last move) to its arrival;
- slider moves: the prism's index coefficient (or the first light's intensity)
  changed as the panel's callback changes it, post to arrival (relight + camera
  pass + encode + send);
- compiles: `jax_log_compiles` records counted from the end of the warm-up to
  the end of the drag and the slider moves (the goal is none).

Wall-clock times on the host it runs on, which other work may share (say so with them).
Needs pip `playwright` and Debian's chromium.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import statistics
import time


class _Compiles(logging.Handler):
    def __init__(self):
        super().__init__()
        self.names = []

    def emit(self, record):
        msg = record.getMessage()
        if msg.startswith("Compiling "):
            self.names.append(msg.split(" with ")[0][len("Compiling ") :])


def _wait(predicate, timeout=120.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.002)
    raise TimeoutError("no frame")


def _orbit(cam):
    """A function of an angle to the camera `cam` turned by it about the vertical axis."""
    import numpy as np

    from spectralgrad.viewer.camera import browser_camera

    centre = np.asarray(cam.look_at)
    eye = np.asarray(cam.position)

    def pose(angle):
        rel = eye - centre
        c, s = math.cos(angle), math.sin(angle)
        moved = centre + np.array([c * rel[0] + s * rel[2], rel[1], -s * rel[0] + c * rel[2]])
        wxyz, position = browser_camera(moved, centre, (0.0, 1.0, 0.0))
        return cam._replace(position=tuple(position), wxyz=tuple(wxyz))

    return pose


def _arrival_of(page, tab, k):
    """When frame k reached the page.

    Frame k reaches the page first of the frames sent after its send was queued
    (one websocket, in order; each move waits for its frame).
    """
    from spectralgrad.viewer import browser

    end = tab.timings[k][1] - 0.002  # Date.now() has 1 ms steps

    def first():
        later = [a for a in browser.arrivals(page) if a >= end]
        return min(later) if later else None

    return _wait(first)


def _frame_after(tab, posted, kind=None):
    """The index of the first frame started at or after `posted` (of `kind`, if given)."""
    from spectralgrad.viewer.worker import STILL_AFTER

    def find():
        for i, (start, _, k, _) in enumerate(tab.timings):
            if start >= posted and (kind is None or k == kind):
                return i + 1  # +1: 0 is falsy
        return None

    return _wait(find, timeout=STILL_AFTER + 120) - 1


def _time_moves(page, tab, pose, moves):
    """A drag of `moves` camera moves, then the still frame.

    **Returns:**

    `(moving, served, still)`: each move's time to the page and on the server,
    and the still frame's time to the page, in ms.
    """
    moving, served = [], []
    for i in range(moves):
        posted = time.time()
        tab.set_camera(pose(0.01 * (i + 1)))
        k = _frame_after(tab, posted)
        moving.append((_arrival_of(page, tab, k) - posted) * 1000)
        start, end, _, _ = tab.timings[k]
        served.append((end - start) * 1000)
        time.sleep(0.02)  # a drag's next move; shorter than STILL_AFTER
    k = _frame_after(tab, posted, "still")
    still = (_arrival_of(page, tab, k) - tab.timings[k][0]) * 1000
    return moving, served, still


def _time_relights(page, tab, scene, slider_moves):
    """`slider_moves` moves of a slider that relights (the glass's index, else a lamp).

    **Returns:**

    `(path, relight)`: the slider's parameter and each move's time to the page in ms.
    """
    from spectralgrad.viewer.worker import STILL_AFTER

    relight = []
    if scene.structure.optics.any_dielectric and "glass" in scene.params["materials"]:
        path, base, step = "materials.glass.index_coefficient", 0.5, 0.02
    else:
        name = next(iter(scene.params["lights"]))
        path = f"lights.{name}.intensity"
        base = float(scene.params["lights"][name]["intensity"])
        step = 0.05 * base
    for i in range(slider_moves):
        posted = time.time()
        tab.set_value(path, None, base + step * (i + 1))
        k = _frame_after(tab, posted)
        assert tab.timings[k][3]  # relit
        relight.append((_arrival_of(page, tab, k) - posted) * 1000)
        time.sleep(STILL_AFTER + 0.3)  # let the still frame go out too
    return path, relight


def bench(config: str, moves: int, slider_moves: int, overrides=()) -> dict:
    import jax

    import spectralgrad as sg
    from spectralgrad.viewer import browser
    from spectralgrad.viewer.server import view

    scene = sg.load_scene(config, list(overrides))
    t0 = time.perf_counter()
    viewer = view(scene, port=0, block=False, log=lambda m: None)
    warm = time.perf_counter() - t0
    compiles = _Compiles()
    logging.getLogger("jax").addHandler(compiles)
    jax.config.update("jax_log_compiles", True)
    out = {"config": config, "warm_up_s": warm}
    try:
        url = f"http://127.0.0.1:{viewer.server.get_port()}"
        with browser.open_page(url, 800, 600, timeout_ms=120000) as page:
            tab = _wait(lambda: next(iter(viewer.tabs.values()), None))
            _wait(lambda: tab.last is not None and tab.last.kind == "still")
            time.sleep(0.5)
            cam = tab.last.camera
            moving, served, still = _time_moves(page, tab, _orbit(cam), moves)
            path, relight = _time_relights(page, tab, scene, slider_moves)
            out.update(
                moving_size=viewer.sizes["moving"][:2],
                still_size=viewer.sizes["still"][:2],
                camera_move_ms=moving,
                camera_move_server_ms=served,
                still_ms=still,
                slider=path,
                relight_ms=relight,
                compiles_after_warm_up=list(compiles.names),
            )
    finally:
        jax.config.update("jax_log_compiles", False)
        logging.getLogger("jax").removeHandler(compiles)
        viewer.stop()
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("configs", nargs="*", default=["configs/room.toml", "configs/prism.toml"])
    p.add_argument("--moves", type=int, default=30)
    p.add_argument("--slider-moves", type=int, default=8)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--json")
    args = p.parse_args(argv)
    from spectralgrad.config.paths import parse_assignment

    overrides = [parse_assignment(s) for s in args.set]
    rows = [bench(c, args.moves, args.slider_moves, overrides) for c in args.configs]
    print(f"date {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    print(
        "| scene | warm-up s | moving size | camera move ms (median / p90; server part) "
        "| still size "
        "| still frame ms | slider change ms (median / max) | compiles after warm-up |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        mv = sorted(r["camera_move_ms"])
        p90 = mv[min(len(mv) - 1, int(0.9 * len(mv)))]
        rl = r["relight_ms"]
        print(
            f"| {r['config']} | {r['warm_up_s']:.0f} | {r['moving_size'][0]}x{r['moving_size'][1]} "
            f"| {statistics.median(mv):.0f} / {p90:.0f}; "
            f"{statistics.median(r['camera_move_server_ms']):.0f} "
            f"| {r['still_size'][0]}x{r['still_size'][1]} | {r['still_ms']:.0f} "
            f"| {statistics.median(rl):.0f} / {max(rl):.0f} ({r['slider']}) "
            f"| {len(r['compiles_after_warm_up'])} |"
        )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(rows, f, indent=1)
    return rows


if __name__ == "__main__":
    main()
