"""The browser's camera and the scene's camera (pure numpy, no viser import).

viser's camera maps camera to world in OpenCV axes: `wxyz` rotates camera
coordinates (+x right, +y down, +z the view direction) into the world, and
`position` is the eye. Its `fov` is vertical, in radians, and the browser
stretches the background image over its whole canvas, whose width over height
is `aspect`.

The scene's image size is static (a new size is a new compile), the browser's
window is any shape. So the viewer renders a few fixed sizes (`frame_sizes`)
and, per aspect, crops the centre of the render to the browser's aspect
(`crop_for_aspect`) and widens the render's vertical fov so that the crop's
rows span exactly the browser's fov (`scene_camera`). Pixels stay square; the
crop's width is chosen among nearby even-margin sizes so that the horizontal
mismatch stays under a tenth of a pixel where such a size exists.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = [
    "BrowserCamera",
    "Crop",
    "rotation_matrix",
    "wxyz_from_matrix",
    "crop_for_aspect",
    "scene_camera",
    "browser_camera",
    "browser_pixels",
    "frame_sizes",
    "Box",
    "keep_inside",
]


class BrowserCamera(NamedTuple):
    """A snapshot of viser's camera: eye, camera-to-world rotation, look-at, fov, aspect."""

    position: tuple[float, float, float]
    wxyz: tuple[float, float, float, float]
    look_at: tuple[float, float, float]
    fov: float  # vertical, radians
    aspect: float  # canvas width / height


class Crop(NamedTuple):
    """The centre of a render that the browser shows: offset and size in pixels."""

    x0: int
    y0: int
    width: int
    height: int


def rotation_matrix(wxyz) -> np.ndarray:
    """The 3x3 rotation matrix of a unit quaternion (w, x, y, z)."""
    w, x, y, z = np.asarray(wxyz, np.float64) / np.linalg.norm(wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def wxyz_from_matrix(m) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    m = np.asarray(m, np.float64)
    t = np.trace(m)
    if t > 0:
        s = 2 * math.sqrt(t + 1)
        q = [s / 4, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * math.sqrt(1 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, 0.0]
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = s / 4
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def frame_sizes(width: int, height: int, supersampling: int) -> dict[str, tuple[int, int, int]]:
    """The two render sizes the viewer compiles: `still` (the config's) and `moving`.

    While the camera moves the viewer renders half the width and height, one ray
    per pixel (about an eighth of the still frame's rays with 2 x 2 supersampling).
    """
    return {
        "still": (width, height, supersampling),
        "moving": (max(2, width // 2), max(2, height // 2), 1),
    }


def crop_for_aspect(width: int, height: int, aspect: float) -> Crop:
    """The centred crop of a `width` x `height` render closest to `aspect`.

    Margins are even (the crop's centre is the render's, where the optical axis
    is), the crop is as large as the render allows, and among the few largest
    the one whose width over height is nearest `aspect` wins.
    """
    if not (aspect > 0 and math.isfinite(aspect)):
        raise ValueError(f"aspect must be positive and finite, got {aspect}")
    best = None
    for k in range(0, 32):
        if aspect >= width / height:  # the browser is wider: keep the width
            cw = width - 2 * k
            if cw < 2:
                break
            ch = _nearest_with_parity(cw / aspect, height)
        else:
            ch = height - 2 * k
            if ch < 2:
                break
            cw = _nearest_with_parity(ch * aspect, width)
        ch, cw = min(max(ch, 1), height), min(max(cw, 1), width)
        err = abs(cw - aspect * ch) / 2  # pixels at the left and right edges
        if best is None or err < best[0] - 1e-12:
            best = (err, cw, ch)
        if err <= 0.1:
            break
    _, cw, ch = best
    return Crop((width - cw) // 2, (height - ch) // 2, cw, ch)


def _nearest_with_parity(x: float, full: int) -> int:
    """The integer nearest `x` whose difference from `full` is even."""
    n = round(x)
    if (full - n) % 2:
        n = n + 1 if x > n else n - 1
    return n


def scene_camera(cam: BrowserCamera, width: int, height: int) -> tuple[dict, Crop]:
    """The scene camera whose `width` x `height` render, cropped, is the browser's view.

    **Arguments:**

    - `cam`: the browser's camera.
    - `width`, `height`: the render's size.

    **Returns:**

    `(camera, crop)`: `camera` has the scene's keys `position`, `look_at`, `up`
    (float64 arrays) and `fov` (vertical, degrees, of the whole render); `crop`
    is the part of the render the browser shows.
    """
    r = rotation_matrix(cam.wxyz)
    eye = np.asarray(cam.position, np.float64)
    forward, down = r[:, 2], r[:, 1]
    distance = float(np.linalg.norm(np.asarray(cam.look_at, np.float64) - eye))
    look_at = eye + forward * (distance if distance > 1e-6 else 1.0)
    crop = crop_for_aspect(width, height, cam.aspect)
    half = math.tan(cam.fov / 2) * height / crop.height
    fov = math.degrees(2 * math.atan(half))
    return {"position": eye, "look_at": look_at, "up": -down, "fov": np.float64(fov)}, crop


def browser_camera(position, look_at, up) -> tuple[np.ndarray, np.ndarray]:
    """viser's (wxyz, position) for a scene camera's position, look-at and up."""
    eye = np.asarray(position, np.float64)
    f = np.asarray(look_at, np.float64) - eye
    f /= np.linalg.norm(f)
    right = np.cross(f, np.asarray(up, np.float64))
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    return wxyz_from_matrix(np.stack([right, down, f], axis=1)), eye


def browser_pixels(cam: BrowserCamera, points, width: int, height: int) -> np.ndarray:
    """Where the browser's projection puts world points on an image stretched over its canvas.

    The browser (three.js) projects with its vertical fov and its aspect onto the
    canvas; an image of `width` x `height` pixels stretched over the canvas puts
    canvas point (u, v) in [0, 1]^2 at pixel (u * width, v * height). Pixel
    coordinates are continuous, x right, y down, pixel centres at +0.5.
    """
    r = rotation_matrix(cam.wxyz)
    rel = (np.asarray(points, np.float64) - np.asarray(cam.position, np.float64)) @ r
    half = math.tan(cam.fov / 2)
    u = rel[:, 0] / (rel[:, 2] * half * cam.aspect)
    v = rel[:, 1] / (rel[:, 2] * half)
    return np.stack([(u + 1) * width / 2, (v + 1) * height / 2], axis=-1)


class Box(NamedTuple):
    """A room's placement: the unit box `[-0.5, 0.5]³` scaled by `scale` (3,),
    turned by `rotation` (3, 3) and moved to `position` (3,), as
    `geometry.transforms.transform` places it."""

    position: np.ndarray
    scale: np.ndarray
    rotation: np.ndarray

    def local(self, point) -> np.ndarray:
        """`point` in the unit box's coordinates."""
        return self.rotation.T @ (np.asarray(point, np.float64) - self.position) / self.scale

    def world(self, local) -> np.ndarray:
        return self.rotation @ (self.scale * np.asarray(local, np.float64)) + self.position

    def contains(self, point, margin: float = 0.0) -> bool:
        return bool(np.all(np.abs(self.local(point)) <= 0.5 - margin))


# How close to a wall the eye may come, as a fraction of the room's side: a
# camera ray that starts on a wall would meet it at t = 0.
WALL_MARGIN = 0.02


def keep_inside(cam: BrowserCamera, boxes, up, margin: float = WALL_MARGIN) -> BrowserCamera:
    """`cam` with its eye moved back inside each of `boxes` (rooms the eye must
    stay in) where it left one, still looking at its look-at point.

    Orbiting about a look-at point 8 units away takes the eye through the wall
    of a 10-unit room, where the camera sees only the walls' back sides; the
    eye stops `margin` of the side short of the wall instead, as if it slid
    along it. **Returns** `cam` itself where the eye is inside every box.
    """
    eye, moved = np.asarray(cam.position, np.float64), False
    for box in boxes:
        if not box.contains(eye, margin):
            eye, moved = box.world(np.clip(box.local(eye), -0.5 + margin, 0.5 - margin)), True
    if not moved:
        return cam
    f = np.asarray(cam.look_at, np.float64) - eye
    wxyz = cam.wxyz  # kept where the view would be along `up` (no roll to solve)
    if np.linalg.norm(np.cross(f, np.asarray(up, np.float64))) > 1e-9 * max(np.linalg.norm(f), 1):
        wxyz = tuple(float(x) for x in browser_camera(eye, cam.look_at, up)[0])
    return cam._replace(position=tuple(float(x) for x in eye), wxyz=wxyz)
