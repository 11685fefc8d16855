"""Property test of the planner over random missions (hypothesis).

For random vehicles, limits around feasibility and random waypoints in a box, ``plan()``
must either return a trajectory that

1. passes a dense constraint check written here (independently of
   ``planner.constraints``) against the mission's limits, and
2. satisfies the equations of motion (paper eqs. 5-10: load and quadrotor Newton
   equations, cable kinematics, attitude kinematics and Euler's equation), checked with
   central differences of exact samples -- independently of the flatness map,

or raise :class:`InfeasibleError` / :class:`SolverError` -- never anything else.

The number of examples is bounded (default 15; ``SLUNG_PROPERTY_EXAMPLES`` overrides it
for longer runs outside the suite).
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dynamics.errors import InfeasibleError, MissionError, SolverError
from planner.api import plan
from planner.options import PlanOptions
from slung.io.mission_toml import mission_from_dict

N_EXAMPLES = int(os.environ.get("SLUNG_PROPERTY_EXAMPLES", "15"))
_LOG = os.environ.get("SLUNG_PROPERTY_LOG")  # optional: one outcome line per mission


def _log(outcome: str, mission, extra: str = "") -> None:
    if _LOG:
        with open(_LOG, "a", encoding="utf-8") as fh:
            fh.write(f"{outcome}\t{mission.objective.mode}\t{len(mission.waypoints)}\t{extra}\n")

# Tolerances.
# Limits: the planner promises every constraint within check_tol (1e-3) of its scale on
# its dense grid; we sample a different, finer grid, so allow 2e-3 of the scale.
LIMIT_TOL = 2e-3
# Central differences with step H.  The load path is a degree-7 spline, C^6 at its
# knots, so Omega (a function of x_L up to the 5th derivative) is only C^1: its second
# derivative jumps at a knot by up to D ~ 1e5 rad/s^3 in aggressive plans, and the
# central difference there is off by up to H D / 4 (linear in H; measured on a random
# mission: 3.0, 0.3, 0.03 rad/s^2 for H = 1e-4, 1e-5, 1e-6).  Smooth signals err by
# H^2/6 |f'''| (negligible) and roundoff by ~1e-13 |f| / H.  H = 1e-6 balances the two:
# a kink error of J * 0.03 rad/s^2 ~ 1e-4 N m and ~1e-5 in dR/dt, well inside
# DYN_TOL = 1e-4 of each equation's scale (the Euler scale is ~10 N m when such kinks
# occur, i.e. for |dOmega/dt| ~ 3e3 rad/s^2).
H = 1e-6
DYN_TOL = 1e-4


def _hat(w):
    z = np.zeros(w.shape[:-1])
    return np.stack([np.stack([z, -w[..., 2], w[..., 1]], -1),
                     np.stack([w[..., 2], z, -w[..., 0]], -1),
                     np.stack([-w[..., 1], w[..., 0], z], -1)], -2)


@st.composite
def missions(draw):
    fl = st.floats
    mQ = draw(fl(0.3, 1.5))
    mL = draw(fl(0.05, 0.5))
    l = draw(fl(0.5, 1.5))
    Jxy = draw(fl(1e-3, 1e-2))
    g = 9.81
    hover = (mQ + mL) * g
    # around feasibility: below ~1.25 hover the reserved upper bound is under the hover thrust
    tmax = hover * draw(fl(1.05, 3.0))
    tmin = hover * draw(fl(0.0, 0.4))
    reserve = draw(fl(0.0, 0.2))
    limits = {"thrust_min": tmin, "thrust_max": tmax, "control_reserve": reserve,
              "tension_min": draw(st.sampled_from([0.0, 0.2 * mL * g]))}
    if draw(st.booleans()):
        limits["max_tilt_deg"] = draw(fl(30.0, 75.0))
    if draw(st.booleans()):
        limits["max_body_rate"] = draw(fl(5.0, 20.0))
    n = draw(st.integers(2, 3))
    pts = [[0.0, 0.0, 0.0]]
    for _ in range(n - 1):
        step = [draw(fl(-2.5, 2.5)), draw(fl(-2.5, 2.5)), draw(fl(-1.0, 1.0))]
        if np.linalg.norm(step) < 0.3:
            step[0] += 0.5  # keep consecutive waypoints >= 0.2 m apart
        pts.append([p + s for p, s in zip(pts[-1], step)])
    mode = draw(st.sampled_from(["min_time", "min_time", "fixed_time"]))
    objective = {"mode": mode}
    if mode == "fixed_time":
        objective["duration"] = draw(fl(2.0, 6.0))
    d = {"vehicle": {"quad_mass": mQ, "load_mass": mL, "cable_length": l,
                     "inertia": [Jxy, Jxy, 1.7 * Jxy], "gravity": g},
         "limits": limits, "objective": objective,
         "waypoints": [{"position": p} for p in pts]}
    try:
        return mission_from_dict(d, name="random")
    except MissionError as exc:  # the strategy only builds valid missions
        raise AssertionError(f"strategy built an invalid mission: {exc}") from None


def _check_limits(mission, result, t):
    s = result.sample(t)
    lim = mission.limits
    opts = PlanOptions()
    span = lim.thrust_upper
    assert np.all(s["f"] <= lim.thrust_upper + LIMIT_TOL * span), s["f"].max()
    assert np.all(s["f"] >= lim.thrust_lower - LIMIT_TOL * span), s["f"].min()
    weight = mission.vehicle.load_mass * mission.vehicle.gravity
    assert np.all(s["tension"] >= lim.tension_min - LIMIT_TOL * weight), s["tension"].min()
    assert np.all(s["tension"] > 0.0)  # the cable stays taut
    tilt = lim.max_tilt_deg if lim.max_tilt_deg is not None else opts.default_max_tilt_deg
    if tilt is not None:
        assert np.all(s["R"][:, 2, 2] >= math.cos(math.radians(tilt)) - LIMIT_TOL)
    cable = (lim.max_cable_angle_deg if lim.max_cable_angle_deg is not None
             else opts.default_max_cable_angle_deg)
    if cable is not None:
        assert np.all(-s["q"][:, 2] >= math.cos(math.radians(cable)) - LIMIT_TOL)
    if lim.max_body_rate is not None:
        w = np.linalg.norm(s["Omega"], axis=1)
        assert np.all(w <= lim.max_body_rate * (1 + LIMIT_TOL)), w.max()
    # waypoints: start and goal reached at rest
    np.testing.assert_allclose(s["xL"][0], mission.start.position, atol=1e-6)
    np.testing.assert_allclose(s["xL"][-1], mission.goal.position, atol=1e-6)
    np.testing.assert_allclose(s["vL"][[0, -1]], 0.0, atol=1e-6)
    np.testing.assert_allclose(s["aL"][[0, -1]], 0.0, atol=1e-5)


def _check_dynamics(mission, result, t):
    """Paper eqs. (5)-(10) on exact samples, derivatives by central differences."""
    v = mission.vehicle
    mQ, mL, l, g, J = v.quad_mass, v.load_mass, v.cable_length, v.gravity, v.inertia
    e3 = np.array([0.0, 0.0, 1.0])
    t = t[(t - H >= 0) & (t + H <= result.duration)]
    s, sp, sm = result.sample(t), result.sample(t + H), result.sample(t - H)

    def d(key):
        return (sp[key] - sm[key]) / (2 * H)

    def close(lhs, rhs, scale, what):
        err = np.max(np.abs(lhs - rhs))
        assert err <= DYN_TOL * scale, f"{what}: residual {err:.3g} > {DYN_TOL * scale:.3g}"

    f, T, q, R = s["f"], s["tension"], s["q"], s["R"]
    acc_scale = g + np.max(np.abs(s["aL"]))
    close(d("xL"), s["vL"], 1.0 + np.max(np.abs(s["vL"])), "dxL/dt = vL")
    close(d("vL"), s["aL"], acc_scale, "dvL/dt = aL")
    # load: m_L a_L = -T q - m_L g e3
    close(mL * s["aL"], -T[:, None] * q - mL * g * e3, mL * acc_scale, "load Newton")
    # quadrotor: m_Q a_Q = f R e3 + T q - m_Q g e3, with x_Q = x_L - l q
    close(s["xQ"], s["xL"] - l * q, l, "xQ = xL - l q")
    aQ = d("vQ")
    close(mQ * aQ, f[:, None] * R[:, :, 2] + T[:, None] * q - mQ * g * e3,
          mQ * (g + np.max(np.abs(aQ))), "quadrotor Newton")
    # cable kinematics: dq/dt = omega x q, omega . q = 0, |q| = 1
    wq = np.max(np.linalg.norm(s["omega"], axis=1)) + 1.0
    close(d("q"), np.cross(s["omega"], q), wq, "dq/dt = omega x q")
    close(np.einsum("ij,ij->i", s["omega"], q), 0.0, wq, "omega . q")
    close(np.linalg.norm(q, axis=1), 1.0, 1.0, "|q| = 1")
    # attitude: dR/dt = R hat(Omega), R in SO(3)
    Wb = np.max(np.linalg.norm(s["Omega"], axis=1)) + 1.0
    close(d("R"), R @ _hat(s["Omega"]), Wb, "dR/dt = R hat(Omega)")
    close(np.einsum("nki,nkj->nij", R, R), np.eye(3), 1.0, "R^T R = I")
    # Euler: J dOmega/dt + Omega x J Omega = M
    dW = d("Omega")
    JW = s["Omega"] @ J.T
    M_scale = np.max(np.abs(dW @ J.T)) + np.max(np.abs(np.cross(s["Omega"], JW))) + 1e-6
    close(dW @ J.T + np.cross(s["Omega"], JW), s["M"], M_scale, "Euler equation")


@pytest.mark.slow
@settings(max_examples=N_EXAMPLES, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(mission=missions())
def test_random_missions_plan_or_fail_cleanly(mission):
    try:
        result = plan(mission)
    except (InfeasibleError, SolverError) as exc:
        assert "\n" not in str(exc) and str(exc)
        _log(type(exc).__name__, mission, " ".join(str(exc).split())[:160])
        return
    assert result.success and result.duration > 0
    if mission.objective.mode == "fixed_time":
        assert math.isclose(result.duration, mission.objective.duration, rel_tol=1e-9)
    t = np.linspace(0.0, result.duration, int(result.duration / 0.002) + 1)
    _check_limits(mission, result, t)
    _check_dynamics(mission, result, t[::5])
    _log("solved", mission, f"{result.duration:.3f} s")
