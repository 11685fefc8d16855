"""Validated options of the planner (:func:`planner.api.plan`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Optional

from dynamics.errors import InvalidInputError

__all__ = ["PlanOptions"]

_LINEAR_SOLVERS = ("mumps",)

#: Allowed ``PlanOptions.yaw`` (see :mod:`planner.yaw`).
YAW_MODES = ("profile", "min_torque", "joint", "auto")

#: Allowed ``PlanOptions.allocation`` (see :mod:`planner.passage`).
ALLOCATIONS = ("free", "fixed")
#: How the solves with free passage times start (``PlanOptions.free_stage_start``).
FREE_STAGE_STARTS = ("convex", "exact", "both")


def validated_replace(options, changes: dict):
    """A validated copy of the options dataclass ``options`` with ``changes`` applied.

    Unknown names raise :class:`InvalidInputError` listing the allowed ones.
    """
    names = {f.name for f in fields(options)}
    bad = [k for k in changes if k not in names]
    if bad:
        raise InvalidInputError(
            f"unknown option {bad[0]!r}; allowed: {', '.join(sorted(names))}")
    return replace(options, **changes)


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise InvalidInputError(msg)


#: Values of the automatic (``None``) spline options for every mission but a one-segment
#: move (:meth:`PlanOptions.resolved`).
SPLINE_DEFAULTS = {"ctrl_per_segment": 6, "samples_per_span": 8, "smoothness_weight": 1e-2}
#: Their values for a one-segment ``min_time`` move without obstacles (measured, see
#: :meth:`PlanOptions.resolved`).
ONE_SEGMENT_DEFAULTS = {"ctrl_per_segment": 8, "smoothness_weight": 1e-3}
#: Samples per span of a one-segment ``min_time`` move with rotor limits.
ONE_SEGMENT_ROTOR_SAMPLES = 16


def _one_segment_move(mission) -> bool:
    """Whether ``mission`` is a ``min_time`` move between two waypoints, with no passage
    time and no obstacle (the missions :data:`ONE_SEGMENT_DEFAULTS` was measured on)."""
    wps = getattr(mission, "waypoints", ())
    obj = getattr(mission, "objective", None)
    return (len(wps) == 2 and getattr(obj, "mode", None) == "min_time"
            and all(getattr(w, "time", None) is None for w in wps)
            and not getattr(mission, "obstacles", ()))


@dataclass(frozen=True)
class PlanOptions:
    """Options of the spline NLP (all validated on construction).

    Parameters
    ----------
    sample_dt : float
        Step (s) of the output grid of :meth:`PlanResult.samples` / the CSV, default 0.01.
    degree : int
        B-spline degree of the load path, >= 7 (C^6: the moment needs x_L^(6)), default 7.
    ctrl_per_segment : int or None
        Free control points per waypoint segment (besides the 2 x 7 pinned by the rest
        conditions). More gives the optimiser more freedom and costs time. ``None``
        (default): 6, or 8 on a one-segment ``min_time`` mission (:meth:`resolved`).
    samples_per_span : int or None
        Collocation samples per knot span of the spline (uniform in normalised time):
        the min-time optimum rides its limits over whole intervals and a sparser grid lets
        the spline bulge past them between samples. ``None`` (default): 8, or 16 on a
        one-segment ``min_time`` mission with rotor limits (:meth:`resolved`).
    dense_dt : float
        Step (s) of the exact post-solve check of every constraint, default 0.002 (<= 0.01);
        at 5 ms one of 200 random missions slipped a 0.27 % body-rate overshoot between checks.
    check_tol : float
        Relative tolerance of that check (of the limit's scale), default 1e-3.
    max_refinements : int
        How many times the collocation grid may be refined after a failed check, default 3
        (each time the samples of the knot spans where the check fails are doubled:
        ``planner.grid.refined_samples``).
    backoff : float
        Relative tightening of every inequality at the collocation samples, so the
        trajectory between samples stays inside the limits, default 5e-3.
    rate_backoff : float
        Relative tightening of the body-rate limit at the samples, default 0.03 (the body
        rate depends on x_L^(5), which bulges more between samples).
    rotor_backoff : float or None
        Relative tightening of the rotor-thrust rows at the samples (of ``rotor_upper``).
        ``None`` (default): ``backoff``. The rotor thrusts depend on x_L^(6) and slip 1.0-1.8 %
        of ``rotor_upper`` between 8 samples per span, so with 0.5 % the dense check often
        fails and the failing spans are refined (``planner.grid``); 0.015 passes at 8 samples
        per span on the first grid: measured on random 8-waypoint missions, 0.78x the CPU
        (geometric mean) and plans 0.3 % longer (docs/mintime.md, 2026-12-25, second
        session).
    tol : float
        Ipopt ``tol``, default 1e-6.
    max_iter : int
        Ipopt ``max_iter``, default 500.
    print_level : int
        Ipopt ``print_level`` (0..12), default 0.
    smoothness_weight : float or None
        Weight of the normalised smoothness regulariser in ``min_time`` (relative to the
        normalised duration). ``None`` (default): 1e-2, or 1e-3 on a one-segment
        ``min_time`` mission (:meth:`resolved`; measured: 1e-3 gives 0.4-3.3 % shorter
        durations on 4 and 8 waypoints but about twice the exact-Hessian iterations).
    default_max_tilt_deg : float or None
        Tilt limit (deg) applied when the mission sets none, default 60. Without it the
        min-time optimum tilts past 110 deg with the load above the quadrotor.
        ``None`` disables the default.
    default_max_cable_angle_deg : float or None
        Swing limit (deg) applied when the mission sets none, default 70; ``None`` disables.
    default_tension_fraction : float
        When the mission's ``tension_min`` is 0, the plan keeps the tension above this
        fraction of the hanging weight m_L g (a taut-cable margin), default 0.1.
    obstacle_margin : float
        Clearance (m) added to every obstacle radius, default 0.05.
    duration_guess_factor : float
        The initial guess uses this multiple of the conservative duration, default 1.0.
    yaw : {"auto", "profile", "min_torque", "joint"}
        ``"auto"`` (default): ``"joint"`` for ``min_time`` missions with rotor limits where no
        waypoint gives a yaw or a time (and ``free_durations = 0``), else ``"profile"``
        (:func:`planner.yaw_joint.joint_yaw`; ``stats["yaw_mode"]`` tells which);
        ``"profile"``: the C^2 smoothstep through the waypoint yaws (constant when
        none is given); ``"min_torque"``: after the load path is planned, the yaw is planned as
        a spline for the least yaw torque under every limit (:mod:`planner.yaw`; measured on
        waypoints_3d with rotor limits: max |M_z| 0.064 -> 0.045 N m, +4 s); ``"joint"``: the
        yaw spline is planned together with the load path in the one NLP
        (:mod:`planner.yaw_joint`: free where no waypoint gives a yaw, the given yaws met
        exactly), so the body may turn to keep the yaw moment and the rotor thrusts inside
        their limits instead of the load slowing down (measured on the built-in examples: never
        longer, 0.7-1.1x the CPU time on average; obstacle 2.493 -> 2.374 s). Not with
        ``free_durations = 1``.
    free_durations : int
        1: free-duration ``min_time`` first tries the per-segment NLP
        (:mod:`planner.segsolve`: one B-spline and one time scale per waypoint segment, so
        every segment duration is optimised; falls back to the global-time-scale cascade);
        0 (default): the cascade only (one time scale over the sqrt-distance allocation).
    resolution_levels : int
        With ``free_durations``: nested knot refinements of the segments whose limits bind,
        re-solved warm until the duration improves by less than 0.2 %, default 0 (0..4;
        one-segment missions only, see :mod:`planner.segsolve`).
    allocation : {"free", "fixed"}
        ``"free"`` (default): the interior waypoints' passage times are decision variables
        of the NLP (:mod:`planner.passage`), so every segment duration is optimised: for
        ``min_time`` the shortest plan, for ``fixed_time`` the smoothest one in the given
        duration. Measured (min_time, built-in examples): aggressive 4.177 -> 3.643 s,
        waypoints_3d 4.170 -> 3.118 s; zig-zag of 16 waypoints 13.80 -> 9.67 s; fixed_time
        example smoothness integral 233 -> 89. Applies only where the mission leaves the
        allocation open (:func:`planner.passage.free_allocation`: interior waypoints without
        a time, and a yaw that is constant or planned jointly); elsewhere, and with
        ``"fixed"``, the passage times are the square-root-of-distance allocation (or the
        waypoints' times). ``stats["allocation"]`` says which ran.
    free_starts : int
        With free passage times: how many more times a free stage whose restart failed too
        is solved from the nudged fixed-allocation optimum, the shortest plan of all starts
        kept (:data:`planner.refine.FREE_START_EPS`; 0..3, default 1). Measured before
        ``planner.ipopt_options.PASSAGE_THETA_MAX_FACT``, when the free stage failed on 5 of 20
        random 8-waypoint missions: 4.504 -> 3.834 s and 4.785 -> 4.472 s, 16 waypoints 11.50 ->
        7.60 s and 9.09 -> 7.48 s, at up to 2-4x the CPU on those missions; with it the
        free stage and restart rarely both fail (none of 31 random missions), so the
        second start rarely runs. 0 for the faster plan when it would.
    free_stage_start : {"convex", "exact", "both"}
        How the solves with free passage times (the free stage and the polish of
        ``min_time``) start: ``"convex"`` (default) with each sample's Lagrangian Hessian
        block projected onto its positive semidefinite part until the time scale settles
        (:data:`planner.sample_hessian.CONVEX_START`), ``"exact"`` on the exact Hessian
        throughout, ``"both"``: the allocation solved both ways (the fixed-allocation
        optimum, its first stage, once), the shorter plan kept (``stats
        ["free_stage_candidates"]``, ``stats["free_stage_start"]``: which). The two end in
        different local optima on some missions, neither shorter on every one (measured,
        docs/mintime.md, seventh session of 2026-12-25: on random 8-16 waypoint missions 1
        plan in 8-20 shorter by 1.1-5.3 %, none longer), so ``"both"`` buys the shorter of
        the two draws for 1.5-2.0x the CPU; with 2+ CPUs the second start runs in a child
        process beside the first (:mod:`planner.both_starts`), so the wall time grows less.
    """

    sample_dt: float = 0.01
    degree: int = 7
    ctrl_per_segment: Optional[int] = None
    samples_per_span: Optional[int] = None
    dense_dt: float = 0.002
    check_tol: float = 1e-3
    max_refinements: int = 3
    backoff: float = 5e-3
    rate_backoff: float = 0.03
    rotor_backoff: Optional[float] = None
    tol: float = 1e-6
    max_iter: int = 500
    print_level: int = 0
    smoothness_weight: Optional[float] = None
    default_max_tilt_deg: Optional[float] = 60.0
    default_max_cable_angle_deg: Optional[float] = 70.0
    default_tension_fraction: float = 0.1
    obstacle_margin: float = 0.05
    duration_guess_factor: float = 1.0
    yaw: str = "auto"
    free_durations: int = 0
    resolution_levels: int = 0
    allocation: str = "free"
    free_starts: int = 1
    free_stage_start: str = "convex"

    def __post_init__(self) -> None:
        if self.yaw not in YAW_MODES:
            raise InvalidInputError(f"option yaw must be one of {', '.join(YAW_MODES)}, "
                                    f"got {self.yaw!r}")
        if self.allocation not in ALLOCATIONS:
            raise InvalidInputError(f"option allocation must be one of "
                                    f"{', '.join(ALLOCATIONS)}, got {self.allocation!r}")
        if self.free_stage_start not in FREE_STAGE_STARTS:
            raise InvalidInputError(f"option free_stage_start must be one of "
                                    f"{', '.join(FREE_STAGE_STARTS)}, got "
                                    f"{self.free_stage_start!r}")
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None or f.name in ("yaw", "allocation", "free_stage_start"):
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise InvalidInputError(f"option {f.name} must be a number, got {v!r}")
            if not math.isfinite(v):
                raise InvalidInputError(f"option {f.name} must be finite, got {v!r}")
        for name in ("degree", "ctrl_per_segment", "samples_per_span", "max_refinements",
                     "max_iter", "print_level", "free_durations", "resolution_levels",
                     "free_starts"):
            if getattr(self, name) is None:
                continue
            _check(float(getattr(self, name)).is_integer(),
                   f"option {name} must be an integer, got {getattr(self, name)!r}")
            object.__setattr__(self, name, int(getattr(self, name)))
        _check(0 < self.sample_dt <= 1.0,
               f"option sample_dt must be in (0, 1] s, got {self.sample_dt}")
        _check(7 <= self.degree <= 11, f"option degree must be in 7..11, got {self.degree}")
        _check(self.ctrl_per_segment is None or 1 <= self.ctrl_per_segment <= 40,
               f"option ctrl_per_segment must be in 1..40, got {self.ctrl_per_segment}")
        _check(self.samples_per_span is None or 2 <= self.samples_per_span <= 64,
               f"option samples_per_span must be in 2..64, got {self.samples_per_span}")
        _check(0 < self.dense_dt <= 0.01,
               f"option dense_dt must be in (0, 0.01] s, got {self.dense_dt}")
        _check(0 < self.check_tol < 0.1,
               f"option check_tol must be in (0, 0.1), got {self.check_tol}")
        _check(0 <= self.max_refinements <= 6,
               f"option max_refinements must be in 0..6, got {self.max_refinements}")
        _check(0 <= self.backoff < 0.05, f"option backoff must be in [0, 0.05), got {self.backoff}")
        _check(0 <= self.rate_backoff < 0.2,
               f"option rate_backoff must be in [0, 0.2), got {self.rate_backoff}")
        _check(self.rotor_backoff is None or 0 <= self.rotor_backoff < 0.05,
               f"option rotor_backoff must be in [0, 0.05) or None, got {self.rotor_backoff}")
        _check(0 < self.tol < 1e-2, f"option tol must be in (0, 1e-2), got {self.tol}")
        _check(1 <= self.max_iter <= 10000,
               f"option max_iter must be in 1..10000, got {self.max_iter}")
        _check(0 <= self.print_level <= 12,
               f"option print_level must be in 0..12, got {self.print_level}")
        _check(self.smoothness_weight is None or 0 <= self.smoothness_weight <= 1.0,
               f"option smoothness_weight must be in [0, 1], got {self.smoothness_weight}")
        if self.default_max_tilt_deg is not None:
            _check(0 < self.default_max_tilt_deg < 90,
                   f"option default_max_tilt_deg must be in (0, 90) or None, "
                   f"got {self.default_max_tilt_deg}")
        if self.default_max_cable_angle_deg is not None:
            _check(0 < self.default_max_cable_angle_deg < 90,
                   f"option default_max_cable_angle_deg must be in (0, 90) or None, "
                   f"got {self.default_max_cable_angle_deg}")
        _check(0 <= self.default_tension_fraction < 1,
               f"option default_tension_fraction must be in [0, 1), got "
               f"{self.default_tension_fraction}")
        _check(0 <= self.obstacle_margin <= 1,
               f"option obstacle_margin must be in [0, 1] m, got {self.obstacle_margin}")
        _check(0.2 <= self.duration_guess_factor <= 10,
               f"option duration_guess_factor must be in [0.2, 10], got "
               f"{self.duration_guess_factor}")
        self._check_mintime()

    def _check_mintime(self) -> None:
        _check(self.free_durations in (0, 1),
               f"option free_durations must be 0 or 1, got {self.free_durations}")
        _check(0 <= self.resolution_levels <= 4,
               f"option resolution_levels must be in 0..4, got {self.resolution_levels}")
        _check(0 <= self.free_starts <= 3,
               f"option free_starts must be in 0..3, got {self.free_starts}")
        _check(not (self.yaw == "joint" and self.free_durations),
               "option yaw = 'joint' cannot be combined with free_durations = 1 (the "
               "per-segment NLP has no yaw variables); use one of them")

    def resolved(self, mission) -> "PlanOptions":
        """A copy with every ``None`` (automatic) option replaced by its value for ``mission``.

        The one rule of the automatic defaults (:data:`SPLINE_DEFAULTS`,
        :data:`ONE_SEGMENT_DEFAULTS`): a ``min_time`` mission with two waypoints, no
        passage time and no obstacle (a one-segment move, e.g. rest-to-rest) gets 8 control
        points, the smoothness weight 1e-3 and, with rotor limits, 16 samples per span;
        every other mission 6, 1e-2 and 8. Values the user set are kept. Idempotent.

        Measured (``docs/mintime.md``, "One-segment moves"; 3 m, 1 m, 5 m and a 3-D
        diagonal move, with and without rotor limits, CPU of one cold ``plan`` call):
        against 6 / 1e-2 / 8 every one of the eight moves is 1.1-3.6 % shorter
        (rest_to_rest 1.9117 -> 1.8688 s with rotor limits, 1.8017 -> 1.7377 s without);
        the CPU summed over the four rotor-limited moves 13.1 -> 10.8 s (16 samples per span:
        the rotor rows, which depend on x_L^(6), slip 1.2-1.8 % of their scale between 8
        samples, so 8 needed a second, doubled-grid solve), without rotor limits 1.7 ->
        2.0 s. More control points (10-30) are shorter still but L-BFGS then needs
        75-500 iterations or fails; an obstacle makes the move non-convex (the obstacle
        example with rotor limits ended 1.1 % longer), so it keeps the general defaults.
        """
        auto = {f: v for f, v in SPLINE_DEFAULTS.items() if getattr(self, f) is None}
        if not auto:
            return self
        if _one_segment_move(mission):
            auto.update({f: v for f, v in ONE_SEGMENT_DEFAULTS.items() if f in auto})
            lim = getattr(mission, "limits", None)
            if "samples_per_span" in auto and getattr(lim, "rotor_thrust_max", None) is not None:
                auto["samples_per_span"] = ONE_SEGMENT_ROTOR_SAMPLES
        return replace(self, **auto)

    def replace(self, **changes) -> "PlanOptions":
        """A validated copy with some options changed (unknown names raise)."""
        return validated_replace(self, changes)
