r"""Full-state direct collocation planner: the baseline the flat-spline planner is measured against.

This package transcribes the *full* taut-cable dynamics (paper eqs. 5-10) into an NLP, instead of
planning the flat output :math:`x_L(t)` and recovering everything else through the flatness map
(Section III) as :func:`planner.api.plan` does.  It solves the same missions under the same
constraints (:func:`planner.constraints.resolve_limits` with the flat planner's default
:class:`planner.options.PlanOptions`), so the two methods can be compared case by case
(``python -m benchmarks``).

State and inputs
----------------
The collocated state (23) is the taut state of :mod:`dynamics.state` with the attitude written as a
unit quaternion, augmented with the thrust and the moment::

    y = [x_L (3), v_L (3), q (3), omega (3), quat (4, Hamilton w,x,y,z), Omega (3), f, M (3)]

and the NLP input is their rate ``v = (f', M')``, piecewise constant on each mesh interval, so that
``f`` and ``M`` are continuous (piecewise linear) and every output column is continuous.  The
dynamics are those of :func:`dynamics.models.taut_dynamics` (eqs. 5-10, evaluated with
``R = R(quat)``), with the quaternion kinematics ``quat' = quat (x) (0, Omega) / 2`` in place of
eq. 9 and ``f' = v_0``, ``M' = v_{1:3}``.  ``R(quat)`` uses the homogeneous formula (divided by
``|quat|^2``), which is an exact rotation for every non-zero quaternion.

Transcription
-------------
Legendre-Gauss collocation of degree ``d`` (default 3, order ``2d`` at the mesh points, stage
order ``d``) on ``intervals_per_segment`` uniform intervals per waypoint segment; each segment has
its own duration variable, and waypoint ``i`` is the mesh node at the end of segment ``i``.

Invariants: ``|q| = 1``, ``|quat| = 1`` and ``omega . q = 0`` are *quadratic* first integrals of
the continuous dynamics (``q . (omega x q) = 0``, ``quat . (quat (x) (0, Omega)) = 0``,
``d/dt(omega . q) = -q . (q x F)/(m_Q l) + omega . (omega x q) = 0``), and Gauss-Legendre
collocation conserves quadratic first integrals exactly at the mesh nodes (Hairer, Lubich, Wanner,
*Geometric Numerical Integration*, Thm. IV.2.1).  They are therefore imposed once, at the start node
(whose state is fixed), and hold at every node to the NLP's feasibility tolerance; imposing them at
every node as well would add linearly dependent equality constraints (an LICQ failure that
degrades Ipopt).  For the same reason the rest conditions at the goal fix only the independent
components (``q_x = q_y = 0``, ``omega_x = omega_y = 0``, ``quat_x = quat_y = 0`` plus the yaw).
The residual norms at every node are reported in ``stats`` (``max_unit_q_error``,
``max_unit_quat_error``, ``max_omega_dot_q``).

Objectives
----------
``min_time``
    :math:`\min\ \sum_s T_s + w\,\int_0^T (\dot f/s_f)^2 + |\dot M/s_M|^2\,dt / T_0` with a small
    ``regularization`` weight ``w`` (default 1e-4) that only removes the singular arcs of the
    linear-in-input problem.  The min-time optimum has bang-bang-like arcs, so the collocated
    duration depends on the mesh far more than on ``w``: on the ``rest_to_rest`` example it is
    2.035 s at 12, 1.800 s at 24, 1.721 s at 48 and 1.706 s at 96 intervals (measured; see
    ``benchmarks`` "mesh study"), against 1.802 s for the flat spline planner, whose duration is
    bounded by its spline space rather than by the physics, and which lets the moment step at
    a rest end (:mod:`planner.boundary`; 2.037 s when it pinned x_L^(6) there).  Here the
    moment is a state (continuous, its rate penalised) and a rest node fixes ``M = 0``: on the
    12-interval mesh it ramps up over the first interval.  Freeing ``M`` at the rest nodes was
    measured: 1.710 s at 12 intervals but 681 instead of 26 Ipopt iterations, and an
    8-interval 1 m move no longer converged in 1000.
``fixed_time``
    :math:`\min\ \int_0^T (\dot f/s_f)^2 + |\dot M/s_M|^2\,dt` with :math:`\sum_s T_s = T`.
    The flat planner minimises :math:`\int |x_L^{(4)}|^2 dt` (snap).  In full-state terms the
    thrust vector :math:`f R e_3` is affine in the load snap (eqs. 6, 8: ``f R e3 =
    (m_Q+m_L)(a_L + g e3) - m_Q l q''`` with ``q''`` containing ``x_L^(4)``), so ``f`` is a
    4th-derivative quantity, ``f'`` and ``Omega`` 5th, ``M`` 6th and ``M'`` 7th; penalising the
    input rates is therefore a *smoother* (higher-order) objective than snap, chosen because it
    keeps every output column continuous and is quadratic in the NLP variables.  The two
    methods therefore do not produce the same fixed-time trajectory (only the same
    constraints); the benchmark compares their solve times.

The scales are :math:`s_f = (m_Q+m_L) g/\tau` and :math:`s_M = 10\,J_{max} g/l/\tau` with the
pendulum time :math:`\tau = \sqrt{l/g}`.

Constraints
-----------
Exactly the flat planner's list (:mod:`planner.constraints`): thrust inside
``[limits.thrust_lower, limits.thrust_upper]``, tension ``T = m_L/(m_Q+m_L)(m_Q l |omega x q|^2 -
q . f R e3) >= tension_min`` (eq. 6; the flat planner's taut margin when the mission sets 0), body
rate, tilt, cable angle and load speed limits (with the same defaults), and every obstacle sphere
(+ margin) clear of the whole cable segment from ``x_Q = x_L - l q`` to ``x_L``.  They are imposed
at every mesh node, collocation point and midpoint between consecutive points (interpolated),
tightened by the same relative ``backoff``, and checked after the solve on a dense uniform grid
with :func:`planner.constraints.check_samples`; when that check fails the mesh is doubled and the
NLP solved again from the previous solution (``max_refinements``).

Output
------
:meth:`CollocationResult.sample` evaluates the collocation polynomials (no re-simulation): the
state at ``t`` is the interval's Lagrange interpolant through the node and collocation values;
``q`` and ``quat`` are normalised, ``R = R(quat)``, ``x_Q = x_L - l q``, ``v_Q = v_L - l omega x
q``, ``a_L`` from eq. 6, the tension from eq. 6.  ``psi`` is the flat yaw of ``R``: the angle of
the horizontal ``b1d`` orthogonal to ``b2 = R e2`` (so ``b2 = b3 x b1d / |b3 x b1d|``).

Modules
-------
``options``        :class:`CollocationOptions`.
``model``          the collocated state layout, quaternion helpers, :func:`collocation_dynamics`
                   and the path-constraint quantities (on the shared models of
                   :mod:`dynamics.models`).
``tables``         Gauss-Legendre / Lagrange tables and the per-interval collocation equations.
``context``        mission data shared by the refinement levels (scales, yaws, mode).
``guess``          the built-in initial guess (with the obstacle detour) and the guess from a plan.
``transcription``  the NLP of one mesh level, built in named steps.
``result``         :class:`CollocationResult` (sampling, sidecar, CSV).
``solve``          one level's Ipopt solve, the mesh refinement and :func:`plan_collocation`.
"""

from .model import NV, NX, collocation_dynamics, quat_to_rot_ca
from .options import CollocationOptions
from .result import CollocationResult
from .solve import plan_collocation

__all__ = ["CollocationOptions", "CollocationResult", "plan_collocation",
           "collocation_dynamics", "quat_to_rot_ca", "NX", "NV"]
