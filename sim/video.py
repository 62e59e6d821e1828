"""Chase-camera frames of a :class:`~sim.CassieSim` to a GIF (imageio), on a checkered ground.

>>> rec = GifRecorder(sim, fps=25)
>>> while ...: sim.step(tau); rec.capture()      # renders only when a frame is due (sim time)
>>> rec.save("walk.gif")

The flat grey ground makes forward motion hard to see, so the recorder first textures the terrain with a
checker on the world grid (:func:`checker_ground`; ``checker=None`` keeps it plain). Visual only: each terrain
body's own box visual gets a generated texture (``changeVisualShape``); no body, shape or pose changes, so
collisions, contacts, physics and the depth camera's image are exactly as before (tests check states and
depth bit for bit). PyBullet's box maps its top face to the last quarter of the texture in u and in v
(columns along +x, rows along +y); :func:`box_texture` puts the checks there and the body's colour elsewhere
(the sides). TinyRenderer samples the nearest texel, so the ground (120 m, 240 checks) needs only one texel
per check. Box tops (steps, the walkway around potholes, blocks) are tinted towards the box colour so that
steps and holes stay visible.
"""

from __future__ import annotations

import tempfile
import weakref
from pathlib import Path

import numpy as np

__all__ = ["GifRecorder", "box_texture", "checker_ground", "save_gif"]

#: ground check colours (RGB 0-255); the robot's grey stands out against both
LIGHT, DARK = (228, 224, 212), (168, 180, 196)
#: weight of the box colour in the checks on terrain box tops (0: the ground's checks, 1: plain box colour)
BOX_TINT = 0.45
_TEXTURED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # sim -> number of textured bodies


def save_gif(frames, path, fps: float = 25.0) -> Path:
    """Write (H, W, 3) uint8 frames as a looping GIF at ``fps`` frames per second."""
    import imageio.v2 as imageio

    frames = list(frames)
    if not frames:
        raise ValueError("save_gif needs at least one frame")
    if fps <= 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    imageio.mimsave(path, [np.asarray(f, dtype=np.uint8) for f in frames], duration=1.0 / fps, loop=0)
    return path


def box_texture(rect, square: float, light, dark, side, max_block: int = 256) -> np.ndarray:
    """Texture image for a PyBullet box whose top face is ``rect = (x_min, x_max, y_min, y_max)`` (m): colour
    ``side`` everywhere except the top-face block (last quarter of the rows and of the columns; columns along
    +x, rows along +y), which holds checks of ``square`` m on the world grid (``dark`` where
    ``floor(x/square) + floor(y/square)`` is even, ``light`` where odd), with up to 8 texels per check and at
    most ``max_block`` texels per block side (at least one per check: nearest-texel sampling keeps the edges
    sharp where the face's edges lie on the grid)."""
    x0, x1, y0, y1 = (float(v) for v in rect)
    if not (x1 > x0 and y1 > y0 and np.isfinite([x0, x1, y0, y1]).all()):
        raise ValueError(f"rect must be finite with x_min < x_max and y_min < y_max, got {rect!r}")
    if not np.isfinite(square) or square <= 0:
        raise ValueError(f"square must be > 0 (m), got {square!r}")
    colours = [np.asarray(c, dtype=float) for c in (light, dark, side)]
    if any(c.shape != (3,) or np.any(c < 0) or np.any(c > 255) for c in colours):
        raise ValueError("light, dark and side must be RGB triples in [0, 255]")
    light, dark, side = colours
    blocks = []
    for extent in (x1 - x0, y1 - y0):
        checks = extent / square
        per_check = int(np.clip(np.floor(max_block / max(checks, 1e-9)), 1, 8))
        blocks.append(max(int(np.ceil(checks * per_check - 1e-9)), 1))
    bw, bh = blocks
    image = np.empty((4 * bh, 4 * bw, 3), dtype=np.uint8)
    image[:] = side.round().astype(np.uint8)
    xs = x0 + (np.arange(bw) + 0.5) / bw * (x1 - x0)
    ys = y0 + (np.arange(bh) + 0.5) / bh * (y1 - y0)
    parity = (np.floor(ys / square)[:, None] + np.floor(xs / square)[None, :]) % 2
    image[3 * bh:, 3 * bw:] = np.where(parity[..., None] == 0, dark, light).round().astype(np.uint8)
    return image


def checker_ground(sim, square: float = 0.5, light=LIGHT, dark=DARK) -> int:
    """Checker every terrain body of ``sim`` (a :class:`~sim.CassieSim`: the ground plane's box visual and the
    terrain boxes) with checks of ``square`` m on the world grid (a check corner at the origin); visual only
    (see the module docstring). Returns the number of bodies textured; a second call on the same sim changes
    nothing."""
    import imageio.v2 as imageio
    import pybullet as pb

    if not np.isfinite(square) or square <= 0:
        raise ValueError(f"square must be > 0 (m), got {square!r}")
    if sim in _TEXTURED:
        return _TEXTURED[sim]
    p = sim.p
    count = 0
    for i, body in enumerate(sim._terrain_bodies):  # CassieSim: the ground plane first, then one per box
        for shape in p.getVisualShapeData(body):
            link, geom, dims, frame_pos, rgba = shape[1], shape[2], shape[3], shape[5], shape[7]
            if link != -1 or geom != pb.GEOM_BOX:
                continue
            centre = np.asarray(p.getBasePositionAndOrientation(body)[0]) + np.asarray(frame_pos)
            half = np.asarray(dims[:2]) / 2  # terrain bodies are axis-aligned
            rect = (centre[0] - half[0], centre[0] + half[0], centre[1] - half[1], centre[1] + half[1])
            side = np.asarray(rgba[:3]) * 255
            tint = 0.0 if i == 0 else BOX_TINT
            light_c, dark_c = ((1 - tint) * np.asarray(c, dtype=float) + tint * side for c in (light, dark))
            image = box_texture(rect, square, light_c, dark_c, side)
            with tempfile.TemporaryDirectory() as tmp:  # loadTexture reads a file; the texture stays loaded
                path = Path(tmp) / "checker.png"
                imageio.imwrite(path, image)
                texture = p.loadTexture(str(path))
            p.changeVisualShape(body, -1, textureUniqueId=texture, rgbaColor=[1, 1, 1, 1])
            count += 1
    _TEXTURED[sim] = count
    return count


class GifRecorder:
    """Capture chase-camera frames every ``1/fps`` s of *sim* time (``render_rgb`` arguments in ``view``).
    ``checker``: side of the ground checks (m; :func:`checker_ground`), None for the plain ground."""

    def __init__(self, sim, fps: float = 25.0, width: int = 320, height: int = 240, max_frames: int = 2000,
                 checker: float | None = 0.5, **view):
        if fps <= 0 or max_frames < 1:
            raise ValueError(f"need fps > 0 and max_frames >= 1, got {fps}, {max_frames}")
        self.sim, self.fps, self.size, self.view = sim, float(fps), (width, height), view
        self.max_frames = int(max_frames)
        self.frames: list[np.ndarray] = []
        self._next = sim.time
        self.checkered = 0 if checker is None else checker_ground(sim, square=checker)  # bodies textured

    def capture(self, force: bool = False) -> bool:
        """Render a frame if one is due (or ``force``); returns whether it rendered."""
        if len(self.frames) >= self.max_frames or (not force and self.sim.time + 1e-12 < self._next):
            return False
        self.frames.append(self.sim.render_rgb(*self.size, **self.view))
        self._next = self.sim.time + 1.0 / self.fps
        return True

    def save(self, path) -> Path:
        """Write the captured frames (played back in real time)."""
        return save_gif(self.frames, path, fps=self.fps)
