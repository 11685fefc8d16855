r"""Planning pipeline: pre-checks, time allocation, initial guess, NLP solve, dense check.

See :func:`plan`. The load path is one clamped B-spline in normalised time
:math:`\tau = t/T` through all waypoints; the waypoints' normalised passage times are
fixed ratios (from the square roots of the segment lengths, the time scaling of an
acceleration-limited move, or from the waypoints' own times when given) and the total
duration ``T`` is a variable (``min_time``) or fixed (``fixed_time``). By default the yaw is
not optimised: it is held at the waypoint yaws (0 when none is given; a missing yaw repeats the
previous one) with a C^2 quintic-smoothstep transition between waypoints; with
``PlanOptions(yaw="joint")`` it is a spline planned in the same NLP (:mod:`planner.yaw_joint`).

``min_time`` without waypoint times tries strategies in a fixed order
(:func:`_min_time_attempts`: the exact per-sample Lagrangian Hessian first for 3+
waypoints, L-BFGS first for rest-to-rest moves, then fall-backs) and returns the first
plan that passes the dense check; ``stats["attempts"]`` lists what was tried. The order
depends only on the mission, so the output stays deterministic.
"""

from __future__ import annotations

import math
import time

import numpy as np

from dynamics.errors import InfeasibleError, InvalidInputError, MissionError, SolverError
from dynamics.flatness import FlatnessMap

from .boundary import END_ORDERS, end_values
from .checked import margins_ok
from .constraints import ResolvedLimits, check_samples, resolve_limits, worst_of
from .limits import active_rows
from .mintime import _min_time_cascade, _min_time_with_times  # noqa: E402
from .nlp import N_XD, Structure
from .options import PlanOptions
from .passage import free_allocation, waypoint_support
from .prechecks import _min_duration_bound, _prechecks
from .refine import INFEASIBLE, SUCCESS, _solve_allocation
from .result import PlanResult
from .sample_functions import evaluation
from .spline import basis_matrix, derivative_gram, distinct_sorted
from .trajectory import FlatTrajectory
from .yaw_joint import joint_yaw

__all__ = ["plan"]



# ------------------------------------------------------------------ mission data ---------

def _waypoint_miss(traj, tau_wp, pos) -> float:
    """Largest distance (m) of the plan's load from a waypoint (start and goal included) at
    its passage time (``stats["waypoint_miss_m"]``)."""
    xd, _ = traj.flat_derivatives(np.asarray(tau_wp, dtype=float) * traj.duration)
    return float(np.max(np.abs(xd[:, :, 0] - pos)))


def _waypoint_arrays(mission):
    wps = mission.waypoints
    if len(wps) < 2:
        raise MissionError(f"a mission needs at least 2 waypoints, got {len(wps)}")
    pos = np.array([np.asarray(w.position, dtype=float).reshape(3) for w in wps])
    vel = [None if w.velocity is None else np.asarray(w.velocity, dtype=float).reshape(3)
           for w in wps]
    times = [None if w.time is None else float(w.time) for w in wps]
    if times[0] not in (None, 0.0):
        raise MissionError(f"the first waypoint is the start: its time must be 0, got {times[0]}")
    known = [(i, t) for i, t in enumerate(times) if t is not None]
    for (_, a), (j, b) in zip(known[:-1], known[1:], strict=True):
        if not b > a:
            raise MissionError(f"waypoint times must increase, waypoint {j} has {b} <= {a}")
    return pos, vel, times


def _allocation(pos, times, T):
    """Normalised passage times of the waypoints (0 first, 1 last).

    Free waypoints are spread between anchors (start, goal, waypoints with a time) in
    proportion to the square root of the segment lengths.
    """
    K = pos.shape[0]
    seg = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    w = np.sqrt(seg) + 1e-3 * max(float(np.sqrt(seg).max()), 1e-3)
    anchors = {0: 0.0, K - 1: 1.0}
    for i, t in enumerate(times):
        if t is not None and 0 < i and T is not None:
            anchors[i] = min(t / T, 1.0)
    tau = np.zeros(K)
    idx = sorted(anchors)
    for a, b in zip(idx[:-1], idx[1:], strict=True):
        cw = np.concatenate([[0.0], np.cumsum(w[a:b])])
        tau[a:b + 1] = anchors[a] + (anchors[b] - anchors[a]) * cw / cw[-1]
    return tau


def _yaw_values(mission):
    vals, last = [], None
    given = [w.yaw for w in mission.waypoints if w.yaw is not None]
    first = float(given[0]) if given else 0.0
    for w in mission.waypoints:
        if w.yaw is not None:
            last = float(w.yaw)
        vals.append(first if last is None else last)
    return np.array(vals)


# -------------------------------------------------------------------- guess ----------------

def _fixed_duration(mission):
    """The fixed duration (s) of ``mission``, or ``None`` when it is to be minimised."""
    if mission.objective.mode == "fixed_time":
        return float(mission.objective.duration)
    return mission.waypoints[-1].time


#: Derivative order whose integral of squares the projection of a handed-on iterate onto the
#: equality rows minimises (:meth:`_Problem.project`): the highest one any limit row reads
#: (the moment M, and with it the rotor thrusts, needs x_L^(6)).
PROJECTION_ORDER = N_XD - 1


def _least_integral(gram, A, b):
    """``D`` minimising ``trace(D^T gram D)`` under ``A D = b`` (one column per coordinate),
    by the KKT system (``gram`` normalised; a 1e-12 ridge for its null space)."""
    G = gram / np.abs(gram).max()
    n, m = G.shape[0], A.shape[0]
    K = np.zeros((n + m, n + m))
    K[:n, :n] = 2 * G + 1e-12 * np.eye(n)
    K[:n, n:] = A.T
    K[n:, :n] = A
    rhs = np.vstack([np.zeros((n, b.shape[1])), b])
    return np.linalg.lstsq(K, rhs, rcond=None)[0][:n]


class _Problem:
    """Everything about one mission and one structure needed for guesses and bounds."""

    def __init__(self, mission, opts: PlanOptions, lim: ResolvedLimits, samples_per_span,
                 hessian: str = "lbfgs", passage: tuple = (), extra_tau: tuple = (),
                 wp_support: tuple = ()):
        opts = opts.resolved(mission)
        if samples_per_span is None:
            samples_per_span = opts.samples_per_span
        self.mission, self.opts, self.lim = mission, opts, lim
        self.hessian = hessian
        self.samples_per_span = samples_per_span
        self.pos, self.vel, self.times = _waypoint_arrays(mission)
        K = self.pos.shape[0]
        nseg = K - 1
        # 2 * 7 (not 2 * N_END_ROWS): the spline space is kept from when the ends pinned
        # derivatives 0..6, so freeing x_L^(6) at the ends only enlarges the feasible set
        n_ctrl = 2 * N_XD + opts.ctrl_per_segment * nseg
        yaw = joint_yaw(mission, opts, lim)
        h = "objective" if _fixed_duration(mission) is not None else hessian
        if yaw and (h == "objective" or any(t is not None for t in self.times[1:])):
            h = "exact"        # fixed-duration solves with the yaw free (planner.yaw_joint)
        self.structure = Structure(
            degree=opts.degree, n_ctrl=n_ctrl,
            n_colloc=samples_per_span * (n_ctrl - opts.degree) + 1, n_interior=K - 2,
            rows=active_rows(lim),
            smoothness_order=int(mission.objective.smoothness_order), hessian=h, yaw=yaw,
            passage=tuple(passage), extra_tau=tuple(extra_tau),
            wp_support=() if passage else tuple(wp_support))
        self.knots = self.structure.knots
        self._end_rows = None            # basis rows of the end conditions (equality_rows)
        self.yaw = _yaw_values(mission)
        self.fmap = FlatnessMap(mission.vehicle)

    def with_samples(self, samples_per_span):
        """The same problem on the uniform grid of ``samples_per_span`` (no added samples)."""
        return _Problem(self.mission, self.opts, self.lim, samples_per_span, self.hessian,
                        self.structure.passage, wp_support=self.structure.wp_support)

    def with_extra_samples(self, tau):
        """The same problem with the samples ``tau`` added to its grid (a local refinement)."""
        extra = np.concatenate([self.structure.extra_tau, np.asarray(tau, dtype=float)])
        return _Problem(self.mission, self.opts, self.lim, self.samples_per_span,
                        self.hessian, self.structure.passage, tuple(np.sort(extra).tolist()),
                        self.structure.wp_support)

    def with_waypoints_at(self, tau_wp):
        """The same problem with its fixed waypoint rows on the knot spans of the allocation
        ``tau_wp`` (``Structure.wp_support``; sparse rows); itself with free passage times."""
        if self.structure.passage or not self.structure.n_interior:
            return self
        return _Problem(self.mission, self.opts, self.lim, self.samples_per_span,
                        self.hessian, (), self.structure.extra_tau,
                        waypoint_support(self.knots, self.structure.degree, tau_wp))

    def with_passage(self, wins):
        """The same problem with the free passage times of the windows ``wins``
        (:mod:`planner.passage`)."""
        return _Problem(self.mission, self.opts, self.lim, self.samples_per_span,
                        self.hessian, wins, self.structure.extra_tau)

    def gram(self) -> np.ndarray:
        """The smoothness Gram matrix of this spline (``planner.nlp._Solver.gram``'s numbers,
        without building a solver; :func:`planner.spline.derivative_gram`, cached)."""
        st = self.structure
        return derivative_gram(self.knots, st.degree, st.smoothness_order)

    def free_passage(self) -> bool:
        """Whether the interior passage times are NLP variables (:func:`free_allocation`)."""
        return free_allocation(self.mission, self.opts, self.structure.yaw, self.yaw)

    # linear constraints A P = b(T) shared by the guess and the NLP
    def equality_rows(self, tau_wp, T, extra=()):
        """Rows of the boundary conditions (planner.boundary), the interior waypoints and
        the ``extra`` via points ``(tau, x_L)``, normalised: ``A P = b`` in normalised time."""
        d, kn = self.structure.degree, self.knots
        if self._end_rows is None:       # the same for every T (the guess tries up to 60)
            self._end_rows = [[basis_matrix(kn, d, [tau], k)[0] for k in END_ORDERS]
                              for tau in (0.0, 1.0)]
        rows, rhs = [], []
        for i, end_rows in ((0, self._end_rows[0]), (len(self.pos) - 1, self._end_rows[1])):
            vals = end_values(self.pos[i], self.vel[i], T)
            for j, row in enumerate(end_rows):
                rows.append(row)
                rhs.append(vals[j])
        for i in range(1, len(self.pos) - 1):
            rows.append(basis_matrix(kn, d, [tau_wp[i]], 0)[0])
            rhs.append(self.pos[i])
            if self.vel[i] is not None:
                rows.append(basis_matrix(kn, d, [tau_wp[i]], 1)[0])
                rhs.append(self.vel[i] * T)
        for tau, x in extra:
            rows.append(basis_matrix(kn, d, [tau], 0)[0])
            rhs.append(x)
        A = np.array(rows)
        A = A / np.linalg.norm(A, axis=1, keepdims=True)
        b = np.array(rhs) / np.linalg.norm(np.array(rows), axis=1, keepdims=True)
        return A, b

    def min_snap(self, tau_wp, T, gram, extra=()):
        """Unconstrained minimiser of the smoothness integral through the waypoints."""
        A, b = self.equality_rows(tau_wp, T, extra)
        return _least_integral(gram, A, b)

    def project(self, P, tau_wp, T, rows=None):
        r"""The control points nearest to ``P`` that meet the equality rows
        (:meth:`equality_rows`: boundary conditions, waypoints) exactly at the allocation
        ``tau_wp`` and duration ``T``: ``P + D`` with ``D`` of least
        :math:`\int (D^{(r)})^2`, r = :data:`PROJECTION_ORDER`, under ``A (P + D) = b``. An
        NLP iterate that is not converged meets those rows only to ~1e-3 (planner.refine
        hands such iterates on). Measured: the least-norm ``D`` broke the tilt or body-rate
        limit by 0.6-1.5 % (its high derivatives); this one keeps every limit of the
        iterates measured (docs/mintime.md, third session of 2026-12-24). ``rows``: the
        ``(A, b)`` of :meth:`equality_rows` if already built."""
        A, b = self.equality_rows(tau_wp, T) if rows is None else rows
        G = derivative_gram(self.knots, self.structure.degree, PROJECTION_ORDER)
        return P + _least_integral(G, A, b - A @ P)

    def equality_residual(self, P, tau_wp, T, rows=None) -> float:
        """Largest residual of the equality rows (:meth:`equality_rows`, unit-norm rows: the
        boundary conditions in normalised time and the waypoint positions, m) of the load
        control points ``P`` at the allocation ``tau_wp`` and duration ``T`` (``rows``: as in
        :meth:`project`)."""
        A, b = self.equality_rows(tau_wp, T) if rows is None else rows
        return float(np.max(np.abs(A @ P - b)))

    def evaluate(self, P, T, tau_wp, tau):
        traj = self.trajectory(P, T, tau_wp)
        return self.fmap.at(traj, np.asarray(tau) * T), traj

    def trajectory(self, P, T, tau_wp, cy=None):
        """The plan; with yaw control points ``cy`` (joint yaw) the yaw is that spline."""
        if cy is None:
            return FlatTrajectory(duration=T, degree=self.structure.degree, knots=self.knots,
                                  control_points=P, yaw_breaks=tau_wp, yaw_values=self.yaw)
        B = basis_matrix(self.knots, self.structure.degree, [0.0, 1.0], 0)
        return FlatTrajectory(duration=T, degree=self.structure.degree, knots=self.knots,
                              control_points=P, yaw_breaks=np.array([0.0, 1.0]),
                              yaw_values=B @ cy, yaw_control_points=cy)

    def detours(self, P, T, tau_wp, gram):
        """Via points that route the initial guess around obstacles (sideways, horizontal)."""
        lim = self.lim
        extra = []
        if not lim.n_obstacles:
            return P, extra
        tau = np.linspace(0, 1, 401)
        for _ in range(3):
            smp, _traj = self.evaluate(P, T, tau_wp, tau)
            added = False
            from .constraints import segment_distance
            for k in range(lim.n_obstacles):
                c, r = lim.obstacle_centers[k], lim.obstacle_clearance[k]
                dist = segment_distance(c, smp["xQ"], smp["xL"])
                j = int(np.argmin(dist))
                if dist[j] >= r * 1.05:
                    continue
                x = smp["xL"][j]
                tang = smp["vL"][j]
                th = np.array([tang[0], tang[1], 0.0])
                off = np.array([x[0] - c[0], x[1] - c[1], 0.0])
                if np.linalg.norm(th) > 1e-9:
                    th = th / np.linalg.norm(th)
                    off = off - th * off.dot(th)
                    side = np.cross([0.0, 0.0, 1.0], th)
                else:
                    side = np.array([0.0, 1.0, 0.0])
                if np.linalg.norm(off) < 1e-3 * r:
                    off = side
                off = off / np.linalg.norm(off)
                target = np.array([c[0], c[1], x[2]]) + off * (r * 1.3 + 0.1)
                extra.append((float(tau[j]), target))
                added = True
            if not added:
                break
            P = self.min_snap(tau_wp, T, gram, extra)
        return P, extra


def _guess_duration(prob: _Problem, gram, T_lo: float):
    """Smallest duration on a 1.15 geometric grid whose min-snap guess meets every limit."""
    veh = prob.mission.vehicle
    lim = prob.lim
    g = veh.gravity
    amax = math.sqrt(max((lim.thrust_upper / veh.total_mass) ** 2 - g * g, 1e-6))
    if lim.tilt_deg is not None:
        amax = min(amax, g * math.tan(math.radians(lim.tilt_deg)))
    amax *= 0.5
    tau = np.linspace(0, 1, 201)
    # checked at the NLP's own collocation samples too: a guess that meets the limits only
    # between them starts the NLP infeasible (measured at 32 zig-zag waypoints: 201 points
    # are ~6 per segment and missed a body-rate violation of 84 % at the samples)
    tau_check = distinct_sorted(np.concatenate([tau, prob.structure.tau_colloc]))
    tau_wp = _allocation(prob.pos, [None] * len(prob.pos), None)
    P = prob.min_snap(tau_wp, 1.0, gram)
    acc_tau = np.abs(np.einsum("nc,cd->nd", basis_matrix(prob.knots, prob.structure.degree,
                                                          tau, 2), P)).max()
    T = max(math.sqrt(acc_tau / amax) if acc_tau > 0 else 1.0, T_lo, 0.2)
    for _ in range(60):
        P = prob.min_snap(tau_wp, T, gram)
        P, _extra = prob.detours(P, T, tau_wp, gram)
        smp, _ = prob.evaluate(P, T, tau_wp, tau_check)
        m = check_samples(smp, lim)
        m = {k: v for k, v in m.items() if not k.startswith("obstacle")}
        if margins_ok(m, 0.0):
            return T, P, tau_wp
        T *= 1.15
    raise InfeasibleError(
        "no smooth initial guess meets the limits even at a slow pace "
        f"(T = {T:.3g} s); the limits are too tight for these waypoints",
        worst_violation=worst_of(m))


# ---------------------------------------------------------------------- NLP ----------------

def _fail(res, margins, mode, extra=""):
    wv = worst_of(margins)
    status = res["status"]
    msg = (f"planning failed: Ipopt status {status} after {res['iterations']} iterations; "
           f"worst violation {wv['constraint']} by {wv['amount']:.3g} (relative) "
           f"at t = {wv['time']:.3f} s{extra}")
    if status in INFEASIBLE:
        raise InfeasibleError(msg, status=status, worst_violation=wv)
    if status in SUCCESS:
        raise SolverError(
            f"planning failed: the dense check still finds {wv['constraint']} violated by "
            f"{wv['amount']:.3g} (relative) at t = {wv['time']:.3f} s after refinements",
            status=status, worst_violation=wv)
    raise SolverError(msg, status=status, worst_violation=wv)


def plan(mission, options: PlanOptions | None = None, *, progress=None) -> PlanResult:
    """Plan a trajectory for ``mission`` (see :mod:`planner.api`)."""
    from .mission import Mission

    t_start = time.perf_counter()
    if not isinstance(mission, Mission):
        raise InvalidInputError(f"mission must be a planner.mission.Mission, got "
                                f"{type(mission).__name__}")
    if options is None:
        extra = dict(getattr(mission, "planner_options", None) or {})
        opts = PlanOptions().replace(**extra) if extra else PlanOptions()
    else:
        opts = options
    if not isinstance(opts, PlanOptions):
        raise InvalidInputError(f"options must be a PlanOptions, got {type(opts).__name__}")
    opts = opts.resolved(mission)        # the automatic spline options (one-segment rule)
    if progress is not None and not callable(progress):
        raise InvalidInputError("progress must be callable(iteration, objective, inf_pr)")
    lim = resolve_limits(mission, opts)
    prob = _Problem(mission, opts, lim, opts.samples_per_span)
    pos, vel, times = prob.pos, prob.vel, prob.times
    _prechecks(mission, lim, pos, vel)
    mode = mission.objective.mode
    stats = {"iterations": 0, "solve_time_s": 0.0, "setup_time_s": 0.0, "refinements": 0}
    # the smoothness Gram matrix of the solver's structure (the same numbers as its
    # ``_Solver.gram``) without building that solver: the min_time cascade with 3+
    # waypoints starts with another structure (exact Hessian) and needs this one only
    # after a failure (measured: 0.15-0.35 s of set-up at 8-32 zig-zag waypoints)
    gram = prob.gram()
    T_lo = _min_duration_bound(mission, lim, pos, vel)
    fixed_T = mission.objective.duration if mode == "fixed_time" else times[-1]
    if mode != "fixed_time" and fixed_T is not None:
        mode_eff = "fixed_time"       # the goal's time fixes the duration
    else:
        mode_eff = mode
    interior_times = any(t is not None for t in times[1:-1])

    if mode_eff == "fixed_time":
        T = float(fixed_T)
        if T < T_lo:
            raise InfeasibleError(
                f"fixed duration {T:.4g} s is shorter than {T_lo:.4g} s, the least time the "
                "thrust limit allows for this start-to-goal distance",
                worst_violation={"constraint": "thrust_upper", "time": 0.0,
                                 "amount": (T_lo - T) / T_lo})
        tau_wp = _allocation(pos, times, T)
        P = prob.min_snap(tau_wp, T, gram)
        P, _ = prob.detours(P, T, tau_wp, gram)
        traj, margins, res = _solve_allocation(prob.with_waypoints_at(tau_wp), "fixed_time",
                                               T, P, tau_wp, True, progress, stats)
        tau_wp = res.get("tau_wp", tau_wp)
    elif not interior_times:
        traj, margins, res, tau_wp = _min_time_cascade(prob, mission, opts, lim, T_lo,
                                                       progress, stats)
    else:
        traj, margins, res, tau_wp = _min_time_with_times(prob, gram, T_lo, times, progress,
                                                          stats)
    if traj is None:
        _fail(res, margins, mode)
    stats["nlp_objective"] = res["f"]
    stats["yaw_mode"] = "joint" if traj.yaw_control_points is not None else "profile"
    stats["sample_functions"] = evaluation(prob.structure.rows, prob.structure.yaw)
    r = int(mission.objective.smoothness_order)
    P, T = traj.control_points, traj.duration
    G = derivative_gram(traj.knots, traj.degree, r)      # the returned spline's own basis
    stats["smoothness_integral"] = float(T ** (1 - 2 * r) * np.sum(P * (G @ P)))
    stats["objective"] = (float(T) if mode == "min_time" else stats["smoothness_integral"])
    stats["dense_check_margins"] = {k: v[0] for k, v in margins.items()}
    stats["waypoint_miss_m"] = _waypoint_miss(traj, tau_wp, pos)
    stats["total_time_s"] = time.perf_counter() - t_start
    return PlanResult(success=True, status=res["status"],
                      message=f"{mode} plan of {traj.duration:.4g} s "
                              f"({stats['iterations']} Ipopt iterations)",
                      stats=stats, duration=traj.duration, mission=mission, trajectory=traj,
                      waypoint_times=tuple(float(v) * traj.duration for v in tau_wp),
                      options=opts)
