"""Closed-loop checks of the geometric controllers (paper Section IV and V-B).

Tolerances (named, with the reason):
- ``FEEDFORWARD_RTOL``: at a state of the reference (zero tracking error) every controller must
  return the flatness map's nominal input; both are the same SX arithmetic up to rounding in
  different orders, so agreement to 1e-9 relative (ulps times the conditioning of the
  derivative chain) is required -- a wrong sign or factor anywhere gives O(1).
- ``EXACT_INIT_ERR`` = 1 mm: flying a flat reference from its own initial state, the only error
  source is the simulator's zero-order hold of the input (error O(dt): about 0.05 mm at 1 ms on
  eq. 46 with T0 = 4 s), so 1 mm leaves 20x margin and fails for any inconsistent feedforward.
- ``CONVERGED`` = 1e-3: configuration errors after the recovery, the figure the brief asks for.
"""

import time

import numpy as np
import pytest

from controllers import (
    AttitudeController,
    AttitudeGains,
    ControllerOptions,
    HybridController,
    LoadAttitudeController,
    LoadAttitudeGains,
    LoadPositionController,
    LoadPositionGains,
    QuadPositionController,
    QuadPositionGains,
)
from dynamics.errors import InvalidInputError
from dynamics.flatness import FlatnessMap
from dynamics.params import VehicleParams
from dynamics.references import CircularLoadTrajectory, HoverReference, SumOfSinesTrajectory
from dynamics.simulate import simulate
from dynamics.so3 import expm_so3, rot_y
from dynamics.state import full_from_taut, taut_state

FEEDFORWARD_RTOL = 1e-9
EXACT_INIT_ERR = 1e-3
CONVERGED = 1e-3

P = VehicleParams.reference()
CIRCLE = CircularLoadTrajectory(Ax=1.0, Ay=1.5, Az=0.5, T0=4.0, duration=8.0)


def flat_state(ref, t, params=P):
    fm = FlatnessMap(params).at(ref, [t])
    x = taut_state(fm["xL"][0], fm["vL"][0], fm["q"][0], fm["omega"][0], fm["R"][0],
                   fm["Omega"][0])
    return x, fm


def load_error(res, ref):
    xd = FlatnessMap(P).at(ref, res.t)["xL"]
    return np.linalg.norm(res.x_L - xd, axis=1)


# ----------------------------------------------------------------------------- gains/options
@pytest.mark.parametrize("factory, field, bad", [
    (AttitudeGains, "k_R", -1.0), (AttitudeGains, "eps", 1.0), (AttitudeGains, "eps", 0.0),
    (LoadAttitudeGains, "k_q", 0.0), (LoadAttitudeGains, "k_omega", float("nan")),
    (LoadPositionGains, "k_x", "a"), (QuadPositionGains, "k_v", True),
])
def test_gain_validation_names_gain_and_range(factory, field, bad):
    with pytest.raises(InvalidInputError, match=rf"{factory.__name__}\.{field} must be .*\("):
        factory(**{field: bad})


def test_options_validation_lists_allowed_values():
    with pytest.raises(InvalidInputError, match="nominal, computed, model"):
        ControllerOptions(derivatives="exact")
    with pytest.raises(InvalidInputError, match="thrust_max must be > thrust_min"):
        ControllerOptions(thrust_min=5.0, thrust_max=1.0)
    with pytest.raises(InvalidInputError, match="load_force, paper"):
        ControllerOptions(q_command="x")
    with pytest.raises(InvalidInputError, match="reference must provide flat_derivatives"):
        HybridController(P, object())


# ----------------------------------------------------------------------------- feedforward
@pytest.mark.parametrize("derivatives", ["nominal", "computed", "model"])
@pytest.mark.parametrize("ref", [CircularLoadTrajectory(1.0, 1.5, 0.5, 2.0),
                                 SumOfSinesTrajectory.random(3)], ids=["circle_T2", "random"])
def test_zero_error_gives_nominal_input(derivatives, ref):
    """On the reference, (c) in the hybrid and alone returns the flatness input (32, 21)."""
    opts = ControllerOptions(derivatives=derivatives)
    for t in (0.3, 1.1):
        x, fm = flat_state(ref, t)
        u_nom = np.r_[fm["f"][0], fm["M"][0]]
        full = full_from_taut(x, P.cable_length)
        for ctrl in (HybridController(P, ref, options=opts),
                     LoadPositionController(P, ref, options=opts)):
            u = np.array(ctrl.casadi_law()(t, full, 1.0, ctrl.reference_values([t])[:, 0]))
            scale = np.array([P.hover_thrust] + [np.abs(fm["M"][0]).max() + 1e-3] * 3)
            np.testing.assert_allclose(u.ravel() / scale, u_nom / scale, rtol=0,
                                       atol=FEEDFORWARD_RTOL * 10)


def test_numpy_call_matches_law_and_generic_path_matches_fast_path():
    ref = SumOfSinesTrajectory.random(5)
    x, _ = flat_state(ref, 0.0)
    x[0:3] += [0.1, -0.05, 0.02]
    c = HybridController(P, ref)
    fast = simulate(P, x, "taut", c, 0.2)
    slow = simulate(P, x, "taut", c, 0.2, fast=False)
    assert fast.stats["path"] == "fast" and slow.stats["path"] == "generic"
    # same SX Function on both paths: agreement to round-off accumulated over 200 RK4 steps
    np.testing.assert_allclose(fast.full, slow.full, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fast.inputs, slow.inputs, rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------- (a) attitude
def test_attitude_mode_converges_exponentially_from_large_error():
    """Prop. 1: Psi_R decays exponentially to a time-varying R_d (from a 170 deg error)."""
    ref = CircularLoadTrajectory(1.0, 1.5, 0.5, 3.0, duration=3.0)
    x, _ = flat_state(ref, 0.0)
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    x[12:21] = (x[12:21].reshape(3, 3) @ expm_so3(np.deg2rad(170) * axis)).ravel()
    c = AttitudeController(P, ref)
    res = simulate(P, x, "taut", c, 3.0)
    assert res.success, res.message
    psi = c.monitor(res.t, res.full, res.taut.astype(float))["Psi_R"]
    assert psi[0] > 1.9
    i1, i2, i3 = np.searchsorted(res.t, [0.4, 0.9, 1.0])
    # exponential: log-linear decay with rate > 10 1/s between 0.4 and 0.9 s (design: the
    # closed loop has 25 rad/s, damping 0.8, so Psi_R ~ e^{-2 * 20 t}); it then sits at the
    # ~1e-11 floor of the zero-order hold with a moving R_d
    assert psi[i2] < psi[i1] * np.exp(-10 * 0.5)
    assert psi[i3:].max() < 1e-9


# ----------------------------------------------------------------------------- (b) load attitude
def test_load_attitude_mode_tracks_time_varying_qd_from_170_deg():
    """Prop. 2: tracks q_d(t) of eq. (46) (T0 = 3 s) from a 170 deg initial error."""
    ref = CircularLoadTrajectory(1.0, 1.5, 0.5, 3.0, duration=5.0)
    x, fm = flat_state(ref, 0.0)
    n = np.cross(fm["q"][0], [1.0, 0.0, 0.0])
    Ry = expm_so3(np.deg2rad(170) * n / np.linalg.norm(n))   # about an axis normal to q_d
    x[6:9] = Ry @ fm["q"][0]                             # cable 170 deg from q_d(0)
    x[9:12] = 0.0
    x[12:21] = (Ry @ fm["R"][0]).ravel()                 # thrust axis along the cable
    # F_n = -c q with c = hover thrust keeps the cable taut (Remark 6)
    opts = ControllerOptions(normal_force=P.hover_thrust)
    c = LoadAttitudeController(P, ref, options=opts)
    res = simulate(P, x, "taut", c, 5.0)
    assert res.success, res.message
    assert len(res.events) == 0          # stayed taut all along
    psi = c.monitor(res.t, res.full, 1.0)["Psi_q"]
    assert psi[0] > 1.95
    i2, i3, i4 = np.searchsorted(res.t, [2.0, 3.0, 4.0])
    assert psi[i3] < psi[i2] * 1e-2 and psi[i4] < psi[i3] * 1e-2   # exponential decay
    assert psi[-1] < 1e-9


# ----------------------------------------------------------------------------- (c) exact tracking
def test_exact_initial_state_tracks_within_1mm_and_error_shrinks_with_dt():
    x, _ = flat_state(CIRCLE, 0.0)
    errs = {}
    for d in ("nominal", "computed"):
        c = LoadPositionController(P, CIRCLE, options=ControllerOptions(derivatives=d))
        for dt in (2e-3, 1e-3, 5e-4):
            res = simulate(P, x, "taut", c, 8.0, dt=dt)
            assert res.success
            errs[d, dt] = load_error(res, CIRCLE).max()
        assert errs[d, 1e-3] < EXACT_INIT_ERR
        # zero-order hold is first order: halving dt halves the error (ratio 2 +- 20%)
        assert 1.6 < errs[d, 2e-3] / errs[d, 1e-3] < 2.4
        assert 1.6 < errs[d, 1e-3] / errs[d, 5e-4] < 2.4
    print("max load error (m) by (derivatives, dt):", errs)


def test_position_offset_converges_both_derivative_choices():
    ref = CircularLoadTrajectory(1.0, 1.5, 0.5, 6.0, duration=10.0)
    x, _ = flat_state(ref, 0.0)
    x[0:3] += [0.3, -0.2, 0.2]
    for d in ("nominal", "computed", "model"):
        c = LoadPositionController(P, ref, options=ControllerOptions(derivatives=d))
        res = simulate(P, x, "taut", c, 10.0)
        e = load_error(res, ref)
        assert e[0] > 0.4 and e[-1] < 1e-4, (d, e[-1])


# ----------------------------------------------------------------------------- Section V-B flip
@pytest.fixture(scope="module")
def flip_runs():
    """Quadrotor flipped 178 deg about y, load attitude 178 deg off, load 2.1 m away."""
    ref = CircularLoadTrajectory(1.0, 1.5, 0.5, 6.0, duration=12.0)
    a = np.deg2rad(178)
    x0 = taut_state([-1.0, 0.5, -1.0], np.zeros(3), rot_y(a) @ [0.0, 0.0, -1.0], np.zeros(3),
                    rot_y(a), np.zeros(3))
    out = {}
    for d in ("nominal", "computed"):
        opts = ControllerOptions(derivatives=d, saturate=True, thrust_min=0.0, thrust_max=15.0)
        c = HybridController(P, ref, options=opts)
        res = simulate(P, x0, "taut", c, 12.0)
        mon = c.monitor(res.t, res.full, res.taut.astype(float))
        out[d] = (res, mon, load_error(res, ref))
    return out


@pytest.mark.parametrize("d", ["nominal", "computed"])
def test_flip_recovery_section_VB(flip_runs, d):
    res, mon, err = flip_runs[d]
    assert res.success, res.message
    # flipped: Psi_R(R(0), I) = 1 - cos 178 deg, cable 178 deg from hanging; against the
    # controller's commands R_c(0), q_c(0) the errors are also near their maximum 2
    assert 0.5 * np.trace(np.eye(3) - res.R[0]) > 1.99 and 1 + res.q[0][2] > 1.99
    assert mon["Psi_R"][0] > 1.5 and mon["Psi_q"][0] > 1.8 and err[0] > 2.0
    # the flipped vehicle cannot pull the load: the cable goes slack, the quadrotor position
    # controller recovers the attitude, the cable re-tightens (one slack/taut pair here)
    kinds = [e.kind for e in res.events]
    assert kinds[:2] == ["slack", "taut"] and res.taut[-1]
    late = res.t >= 6.0
    assert mon["Psi_R"][late].max() < CONVERGED
    assert mon["Psi_q"][late].max() < CONVERGED
    assert err[-1] < 1e-3
    assert np.all(res.inputs[:, 0] <= 15.0 + 1e-12) and np.all(res.inputs[:, 0] >= 0.0)


def test_flip_compare_command_derivatives(flip_runs):
    """Computed command derivatives converge much faster after the transient than nominal."""
    stats = {}
    for d, (res, mon, err) in flip_runs.items():
        w = (res.t >= 3.0) & (res.t <= 6.0)
        stats[d] = dict(PsiR_peak_3_6=mon["Psi_R"][w].max(), Psiq_peak_3_6=mon["Psi_q"][w].max(),
                        err_6=float(np.interp(6.0, res.t, err)), err_final=err[-1],
                        slack_time=float(np.sum(np.diff(res.t)[~res.taut[:-1]])))
    print("flip recovery:", stats)
    assert stats["computed"]["PsiR_peak_3_6"] < 1e-3 * stats["nominal"]["PsiR_peak_3_6"]
    assert stats["computed"]["Psiq_peak_3_6"] < 1e-2 * stats["nominal"]["Psiq_peak_3_6"]
    assert stats["computed"]["err_6"] < stats["nominal"]["err_6"]


# ----------------------------------------------------------------------------- (d) slack mode
def test_quad_position_controller_tracks_nominal_quadrotor_path():
    """Lee et al. 2010 on the free quadrotor: a slack cable from the start (load ballistic)."""
    ref = HoverReference(position=[0.0, 0.0, 1.0], duration=3.0)
    xQd = np.array([0.0, 0.0, 2.0])                     # x_L^d - l q^d
    x0 = np.concatenate([[0.0, 0.0, 1.8], [0, 0, 4.9], xQd + [0.3, -0.2, 0.0], np.zeros(3),
                         expm_so3([0.4, 0.3, 0.0]).ravel(), np.zeros(3)])
    c = QuadPositionController(P, ref)
    # the load is thrown upwards (slack for ~1.1 s); meanwhile the quadrotor settles on x_Q^d
    res = simulate(P, x0, "slack", c, 1.0)
    e = np.linalg.norm(res.x_Q - xQd, axis=1)
    assert np.all(res.mode == "slack") and res.success
    # 3 rad/s, damping 0.9 (exp(-2.7 t) = 0.07 at 1 s) delayed ~0.2 s by the initial 29 deg
    # tilt: 0.22 at 1 s; no feedback would leave the 0.36 m offset (and the quad falling)
    assert e[0] > 0.3 and e[-1] < 0.25 * e[0] and np.all(np.diff(e[300:]) < 0)


def test_speed_report():
    for d in ("nominal", "computed"):
        c = HybridController(P, CIRCLE, options=ControllerOptions(derivatives=d))
        x, _ = flat_state(CIRCLE, 0.0)
        simulate(P, x, "taut", c, 0.5)                   # build and cache
        t0 = time.perf_counter()
        res = simulate(P, x, "taut", c, 8.0, dt=1e-3)
        wall = time.perf_counter() - t0
        print(f"{d}: {8.0 / wall:.1f} simulated s per wall s at 1 kHz "
              f"({c.casadi_law().n_instructions()} SX instructions)")
        assert res.success
