"""Foothold planner (Kim et al. 2020, report section 2.6): depth image -> height map -> steppable cells ->
footholds.

``update`` turns one depth image into a world-frame height map (fused with the previous map where the new
image has no data, when ``config.fuse``), classifies cells, and precomputes for every cell the nearest
steppable cell (exact Euclidean distance transform with indices). ``query(xy)`` then answers in O(1):

* in a steppable cell: ``Foothold(xyz=(x, y, cell height), moved=False, status="ok")``;
* elsewhere: the centre of the nearest steppable cell with its height, ``moved=True, status="moved"``;
* with no steppable cell within ``config.max_move`` (or no map yet): ``ok=False`` with
  ``status="no_steppable"`` (or ``"no_map"``) and ``z = NaN``; ``Foothold.require()`` or
  ``query(xy, strict=True)`` raise :class:`NoFootholdError` instead.

Bad input to ``update`` (wrong shape, empty, no finite depth in range, bad pose) raises ``ValueError`` and
leaves the planner's current map untouched.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from scipy import ndimage

from perception.camera import PinholeCamera
from perception.heightmap import (
    HeightMap,
    HeightMapConfig,
    SteppabilityConfig,
    fill_small_gaps,
    grid_origin,
    reduce_cells,
    steppable_mask,
    terrain_hazard,
)
from perception.transforms import Extrinsics, as_transform, transform_points


class NoFootholdError(LookupError):
    """No steppable cell within reach of the queried point (or no map yet)."""


@dataclasses.dataclass(frozen=True)
class FootholdPlannerConfig:
    """``height_map`` grid, ``steppability`` thresholds, ``max_move`` (m): farthest a nominal foothold may be
    moved; ``min_depth``/``max_depth`` (m): depth range trusted (``None`` = camera's near/far, pixels at
    ``far`` are "nothing hit"); ``fuse``: keep old cells the new image does not see."""

    height_map: HeightMapConfig = HeightMapConfig()
    steppability: SteppabilityConfig = SteppabilityConfig()
    max_move: float = 0.3
    min_depth: float | None = None
    max_depth: float | None = 3.0
    fuse: bool = True

    def __post_init__(self):
        if not isinstance(self.height_map, HeightMapConfig):
            raise ValueError("height_map must be a HeightMapConfig")
        if not isinstance(self.steppability, SteppabilityConfig):
            raise ValueError("steppability must be a SteppabilityConfig")
        if not (np.isfinite(self.max_move) and self.max_move >= 0):
            raise ValueError(f"max_move must be >= 0, got {self.max_move}")
        for name in ("min_depth", "max_depth"):
            value = getattr(self, name)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be None or positive, got {value}")


@dataclasses.dataclass(frozen=True)
class Foothold:
    """``xyz`` (3,) world foothold (z NaN when not ok), ``moved`` (left the queried cell), ``status`` one of
    ``"ok"``, ``"moved"``, ``"no_steppable"``, ``"no_map"``, ``distance`` (m) moved in the plane."""

    xyz: np.ndarray
    moved: bool
    status: str
    distance: float = 0.0

    @property
    def ok(self) -> bool:
        return self.status in ("ok", "moved")

    @property
    def steppable(self) -> bool:
        return self.ok

    def require(self) -> Foothold:
        """Return self, or raise :class:`NoFootholdError` when there is no foothold."""
        if not self.ok:
            raise NoFootholdError(f"no steppable foothold near ({self.xyz[0]:.3f}, {self.xyz[1]:.3f}): "
                                  f"{self.status}")
        return self


@dataclasses.dataclass(frozen=True, eq=False)
class PlannerMap:
    """One consistent snapshot published by ``update``: the height map, steppable mask (ny, nx),
    gradient (m/m), reach interval, and the nearest steppable cell of every cell (``nearest_iy/ix``)."""

    height_map: HeightMap
    raw_heights: np.ndarray
    steppable: np.ndarray
    gradient: np.ndarray
    reach: tuple[float, float]
    nearest_iy: np.ndarray | None
    nearest_ix: np.ndarray | None


class FootholdPlanner:
    """Depth image -> footholds. See the module docstring for the query contract."""

    def __init__(self, config: FootholdPlannerConfig | None = None):
        self.config = config if config is not None else FootholdPlannerConfig()
        self._map: PlannerMap | None = None

    # -- state -------------------------------------------------------------------------------------
    @property
    def map(self) -> PlannerMap | None:
        """The last valid snapshot (None before the first successful update)."""
        return self._map

    @property
    def height_map(self) -> HeightMap | None:
        return None if self._map is None else self._map.height_map

    def reset(self) -> None:
        self._map = None

    # -- update ------------------------------------------------------------------------------------
    def world_points(self, depth: np.ndarray, camera: PinholeCamera, extrinsics: Extrinsics,
                     body_pose) -> np.ndarray:
        """(N, 3) world points of the valid pixels of ``depth``; raises ValueError on bad input."""
        return self._world_points(depth, camera, extrinsics, as_transform(body_pose))

    def _world_points(self, depth, camera, extrinsics, world_from_body: np.ndarray,
                      ignore: np.ndarray | None = None) -> np.ndarray:
        if not isinstance(camera, PinholeCamera):
            raise ValueError(f"camera must be a PinholeCamera, got {type(camera).__name__}")
        if not isinstance(extrinsics, Extrinsics):
            raise ValueError(f"extrinsics must be an Extrinsics, got {type(extrinsics).__name__}")
        depth = np.asarray(depth, dtype=float)
        if depth.size == 0:
            raise ValueError("depth image is empty")
        if depth.shape != camera.shape:
            raise ValueError(f"depth image has shape {depth.shape}, the camera expects {camera.shape}")
        lo = self.config.min_depth if self.config.min_depth is not None else camera.near
        hi = min(self.config.max_depth or np.inf, camera.far * (1 - 1e-6))
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(depth) & (depth >= lo) & (depth < hi)
        if not valid.any():
            raise ValueError(f"depth image has no finite depth in [{lo:.3g}, {hi:.3g}) m")
        if ignore is not None:
            valid &= ~ignore
        points_cam = camera.rays()[valid] * depth[valid][:, None]
        return transform_points(world_from_body @ extrinsics.matrix(), points_cam)

    def update(self, depth: np.ndarray, camera: PinholeCamera, extrinsics: Extrinsics, body_pose,
               stance_foot_height: float | None = None, ignore: np.ndarray | None = None,
               exclude: Sequence[tuple[np.ndarray, float]] = ()) -> PlannerMap:
        """Build the map from a metric depth image (H, W) (m, along the optical axis, see
        :mod:`perception.camera`), the camera's ``extrinsics`` and the ``body_pose`` (4x4 world-from-body or
        ``(position, quaternion xyzw)``). ``stance_foot_height`` (m) sets the kinematic reach; without it the
        reach is the leg-length range below the body. Self-filtering (the robot's own legs in view):
        ``ignore`` (H, W) bool marks pixels to drop (e.g. a segmentation mask of the robot), ``exclude`` is a
        list of world spheres ``(center (3,), radius m)`` whose points are dropped (e.g. around the feet and
        knees). Returns the new snapshot."""
        if stance_foot_height is not None and not np.isfinite(stance_foot_height):
            raise ValueError(f"stance_foot_height must be finite or None, got {stance_foot_height}")
        T = as_transform(body_pose)
        if ignore is not None:
            ignore = np.asarray(ignore, dtype=bool)
            if ignore.shape != camera.shape:
                raise ValueError(f"ignore mask has shape {ignore.shape}, the camera expects {camera.shape}")
        points = self._world_points(depth, camera, extrinsics, T, ignore)
        if len(exclude):
            centers = np.array([np.asarray(c, dtype=float).reshape(3) for c, _ in exclude])
            radii = np.array([float(r) for _, r in exclude])
            if not (np.all(np.isfinite(centers)) and np.all(np.isfinite(radii))):
                raise ValueError("exclude spheres must be finite")
            d2 = np.sum((points[:, None, :] - centers[None]) ** 2, axis=2)
            points = points[np.all(d2 > radii ** 2, axis=1)]
        cfg = self.config.height_map
        yaw = np.arctan2(T[1, 0], T[0, 0])
        c, s = np.cos(yaw), np.sin(yaw)
        ox, oy = cfg.offset
        center = T[:2, 3] + np.array([c * ox - s * oy, s * ox + c * oy])
        origin = grid_origin(center, cfg)
        raw, counts = reduce_cells(points, origin, cfg.shape, cfg.cell_size, cfg.quantile)
        if self.config.fuse and self._map is not None:
            raw, counts = _fuse(self._map, raw, counts, origin)
        reach = self.config.steppability.reach(
            None if stance_foot_height is None else float(stance_foot_height), float(T[2, 3]))
        return self._publish(raw, counts, origin, reach)

    def assume_flat(self, center_xy, height: float, radius: float) -> PlannerMap:
        """Mark the unknown cells within ``radius`` (m) of world ``center_xy`` as ground at ``height`` (m): a
        prior for the ground under a robot standing still at reset, which its camera cannot see. Measured
        cells are kept; later images overwrite the prior where they see it. Without a map yet, a map centred
        at ``center_xy`` is created, with the reach about ``height``."""
        center_xy = np.asarray(center_xy, dtype=float).reshape(2)
        finite = np.all(np.isfinite(center_xy)) and np.isfinite(height) and np.isfinite(radius)
        if not (finite and radius >= 0):
            raise ValueError("assume_flat needs a finite center, height and radius >= 0")
        cfg = self.config.height_map
        if self._map is None:
            origin = grid_origin(center_xy, cfg)
            raw = np.full(cfg.shape, np.nan)
            counts = np.zeros(cfg.shape, dtype=np.int64)
            reach = self.config.steppability.reach(float(height), np.nan)
        else:
            origin = self._map.height_map.origin
            raw, counts = self._map.raw_heights.copy(), self._map.height_map.counts
            reach = self._map.reach
        hm = HeightMap(raw, counts, origin, cfg.cell_size)
        xs, ys = hm.centers()
        disc = (xs - center_xy[0]) ** 2 + (ys - center_xy[1]) ** 2 <= radius ** 2
        raw[disc & ~np.isfinite(raw)] = float(height)
        return self._publish(raw, counts, origin, reach)

    def _publish(self, raw: np.ndarray, counts: np.ndarray, origin: np.ndarray, reach: tuple[float, float]
                 ) -> PlannerMap:
        """Fill gaps, classify, precompute nearest steppable cells and swap the snapshot in (atomically)."""
        cfg = self.config.height_map
        heights = fill_small_gaps(raw, cfg.fill_distance / cfg.cell_size)
        hmap = HeightMap(heights, counts, origin, cfg.cell_size)
        steppable, grad = steppable_mask(hmap, reach, self.config.steppability)
        if steppable.any():
            _, (niy, nix) = ndimage.distance_transform_edt(~steppable, return_indices=True)
        else:
            niy = nix = None
        self._map = PlannerMap(hmap, raw, steppable, grad, reach, niy, nix)
        return self._map

    # -- queries -----------------------------------------------------------------------------------
    def query(self, xy, strict: bool = False) -> Foothold:
        """Foothold for a nominal world ``xy`` (2,) (see module docstring); ``strict`` raises instead of
        returning ``ok=False``."""
        xy = np.asarray(xy, dtype=float).reshape(-1)[:2]
        if xy.shape != (2,) or not np.all(np.isfinite(xy)):
            raise ValueError(f"query point must be a finite (x, y), got {xy}")
        result = self._query(xy)
        return result.require() if strict else result

    def _query(self, xy: np.ndarray) -> Foothold:
        m = self._map
        if m is None:
            return Foothold(np.array([xy[0], xy[1], np.nan]), False, "no_map", np.inf)
        hm = m.height_map
        iy, ix, inside = hm.cell_index(xy)
        iy, ix, inside = int(iy[0]), int(ix[0]), bool(inside[0])
        if inside and m.steppable[iy, ix]:
            return Foothold(np.array([xy[0], xy[1], hm.heights[iy, ix]]), False, "ok", 0.0)
        if m.nearest_iy is None:
            return Foothold(np.array([xy[0], xy[1], np.nan]), False, "no_steppable", np.inf)
        if inside:
            ty, tx = int(m.nearest_iy[iy, ix]), int(m.nearest_ix[iy, ix])
        else:  # off the map: nearest steppable cell centre by brute force
            sy, sx = np.nonzero(m.steppable)
            k = int(np.argmin(np.sum((hm.cell_center(sy, sx) - xy) ** 2, axis=1)))
            ty, tx = int(sy[k]), int(sx[k])
        target = hm.cell_center(ty, tx)
        distance = float(np.hypot(*(target - xy)))
        if distance > self.config.max_move:
            return Foothold(np.array([xy[0], xy[1], np.nan]), False, "no_steppable", distance)
        return Foothold(np.array([target[0], target[1], hm.heights[ty, tx]]), True, "moved", distance)

    def height(self, xy, y: float | None = None, default: float = np.nan) -> float | np.ndarray:
        """Terrain height (m) of the map cell at world ``xy`` ((2,) -> float, (N, 2) -> (N,)), or at
        ``(x, y)`` given as two floats (so ``ground_height=planner.height`` fits ``ocp.SrbdMpc.solve``);
        ``default`` where unknown, off the map or before the first update (NaN: the MPC reports invalid
        input; ``functools.partial(planner.height, default=h)`` falls back to ``h``)."""
        if y is not None:
            xy = (float(xy), float(y))
        xy = np.asarray(xy, dtype=float)
        single = xy.ndim == 1
        pts = xy.reshape(-1, 2)
        if self._map is None:
            out = np.full(len(pts), float(default))
        else:
            out = self._map.height_map.height_at(pts, default)
        return float(out[0]) if single else out

    def hazard(self) -> np.ndarray | None:
        """(ny, nx) bool of the current map: its obstacles (``perception.heightmap.terrain_hazard``), or
        None before the first update."""
        m = self._map
        if m is None:
            return None
        return terrain_hazard(m.height_map, m.gradient, m.reach, self.config.steppability)

    def is_steppable(self, xy) -> np.ndarray:
        """(N,) bool: the cells of (N, 2) world points are steppable (False off the map / before update)."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        if self._map is None:
            return np.zeros(len(pts), bool)
        iy, ix, inside = self._map.height_map.cell_index(pts)
        out = np.zeros(len(pts), bool)
        out[inside] = self._map.steppable[iy[inside], ix[inside]]
        return out


def _fuse(previous: PlannerMap, raw: np.ndarray, counts: np.ndarray, origin: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray]:
    """Keep the previous map's measured cells where the new image has none (both grids on one lattice)."""
    old = previous.height_map
    cell = old.cell_size
    shift = np.round((old.origin - origin) / cell).astype(int)  # new index of old cell (0, 0): (dx, dy)
    ny, nx = raw.shape
    oy, ox = previous.raw_heights.shape
    # overlap in new-grid indices
    x0, x1 = max(0, shift[0]), min(nx, shift[0] + ox)
    y0, y1 = max(0, shift[1]), min(ny, shift[1] + oy)
    if x0 >= x1 or y0 >= y1:
        return raw, counts
    old_raw = previous.raw_heights[y0 - shift[1]:y1 - shift[1], x0 - shift[0]:x1 - shift[0]]
    old_counts = old.counts[y0 - shift[1]:y1 - shift[1], x0 - shift[0]:x1 - shift[0]]
    raw, counts = raw.copy(), counts.copy()
    window = raw[y0:y1, x0:x1]
    take = ~np.isfinite(window) & np.isfinite(old_raw)
    window[take] = old_raw[take]
    counts[y0:y1, x0:x1][take] = old_counts[take]
    return raw, counts
