"""Convex safe regions for a foothold: where the whole foot fits on steppable, level cells.

A foothold planner that moves a foot to one safe *point* leaves the MPC no room: pinned there, the step is
often kinematically or dynamically poor, and the re-plan may be infeasible. Instead, the MPC can be given an
axis-aligned *box* of safe foot centres (a convex piece of the non-convex safe set) and choose the foothold
inside it. Arrays only (numpy, scipy, OpenCV); nothing here knows the robot.

- :func:`safe_centre_mask`: cells where a foot centred there (a ``half_length`` × ``half_width`` rectangle
  at heading ``yaw``) lies wholly on steppable cells whose heights span less than ``level_tolerance``;
  morphological erosion of the steppable mask and a max-min filter of the heights, with the rasterized foot.
- :func:`grow_box`: the largest box of safe cells grown greedily, one row or column at a time, from a seed.
- :func:`safe_region`: for a desired foothold, the nearest safe cell and the box grown from it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from perception.heightmap import foot_kernel_cells
from perception.planner import PlannerMap


def safe_centre_mask(pmap: PlannerMap, half_length: float, half_width: float, yaw: float = 0.0,
                     level_tolerance: float = 0.01) -> np.ndarray:
    """(ny, nx) bool: a foot centred on the cell lies on steppable cells (``pmap.steppable``) whose heights
    differ by less than ``level_tolerance`` (m). Unknown and off-map cells count as unsafe."""
    hm = pmap.height_map
    kernel = foot_kernel_cells(half_length, half_width, yaw, hm.cell_size)
    step = pmap.steppable.astype(np.uint8)
    # cells outside the map are unsafe: erode with a zero border
    fits = cv2.erode(step, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    heights = np.where(np.isfinite(hm.heights), hm.heights, 0.0).astype(np.float32)
    hi = cv2.dilate(heights, kernel, borderType=cv2.BORDER_REPLICATE)
    lo = cv2.erode(heights, kernel, borderType=cv2.BORDER_REPLICATE)
    return fits & ((hi - lo) < level_tolerance)


def grow_box(mask: np.ndarray, iy: int, ix: int, max_half_cells: int) -> tuple[int, int, int, int]:
    """Inclusive cell box ``(y0, y1, x0, x1)`` of ``mask`` cells containing the seed ``(iy, ix)`` (which must
    be in the mask), grown greedily: each round tries to add one row or column on each side (the side whose
    new line is wholly in the mask), at most ``max_half_cells`` from the seed."""
    ny, nx = mask.shape
    if not mask[iy, ix]:
        raise ValueError("the seed cell is not in the mask")
    y0 = y1 = iy
    x0 = x1 = ix
    grew = True
    while grew:
        grew = False
        if y0 > 0 and iy - y0 < max_half_cells and mask[y0 - 1, x0 : x1 + 1].all():
            y0 -= 1
            grew = True
        if y1 < ny - 1 and y1 - iy < max_half_cells and mask[y1 + 1, x0 : x1 + 1].all():
            y1 += 1
            grew = True
        if x0 > 0 and ix - x0 < max_half_cells and mask[y0 : y1 + 1, x0 - 1].all():
            x0 -= 1
            grew = True
        if x1 < nx - 1 and x1 - ix < max_half_cells and mask[y0 : y1 + 1, x1 + 1].all():
            x1 += 1
            grew = True
    return y0, y1, x0, x1


@dataclass(frozen=True)
class SafeRegion:
    """A safe foothold ``centre`` (3,: world x, y and the ground height, m) and the box ``lo``, ``hi`` (2,) of
    foot centres around it that are all safe; ``moved``: the desired foothold itself was not safe;
    ``distance`` (m) from the desired foothold to ``centre``."""

    centre: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    moved: bool
    distance: float

    def contains(self, xy, margin: float = 0.0) -> bool:
        xy = np.asarray(xy, float)[:2]
        return bool(np.all(xy >= self.lo - margin) and np.all(xy <= self.hi + margin))


def safe_region(pmap: PlannerMap, xy, mask: np.ndarray, max_move: float = 0.3, max_half_size: float = 0.1,
                level_tolerance: float = 0.01) -> SafeRegion | None:
    """The safe box for a desired foothold ``xy`` (2,): seeded at its own cell when that is safe, else at the
    nearest safe cell (exact Euclidean distance transform) within ``max_move`` (m); grown to at most
    ``max_half_size`` (m) about the seed over safe cells within ``level_tolerance`` (m) of the seed's height,
    and shrunk to the cell centres (every point of the box is the centre of a safe foot up to half a cell).
    None without a safe cell in reach."""
    hm = pmap.height_map
    xy = np.asarray(xy, float)[:2]
    if not mask.any():
        return None
    iy, ix, inside = hm.cell_index(xy)
    iy, ix, inside = int(iy[0]), int(ix[0]), bool(inside[0])
    if inside and mask[iy, ix]:
        sy, sx, moved = iy, ix, False
    else:
        if inside:
            _, (niy, nix) = ndimage.distance_transform_edt(~mask, return_indices=True)
            sy, sx = int(niy[iy, ix]), int(nix[iy, ix])
        else:
            cy, cx = np.nonzero(mask)
            k = int(np.argmin(np.sum((hm.cell_center(cy, cx) - xy) ** 2, axis=1)))
            sy, sx = int(cy[k]), int(cx[k])
        moved = True
    seed = hm.cell_center(sy, sx).reshape(2)
    centre_xy = xy if not moved else seed
    distance = float(np.hypot(*(centre_xy - xy)))
    if distance > max_move:
        return None
    with np.errstate(invalid="ignore"):
        level = mask & (np.abs(hm.heights - hm.heights[sy, sx]) < level_tolerance)
    y0, y1, x0, x1 = grow_box(level, sy, sx, max(int(np.floor(max_half_size / hm.cell_size)), 0))
    lo = hm.cell_center(y0, x0).reshape(2)
    hi = hm.cell_center(y1, x1).reshape(2)
    if not moved:  # the desired point's own cell: keep the point itself inside the box
        lo, hi = np.minimum(lo, xy), np.maximum(hi, xy)
    z = float(np.median(hm.heights[y0 : y1 + 1, x0 : x1 + 1]))
    return SafeRegion(np.array([centre_xy[0], centre_xy[1], z]), lo, hi, moved, distance)
