"""Flatness round trip: the map's (f, M) fed open loop into the taut model reproduce x_L(t).

The taut model (eqs. 5-10, ``dynamics.models.taut_dynamics``) is integrated from the map's
initial state with the map's inputs evaluated at every integrator stage (no hold), by
scipy's DOP853 at rtol = atol = 1e-12: an integrator independent of slung's simulator.

Why the tolerance is tight but not round-off: the open-loop system is unstable (the
attitude double-integrates moment errors, and the thrust direction error moves the load
through eq. 6), so integrator error ~1e-12 grows over the horizon. Over one period of
the circle (2 s or 4 s) the measured load error is 4e-12 to 1e-11 m; ``ROUNDTRIP_TOL = 1e-8 m``
leaves three orders of margin while a wrong term anywhere in the map (e.g. the thrust off by
1%, or a moment error of 1e-3 N m) drives the load centimetres away within a second.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from dynamics.flatness import FlatnessMap, params_vector
from dynamics.models import taut_dynamics
from dynamics.params import VehicleParams
from dynamics.references import CircularLoadTrajectory, SumOfSinesTrajectory
from dynamics.state import taut_state

ROUNDTRIP_TOL = 1e-8

P = VehicleParams.reference()


def _fly_open_loop(ref, duration, params=P):
    fm = FlatnessMap(params)
    F = taut_dynamics()
    p = params_vector(params)

    def inputs(t):
        o = fm.at(ref, [t])
        return np.concatenate([o["f"], o["M"][0]])

    o0 = fm.at(ref, [0.0])
    x0 = taut_state(o0["xL"][0], o0["vL"][0], o0["q"][0], o0["omega"][0], o0["R"][0],
                    o0["Omega"][0])

    def rhs(t, x):
        return np.array(F(x, inputs(t), p)).ravel()

    t_eval = np.linspace(0, duration, 41)
    sol = solve_ivp(rhs, (0, duration), x0, method="DOP853", rtol=1e-12, atol=1e-12,
                    t_eval=t_eval)
    assert sol.success, sol.message
    xL_ref = fm.at(ref, t_eval)["xL"]
    return np.max(np.linalg.norm(sol.y[0:3].T - xL_ref, axis=1))


@pytest.mark.parametrize("T0", [2.0, 4.0])
def test_circle_round_trip(T0):
    ref = CircularLoadTrajectory(Ax=1.0, Ay=1.5, Az=0.0, T0=T0)
    err = _fly_open_loop(ref, T0)
    assert err < ROUNDTRIP_TOL, err


def test_random_smooth_round_trip():
    ref = SumOfSinesTrajectory.random(3, duration=3.0)
    err = _fly_open_loop(ref, 3.0)
    assert err < ROUNDTRIP_TOL, err


def test_round_trip_detects_a_wrong_vehicle():
    """Sanity of the test itself: flying the map of a 1% heavier quadrotor misses by far."""
    ref = CircularLoadTrajectory(Ax=1.0, Ay=1.5, Az=0.0, T0=2.0)
    fm_wrong = FlatnessMap(P.replace(quad_mass=P.quad_mass * 1.01))
    F = taut_dynamics()
    p = params_vector(P)
    o0 = fm_wrong.at(ref, [0.0])
    x0 = taut_state(o0["xL"][0], o0["vL"][0], o0["q"][0], o0["omega"][0], o0["R"][0],
                    o0["Omega"][0])

    def rhs(t, x):
        o = fm_wrong.at(ref, [t])
        return np.array(F(x, np.concatenate([o["f"], o["M"][0]]), p)).ravel()

    sol = solve_ivp(rhs, (0, 1.0), x0, method="DOP853", rtol=1e-10, atol=1e-10)
    err = np.linalg.norm(sol.y[0:3, -1] - fm_wrong.at(ref, [1.0])["xL"][0])
    assert err > 100 * ROUNDTRIP_TOL


def test_round_trip_through_the_hybrid_simulator_converges_at_second_order():
    """The same round trip through slung's own simulator (RK4 with the input held over each step).

    The held input is the map's value at the step midpoint, so the hold error is O(dt^2):
    the load error must fall ~4x per halving of dt and be below 1e-6 m at 1 ms
    (measured: 2.8e-6, 7.1e-7, 1.8e-7 m at 2, 1, 0.5 ms over 2 s of the T0 = 4 s circle).
    """
    from dynamics.simulate import simulate

    fm = FlatnessMap(P)
    ref = CircularLoadTrajectory(Ax=1.0, Ay=1.5, Az=0.0, T0=4.0)
    o0 = fm.at(ref, [0.0])
    x0 = taut_state(o0["xL"][0], o0["vL"][0], o0["q"][0], o0["omega"][0], o0["R"][0],
                    o0["Omega"][0])
    errors = []
    for dt in (2e-3, 1e-3, 5e-4):
        grid = np.arange(0.0, 2.0 + dt / 2, dt)
        o = fm.at(ref, grid + dt / 2)
        U = np.column_stack([o["f"], o["M"]])

        def controller(t, state, U=U, dt=dt):
            return U[int(round(t / dt))]

        res = simulate(P, x0, "taut", controller, 2.0, dt=dt)
        assert res.status == "completed" and not res.events
        errors.append(np.max(np.linalg.norm(res.x_L - fm.at(ref, res.t)["xL"], axis=1)))
    assert errors[1] < 1e-6
    assert 3.0 < errors[0] / errors[1] < 5.0 and 3.0 < errors[1] / errors[2] < 5.0
