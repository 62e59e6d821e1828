"""Multi-step footstep planning on the height map: the next ``K`` footholds chosen together.

Moving one foothold at a time round a hole that blocks a foot's line gives step sequences no gait can
follow: a short step, then a 0.6 m one over the hole, then one backwards (potholes seed 15). Here the next
``K`` footholds are chosen jointly, by dynamic programming (Viterbi) over a grid of candidate foot centres
round each nominal foothold:

- a candidate is *safe* when the whole foot lies on steppable, level cells (:func:`footstep_masks`); a foot
  that touches only unseen cells costs ``unknown_cost`` (the far steps lie beyond what the camera has seen
  yet); one touching a known bad cell costs ``blocked_cost`` (large but finite, so a plan always exists
  and the least bad one is taken when nothing is safe);
- node cost: ``nominal_weight`` · |p_k − nominal_k|² (+ ``previous_weight`` · |p_0 − previous|² on the first
  step, against flip-flopping between re-plans);
- edge cost: ``step_weight`` · |(p_k − p_{k−1}) − (nominal_k − nominal_{k−1})|², the step vector kept close to
  the nominal one; in both, the along-heading part of the squared norm is scaled by ``along_scale`` (at a
  fixed step time, a shorter or longer step is a change of speed);
- a step outside the kinematic box (in the heading frame: ``min_width`` to ``max_width`` across, on the
  swing foot's own side, and ``min_along`` to ``max_along`` along) costs ``box_cost`` more: when the CoM
  asks for a step outside it (a capture step), the plan still keeps to safe cells.

Arrays only (numpy, OpenCV); nothing here knows the robot. The exact optimum of this discrete problem is
checked against brute-force enumeration in ``tests/test_footsteps.py``. Handed to the MPC as pins or boxes
(``srbd.stack.StackConfig.footstep_plan``) it did not make the potholes walk better: a kinematic plan moves
feet away from where the CoM dynamics want them (issue 11's note has the measurements).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from perception.planner import PlannerMap
from perception.regions import foot_kernel_cells, safe_centre_mask


@dataclass(frozen=True)
class FootstepPlannerConfig:
    """Candidate grid (``radius``, ``spacing`` in m round each nominal foothold), costs (weights in 1/m²,
    penalties dimensionless) and the kinematic step box (m, heading frame; widths on the swing side)."""

    radius: float = 0.25
    spacing: float = 0.025
    nominal_weight: float = 1.0
    step_weight: float = 1.0
    previous_weight: float = 1.0
    along_scale: float = 1.0
    unknown_cost: float = 0.002
    blocked_cost: float = 100.0
    box_cost: float = 10.0
    min_width: float = 0.08
    max_width: float = 0.5
    min_along: float = -0.3
    max_along: float = 0.6

    def __post_init__(self):
        if not (self.radius >= 0 and self.spacing > 0):
            raise ValueError(f"need radius >= 0 and spacing > 0, got {self.radius}, {self.spacing}")
        for name in ("nominal_weight", "step_weight", "previous_weight", "along_scale", "unknown_cost",
                     "blocked_cost", "box_cost"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        if not (self.min_width <= self.max_width and self.min_along <= self.max_along):
            raise ValueError("the step box needs min_width <= max_width and min_along <= max_along")


@dataclass(frozen=True)
class FootstepPlan:
    """``footholds`` (K, 2) world xy (m); ``status`` (K,) per step: 0 safe, 1 on unseen cells, 2 blocked;
    ``in_box`` (K,) the step lies in the kinematic step box; ``cost`` of the plan (the DP objective)."""

    footholds: np.ndarray
    status: np.ndarray
    in_box: np.ndarray
    cost: float

    @property
    def feasible(self) -> bool:
        """Every step within the step box."""
        return bool(np.all(self.in_box))

    @property
    def safe(self) -> bool:
        """Every step within the step box and on seen, safe cells."""
        return bool(self.feasible and np.all(self.status == 0))


def footstep_masks(pmap: PlannerMap, half_length: float, half_width: float, yaw: float = 0.0,
                   level_tolerance: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """(ny, nx) bool masks of foot centres: ``safe`` (:func:`perception.regions.safe_centre_mask`: the whole
    foot on seen steppable cells level to ``level_tolerance`` m) and ``possible`` (the same with unseen cells
    counted as steppable and left out of the level check: the foot touches no known bad cell)."""
    hm = pmap.height_map
    safe = safe_centre_mask(pmap, half_length, half_width, yaw, level_tolerance)
    kernel = foot_kernel_cells(half_length, half_width, yaw, hm.cell_size)
    known = np.isfinite(hm.heights)
    ok = (pmap.steppable | ~known).astype(np.uint8)
    fits = cv2.erode(ok, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=1).astype(bool)
    big = 1e6  # unseen cells: below every height for the max filter, above every one for the min filter
    h = hm.heights.astype(np.float32)
    hi = cv2.dilate(np.where(known, h, -big).astype(np.float32), kernel, borderType=cv2.BORDER_CONSTANT,
                    borderValue=-big)
    lo = cv2.erode(np.where(known, h, big).astype(np.float32), kernel, borderType=cv2.BORDER_CONSTANT,
                   borderValue=big)
    level = (hi - lo < level_tolerance) | (hi < -big / 2)  # (no known cell under the foot: level)
    return safe, fits & level | safe


def _lookup(pmap: PlannerMap, safe: np.ndarray, possible: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(N,) status of foot centres ``xy`` (N, 2): 0 safe, 1 unseen (also off the map), 2 blocked."""
    iy, ix, inside = pmap.height_map.cell_index(xy)
    status = np.ones(len(xy), dtype=int)
    iy, ix = iy[inside], ix[inside]
    status[inside] = np.where(safe[iy, ix], 0, np.where(possible[iy, ix], 1, 2))
    return status


def plan_footsteps(pmap: PlannerMap, safe: np.ndarray, possible: np.ndarray, start_xy, first_side: int,
                   nominal, yaw: float = 0.0, config: FootstepPlannerConfig | None = None,
                   previous=None) -> FootstepPlan:
    """The next ``K`` footholds from the stance foot at ``start_xy`` (2,), the first one by the foot on side
    ``first_side`` (+1 left, −1 right; the sides then alternate), near ``nominal`` (K, 2) world xy (m), with
    the masks of :func:`footstep_masks` for heading ``yaw`` (rad). ``previous`` (2,): the first foothold of
    the last plan (or None)."""
    cfg = config or FootstepPlannerConfig()
    nominal = np.asarray(nominal, float).reshape(-1, 2)
    start = np.asarray(start_xy, float).reshape(2)
    if not (np.all(np.isfinite(nominal)) and np.all(np.isfinite(start))):
        raise ValueError("plan_footsteps needs finite start_xy and nominal footholds")
    if first_side not in (1, -1):
        raise ValueError(f"first_side must be +1 (left) or -1 (right), got {first_side}")
    n = int(np.floor(cfg.radius / cfg.spacing + 1e-9))
    g = np.arange(-n, n + 1) * cfg.spacing
    offsets = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    offsets = offsets[np.hypot(offsets[:, 0], offsets[:, 1]) <= cfg.radius + 1e-9]
    along = np.array([np.cos(yaw), np.sin(yaw)])
    left = np.array([-along[1], along[0]])
    penalty = np.array([0.0, cfg.unknown_cost, cfg.blocked_cost])
    metric = np.outer(along, along) * cfg.along_scale + np.outer(left, left)  # |v|² with along scaled

    def sq(v):  # (..., 2) -> (...): the scaled squared norm
        return np.einsum("...i,ij,...j->...", v, metric, v)

    cands, statuses, back, boxes = [], [], [], []
    total = None
    prev_pts, prev_nom = start[None, :], start
    for k, nom in enumerate(nominal):
        pts = nom + offsets
        status = _lookup(pmap, safe, possible, pts)
        node = cfg.nominal_weight * sq(offsets) + penalty[status]
        if k == 0 and previous is not None:
            node = node + cfg.previous_weight * np.sum((pts - np.asarray(previous, float)[:2]) ** 2, axis=1)
        d = pts[None, :, :] - prev_pts[:, None, :]  # (P, C, 2) step vectors
        side = first_side * (1 if k % 2 == 0 else -1)
        across = side * (d @ left)
        ahead = d @ along
        allowed = ((across >= cfg.min_width) & (across <= cfg.max_width)
                   & (ahead >= cfg.min_along) & (ahead <= cfg.max_along))
        edge = cfg.step_weight * sq(d - (nom - prev_nom))
        edge = np.where(allowed, edge, edge + cfg.box_cost)
        acc = edge if total is None else total[:, None] + edge
        best = np.argmin(acc, axis=0)
        total = acc[best, np.arange(len(pts))] + node
        cands.append(pts)
        statuses.append(status)
        back.append(best)
        boxes.append(allowed[best, np.arange(len(pts))])
        prev_pts, prev_nom = pts, nom
    if total is None:
        return FootstepPlan(np.zeros((0, 2)), np.zeros(0, dtype=int), np.zeros(0, dtype=bool), 0.0)
    j = int(np.argmin(total))
    chosen = [j]
    for k in range(len(nominal) - 1, 0, -1):
        chosen.append(int(back[k][chosen[-1]]))
    chosen.reverse()
    footholds = np.array([cands[k][c] for k, c in enumerate(chosen)])
    status = np.array([statuses[k][c] for k, c in enumerate(chosen)])
    in_box = np.array([boxes[k][c] for k, c in enumerate(chosen)])
    return FootstepPlan(footholds, status, in_box, float(total[j]))
