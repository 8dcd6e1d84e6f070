"""Drive the viewer from a headless Chromium (the browser tests, the benchmark, screenshots).

Uses pip `playwright` with the system's Chromium (Debian: `apt-get install
chromium`) through `executable_path`; `playwright install` (its own browser
download) is never needed. The flags keep Chromium off the network.
"""

from __future__ import annotations

import contextlib
import pathlib
import shutil
import tempfile

__all__ = ["CHROMIUM", "FLAGS", "chromium_path", "open_page", "shown_images", "arrivals"]

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


def chromium_path() -> str | None:
    """The Chromium executable, or None where there is none."""
    for candidate in (CHROMIUM, shutil.which("chromium"), shutil.which("chromium-browser")):
        if candidate and pathlib.Path(candidate).exists():
            return candidate
    return None


# viser's client turns each background image it receives into a Blob and an object
# URL for its texture; this records those blobs (the last few, base64) in the page.
_RECORD_IMAGES = """
window.__sgImages = []; window.__sgImageCount = 0;
const sgCreate = URL.createObjectURL;
URL.createObjectURL = function (obj) {
  const url = sgCreate.call(URL, obj);
  if (obj instanceof Blob && obj.type.startsWith("image/")) {
    const n = ++window.__sgImageCount;
    (window.__sgArrivals = window.__sgArrivals || []).push(Date.now() / 1000);
    obj.arrayBuffer().then((buf) => {
      const bytes = new Uint8Array(buf);
      let text = "";
      for (let i = 0; i < bytes.length; i += 8192)
        text += String.fromCharCode.apply(null, bytes.subarray(i, i + 8192));
      window.__sgImages.push({ n: n, wall: Date.now() / 1000, b64: btoa(text) });
      if (window.__sgImages.length > 8) window.__sgImages.shift();
    });
  }
  return url;
};
"""


@contextlib.contextmanager
def open_page(url: str, width: int = 800, height: int = 600, timeout_ms: int = 60000):
    """A headless Chromium page on `url` that records the images the viewer shows.

    Yields the playwright page; `shown_images(page)` reads what it recorded. A
    fresh profile directory is used and removed.
    """
    from playwright.sync_api import sync_playwright

    exe = chromium_path()
    if exe is None:
        raise RuntimeError("no chromium: apt-get install chromium")
    profile = tempfile.mkdtemp(prefix="spectralgrad-chromium-")
    try:
        with sync_playwright() as p:
            context = p.chromium.launch_persistent_context(
                profile,
                executable_path=exe,
                headless=True,
                args=FLAGS,
                viewport={"width": width, "height": height},
            )
            try:
                context.add_init_script(_RECORD_IMAGES)
                page = context.pages[0] if context.pages else context.new_page()
                page.set_default_timeout(timeout_ms)
                page.goto(url)
                yield page
            finally:
                context.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


def arrivals(page) -> list[float]:
    """Wall-clock times (s, `Date.now()`) at which the page turned each image into a texture URL."""
    return page.evaluate("window.__sgArrivals || []")


def shown_images(page) -> tuple[int, list]:
    """(how many images the page has loaded, the last few as uint8 arrays, oldest first)."""
    import base64
    import io

    import numpy as np
    from PIL import Image

    count = page.evaluate("window.__sgImageCount")
    out = []
    for item in page.evaluate("window.__sgImages"):
        with Image.open(io.BytesIO(base64.b64decode(item["b64"]))) as im:
            out.append(np.asarray(im.convert("RGB")))
    return count, out
