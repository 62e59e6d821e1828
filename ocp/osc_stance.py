"""Stance switching and simple planners around :class:`ocp.osc.LowLevelController`.

* :class:`StanceFSM`: stance state machine driven by a periodic gait schedule (double support, then single
  stance alternating feet), with early/late touchdown handling from measured contact forces. With
  ``use_contact=False`` it switches purely on the schedule, so an experiment can plan a wrong switch time on
  purpose (the controller then switches stance while the foot is still in the air, or after it landed).
* :class:`StandingController`: double-support balance (start-up): pelvis orientation, pelvis height, CoM
  over the middle of the support polygon.
* :class:`SteppingController`: stepping in place without MPC: the FSM, a capture-point (Raibert-style)
  foothold rule for the swing foot, a CoM-height PD for the stance force plan.
* :func:`plan_from_mpc`: the :class:`~ocp.osc.LowLevelPlan` at time t from an ``ocp.mpc.MpcSolution``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ocp.osc import LowLevelController, LowLevelPlan, make_plan

GRAVITY = 9.81


@dataclass(frozen=True)
class StepSchedule:
    """Periodic schedule: ``double_support`` s with both feet down, then ``single_support`` s on one foot;
    the first single-stance phase (after ``start_time`` s of standing) is on ``first_stance``."""

    single_support: float = 0.35
    double_support: float = 0.10
    start_time: float = 0.5
    first_stance: str = "left"

    def __post_init__(self):
        if not self.single_support > 0:
            raise ValueError("single_support must be > 0 s")
        if self.double_support < 0 or self.start_time < 0:
            raise ValueError("double_support and start_time must be >= 0 s")
        if self.first_stance not in ("left", "right"):
            raise ValueError("first_stance must be 'left' or 'right'")

    @property
    def period(self) -> float:
        return self.single_support + self.double_support


@dataclass(frozen=True)
class FsmConfig:
    """``touchdown_force`` (N normal force that counts as contact), ``min_swing_fraction`` (a contact before
    this fraction of the swing is ignored), ``max_late`` (s a late touchdown may extend single stance),
    ``use_contact`` (False: switch on the schedule only), ``on_time_tolerance`` (s; a touchdown closer than
    this to the plan counts as on time)."""

    touchdown_force: float = 30.0
    min_swing_fraction: float = 0.5
    max_late: float = 0.15
    use_contact: bool = True
    on_time_tolerance: float = 0.01

    def __post_init__(self):
        if self.touchdown_force < 0 or not 0 <= self.min_swing_fraction <= 1 or self.max_late < 0:
            raise ValueError("touchdown_force >= 0, 0 <= min_swing_fraction <= 1, max_late >= 0 required")


class StanceFSM:
    """Stance mode machine. ``update(t, normal_forces)`` -> ``"double"``, ``"left"`` or ``"right"``.

    ``normal_forces`` maps a foot to its measured normal force (N). Single stance on foot s starts at its
    planned time (after the double-support phase) and ends at the swing foot's touchdown: early if the swing
    foot's force exceeds ``touchdown_force`` after ``min_swing_fraction`` of the swing, late (the phase is
    extended, up to ``max_late``) if it has not touched down at the planned time. Every switch is recorded
    in ``events`` as ``(t, kind, foot)``: ``liftoff``; ``touchdown`` (on time), ``early``, ``late`` (from the
    contact force), ``forced`` (no contact by ``max_late`` after the plan), ``scheduled`` (``use_contact``
    False: on the schedule whatever the forces).
    """

    def __init__(self, schedule: StepSchedule, config: FsmConfig | None = None):
        self.schedule = schedule
        self.config = config or FsmConfig()
        self.mode = "double"
        self.stance = None
        self.phase_start = 0.0
        self.swing_start = None
        self.planned_touchdown = None
        self.next_stance = schedule.first_stance
        self.next_liftoff = schedule.start_time
        self.events: list[tuple[float, str, str]] = []
        self.steps = 0

    def swing_foot(self) -> str | None:
        if self.mode == "double":
            return None
        return "right" if self.mode == "left" else "left"

    def update(self, t: float, normal_forces: dict[str, float] | None = None) -> str:
        sch, cfg = self.schedule, self.config
        if self.mode == "double":
            if t >= self.next_liftoff - 1e-12:
                self.mode = self.next_stance
                self.swing_start = t
                self.planned_touchdown = t + sch.single_support
                self.events.append((t, "liftoff", self.swing_foot()))
            return self.mode
        swing = self.swing_foot()
        fz = None if normal_forces is None else normal_forces.get(swing)
        frac = (t - self.swing_start) / sch.single_support
        touched = cfg.use_contact and fz is not None and fz > cfg.touchdown_force
        kind = None
        if cfg.use_contact:
            if touched and frac >= cfg.min_swing_fraction:
                dt = t - self.planned_touchdown
                kind = "touchdown" if abs(dt) <= cfg.on_time_tolerance else ("early" if dt < 0 else "late")
            elif t >= self.planned_touchdown + cfg.max_late - 1e-12:
                kind = "forced"
        elif t >= self.planned_touchdown - 1e-12:
            kind = "scheduled"
        if kind is not None:
            self.events.append((t, kind, swing))
            self.steps += 1
            self.next_stance = swing
            self.mode = "double"
            self.next_liftoff = t + sch.double_support
            if sch.double_support == 0:
                return self.update(t, normal_forces)
        return self.mode


@dataclass(frozen=True)
class StandingConfig:
    """Standing: pelvis height command (m above the ground), pelvis yaw (rad)."""

    base_height: float = 0.95
    yaw: float = 0.0


class StandingController:
    """Double-support balance for start-up: ``update(t, q, v) -> tau``."""

    def __init__(self, controller: LowLevelController, config: StandingConfig | None = None):
        self.ctrl = controller
        self.config = config or StandingConfig()

    def plan(self) -> LowLevelPlan:
        return make_plan(stance="double", base_height=self.config.base_height,
                         pelvis_rpy=[0.0, 0.0, self.config.yaw])

    def update(self, t, q, v) -> np.ndarray:
        return self.ctrl.update(t, q, v, self.plan())


@dataclass(frozen=True)
class SteppingConfig:
    """Stepping in place: CoM height (m), step width (m between foot centres), swing apex (m), capture-point
    gain (1: foot on the capture point), height PD gains for the stance force plan (1/s², 1/s), velocity
    command (m/s, world xy; 0 = in place), ``swing_duration`` (s, the swing trajectory's planned touchdown
    after lift-off; None = the schedule's single support; set it apart from the schedule to make the FSM
    switch at a wrong time on purpose, with ``FsmConfig(use_contact=False)``), ``freeze_fraction`` (the
    foothold is recomputed every tick until this fraction of the swing, then held)."""

    com_height: float = 0.83
    base_height: float = 0.95
    step_width: float = 0.27
    swing_height: float = 0.08
    capture_gain: float = 1.0
    kp_height: float = 100.0
    kd_height: float = 20.0
    velocity: tuple[float, float] = (0.0, 0.0)
    max_step: float = 0.25
    swing_duration: float | None = None
    freeze_fraction: float = 0.7
    home_gain: float = 1.0
    max_home_velocity: float = 0.3
    ds_shift: float = 0.5


class SteppingController:
    """Stepping in place with a capture-point foothold rule; ``update(t, q, v, normal_forces) -> tau``.

    Swing foothold (world xy) at each tick: ``p_com + gain·(v_com - v_cmd)·sqrt(z/g) + v_cmd·T/2 ± width/2``
    (lateral offset in the pelvis heading frame, towards the swing side), clipped to ``max_step`` from the
    CoM; z from the stance foot. Stance force plan (the LIP force): along the stance foot -> CoM line with
    vertical part ``m (g + kp (z* - z) - kd ż)``, moment zero.
    """

    def __init__(self, controller: LowLevelController, schedule: StepSchedule,
                 config: SteppingConfig | None = None, fsm_config: FsmConfig | None = None):
        self.ctrl = controller
        self.schedule = schedule
        self.config = config or SteppingConfig()
        self.fsm = StanceFSM(schedule, fsm_config)
        self.last_plan: LowLevelPlan | None = None
        self._target = None
        self.last_target: np.ndarray | None = None
        self.home: np.ndarray | None = None
        self._t_last: float | None = None

    def _heading(self, q):
        R, _ = self.ctrl.base_pose()
        yaw = np.arctan2(R[1, 0], R[0, 0])
        return yaw

    def update(self, t, q, v, normal_forces=None) -> np.ndarray:
        cfg = self.config
        ctrl = self.ctrl
        mode = self.fsm.update(t, normal_forces)
        ctrl.compute_terms(q, v)
        yaw = self._heading(q)
        if self.home is None:
            self.home = ctrl.com[:2].copy()
        vcmd = np.asarray(cfg.velocity, float)
        self.home = self.home + vcmd * (t - self._t_last) if self._t_last is not None else self.home
        self._t_last = t
        v_home = cfg.home_gain * (self.home - ctrl.com[:2])
        nv_home = np.linalg.norm(v_home)
        if nv_home > cfg.max_home_velocity:
            v_home *= cfg.max_home_velocity / nv_home
        if mode == "double":
            # shift the CoM towards the next stance foot before it takes the weight
            mid = 0.5 * (ctrl.foot_position("left") + ctrl.foot_position("right"))[:2]
            nxt = ctrl.foot_position(self.fsm.next_stance)[:2]
            landed = self.fsm.events[-1] if self.fsm.events and self.fsm.events[-1][1] != "liftoff" else None
            plan = make_plan(stance="double", com_height=cfg.com_height, pelvis_rpy=[0, 0, yaw],
                             com_xy=mid + cfg.ds_shift * (nxt - mid), com_velocity=[*vcmd, 0.0],
                             touchdown_time=None if landed is None else landed[0],
                             impact_foot=None if landed is None else landed[2])
            self._target = None
        else:
            swing = self.fsm.swing_foot()
            com, vcom = ctrl.com, ctrl.vcom
            vdes = vcmd + v_home
            side = 1.0 if swing == "left" else -1.0
            lateral = np.array([-np.sin(yaw), np.cos(yaw)]) * side * cfg.step_width / 2
            tc = np.sqrt(max(com[2] - ctrl.foot_position(mode)[2], 0.3) / GRAVITY)
            xy = com[:2] + cfg.capture_gain * (vcom[:2] - vdes) * tc + vdes * self.schedule.single_support / 2
            d = xy - com[:2]
            n = np.linalg.norm(d)
            if n > cfg.max_step:
                xy = com[:2] + d * cfg.max_step / n
            xy = xy + lateral
            z = ctrl.foot_position(mode)[2]
            target = np.array([xy[0], xy[1], z])
            phase = (t - self.fsm.swing_start) / self.schedule.single_support
            if self._target is not None and phase > cfg.freeze_fraction:
                target = self._target  # late in the swing the foothold is frozen (no last-moment retargeting)
            # LIP force: along stance foot -> CoM (no moment about the CoM), vertical part m (g + PD(height))
            fz = ctrl.mass * (GRAVITY + cfg.kp_height * (cfg.com_height - com[2]) - cfg.kd_height * vcom[2])
            r = ctrl.foot_position(mode)
            lever = com - r
            force = max(fz, 0.0) * lever / max(lever[2], 0.3)
            plan = make_plan(stance=mode, force=force, moment=np.zeros(3),
                             swing_target=target, liftoff_time=self.fsm.swing_start,
                             touchdown_time=self.fsm.planned_touchdown if cfg.swing_duration is None
                             else self.fsm.swing_start + cfg.swing_duration, swing_height=cfg.swing_height,
                             com_height=cfg.com_height, pelvis_rpy=[0, 0, yaw], com_xy=self.home,
                             com_velocity=[*vdes, 0.0])
            self._target = target
            self.last_target = target
        self.last_plan = plan
        return ctrl.update(t, q, v, plan, terms_ready=True)


def plan_from_mpc(solution, t_solve: float, t: float, stance: str, liftoff_time: float | None = None,
                  com_height: float | None = None, base_yaw: float | None = None) -> LowLevelPlan:
    """:class:`LowLevelPlan` at time ``t`` (s) from an ``ocp.mpc.MpcSolution`` solved at ``t_solve`` (s).

    The input of the interval containing ``t - t_solve`` is used (zero-order hold of ``u``, as the MPC
    assumes): force ``u[:3]`` (N, world), moment ``(0, u[3], u[4])`` (N·m, world y and z, tracked rows
    ``moment_axes=(1, 2)``). The swing foot goes to ``solution.swing_target`` at ``t_solve +
    solution.touchdown_time``. Pelvis orientation and CoM height/velocity come from the first planned knot
    after ``t`` (``com_height``/``base_yaw`` override them). ``stance`` is the FSM's mode (``"double"`` drops
    the force plan).
    """
    dt = max(t - t_solve, 0.0)
    knots = np.asarray(solution.knot_times, float)
    k = int(min(np.searchsorted(knots, dt, side="left"), len(knots) - 1))
    u = np.asarray(solution.u, float)[k]
    x = np.asarray(solution.x, float)[k]
    rpy = x[3:6].copy()
    if base_yaw is not None:
        rpy[2] = base_yaw
    common = dict(pelvis_rpy=rpy, com_height=float(x[2]) if com_height is None else com_height,
                  com_velocity=x[6:9].copy())
    if stance == "double":
        return make_plan(stance="double", com_xy=x[:2].copy(), **common)
    return make_plan(stance=stance, force=u[:3].copy(), moment=np.array([0.0, u[3], u[4]]),
                     moment_axes=(1, 2),
                     swing_target=np.asarray(solution.swing_target, float).copy(), liftoff_time=liftoff_time,
                     touchdown_time=t_solve + float(solution.touchdown_time), **common)
