"""Terrains as axis-aligned boxes over a ground plane, with a ground-truth height query.

A :class:`Terrain` is a passive description: the plane height and a list of boxes ``(x_min, x_max,
y_min, y_max, z_top)`` that stand on a floor far below (every box extends down to ``base - 1`` m). The
simulator builds PyBullet static bodies from it; perception tests query :meth:`Terrain.height` for the
truth. The walking direction is +x, the robot starts around the origin.

Potholes are holes in a walkway: the plane sits at the hole bottom and the walkway surface (z = 0) is
a set of boxes that tile the walkway around the holes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

__all__ = ["Terrain"]


@dataclasses.dataclass(frozen=True, eq=False)
class Terrain:
    """Ground plane at ``plane_height`` plus boxes ``(x_min, x_max, y_min, y_max, z_top)`` (m), rows of
    ``boxes`` (M, 5). ``name`` describes how it was made (saved with results). ``holes`` (K, 4) records the
    holes ``(x_min, x_max, y_min, y_max)`` (m) a factory cut (``potholes``) for analyses; the ground is the
    boxes' alone."""

    plane_height: float = 0.0
    boxes: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 5)))
    name: str = "flat"
    friction: float = 1.0
    restitution: float = 0.0
    holes: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 4)))

    def __post_init__(self):
        boxes = np.asarray(self.boxes, dtype=float).reshape(-1, 5)
        if not np.all(np.isfinite(boxes)):
            raise ValueError("Terrain boxes must be finite")
        if np.any(boxes[:, 1] <= boxes[:, 0]) or np.any(boxes[:, 3] <= boxes[:, 2]):
            raise ValueError("Terrain boxes need x_min < x_max and y_min < y_max")
        if np.any(boxes[:, 4] <= self.plane_height - 1.0 + 1e-6):
            raise ValueError("Terrain box tops must be above the floor (plane_height - 1 m)")
        if self.friction <= 0 or self.restitution < 0 or self.restitution > 1:
            raise ValueError(f"need friction > 0 and restitution in [0, 1], got {self.friction}, "
                             f"{self.restitution}")
        boxes.setflags(write=False)
        object.__setattr__(self, "boxes", boxes)
        holes = np.asarray(self.holes, dtype=float).reshape(-1, 4)
        if not np.all(np.isfinite(holes)) or np.any(holes[:, 1] <= holes[:, 0]) or np.any(
                holes[:, 3] <= holes[:, 2]):
            raise ValueError("Terrain holes need finite x_min < x_max and y_min < y_max")
        holes.setflags(write=False)
        object.__setattr__(self, "holes", holes)

    def in_hole(self, x: float, y: float) -> bool:
        """Whether the point ``(x, y)`` (m) lies in one of the recorded ``holes`` (edges included)."""
        h = self.holes
        return bool(np.any((h[:, 0] <= x) & (x <= h[:, 1]) & (h[:, 2] <= y) & (y <= h[:, 3])))

    # ------------------------------------------------------------------ factories
    @classmethod
    def flat(cls, height: float = 0.0, friction: float = 1.0) -> Terrain:
        """Flat ground at ``height`` (m)."""
        return cls(plane_height=float(height), name="flat", friction=friction)

    @classmethod
    def steps(
        cls,
        heights: Sequence[float] = (0.05, 0.10, 0.05, 0.0),
        start: float = 1.0,
        length: float = 0.6,
        width: float = 2.0,
        friction: float = 1.0,
    ) -> Terrain:
        """Stairs along +x: step i covers ``x in [start + i*length, start + (i+1)*length]`` at absolute height
        ``heights[i]`` (m, up or down; negative heights dig below the plane, which then moves down);
        after the last step the ground stays at ``heights[-1]`` for 20 m."""
        heights = [float(h) for h in heights]
        if not heights:
            raise ValueError("steps needs at least one height")
        if length <= 0 or width <= 0:
            raise ValueError("steps needs length > 0 and width > 0")
        low = min(0.0, *heights)
        plane = low - 0.2 if low < 0 else 0.0
        boxes = []
        if low < 0:  # the plane drops: pave the approach at z = 0
            boxes.append((-20.0, start, -width / 2 - 10, width / 2 + 10, 0.0))
        for i, h in enumerate(heights):
            x0 = start + i * length
            x1 = x0 + (length if i < len(heights) - 1 else 20.0)
            if h > plane:
                boxes.append((x0, x1, -width / 2, width / 2, h))
        return cls(plane_height=plane, boxes=np.array(boxes).reshape(-1, 5), name=f"steps{tuple(heights)}",
                   friction=friction)

    @classmethod
    def potholes(
        cls,
        holes: Sequence[tuple[float, float, float, float]] | None = None,
        depth: float = 0.05,
        seed: int | None = None,
        count: int = 6,
        size: float = 0.25,
        walkway: tuple[float, float, float, float] = (-2.0, 12.0, -1.0, 1.0),
        friction: float = 1.0,
    ) -> Terrain:
        """Rectangular holes ``(x_center, y_center, size_x, size_y)`` of ``depth`` (m) in a walkway
        ``(x_min, x_max, y_min, y_max)`` at z = 0. Without ``holes``, ``count`` square holes of side ``size``
        are drawn from ``seed`` in ``x in [1, x_max - 1]``, ``|y| < 0.3``."""
        if depth <= 0:
            raise ValueError("pothole depth must be > 0")
        if holes is None:
            rng = np.random.default_rng(seed)
            xs = rng.uniform(1.0, walkway[1] - 1.0, size=count)
            ys = rng.uniform(-0.3, 0.3, size=count)
            holes = [(x, y, size, size) for x, y in zip(xs, ys)]
        rects = []
        for xc, yc, sx, sy in holes:
            if sx <= 0 or sy <= 0:
                raise ValueError("pothole sizes must be > 0")
            rects.append((xc - sx / 2, xc + sx / 2, yc - sy / 2, yc + sy / 2))
        boxes = [(*r, 0.0) for r in _complement(walkway, rects)]
        return cls(plane_height=-float(depth), boxes=np.array(boxes).reshape(-1, 5),
                   name=f"potholes(depth={depth}, n={len(rects)}, seed={seed})", friction=friction,
                   holes=np.array(rects).reshape(-1, 4))

    @classmethod
    def random_blocks(
        cls,
        seed: int = 0,
        max_height: float = 0.05,
        block: float = 0.4,
        region: tuple[float, float, float, float] = (0.6, 10.0, -1.0, 1.0),
        friction: float = 1.0,
    ) -> Terrain:
        """A grid of ``block``-sized square blocks over ``region`` with heights uniform in
        ``[0, max_height]`` (m), drawn from ``seed``; flat ground elsewhere."""
        if max_height <= 0 or block <= 0:
            raise ValueError("random_blocks needs max_height > 0 and block > 0")
        rng = np.random.default_rng(seed)
        xs = np.arange(region[0], region[1] - 1e-9, block)
        ys = np.arange(region[2], region[3] - 1e-9, block)
        boxes = []
        for x0 in xs:
            for y0 in ys:
                h = rng.uniform(0.0, max_height)
                boxes.append((x0, min(x0 + block, region[1]), y0, min(y0 + block, region[3]), h))
        return cls(plane_height=0.0, boxes=np.array(boxes).reshape(-1, 5),
                   name=f"random_blocks(seed={seed}, max_height={max_height})", friction=friction)

    @classmethod
    def make(cls, kind: str = "flat", **kwargs) -> Terrain:
        """Build a terrain by factory name (``"flat"``, ``"steps"``, ``"potholes"``, ``"random_blocks"``) with
        that factory's keyword arguments: for configs and command lines."""
        factories = {"flat": cls.flat, "steps": cls.steps, "potholes": cls.potholes,
                     "random_blocks": cls.random_blocks}
        if kind not in factories:
            raise ValueError(f"unknown terrain kind {kind!r}; known: {sorted(factories)}")
        return factories[kind](**kwargs)

    # ------------------------------------------------------------------ queries
    def height(self, x, y) -> np.ndarray:
        """Ground-truth terrain height (m) at ``x, y`` (broadcast arrays or scalars; returns the broadcast
        shape). On a box edge the higher surface wins."""
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        out = np.full(x.shape, self.plane_height)
        if len(self.boxes) == 0:
            return out if out.ndim else float(out)
        xf, yf = x.reshape(-1, 1), y.reshape(-1, 1)
        b = self.boxes
        inside = (xf >= b[:, 0]) & (xf <= b[:, 1]) & (yf >= b[:, 2]) & (yf <= b[:, 3])
        tops = np.where(inside, b[:, 4], -np.inf).max(axis=1)
        out = np.maximum(out.reshape(-1), tops).reshape(x.shape)
        return out if out.ndim else float(out)

    def height_at(self, x: float, y: float) -> float:
        """Scalar :meth:`height` (faster for one point)."""
        b = self.boxes
        h = self.plane_height
        if len(b):
            inside = (x >= b[:, 0]) & (x <= b[:, 1]) & (y >= b[:, 2]) & (y <= b[:, 3])
            if inside.any():
                h = max(h, float(b[inside, 4].max()))
        return h

    def describe(self) -> dict:
        """JSON-able description (saved with results)."""
        return {"name": self.name, "plane_height": self.plane_height, "boxes": self.boxes.tolist(),
                "friction": self.friction, "restitution": self.restitution, "holes": self.holes.tolist()}


def _complement(region, rects) -> list[tuple[float, float, float, float]]:
    """Axis-aligned rectangles tiling ``region`` minus the union of ``rects`` (sweep over x breakpoints)."""
    x0, x1, y0, y1 = region
    xs = sorted({x0, x1, *[min(max(v, x0), x1) for r in rects for v in r[:2]]})
    out = []
    for xa, xb in zip(xs[:-1], xs[1:]):
        if xb - xa < 1e-12:
            continue
        xm = 0.5 * (xa + xb)
        cuts = sorted((max(r[2], y0), min(r[3], y1)) for r in rects
                      if r[0] < xm < r[1] and r[2] < y1 and r[3] > y0)
        y = y0
        for ca, cb in cuts:
            if ca > y + 1e-12:
                out.append((xa, xb, y, ca))
            y = max(y, cb)
        if y1 > y + 1e-12:
            out.append((xa, xb, y, y1))
    return out
