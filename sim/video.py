"""Chase-camera frames of a :class:`~sim.CassieSim` to a GIF (imageio).

>>> rec = GifRecorder(sim, fps=25)
>>> while ...: sim.step(tau); rec.capture()      # renders only when a frame is due (sim time)
>>> rec.save("walk.gif")
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["GifRecorder", "save_gif"]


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


class GifRecorder:
    """Capture chase-camera frames every ``1/fps`` s of *sim* time (``render_rgb`` arguments in ``view``)."""

    def __init__(self, sim, fps: float = 25.0, width: int = 320, height: int = 240, max_frames: int = 2000,
                 **view):
        if fps <= 0 or max_frames < 1:
            raise ValueError(f"need fps > 0 and max_frames >= 1, got {fps}, {max_frames}")
        self.sim, self.fps, self.size, self.view = sim, float(fps), (width, height), view
        self.max_frames = int(max_frames)
        self.frames: list[np.ndarray] = []
        self._next = sim.time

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
