"""A screenshot of the viewer in headless Chromium (the README's picture).

    .venv/bin/python -m experiments.viewer_screenshot configs/prism.toml -o docs/images/viewer.png

Starts the viewer, opens it with the browser tests' machinery
(`spectralgrad.viewer.browser`), opens the glass's folder of the panel, waits for
the full-size frame and saves the page.
"""

from __future__ import annotations

import argparse
import time


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("config", nargs="?", default="configs/prism.toml")
    p.add_argument("-o", "--output", default="experiments/out/viewer.png")
    p.add_argument("--width", type=int, default=1100)
    p.add_argument("--height", type=int, default=620)
    p.add_argument("--folder", default="materials.glass", help="panel folder to open")
    args = p.parse_args(argv)

    import spectralgrad as sg
    from spectralgrad.viewer import browser
    from spectralgrad.viewer.server import view

    scene = sg.load_scene(args.config)
    viewer = view(scene, port=0, block=False)
    try:
        url = f"http://127.0.0.1:{viewer.server.get_port()}"
        with browser.open_page(url, args.width, args.height, timeout_ms=120000) as page:
            deadline = time.time() + 300
            while not viewer.tabs and time.time() < deadline:
                time.sleep(0.1)
            tab = next(iter(viewer.tabs.values()))
            if args.folder:
                page.get_by_text(args.folder, exact=True).click()
            # the notice about software WebGL (headless Chromium has no GPU)
            page.mouse.click(args.width * 0.35, args.height * 0.5)
            for close in page.locator("button.mantine-Notification-closeButton").all():
                close.click()
            while time.time() < deadline:
                last = tab.last
                if last is not None and last.kind == "still" and tab.sent[-1][1] == "still":
                    n, _ = browser.shown_images(page)
                    if n >= tab.camera_frames:
                        break
                time.sleep(0.1)
            time.sleep(1.0)
            page.screenshot(path=args.output)
            print(f"wrote {args.output}")
    finally:
        viewer.stop()


if __name__ == "__main__":
    main()
