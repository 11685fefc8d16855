"""Tests of the hybrid simulator dynamics.simulate (paper Section II-C)."""

from __future__ import annotations

import time

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import quad

from dynamics.errors import InvalidInputError, SimulationError
from dynamics.models import (
    params_vector,
    slack_energy,
    slack_from_full,
    slack_input_power,
    taut_energy,
    taut_from_full,
    taut_input_power,
)
from dynamics.params import VehicleParams
from dynamics.simulate import HybridState, SimulationResult, simulate
from dynamics.so3 import orthogonality_error, rot_x, vee, vee_ca
from dynamics.state import slack_state, taut_state

REF = VehicleParams.reference()
E3 = np.array([0.0, 0.0, 1.0])


# ------------------------------------------------------------------------------ test controllers
class HoverPD:
    """PD on the quadrotor position around a slow circle, geometric attitude PD (Lee 2010).

    Written twice -- numpy (``__call__``, generic path) and casadi (``casadi_law``, fast path) --
    so that the fast == generic test compares two independent implementations of the same law.
    The reference is ``(x_d (3), psi)``; psi turns at ``yaw_rate`` (the quadrotor keeps rotating).
    """

    def __init__(self, params, kx=4.0, kv=3.0, kR=0.4, kW=0.04, amp=0.3, w=1.0, yaw_rate=0.0):
        self.P = params
        self.kx, self.kv, self.kR, self.kW = kx, kv, kR, kW
        self.amp, self.w, self.yaw_rate = amp, w, yaw_rate

    def reference_values(self, t):
        t = np.asarray(t, dtype=float)
        return np.array([self.amp * np.sin(self.w * t), self.amp * (np.cos(self.w * t) - 1.0),
                         0.0 * t, self.yaw_rate * t])

    def __call__(self, t, s: HybridState):
        r = self.reference_values(np.array([t]))[:, 0]
        mt, g, J = self.P.total_mass, self.P.gravity, self.P.inertia
        Fd = mt * (-self.kx * (s.x_Q - r[0:3]) - self.kv * s.v_Q + g * E3)
        R = s.R
        f = Fd @ R[:, 2]
        b3 = Fd / np.linalg.norm(Fd)
        b2 = np.cross(b3, [np.cos(r[3]), np.sin(r[3]), 0.0])
        b2 /= np.linalg.norm(b2)
        Rd = np.column_stack([np.cross(b2, b3), b2, b3])
        eR = 0.5 * vee(Rd.T @ R - R.T @ Rd)
        Om = s.Omega
        M = -self.kR * eR - self.kW * Om + np.cross(Om, J @ Om)
        return np.concatenate([[f], M])

    def casadi_law(self):
        t = ca.SX.sym("t")
        x = ca.SX.sym("x", 30)
        taut = ca.SX.sym("taut")
        r = ca.SX.sym("ref", 4)
        mt, g, J = self.P.total_mass, self.P.gravity, ca.DM(self.P.inertia)
        xQ, vQ, Om = x[6:9], x[9:12], x[27:30]
        R = ca.reshape(x[18:27], 3, 3).T
        Fd = mt * (-self.kx * (xQ - r[0:3]) - self.kv * vQ + g * ca.DM(E3))
        f = ca.dot(Fd, R[:, 2])
        b3 = Fd / ca.norm_2(Fd)
        b2 = ca.cross(b3, ca.vertcat(ca.cos(r[3]), ca.sin(r[3]), 0))
        b2 = b2 / ca.norm_2(b2)
        Rd = ca.horzcat(ca.cross(b2, b3), b2, b3)
        eR = 0.5 * vee_ca(Rd.T @ R - R.T @ Rd)
        M = -self.kR * eR - self.kW * Om + ca.cross(Om, J @ Om)
        return ca.Function("hover_pd", [t, x, taut, r], [ca.vertcat(f, M)])


class Constant:
    """Constant input, with a (trivial) casadi law so that it can run on both paths."""

    def __init__(self, u):
        self.u = np.asarray(u, dtype=float)

    def __call__(self, t, s):
        return self.u

    def casadi_law(self):
        t, x, taut, r = ca.SX.sym("t"), ca.SX.sym("x", 30), ca.SX.sym("taut"), ca.SX.sym("r", 0)
        return ca.Function("const", [t, x, taut, r], [ca.DM(self.u) + 0 * t])

    def reference_values(self, t):
        return np.zeros((0, np.size(t)))


def _swinging_hover_state(angle=0.3, wy=1.0, Omega=(0.5, -0.3, 2.0)):
    q0 = np.array([np.sin(angle), 0.0, -np.cos(angle)])
    return taut_state([0, 0, 0], [0, 0, 0], q0, [0.0, wy, 0.0], rot_x(0.1), Omega)


# ------------------------------------------------------------------------------ fast path
def test_fast_path_equals_generic_path_and_speed():
    c = HoverPD(REF, yaw_rate=0.5)
    x0 = _swinging_hover_state()
    simulate(REF, x0, "taut", c, 0.01)                  # warm the fused-function cache
    t0 = time.perf_counter()
    fast = simulate(REF, x0, "taut", c, 10.0, dt=1e-3)
    wall = time.perf_counter() - t0
    print(f"\nfast path: 10 s at dt = 1 ms in {wall * 1e3:.1f} ms wall = {10.0 / wall:.0f}x real "
          f"time (build {fast.stats['build_time'] * 1e3:.1f} ms)")
    gen = simulate(REF, x0, "taut", c, 3.0, dt=1e-3, fast=False)
    print(f"generic path: 3 s in {gen.stats['wall_time']:.2f} s wall")
    assert fast.success and gen.success
    assert fast.stats["path"] == "fast" and gen.stats["path"] == "generic"
    n = gen.t.size
    np.testing.assert_array_equal(fast.t[:n], gen.t)
    # same law, two implementations (numpy / casadi), same integrator: only round-off differs
    np.testing.assert_allclose(fast.full[:n], gen.full, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.inputs[:n - 1], gen.inputs[:n - 1], rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.tension[:n - 1], gen.tension[:n - 1], rtol=0, atol=1e-9)
    assert np.all(fast.mode == "taut")
    # the PD keeps the quadrotor near its circle
    assert np.max(np.abs(fast.x_Q[-2000:, 2])) < 0.05


def test_fast_path_equals_generic_path_with_events():
    """A chunk interrupted by guard crossings is replayed by the single-step path."""
    x0, u, _, _ = _pendulum_setup()
    fast = simulate(REF, x0, "taut", Constant(u), 1.2, dt=1e-3)
    gen = simulate(REF, x0, "taut", Constant(u), 1.2, dt=1e-3, fast=False)
    assert fast.stats["path"] == "fast" and fast.stats["chunks_interrupted"] >= 2
    assert [e.kind for e in fast.events] == [e.kind for e in gen.events]
    assert len(fast.events) >= 2
    for a, b in zip(fast.events, gen.events, strict=True):
        assert abs(a.time - b.time) < 1e-12
    np.testing.assert_allclose(fast.full, gen.full, rtol=0, atol=1e-11)
    np.testing.assert_array_equal(fast.mode, gen.mode)


# ------------------------------------------------------------------------------ invariants
def test_invariants_over_10s_with_rotation_and_swinging_load():
    c = HoverPD(REF, yaw_rate=1.0)           # the quadrotor spins about its thrust axis
    x0 = _swinging_hover_state(angle=0.5, wy=1.5, Omega=(1.0, -0.5, 3.0))
    res = simulate(REF, x0, "taut", c, 10.0, dt=1e-3)
    assert res.success and np.all(res.mode == "taut")
    q_err = np.max(np.abs(np.linalg.norm(res.q, axis=1) - 1.0))
    R_err = np.max(orthogonality_error(res.R))
    wq = np.max(np.abs(np.einsum("ij,ij->i", res.q, res.omega)))
    swing = np.degrees(np.arccos(-res.q[:, 2])).max()
    yaw_turns = np.unwrap(np.arctan2(res.R[:, 1, 0], res.R[:, 0, 0]))[-1] / (2 * np.pi)
    print(f"\n10 s invariants: max||q|-1| = {q_err:.2e}, max||R^T R - I|| = {R_err:.2e}, "
          f"max|omega.q| = {wq:.2e} (swing up to {swing:.0f} deg, {yaw_turns:.2f} yaw turns)")
    assert q_err < 1e-10 and R_err < 1e-10 and wq < 1e-10
    assert swing > 20 and yaw_turns > 1.0      # the run really rotates and swings
    assert np.all(np.linalg.det(res.R) > 0)


def test_energy_balance_along_simulation():
    """E(t) - E(0) = int P dt along a closed-loop 5 s taut run (trapezoidal rule).

    The input is held over each step, so the power over step k is integrated with the
    trapezoid on P(x_k, u_k) and P(x_{k+1}, u_k): its error is O(dt^2) (RK4 and the projection
    contribute O(dt^4)), so halving dt must shrink the residual ~4x (accepted 3-5x).
    """
    errs = []
    for dt in (2e-3, 1e-3):
        c = HoverPD(REF, amp=0.5, w=2.0, yaw_rate=0.7)
        res = simulate(REF, _swinging_hover_state(angle=0.4, wy=2.0), "taut", c, 5.0, dt=dt)
        assert res.success and np.all(res.mode == "taut")
        p = params_vector(REF)
        X = np.stack([taut_from_full(f) for f in res.full])
        n = X.shape[0]
        E = np.array(taut_energy().map(n)(X.T, p)).ravel()
        Pf = taut_input_power().map(n - 1)
        P0 = np.array(Pf(X[:-1].T, res.inputs[:-1].T, p)).ravel()
        P1 = np.array(Pf(X[1:].T, res.inputs[:-1].T, p)).ravel()
        W = np.concatenate([[0.0], np.cumsum(0.5 * np.diff(res.t) * (P0 + P1))])
        errs.append(float(np.max(np.abs(E - E[0] - W))))
        work = float(np.max(np.abs(W)))
    print(f"\nsimulated energy balance: residual {errs[0]:.2e} J (dt=2ms), {errs[1]:.2e} J "
          f"(dt=1ms); |input work| up to {work:.2f} J")
    assert errs[1] < 1e-5 * max(1.0, work)
    assert 3.0 < errs[0] / errs[1] < 5.0


# ------------------------------------------------------------------------------ slack / events
def test_slack_load_follows_exact_parabola_then_retaut_at_analytic_time():
    """Hovering quadrotor (f = m_Q g, exact equilibrium), load tossed inside the cable sphere."""
    mQ, mL, l, g = REF.quad_mass, REF.load_mass, REF.cable_length, REF.gravity
    xQ0 = np.array([0.5, -0.2, 2.0])
    xL0 = xQ0 + np.array([0.0, 0.0, -0.2])
    vL0 = np.array([0.6, -0.3, 1.2])
    x0 = slack_state(xL0, vL0, xQ0, [0, 0, 0], np.eye(3), [0, 0, 0])
    res = simulate(REF, x0, "slack", Constant([mQ * g, 0, 0, 0]), 1.0, dt=1e-3)
    assert res.success
    ev = res.events[0]
    assert ev.kind == "taut"
    # closed-form re-taut time: |r0 + v t - g t^2/2 e3| = l (quartic), first root > 0
    r0, v = xL0 - xQ0, vL0
    a = -0.5 * g * E3
    coeffs = [a @ a, 2 * a @ v, v @ v + 2 * a @ r0, 2 * r0 @ v, r0 @ r0 - l * l]
    roots = np.roots(coeffs)
    t_star = min(r.real for r in roots if abs(r.imag) < 1e-12 and r.real > 0)
    for _ in range(3):                             # polish with Newton on the quartic
        t_star -= np.polyval(coeffs, t_star) / np.polyval(np.polyder(coeffs), t_star)
    print(f"\nre-taut time error (ballistic): {abs(ev.time - t_star):.1e} s")
    assert abs(ev.time - t_star) < 1e-9
    # before the event: exact ballistic parabola and a motionless quadrotor
    pre = res.t < ev.time
    tt = res.t[pre][:, None]
    xL_exact = xL0 + vL0 * tt - 0.5 * g * tt ** 2 * E3
    np.testing.assert_allclose(res.x_L[pre], xL_exact, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res.v_L[pre], vL0 - g * tt * E3, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res.x_Q[pre], np.broadcast_to(xQ0, (tt.size, 3)), atol=1e-12)
    assert np.all(res.mode[pre] == "slack") and np.all(res.tension[pre] == 0.0)
    # the impulse: momentum conserved, kinetic energy drops by 1/2 mu v_rel_q^2
    b, a_ = ev.full_before, ev.full_after
    np.testing.assert_allclose(mQ * a_[9:12] + mL * a_[3:6], mQ * b[9:12] + mL * b[3:6],
                               atol=1e-13)
    q = a_[12:15]
    assert np.linalg.norm(b[0:3] - b[6:9]) == pytest.approx(l, abs=1e-12)
    mu = mQ * mL / (mQ + mL)
    vr = b[3:6] - b[9:12]
    ke = lambda s: 0.5 * mQ * s[9:12] @ s[9:12] + 0.5 * mL * s[3:6] @ s[3:6]  # noqa: E731
    assert ke(b) - ke(a_) == pytest.approx(0.5 * mu * (vr @ q) ** 2, rel=1e-12)
    assert abs((a_[3:6] - a_[9:12]) @ q) < 1e-14
    assert np.all(res.mode[res.t > ev.time + 1e-9][:1] == "taut")


def _pendulum_setup():
    """Constant thrust f with R = I and M = 0: the cable is a pendulum in the field G = -f/m_Q e3.

    Relative to the quadrotor the load obeys r'' = G - (T/mu) q (from eqs. 6-8), so a planar
    swing from q = -e3 with rate w0 has ``theta'^2 = w0^2 + 2|G|/l (cos theta - 1)`` and
    ``T/mu = 3|G| cos theta + l w0^2 - 2|G|``: the tension vanishes at
    ``cos theta* = (2|G| - l w0^2) / (3|G|)`` (reached while theta' > 0 when
    ``2|G| < l w0^2 < 5|G|``), at ``t* = int_0^theta* dtheta / theta'(theta)``.

    (Dropping the thrust to zero would not do: with f = 0 the tension is mu l |omega|^2 > 0.)
    """
    mQ, l = REF.quad_mass, REF.cable_length
    f = REF.hover_thrust
    G = f / mQ
    w0 = 6.0
    x0 = taut_state([0, 0, 0], [0, 0, 0], [0, 0, -1], [0, w0, 0], np.eye(3), [0, 0, 0])
    cos_star = (2 * G - l * w0 ** 2) / (3 * G)
    th_star = np.arccos(cos_star)
    t_star, err = quad(lambda th: 1.0 / np.sqrt(w0 ** 2 + 2 * G / l * (np.cos(th) - 1.0)),
                       0.0, th_star, epsabs=1e-14, epsrel=1e-13, limit=200)
    assert err < 1e-12
    return x0, np.array([f, 0.0, 0.0, 0.0]), t_star, G


def test_tension_zero_event_time_and_ballistic_retaut_time():
    mQ, mL, l = REF.quad_mass, REF.load_mass, REF.cable_length
    x0, u, t_star, G = _pendulum_setup()
    res = simulate(REF, x0, "taut", Constant(u), 1.2, dt=1e-3, fast=False)
    assert res.success
    kinds = [e.kind for e in res.events]
    assert kinds[:2] == ["slack", "taut"]
    e_slack, e_taut = res.events[0], res.events[1]
    err_slack = abs(e_slack.time - t_star)
    # tension at the event is zero and the identity map keeps the physical state
    np.testing.assert_allclose(e_slack.full_after, e_slack.full_before, atol=1e-14)
    # the re-taut time from the simulated slack state: both bodies ballistic (R fixed, f const),
    # relative motion r(t) = r_e + v_e t + G t^2/2 with G = -f/m_Q e3
    s = e_slack.full_after
    r0, v = s[0:3] - s[6:9], s[3:6] - s[9:12]
    a = -0.5 * G * E3
    coeffs = [a @ a, 2 * a @ v, v @ v + 2 * a @ r0, 2 * r0 @ v, r0 @ r0 - l * l]
    roots = np.roots(coeffs)
    tau = min(r.real for r in roots if abs(r.imag) < 1e-9 and r.real > 1e-6)
    for _ in range(3):
        tau -= np.polyval(coeffs, tau) / np.polyval(np.polyder(coeffs), tau)
    err_taut = abs(e_taut.time - (e_slack.time + tau))
    print(f"\nT = 0 event time error {err_slack:.1e} s (t* = {t_star:.6f} s); "
          f"re-taut time error {err_taut:.1e} s")
    assert err_slack < 1e-9
    assert err_taut < 1e-9
    # samples between the events are slack with zero tension, and shortly before it taut, T > 0
    between = (res.t > e_slack.time) & (res.t < e_taut.time)
    assert np.all(res.mode[between] == "slack") and np.all(res.tension[between] == 0)
    before = res.t < e_slack.time
    assert np.all(res.mode[before] == "taut") and np.all(res.tension[before] > 0)
    # impulse at re-taut: momentum conserved, energy lost = 1/2 mu v_rel_q^2
    b, a_ = e_taut.full_before, e_taut.full_after
    np.testing.assert_allclose(mQ * a_[9:12] + mL * a_[3:6], mQ * b[9:12] + mL * b[3:6],
                               atol=1e-13)
    mu = mQ * mL / (mQ + mL)
    q = a_[12:15]
    vr = b[3:6] - b[9:12]
    ke = lambda z: 0.5 * mQ * z[9:12] @ z[9:12] + 0.5 * mL * z[3:6] @ z[3:6]  # noqa: E731
    assert ke(b) - ke(a_) == pytest.approx(0.5 * mu * (vr @ q) ** 2, rel=1e-10)
    assert vr @ q > 0.0
    # slack-mode energy balance between the events: v_Q is linear in t (constant thrust along
    # e3), so P = f e3 . v_Q is linear and the trapezoidal rule is exact: E - E_e = W to
    # round-off
    p = params_vector(REF)
    F = np.vstack([e_slack.full_after, res.full[between]])
    X = np.stack([slack_from_full(z) for z in F])
    E = np.array(slack_energy().map(X.shape[0])(X.T, p)).ravel()
    P = np.array(slack_input_power().map(X.shape[0])(X.T, np.tile(u, (X.shape[0], 1)).T,
                                                    p)).ravel()
    tt = np.concatenate([[e_slack.time], res.t[between]])
    W = np.concatenate([[0.0], np.cumsum(0.5 * np.diff(tt) * (P[1:] + P[:-1]))])
    assert np.max(np.abs(E - E[0] - W)) < 1e-11


# ------------------------------------------------------------------------------ API / errors
def test_result_api_sample_and_record_every():
    c = HoverPD(REF)
    calls = []
    res = simulate(REF, _swinging_hover_state(), "taut", c, 1.25, dt=1e-3, record_every=10,
                   progress=lambda t, tf: calls.append((t, tf)))
    assert isinstance(res, SimulationResult) and res.success and res.status == "completed"
    assert res.t.size == 126 and res.t[-1] == 1.25
    np.testing.assert_allclose(np.diff(res.t), 0.01, atol=1e-12)
    assert res.full.shape == (126, 30) and res.inputs.shape == (126, 4)
    assert res.R.shape == (126, 3, 3) and res.mode.shape == (126,)
    assert res.stats["steps"] == 1250 and res.stats["events"] == 0
    # about every 0.5 s (the fast path reports at its 0.2 s chunk boundaries), and at the end
    ts = np.array([t for t, _ in calls])
    assert calls[-1] == (1.25, 1.25) and np.all(np.diff(ts) > 0)
    assert 2 <= ts.size <= 4 and np.all(np.diff(np.concatenate([[0.0], ts])) <= 0.5 + 0.2 + 1e-9)
    np.testing.assert_allclose(res.tension, np.where(res.taut, res.tension, 0.0))
    # sample at the sample times reproduces them; in between R stays a rotation
    np.testing.assert_allclose(res.sample(res.t), res.full, atol=1e-12)
    mid = res.sample(np.array([0.005, 0.555]))
    assert mid.shape == (2, 30)
    assert np.all(orthogonality_error(mid[:, 18:27].reshape(-1, 3, 3)) < 1e-14)
    assert res.sample(0.3).shape == (30,)
    with pytest.raises(InvalidInputError, match=r"\[0, 1.25\]"):
        res.sample(2.0)
    with pytest.raises(AttributeError):
        res.status = "x"
    # the full 30-layout is accepted as x0
    from dynamics.state import full_from_taut
    res30 = simulate(REF, full_from_taut(_swinging_hover_state(), 1.0), "taut", c, 0.05)
    np.testing.assert_allclose(res30.full[-1], simulate(REF, _swinging_hover_state(), "taut",
                                                        c, 0.05).full[-1], atol=1e-15)


def test_state_passed_to_controller():
    seen = []

    def ctrl(t, s):
        seen.append(s)
        return np.array([REF.hover_thrust, 0, 0, 0])

    x0 = _swinging_hover_state()
    simulate(REF, x0, "taut", ctrl, 0.003, dt=1e-3)
    s = seen[0]
    assert isinstance(s, HybridState) and s.mode == "taut" and s.taut
    np.testing.assert_allclose(s.native, x0, atol=1e-15)
    np.testing.assert_allclose(s.x_Q, s.x_L - REF.cable_length * s.q, atol=1e-15)
    np.testing.assert_allclose(s.v_Q, s.v_L - np.cross(s.omega, s.q), atol=1e-15)
    assert s.R.shape == (3, 3) and s.Omega.shape == (3,)
    with pytest.raises(ValueError):
        s.full[0] = 1.0                                   # read-only snapshot
    assert len(seen) == 4                                 # 3 steps + the final input


def test_non_finite_and_divergence_statuses():
    x0 = _swinging_hover_state()

    def nan_after(t, s):
        return np.array([np.nan if t >= 0.05 else REF.hover_thrust, 0, 0, 0])

    res = simulate(REF, x0, "taut", nan_after, 1.0)
    assert res.status == "non_finite" and not res.success
    assert "non-finite" in res.message and res.t[-1] == pytest.approx(0.05)
    assert np.all(np.isfinite(res.full))
    res = simulate(REF, x0, "taut", Constant([200.0, 0, 0, 0]), 20.0, divergence_limit=100.0)
    assert res.status == "diverged" and not res.success and "divergence_limit" in res.message
    assert res.t[-1] < 20.0 and np.max(np.abs(res.full[-1])) > 100.0
    # same on the fast path
    res = simulate(REF, x0, "taut", Constant([200.0, 0, 0, 0]), 20.0, divergence_limit=100.0,
                   fast=True)
    assert res.status == "diverged" and res.stats["path"] == "fast"


@pytest.mark.parametrize("kwargs, exc, match", [
    ({"x0": np.zeros(5)}, InvalidInputError, r"\(24,\).*\(30,\)"),
    ({"x0": np.full(24, np.nan)}, InvalidInputError, "non-finite"),
    ({"x0": "abc"}, InvalidInputError, "numeric"),
    ({"mode0": "tight"}, InvalidInputError, "taut, slack"),
    ({"dt": 0.0}, InvalidInputError, "dt must be"),
    ({"dt": -1e-3}, InvalidInputError, "dt must be"),
    ({"t_final": -1.0}, InvalidInputError, "t_final must be"),
    ({"t_final": float("inf")}, InvalidInputError, "t_final must be"),
    ({"controller": 3.0}, InvalidInputError, "callable"),
    ({"record_every": 0}, InvalidInputError, "record_every"),
    ({"divergence_limit": 0}, InvalidInputError, "divergence_limit"),
    ({"progress": 5}, InvalidInputError, "progress"),
    ({"fast": "yes"}, InvalidInputError, "fast must be"),
    ({"allow_negative_thrust": 1.5}, InvalidInputError, "allow_negative_thrust must be"),
    ({"fast": True, "controller": lambda t, s: np.zeros(4)}, InvalidInputError, "casadi_law"),
    ({"controller": lambda t, s: np.zeros(3)}, SimulationError, "4 numbers"),
    ({"controller": lambda t, s: 1 / 0}, SimulationError, "ZeroDivisionError"),
    ({"params": {"quad_mass": 1}}, InvalidInputError, "VehicleParams"),
])
def test_bad_input_raises(kwargs, exc, match):
    args = {"params": REF, "x0": _swinging_hover_state(), "mode0": "taut",
            "controller": Constant([REF.hover_thrust, 0, 0, 0]), "t_final": 0.01}
    args.update(kwargs)
    with pytest.raises(exc, match=match):
        simulate(args.pop("params"), args.pop("x0"), args.pop("mode0"), args.pop("controller"),
                 args.pop("t_final"), **args)


def test_bad_initial_geometry_raises():
    c = Constant([REF.hover_thrust, 0, 0, 0])
    x = _swinging_hover_state()
    x[6:9] *= 1.1
    with pytest.raises(InvalidInputError, match="unit vector"):
        simulate(REF, x, "taut", c, 0.01)
    x = _swinging_hover_state()
    x[12:21] = (2.0 * np.eye(3)).ravel()
    with pytest.raises(InvalidInputError, match="rotation"):
        simulate(REF, x, "taut", c, 0.01)
    xs = slack_state([0, 0, -1.5], [0, 0, 0], [0, 0, 0], [0, 0, 0], np.eye(3), [0, 0, 0])
    with pytest.raises(InvalidInputError, match="exceeds the cable length"):
        simulate(REF, xs, "slack", c, 0.01)


def test_retaut_with_negative_tension_goes_slack_again_without_chattering():
    """Upside-down quadrotor thrusting towards the load below: when the cable re-tightens the
    held input gives T = -m_L f / (m_Q + m_L) < 0, so the cable must go slack at the same
    instant (with zero radial velocity after the impulse) and stay slack -- two events, no
    chattering."""
    mQ = REF.quad_mass
    f = 2.0
    R = rot_x(np.pi)                                   # thrust axis R e3 = -e3
    x0 = slack_state([0, 0, -0.9], [0, 0, -1.0], [0, 0, 0], [0, 0, 0], R, [0, 0, 0])
    res = simulate(REF, x0, "slack", Constant([f, 0, 0, 0]), 0.3, dt=1e-3, fast=False)
    assert res.success
    assert [e.kind for e in res.events] == ["taut", "slack"]
    e1, e2 = res.events
    assert e1.time == e2.time
    # relative motion: r'' = -F/m_Q = +f/m_Q e3 (towards the quadrotor); |r| = l at
    # 0.9 + t - a t^2/2 = 1 with a = f/m_Q
    a = f / mQ
    t_star = (1.0 - np.sqrt(1.0 - 2.0 * a * 0.1)) / a
    assert abs(e1.time - t_star) < 1e-9
    # after the second (identity) event the radial relative velocity is zero
    z = e2.full_after
    q = z[12:15]
    assert abs((z[3:6] - z[9:12]) @ q) < 1e-12
    assert np.all(res.mode[res.t > e1.time] == "slack")
    # the fast path (constant law) produces the same events
    fast = simulate(REF, x0, "slack", Constant([f, 0, 0, 0]), 0.3, dt=1e-3)
    assert [e.kind for e in fast.events] == ["taut", "slack"]
    assert abs(fast.events[0].time - e1.time) < 1e-13
    np.testing.assert_allclose(fast.full, res.full, atol=1e-12)


class _MXHover(HoverPD):
    """The same law, exported as an MX Function (the fused step must accept it too)."""

    def casadi_law(self):
        sx = super().casadi_law()
        ins = [ca.MX.sym(n, sx.size_in(i)) for i, n in enumerate(["t", "x", "taut", "r"])]
        return ca.Function("hover_pd_mx", ins, sx.call(ins))


def test_mx_law_and_record_every_consistent_between_paths():
    c = _MXHover(REF, yaw_rate=0.5)
    x0 = _swinging_hover_state()
    fast = simulate(REF, x0, "taut", c, 0.5, dt=1e-3, record_every=7)
    gen = simulate(REF, x0, "taut", c, 0.5, dt=1e-3, record_every=7, fast=False)
    assert fast.stats["path"] == "fast" and gen.stats["path"] == "generic"
    np.testing.assert_array_equal(fast.t, gen.t)
    assert fast.t[-1] == 0.5 and np.allclose(np.diff(fast.t[:-1]), 7e-3)
    np.testing.assert_allclose(fast.full, gen.full, atol=1e-12)
    np.testing.assert_allclose(fast.inputs, gen.inputs, atol=1e-12)


def test_jit_fast_path_matches_vm(tmp_path, monkeypatch):
    """The gcc-compiled fast path (cached on disk) gives the VM's results to round-off."""
    import shutil

    monkeypatch.setenv("SLUNG_CACHE_DIR", str(tmp_path))
    c = HoverPD(REF, kx=3.5, yaw_rate=0.3)          # gains not used elsewhere: fresh compile
    x0 = _swinging_hover_state()
    vm = simulate(REF, x0, "taut", c, 1.0)
    jit = simulate(REF, x0, "taut", c, 1.0, jit=True)
    print(f"\njit: {jit.stats['jit']}")
    np.testing.assert_allclose(jit.full, vm.full, rtol=0, atol=1e-12)
    if shutil.which("gcc") or shutil.which("cc"):
        assert "compiled" in jit.stats["jit"] and list(tmp_path.glob("slung_fused_*.so"))
    else:  # pragma: no cover
        assert "unavailable" in jit.stats["jit"]
    with pytest.raises(InvalidInputError, match="jit must be"):
        simulate(REF, x0, "taut", c, 0.01, jit="yes")


# ------------------------------------------------------------------------------ negative thrust
class ThrustDrop(Constant):
    """Hover thrust, then ``f_after`` from ``t_drop`` on (numpy and casadi, both paths)."""

    def __init__(self, t_drop, f_after=-0.5):
        super().__init__([REF.hover_thrust, 0, 0, 0])
        self.t_drop, self.f_after = t_drop, f_after

    def __call__(self, t, s):
        return np.array([self.f_after if t >= self.t_drop else REF.hover_thrust, 0, 0, 0])

    def casadi_law(self):
        t, x, taut, r = ca.SX.sym("t"), ca.SX.sym("x", 30), ca.SX.sym("taut"), ca.SX.sym("r", 0)
        f = ca.if_else(t >= self.t_drop, self.f_after, REF.hover_thrust)
        return ca.Function("drop", [t, x, taut, r], [ca.vertcat(f, 0, 0, 0)])


@pytest.mark.parametrize("fast", [False, True], ids=["generic", "fast"])
@pytest.mark.parametrize("t_drop, t_msg", [(0.0, "0"), (0.1225, "0.123"), (0.45, "0.45"),
                                           (0.4995, "0.5")],
                         ids=["first_step", "first_chunk", "last_chunk", "final_input"])
def test_negative_thrust_raises_with_time_and_value(fast, t_drop, t_msg):
    """f < 0 at any step start (or in the final, recorded input) is rejected on both paths."""
    x0 = _swinging_hover_state()
    with pytest.raises(SimulationError) as info:
        simulate(REF, x0, "taut", ThrustDrop(t_drop), 0.5, dt=1e-3, fast=fast)
    msg = str(info.value)
    assert "\n" not in msg and "negative thrust" in msg and "allow_negative_thrust" in msg
    assert f"f = -0.5 N at t = {t_msg} s" in msg


@pytest.mark.parametrize("fast", [False, True], ids=["generic", "fast"])
def test_negative_thrust_allowed_with_flag(fast):
    x0 = _swinging_hover_state()
    res = simulate(REF, x0, "taut", ThrustDrop(0.1225), 0.5, dt=1e-3, fast=fast,
                   allow_negative_thrust=True)
    assert res.success and res.stats["path"] == ("fast" if fast else "generic")
    assert np.all(res.thrust[res.t >= 0.123] == -0.5) and np.all(res.thrust[res.t < 0.12] > 0)
    # zero thrust is not negative: allowed without the flag
    assert simulate(REF, x0, "taut", Constant([0.0, 0, 0, 0]), 0.05, fast=fast).success


def test_negative_thrust_paths_agree():
    x0 = _swinging_hover_state()
    runs = [simulate(REF, x0, "taut", ThrustDrop(0.1225), 0.5, fast=f, allow_negative_thrust=True)
            for f in (False, True)]
    np.testing.assert_allclose(runs[0].full, runs[1].full, rtol=0, atol=1e-12)
    assert [e.kind for e in runs[0].events] == [e.kind for e in runs[1].events]


# ------------------------------------------------------------------------------ fused-law cache
def test_fused_law_cache_is_bounded_lru():
    from dynamics.simulate.fused import FUSED_CACHE, FusedLawCache

    assert FUSED_CACHE.maxsize >= 1
    cache = FusedLawCache(maxsize=2)
    laws = [Constant([f, 0, 0, 0]).casadi_law() for f in (1.0, 2.0, 3.0)]
    first, note = cache.get(laws[0], 0, 0, 5)
    assert note == "" and len(cache) == 1
    assert cache.get(laws[0], 0, 0, 5)[0] is first              # hit: same Functions
    cache.get(laws[1], 0, 0, 5)
    cache.get(laws[0], 0, 0, 5)                                 # laws[0] most recently used
    cache.get(laws[2], 0, 0, 5)                                 # evicts laws[1]
    assert len(cache) == 2 and cache.get(laws[0], 0, 0, 5)[0] is first
    cache.clear()
    assert len(cache) == 0 and cache.get(laws[0], 0, 0, 5)[0] is not first
    assert len(FusedLawCache(maxsize=0).get(laws[0], 0, 0, 5)[0]) == 2   # built, not kept
    with pytest.raises(InvalidInputError, match="maxsize"):
        FusedLawCache(maxsize=-1)
