"""Height map on a world-aligned grid, and steppability (terrain gradient, kinematic reach, foot size).

Grid convention: ``heights[iy, ix]`` is the cell whose world ``(x, y)`` lies in
``[origin + (ix, iy) * cell_size, origin + (ix + 1, iy + 1) * cell_size)``; columns run along world x,
rows along world y. The origin is snapped to the global lattice of multiples of ``cell_size`` so that
maps built at different robot positions share cells (this is what makes fusion an index shift).
Unknown cells are ``NaN``.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
from scipy import ndimage


@dataclasses.dataclass(frozen=True)
class HeightMapConfig:
    """Grid and per-cell reduction.

    ``cell_size`` (m); ``extent`` (m, along world x and y) of the grid; ``offset`` (m) of the grid centre
    from the body position, in the body's heading frame (yaw only), so the map can look ahead;
    ``quantile`` in [0, 1] of the z of the points in a cell (0.5 = median; higher is more conservative
    about obstacles); ``fill_distance`` (m): unknown cells within this distance of a measured cell take
    its height (closes the gaps between sparse far-away pixels; 0 disables).
    """

    cell_size: float = 0.02
    extent: tuple[float, float] = (1.6, 1.2)
    offset: tuple[float, float] = (0.4, 0.0)
    quantile: float = 0.5
    fill_distance: float = 0.03

    def __post_init__(self):
        if not (np.isfinite(self.cell_size) and self.cell_size > 0):
            raise ValueError(f"cell_size must be positive, got {self.cell_size}")
        if len(self.extent) != 2 or not all(np.isfinite(e) and e >= self.cell_size for e in self.extent):
            raise ValueError(f"extent must be two lengths >= cell_size, got {self.extent}")
        if len(self.offset) != 2 or not all(np.isfinite(self.offset)):
            raise ValueError(f"offset must be two finite numbers, got {self.offset}")
        if not 0.0 <= self.quantile <= 1.0:
            raise ValueError(f"quantile must be in [0, 1], got {self.quantile}")
        if not (np.isfinite(self.fill_distance) and self.fill_distance >= 0):
            raise ValueError(f"fill_distance must be >= 0, got {self.fill_distance}")

    @property
    def shape(self) -> tuple[int, int]:
        """Grid shape ``(ny, nx)``."""
        return (int(round(self.extent[1] / self.cell_size)), int(round(self.extent[0] / self.cell_size)))


@dataclasses.dataclass(frozen=True, eq=False)
class HeightMap:
    """``heights`` (ny, nx) in m (NaN = unknown), ``counts`` (ny, nx) points per cell (0 = unknown or only
    filled), ``origin`` (2,) world xy (m) of the corner of cell (0, 0), ``cell_size`` (m)."""

    heights: np.ndarray
    counts: np.ndarray
    origin: np.ndarray
    cell_size: float

    @property
    def shape(self) -> tuple[int, int]:
        return self.heights.shape

    @property
    def known(self) -> np.ndarray:
        return np.isfinite(self.heights)

    def cell_index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(iy, ix, inside)``: integer cell indices of (N, 2) world points, and whether on the map."""
        xy = np.atleast_2d(np.asarray(xy, dtype=float))
        ij = np.floor((xy - self.origin) / self.cell_size).astype(np.int64)
        ny, nx = self.shape
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        return ij[:, 1], ij[:, 0], inside

    def cell_center(self, iy, ix) -> np.ndarray:
        """(N, 2) world xy of cell centres."""
        return self.origin + (np.stack([np.asarray(ix), np.asarray(iy)], axis=-1) + 0.5) * self.cell_size

    def centers(self) -> tuple[np.ndarray, np.ndarray]:
        """(ny, nx) arrays of the world x and y of every cell centre."""
        ny, nx = self.shape
        x = self.origin[0] + (np.arange(nx) + 0.5) * self.cell_size
        y = self.origin[1] + (np.arange(ny) + 0.5) * self.cell_size
        return np.meshgrid(x, y)

    def height_at(self, xy: np.ndarray, default: float = np.nan) -> np.ndarray:
        """(N,) height of the cells containing (N, 2) points; ``default`` off the map or where unknown."""
        iy, ix, inside = self.cell_index(xy)
        out = np.full(len(iy), float(default))
        h = self.heights[iy[inside], ix[inside]]
        out[inside] = np.where(np.isfinite(h), h, default)
        return out


def grid_origin(center_xy: np.ndarray, config: HeightMapConfig) -> np.ndarray:
    """World xy of the corner of cell (0, 0) for a grid centred near ``center_xy``, snapped to the lattice."""
    ny, nx = config.shape
    corner = np.asarray(center_xy, dtype=float) - 0.5 * config.cell_size * np.array([nx, ny])
    return np.round(corner / config.cell_size) * config.cell_size


def reduce_cells(points: np.ndarray, origin: np.ndarray, shape: tuple[int, int], cell_size: float,
                 quantile: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell ``quantile`` of the z of (N, 3) world points (linear interpolation between order statistics).

    Vectorized: points are sorted by (cell, z) once; no Python loop over points or cells.
    Returns ``heights`` (ny, nx) with NaN for empty cells and ``counts`` (ny, nx).
    """
    ny, nx = shape
    pts = np.asarray(points, dtype=float)
    ij = np.floor((pts[:, :2] - origin) / cell_size)
    ok = np.isfinite(pts).all(axis=1) & (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
    flat = (ij[ok, 1] * nx + ij[ok, 0]).astype(np.int64)
    z = pts[ok, 2]
    order = np.lexsort((z, flat))
    flat, z = flat[order], z[order]
    counts = np.bincount(flat, minlength=ny * nx)
    starts = np.cumsum(counts) - counts
    heights = np.full(ny * nx, np.nan)
    cells = np.flatnonzero(counts)
    if len(cells):
        pos = quantile * (counts[cells] - 1)
        lo = np.floor(pos).astype(np.int64)
        hi = np.minimum(lo + 1, counts[cells] - 1)
        frac = pos - lo
        z_lo, z_hi = z[starts[cells] + lo], z[starts[cells] + hi]
        heights[cells] = z_lo + frac * (z_hi - z_lo)
    return heights.reshape(ny, nx), counts.reshape(ny, nx)


def fill_small_gaps(heights: np.ndarray, max_cells: float) -> np.ndarray:
    """Copy into every unknown cell within ``max_cells`` (cell units) of a known cell that cell's height."""
    known = np.isfinite(heights)
    if max_cells <= 0 or known.all() or not known.any():
        return heights
    dist, (iy, ix) = ndimage.distance_transform_edt(~known, return_indices=True)
    fill = ~known & (dist <= max_cells)
    out = heights.copy()
    out[fill] = heights[iy[fill], ix[fill]]
    return out


def build_height_map(points_world: np.ndarray, center_xy: np.ndarray, config: HeightMapConfig) -> HeightMap:
    """Height map of (N, 3) world points on the grid of ``config`` centred near ``center_xy`` (2,)."""
    origin = grid_origin(center_xy, config)
    heights, counts = reduce_cells(points_world, origin, config.shape, config.cell_size, config.quantile)
    heights = fill_small_gaps(heights, config.fill_distance / config.cell_size)
    return HeightMap(heights, counts, origin, config.cell_size)


@dataclasses.dataclass(frozen=True)
class SteppabilityConfig:
    """``max_slope`` (m/m) of the terrain gradient; reach ``step_up`` / ``step_down`` (m) about the stance
    foot height, or, without one, the leg length range ``leg_min``..``leg_max`` (m) below the body origin;
    ``foot_radius`` (m): the steppable region is eroded by a disc of this radius; ``fit_half_length`` and
    ``fit_half_width`` (m; 0 = off): then only cells under a foot rectangle of these half sizes that fits
    wholly on the eroded region at one of ``fit_headings`` headings in [0, pi) stay steppable (a
    morphological opening), so a patch too small for the foot, such as the floor of a small hole, is not
    steppable."""

    max_slope: float = 0.5
    step_up: float = 0.25
    step_down: float = 0.25
    leg_min: float = 0.55
    leg_max: float = 1.10
    foot_radius: float = 0.06
    fit_half_length: float = 0.0
    fit_half_width: float = 0.0
    fit_headings: int = 4

    def __post_init__(self):
        for name in ("max_slope", "step_up", "step_down", "leg_min", "leg_max", "foot_radius",
                     "fit_half_length", "fit_half_width"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"SteppabilityConfig.{name} must be finite and >= 0, got {value}")
        if self.leg_min > self.leg_max:
            raise ValueError(f"need leg_min <= leg_max, got {self.leg_min} > {self.leg_max}")
        if not (isinstance(self.fit_headings, int) and self.fit_headings >= 1):
            raise ValueError(f"SteppabilityConfig.fit_headings must be an int >= 1, got {self.fit_headings}")

    def reach(self, stance_foot_height: float | None, body_height: float) -> tuple[float, float]:
        """Reachable terrain height interval ``(low, high)`` in m."""
        if stance_foot_height is not None:
            return (stance_foot_height - self.step_down, stance_foot_height + self.step_up)
        return (body_height - self.leg_max, body_height - self.leg_min)


def terrain_gradient(heights: np.ndarray, cell_size: float) -> np.ndarray:
    """(ny, nx) gradient magnitude (m/m) by 3x3 Sobel; NaN where any cell of the 3x3 stencil is unknown.

    The 3x3 Sobel kernel sums to 8 * cell_size * dh/dx on a linear ramp, hence the scaling.
    """
    known = np.isfinite(heights)
    h = np.where(known, heights, 0.0)
    gx = cv2.Sobel(h, cv2.CV_64F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.Sobel(h, cv2.CV_64F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE)
    grad = np.hypot(gx, gy) / (8.0 * cell_size)
    stencil_known = cv2.erode(known.astype(np.uint8), np.ones((3, 3), np.uint8),
                              borderType=cv2.BORDER_REPLICATE)
    grad[stencil_known == 0] = np.nan
    return grad


def foot_kernel(foot_radius: float, cell_size: float) -> np.ndarray | None:
    """Disc structuring element of radius ``foot_radius`` (m) in cells, or None when under half a cell."""
    k = int(math.floor(foot_radius / cell_size + 0.5))
    if k <= 0:
        return None
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * k + 1, 2 * k + 1))


def foot_kernel_cells(half_length: float, half_width: float, yaw: float, cell_size: float) -> np.ndarray:
    """(k, k) uint8 structuring element: the cells covered by a foot rectangle (m) rotated by ``yaw`` (rad),
    centred on the kernel's middle cell (an odd size)."""
    if not (half_length >= 0 and half_width >= 0 and cell_size > 0):
        raise ValueError("need half_length, half_width >= 0 and cell_size > 0")
    reach = np.hypot(half_length, half_width)
    n = int(np.ceil(reach / cell_size))
    g = np.arange(-n, n + 1) * cell_size
    X, Y = np.meshgrid(g, g)  # rows: y, columns: x (the height map's layout)
    c, s = np.cos(yaw), np.sin(yaw)
    along = c * X + s * Y
    across = -s * X + c * Y
    half = 0.5 * cell_size + 1e-9  # a cell counts when the rectangle comes within half a cell of its centre
    inside = (np.abs(along) <= half_length + half) & (np.abs(across) <= half_width + half)
    return inside.astype(np.uint8)


def _terrain_ok(heights, grad, reach, config) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.isfinite(grad) & (grad <= config.max_slope) & (heights >= reach[0]) & (heights <= reach[1])


def terrain_hazard(height_map: HeightMap, gradient: np.ndarray, reach: tuple[float, float],
                   config: SteppabilityConfig) -> np.ndarray:
    """(ny, nx) bool: known cells that are not steppable for a reason in the terrain itself (gradient above
    ``max_slope``, unknown neighbours, height outside ``reach``), before the foot-disc erosion. Unlike
    ``~steppable`` it does not mark the ring within ``foot_radius`` of the map's edge or of a hazard: the
    obstacles, for planning a path around them."""
    return height_map.known & ~_terrain_ok(height_map.heights, gradient, reach, config)


def steppable_mask(height_map: HeightMap, reach: tuple[float, float], config: SteppabilityConfig
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``(steppable, gradient)``: (ny, nx) bool and m/m. Not steppable: unknown, gradient above
    ``max_slope``, height outside ``reach``; then eroded by the foot disc (off-map = not steppable) and,
    with ``config.fit_half_length`` > 0, opened by the foot rectangle (:func:`foot_fit_mask`)."""
    grad = terrain_gradient(height_map.heights, height_map.cell_size)
    ok = _terrain_ok(height_map.heights, grad, reach, config)
    kernel = foot_kernel(config.foot_radius, height_map.cell_size)
    if kernel is not None:
        ok = cv2.erode(ok.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        ok = ok.astype(bool)
    if config.fit_half_length > 0:
        ok = foot_fit_mask(ok, config.fit_half_length, config.fit_half_width, height_map.cell_size,
                           config.fit_headings)
    return ok, grad


def foot_holding_regions(mask: np.ndarray, half_length: float, half_width: float, yaw: float,
                         cell_size: float) -> np.ndarray:
    """(ny, nx) bool: the cells of ``mask`` in its connected regions (8-connected) that hold a whole
    ``half_length`` × ``half_width`` (m) foot rectangle at heading ``yaw`` (rad) somewhere: a pothole's
    floor too small for the foot drops out whole, while the top around it keeps even its narrow strips and
    the cells by a rim (unlike :func:`foot_fit_mask`, which keeps only the cells a fitted foot covers)."""
    m = np.asarray(mask, bool)
    kernel = foot_kernel_cells(half_length, half_width, yaw, cell_size)
    centres = cv2.erode(m.astype(np.uint8), kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    n, labels = cv2.connectedComponents(m.astype(np.uint8), connectivity=8)
    holding = np.zeros(n, bool)
    holding[np.unique(labels[centres.astype(bool)])] = True
    holding[0] = False  # label 0 is the background (not in mask)
    return holding[labels] & m


def foot_fit_mask(mask: np.ndarray, half_length: float, half_width: float, cell_size: float,
                  headings: int = 4) -> np.ndarray:
    """(ny, nx) bool: the cells of ``mask`` covered by a ``half_length`` × ``half_width`` (m) foot rectangle
    that lies wholly in ``mask`` at one of ``headings`` headings ``k pi / headings``: the union of the
    morphological openings by the rotated foot (cells off the grid count as outside ``mask``)."""
    m = mask.astype(np.uint8)
    out = np.zeros(mask.shape, bool)
    for k in range(headings):
        kernel = foot_kernel_cells(half_length, half_width, k * np.pi / headings, cell_size)
        centres = cv2.erode(m, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        out |= cv2.dilate(centres, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    return out & mask
