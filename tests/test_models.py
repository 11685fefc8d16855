"""Tests of dynamics.so3 and dynamics.models (paper eqs. 2-3, 5-10, 12-14, hybrid maps)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from dynamics.errors import InvalidInputError
from dynamics.models import (
    _build_taut,
    energy,
    input_power,
    params_vector,
    retaut_reset,
    retaut_reset_function,
    slack_dynamics,
    slack_energy,
    slack_guard,
    slack_input_power,
    taut_dynamics,
    taut_energy,
    taut_input_power,
    taut_tension,
    taut_to_slack,
)
from dynamics.params import VehicleParams
from dynamics.so3 import (
    expm_so3,
    expm_so3_ca,
    hat,
    hat_ca,
    orthogonality_error,
    project_to_so3,
    project_to_so3_ca,
    rot_x,
    rot_y,
    rot_z,
    vee,
    vee_ca,
)
from dynamics.state import full_from_slack, full_from_taut, slack_state, taut_state

REF = VehicleParams.reference()
E3 = np.array([0.0, 0.0, 1.0])


def _random_rotation(rng) -> np.ndarray:
    return project_to_so3(rng.normal(size=(3, 3)))


def _random_vehicle(rng) -> VehicleParams:
    A = rng.normal(size=(3, 3)) * 1e-3
    J = A @ A.T + np.diag(rng.uniform(1e-3, 5e-3, 3))     # full (non-diagonal) SPD inertia
    return VehicleParams(quad_mass=rng.uniform(0.3, 2.0), load_mass=rng.uniform(0.05, 1.0),
                         cable_length=rng.uniform(0.3, 2.0), inertia=J,
                         gravity=rng.uniform(9.0, 10.0))


def _random_taut(rng) -> np.ndarray:
    q = rng.normal(size=3)
    q /= np.linalg.norm(q)
    w = rng.normal(size=3) * 2.0
    w -= np.dot(w, q) * q
    return taut_state(rng.normal(size=3), rng.normal(size=3), q, w, _random_rotation(rng),
                      rng.normal(size=3) * 3.0)


def _random_input(rng) -> np.ndarray:
    return np.concatenate([[rng.uniform(0.0, 20.0)], rng.normal(size=3) * 0.05])


# ---------------------------------------------------------------------------------------- so3
def test_so3_helpers_numpy_and_casadi_agree():
    rng = np.random.default_rng(0)
    for _ in range(20):
        w, y = rng.normal(size=3), rng.normal(size=3)
        np.testing.assert_allclose(hat(w) @ y, np.cross(w, y), atol=1e-15)
        np.testing.assert_allclose(vee(hat(w)), w, atol=0)
        np.testing.assert_allclose(np.array(ca.DM(hat_ca(ca.DM(w)))), hat(w), atol=0)
        np.testing.assert_allclose(np.array(ca.DM(vee_ca(ca.DM(hat(w))))).ravel(), w, atol=0)
        E = expm_so3(w)
        assert orthogonality_error(E) < 1e-14
        # Rodrigues == series exponential (scipy-free reference: 30-term Taylor of hat(w))
        S, term = np.eye(3), np.eye(3)
        for k in range(1, 40):
            term = term @ hat(w) / k
            S = S + term
        np.testing.assert_allclose(E, S, atol=1e-12)
        np.testing.assert_allclose(np.array(ca.DM(expm_so3_ca(ca.DM(w)))), E, atol=1e-14)
    # tiny angles: Taylor branch
    w = np.array([1e-7, -2e-7, 3e-8])
    np.testing.assert_allclose(expm_so3(w), np.eye(3) + hat(w) + 0.5 * hat(w) @ hat(w),
                               atol=1e-20)
    np.testing.assert_allclose(np.array(ca.DM(expm_so3_ca(ca.DM(w)))), expm_so3(w), atol=1e-18)
    # elementary rotations are the exponentials of the axes
    for a, (rot, axis) in zip([0.3, -1.2, 2.5], [(rot_x, 0), (rot_y, 1), (rot_z, 2)],
                              strict=True):
        np.testing.assert_allclose(rot(a), expm_so3(a * np.eye(3)[axis]), atol=1e-15)


def test_projection_svd_and_newton_schulz_agree():
    rng = np.random.default_rng(1)
    Rs = np.stack([_random_rotation(rng) for _ in range(10)])
    assert np.all(orthogonality_error(Rs) < 1e-14)
    assert np.all(np.linalg.det(Rs) > 0)
    # a projection is idempotent and returns the nearest rotation of a perturbed matrix
    for R in Rs:
        P = R + 1e-7 * rng.normal(size=(3, 3))
        Rp = project_to_so3(P)
        np.testing.assert_allclose(project_to_so3(Rp), Rp, atol=1e-15)
        Rn = np.array(ca.DM(project_to_so3_ca(ca.DM(P))))
        # Newton-Schulz (casadi, used in the simulator) == SVD polar factor (numpy)
        np.testing.assert_allclose(Rn, Rp, atol=1e-15)
        assert orthogonality_error(Rn) < 1e-15
        # nearest: no other rotation close by is nearer
        for _ in range(5):
            Ro = Rp @ expm_so3(1e-4 * rng.normal(size=3))
            assert np.linalg.norm(Ro - P) > np.linalg.norm(Rp - P)
    with pytest.raises(InvalidInputError, match="3x3"):
        project_to_so3(np.eye(2))


# ---------------------------------------------------------------------------------------- models
def test_params_vector_and_function_signatures():
    p = params_vector(REF)
    np.testing.assert_array_equal(p, [0.5, 0.087, 1.0, 9.81, 2.32e-3, 0, 0, 2.32e-3, 0, 4e-3])
    with pytest.raises(InvalidInputError, match="VehicleParams"):
        params_vector({"quad_mass": 1.0})
    f = taut_dynamics()
    assert f.name() == "taut_dynamics" and f.name_in() == ["x", "u", "p"]
    assert f.size_in(0) == (24, 1) and f.size_in(1) == (4, 1) and f.size_in(2) == (10, 1)
    assert f.size_out(0) == (24, 1)
    assert taut_dynamics() is f                        # built once, cached
    assert slack_dynamics().name() == "slack_dynamics"
    assert taut_tension().name() == "taut_tension"
    assert energy("taut") is taut_energy() and energy("slack") is slack_energy()
    assert input_power("taut") is taut_input_power()
    assert input_power("slack") is slack_input_power()
    with pytest.raises(InvalidInputError, match="allowed: taut, slack"):
        energy("loose")


def test_hover_equilibrium_and_tension():
    p = params_vector(REF)
    x = taut_state([1, 2, 3], [0, 0, 0], [0, 0, -1], [0, 0, 0], np.eye(3), [0, 0, 0])
    u = [REF.hover_thrust, 0, 0, 0]
    np.testing.assert_allclose(np.array(taut_dynamics()(x, u, p)).ravel(), 0, atol=1e-15)
    # at hover T = m_L g
    assert float(taut_tension()(x, u, p)) == pytest.approx(REF.load_mass * REF.gravity, rel=1e-15)


def _newton_euler_accelerations(x, u, prm: VehicleParams):
    """Independent model: two point masses joined by a rigid massless cable.

    Unknowns (a_Q, a_L, T) from
    ``m_Q a_Q = f R e3 - m_Q g e3 + T q``, ``m_L a_L = -m_L g e3 - T q`` and the second
    derivative of the constraint ``|x_L - x_Q|^2 = l^2``:
    ``(x_L - x_Q).(a_L - a_Q) + |v_L - v_Q|^2 = 0``. Rigid body: Euler's equations.
    """
    mQ, mL, l, g, J = prm.quad_mass, prm.load_mass, prm.cable_length, prm.gravity, prm.inertia
    full = full_from_taut(x, l)
    xL, vL, xQ, vQ, q = full[0:3], full[3:6], full[6:9], full[9:12], full[12:15]
    R = x[12:21].reshape(3, 3)
    Om = x[21:24]
    F = u[0] * R @ E3
    A = np.zeros((7, 7))
    b = np.zeros(7)
    A[0:3, 0:3] = mQ * np.eye(3)
    A[0:3, 6] = -q
    b[0:3] = F - mQ * g * E3
    A[3:6, 3:6] = mL * np.eye(3)
    A[3:6, 6] = q
    b[3:6] = -mL * g * E3
    d = xL - xQ
    A[6, 0:3] = -d
    A[6, 3:6] = d
    b[6] = -np.dot(vL - vQ, vL - vQ)
    sol = np.linalg.solve(A, b)
    aQ, aL, T = sol[0:3], sol[3:6], sol[6]
    qdd = (aL - aQ) / l
    wdot = np.cross(q, qdd)               # omega = q x q'  =>  omega' = q x q''
    Omdot = np.linalg.solve(J, u[1:4] - np.cross(Om, J @ Om))
    Rdot = R @ hat(Om)
    return aL, wdot, Rdot, Omdot, T, qdd


def test_taut_model_matches_newton_euler_at_random_states():
    """Eqs. (5)-(10) against the constrained two-body Newton-Euler model, to 1e-10.

    Both are exact formulations of the same mechanics; with O(1-10) magnitudes the only
    differences are round-off (~1e-14), so 1e-10 (relative to max(1, |value|)) is a safe margin
    that still catches any wrong term (those are O(1)).
    """
    rng = np.random.default_rng(2)
    f = taut_dynamics()
    Tf = taut_tension()
    for _ in range(50):
        prm = _random_vehicle(rng)
        p = params_vector(prm)
        x = _random_taut(rng)
        u = _random_input(rng)
        xd = np.array(f(x, u, p)).ravel()
        aL, wdot, Rdot, Omdot, T, qdd = _newton_euler_accelerations(x, u, prm)
        q, w = x[6:9], x[9:12]

        def close(a, b):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-10 * max(1.0, np.abs(b).max()))

        close(xd[0:3], x[3:6])                      # (5)
        close(xd[3:6], aL)                          # (6)
        close(xd[6:9], np.cross(w, q))              # (7)
        close(xd[9:12], wdot)                       # (8)
        close(xd[12:21], Rdot.reshape(9))           # (9) row-major
        close(xd[21:24], Omdot)                     # (10)
        # q'' of the model: omega' x q + omega x q'
        close(np.cross(xd[9:12], q) + np.cross(w, np.cross(w, q)), qdd)
        # the constraint force solved by Newton-Euler is the signed tension of taut_tension()
        close(np.array([float(Tf(x, u, p))]), np.array([T]))
        # omega . q is conserved: d/dt(omega . q) = omega'.q + omega.q' = 0
        assert abs(np.dot(xd[9:12], q) + np.dot(w, xd[6:9])) < 1e-12


def test_slack_model_is_ballistic_plus_free_quadrotor():
    rng = np.random.default_rng(3)
    for _ in range(10):
        prm = _random_vehicle(rng)
        p = params_vector(prm)
        R = _random_rotation(rng)
        x = slack_state(rng.normal(size=3), rng.normal(size=3), rng.normal(size=3),
                        rng.normal(size=3), R, rng.normal(size=3))
        u = _random_input(rng)
        xd = np.array(slack_dynamics()(x, u, p)).ravel()
        np.testing.assert_allclose(xd[0:3], x[3:6], atol=0)
        np.testing.assert_allclose(xd[3:6], -prm.gravity * E3, atol=0)                   # (12)
        np.testing.assert_allclose(xd[6:9], x[9:12], atol=0)
        np.testing.assert_allclose(xd[9:12], u[0] * R @ E3 / prm.quad_mass - prm.gravity * E3,
                                   atol=1e-13)                                          # (13)
        Om = x[21:24]
        np.testing.assert_allclose(
            xd[21:24], np.linalg.solve(prm.inertia, u[1:4] - np.cross(Om, prm.inertia @ Om)),
            rtol=1e-12, atol=1e-12)                                                     # (14)
        np.testing.assert_allclose(xd[12:21], (R @ hat(Om)).ravel(), atol=1e-14)


def _power_balance_residual(dyn: ca.Function, E: ca.Function, P: ca.Function) -> ca.Function:
    """Symbolic ``dE/dx . xdot - P`` (exactly zero for a correct model)."""
    x = ca.SX.sym("x", 24)
    u = ca.SX.sym("u", 4)
    p = ca.SX.sym("p", 10)
    r = ca.jtimes(E(x, p), x, dyn(x, u, p)) - P(x, u, p)
    return ca.Function("power_residual", [x, u, p], [r])


def test_pointwise_energy_balance_both_modes():
    """dE/dt = P exactly (to round-off) at random states in both modes, not with a wrong sign."""
    rng = np.random.default_rng(4)
    res_taut = _power_balance_residual(taut_dynamics(), taut_energy(), taut_input_power())
    res_slack = _power_balance_residual(slack_dynamics(), slack_energy(), slack_input_power())
    res_wrong = _power_balance_residual(_build_taut(_sign_variant=-1.0), taut_energy(),
                                        taut_input_power())
    worst_wrong = 0.0
    for _ in range(30):
        prm = _random_vehicle(rng)
        p = params_vector(prm)
        x = _random_taut(rng)
        u = _random_input(rng)
        assert abs(float(res_taut(x, u, p))) < 1e-11
        xs = taut_to_slack(x, prm.cable_length)
        assert abs(float(res_slack(xs, u, p))) < 1e-11
        worst_wrong = max(worst_wrong, abs(float(res_wrong(x, u, p))))
    assert worst_wrong > 1e-2


def _rk4_energy_error(dyn: ca.Function, dt: float, t_final: float = 5.0) -> float:
    """Integrate taut dynamics + input work with RK4 under a smooth input; max |E - E0 - W|.

    The input ``u(t)`` is evaluated at the RK4 stage times, so the quadrature of the power is as
    accurate as the state (global error O(dt^4)).
    """
    prm = REF
    p = params_vector(prm)
    x = ca.SX.sym("x", 25)
    t = ca.SX.sym("t")
    u = ca.vertcat(prm.hover_thrust * (1.0 + 0.15 * ca.sin(2.0 * t)),
                   1.5e-3 * ca.sin(3.0 * t), 1.0e-3 * ca.cos(2.5 * t), 5e-4 * ca.sin(1.3 * t))
    xd = ca.vertcat(dyn(x[0:24], u, p), taut_input_power()(x[0:24], u, p))
    f = ca.Function("aug", [x, t], [xd])
    h = ca.SX.sym("h")
    k1 = f(x, t)
    k2 = f(x + h / 2 * k1, t + h / 2)
    k3 = f(x + h / 2 * k2, t + h / 2)
    k4 = f(x + h * k3, t + h)
    step = ca.Function("s", [x, t, h], [x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])
    n = int(round(t_final / dt))
    sim = step.mapaccum("sim", n)
    q0 = np.array([np.sin(0.4), 0.0, -np.cos(0.4)])
    w0 = np.array([0.5, 1.5, 0.0])
    w0 -= np.dot(w0, q0) * q0                        # the taut state needs omega . q = 0
    x0 = np.concatenate([taut_state([0, 0, 0], [0.2, 0, 0], q0, w0,
                                    rot_x(0.05), [0.3, -0.2, 1.0]), [0.0]])
    X = np.array(sim(x0, dt * np.arange(n)[None, :], dt)).T
    X = np.vstack([x0, X])
    Ef = taut_energy().map(n + 1)
    E = np.array(Ef(X[:, 0:24].T, p)).ravel()
    # the cable stays taut with this input (checked: the test is about the taut mode)
    U = np.stack([prm.hover_thrust * (1 + 0.15 * np.sin(2 * dt * np.arange(n + 1))),
                  1.5e-3 * np.sin(3 * dt * np.arange(n + 1)),
                  1.0e-3 * np.cos(2.5 * dt * np.arange(n + 1)),
                  5e-4 * np.sin(1.3 * dt * np.arange(n + 1))])
    T = np.array(taut_tension().map(n + 1)(X[:, 0:24].T, U, p)).ravel()
    assert T.min() > 0.1
    return float(np.max(np.abs(E - E[0] - X[:, 24])))


def test_energy_balance_integrated_and_wrong_sign_fails():
    """E(t) - E(0) - int P dt over 5 s stays at RK4 accuracy; a sign error breaks it.

    RK4's global error is O(dt^4): halving dt must shrink the residual ~16x (we accept 8-24x),
    and at dt = 2.5 ms it is below 1e-8 J (the energy itself is ~1 J and the input work over
    the run ~0.5 J). The model with the sign of m_Q l |q'|^2 in (6) flipped has an O(0.1 J)
    residual, so the same check fails by many orders of magnitude.
    """
    e1 = _rk4_energy_error(taut_dynamics(), 5e-3)
    e2 = _rk4_energy_error(taut_dynamics(), 2.5e-3)
    print(f"energy-balance residual over 5 s: dt=5ms {e1:.3e} J, dt=2.5ms {e2:.3e} J")
    assert e2 < 1e-8
    assert 8.0 < e1 / e2 < 24.0
    e_wrong = _rk4_energy_error(_build_taut(_sign_variant=-1.0), 2.5e-3)
    print(f"wrong-sign model residual: {e_wrong:.3e} J")
    assert e_wrong > 1e-3


# ---------------------------------------------------------------------------------------- resets
def test_retaut_reset_momentum_energy_and_direction():
    rng = np.random.default_rng(5)
    fca = retaut_reset_function()
    for _ in range(30):
        prm = _random_vehicle(rng)
        mQ, mL, l = prm.quad_mass, prm.load_mass, prm.cable_length
        q = rng.normal(size=3)
        q /= np.linalg.norm(q)
        xQ = rng.normal(size=3)
        xL = xQ + l * q
        vL, vQ = rng.normal(size=3), rng.normal(size=3)
        R = _random_rotation(rng)
        Om = rng.normal(size=3)
        xs = slack_state(xL, vL, xQ, vQ, R, Om)
        xt = retaut_reset(xs, prm)
        np.testing.assert_allclose(np.array(fca(xs, params_vector(prm))).ravel(), xt,
                                   atol=1e-14)
        full = full_from_taut(xt, l)
        vLp, vQp = full[3:6], full[9:12]
        # positions, attitude unchanged; q is the cable direction
        np.testing.assert_allclose(full[0:3], xL, atol=0)
        np.testing.assert_allclose(full[6:9], xQ, atol=1e-14)
        np.testing.assert_allclose(xt[6:9], q, atol=1e-15)
        np.testing.assert_array_equal(xt[12:24], xs[12:24])
        # linear momentum conserved
        np.testing.assert_allclose(mQ * vQp + mL * vLp, mQ * vQ + mL * vL, atol=1e-13)
        # relative velocity along q removed, tangential part kept
        vr, vrp = vL - vQ, vLp - vQp
        assert abs(np.dot(vrp, q)) < 1e-13
        np.testing.assert_allclose(vrp, vr - np.dot(vr, q) * q, atol=1e-13)
        # kinetic energy drops by exactly 1/2 mu (v_rel . q)^2
        mu = mQ * mL / (mQ + mL)
        ke0 = 0.5 * mQ * vQ @ vQ + 0.5 * mL * vL @ vL
        ke1 = 0.5 * mQ * vQp @ vQp + 0.5 * mL * vLp @ vLp
        assert ke0 - ke1 == pytest.approx(0.5 * mu * np.dot(vr, q) ** 2, abs=1e-12)
        assert ke1 <= ke0 + 1e-14
        # the taut state's omega reproduces the post-impact velocities
        np.testing.assert_allclose(full_from_slack(taut_to_slack(xt, l))[3:12], full[3:12],
                                   atol=1e-13)


def test_taut_to_slack_is_identity_on_the_physical_state():
    rng = np.random.default_rng(6)
    x = _random_taut(rng)
    xs = taut_to_slack(x, REF.cable_length)
    a, b = full_from_taut(x, REF.cable_length), full_from_slack(xs)
    np.testing.assert_allclose(b, a, atol=1e-14)
    with pytest.raises(InvalidInputError, match="shape"):
        retaut_reset(np.zeros(5), REF)


def test_slack_guard_gap_and_rate():
    xs = slack_state([0, 0, -0.8], [0.1, 0.0, -0.5], [0, 0, 0], [0, 0, 0.1], np.eye(3), [0, 0, 0])
    gap, rate = slack_guard()(xs, params_vector(REF))
    assert float(gap) == pytest.approx(0.8 - REF.cable_length, abs=1e-15)
    assert float(rate) == pytest.approx(0.6, abs=1e-15)         # d/dt |x_L - x_Q| = 0.5 + 0.1
