"""Fig. 3 numbers (dynamics/fig3.py) against an independent computation of eq. (46).

Independent route (no flatness map, no casadi):
- closed form: x_L, a_L of eq. (46); q = -(a_L + g e3)/|a_L + g e3|, T = m_L |a_L + g e3|;
  minimum tension m_L sqrt(A_x^2 w^4 + g^2) (attained where the acceleration is A_x w^2, since
  A_x < A_y) and peak cable angle atan(A_y w^2 / g);
- thrust: x_Q = x_L - l q from the closed-form q, a_Q by a 4th-order central finite difference
  (step H), f = |m_Q (a_Q + g e3) - T q|.

Tolerances:
- ``CLOSED_RTOL`` 1e-12: closed-form quantities agree up to round-off of a few operations.
- ``FD_RTOL`` 1e-7 for the thrust: the 4th-order stencil with H = 1e-3 s has truncation error
  ~H^4/90 |x_Q^(6)| and round-off ~16 eps |x_Q| / (12 H^2) ~ 1e-9 m/s^2; the measured relative
  difference is <= 2e-10 for T0 >= 2 s and 1.6e-8 at T0 = 1 s (where |x_Q^(6)| is largest), so
  1e-7 keeps a 6x margin.  A wrong term in the map changes f at O(1e-2) or more.
- ``PEAK_RTOL`` 1e-7 for peaks: the independent peak is a dense grid (20000 per period) with a
  parabolic fit through the three best points, error O(dt^3 f''') << 1e-8 relative.
"""

import numpy as np
import pytest

from dynamics.errors import InvalidInputError
from dynamics.fig3 import (
    DEFAULT_AX,
    DEFAULT_AY,
    DEFAULT_AZ,
    PAPER_T0_VALUES,
    circle_sweep,
    flyable_period,
)
from dynamics.params import VehicleParams

P = VehicleParams.reference()
G = P.gravity
E3 = np.array([0.0, 0.0, 1.0])
H = 1e-3
CLOSED_RTOL = 1e-12
FD_RTOL = 1e-7
PEAK_RTOL = 1e-7


def closed_form(t, T0, Ax=DEFAULT_AX, Ay=DEFAULT_AY, Az=DEFAULT_AZ):
    """x_L, q, T, x_Q of eq. (46) in closed form."""
    w = 2 * np.pi / T0
    s, c = np.sin(w * t), np.cos(w * t)
    xL = np.stack([Ax * s, Ay * c, np.full_like(t, Az)], axis=1)
    aL = np.stack([-Ax * w**2 * s, -Ay * w**2 * c, np.zeros_like(t)], axis=1)
    ag = aL + G * E3
    n = np.linalg.norm(ag, axis=1)
    q = -ag / n[:, None]
    return xL, q, P.load_mass * n, xL - P.cable_length * q


def independent_thrust_vector(t, T0):
    """f R e3 = m_Q (a_Q + g e3) - T q with a_Q from a 4th-order finite difference of x_Q."""
    xq = [closed_form(t + k * H, T0)[3] for k in (-2, -1, 0, 1, 2)]
    aQ = (-xq[0] + 16 * xq[1] - 30 * xq[2] + 16 * xq[3] - xq[4]) / (12 * H**2)
    _, q, T, _ = closed_form(t, T0)
    return P.quad_mass * (aQ + G * E3) - T[:, None] * q


def independent_thrust(t, T0):
    return np.linalg.norm(independent_thrust_vector(t, T0), axis=1)


def independent_yaw_margin(t, T0):
    """|b3 x b1d| with b1d = e1 (psi = 0)."""
    F = independent_thrust_vector(t, T0)
    return np.linalg.norm(np.cross(F / np.linalg.norm(F, axis=1)[:, None], [1.0, 0, 0]), axis=1)


def dense_extremum(fun, T0, sign=+1.0, m=20000):
    t = np.arange(m) * (T0 / m)
    y = sign * fun(t, T0)
    i = int(np.argmax(y))
    y0, y1, y2 = y[i - 1], y[i], y[(i + 1) % m]       # periodic: wrap at the end
    denom = y0 - 2 * y1 + y2
    peak = y1 - 0.125 * (y2 - y0) ** 2 / denom if denom < 0 else y1
    return sign * peak


@pytest.fixture(scope="module")
def sweep():
    return circle_sweep(P, PAPER_T0_VALUES, n=400)


def test_sweep_shape_and_status(sweep):
    assert sweep.success and sweep.status == "ok"
    assert DEFAULT_AX < DEFAULT_AY        # the paper's A_x < A_y
    assert len(sweep.periods) == len(PAPER_T0_VALUES)
    assert sweep.peak_thrust.shape == (len(PAPER_T0_VALUES),)
    np.testing.assert_array_equal(sweep.T0_values, PAPER_T0_VALUES)
    with pytest.raises(InvalidInputError):
        sweep.period(3.3)


@pytest.mark.parametrize("T0", PAPER_T0_VALUES)
def test_paths_tension_thrust_samples(sweep, T0):
    p = sweep.period(T0)
    xL, q, T, xQ = closed_form(p.t, T0)
    np.testing.assert_allclose(p.xL, xL, rtol=0, atol=CLOSED_RTOL * 2)
    np.testing.assert_allclose(p.xQ, xQ, rtol=0, atol=CLOSED_RTOL * 4)
    np.testing.assert_allclose(p.tension, T, rtol=CLOSED_RTOL * 10)
    np.testing.assert_allclose(p.f, independent_thrust(p.t, T0), rtol=FD_RTOL)


@pytest.mark.parametrize("T0", PAPER_T0_VALUES)
def test_peaks_match_independent(sweep, T0):
    p = sweep.period(T0)
    w = 2 * np.pi / T0
    # closed forms
    assert p.min_tension == pytest.approx(
        P.load_mass * np.hypot(DEFAULT_AX * w**2, G), rel=1e-10)
    assert p.peak_cable_angle_deg == pytest.approx(
        np.degrees(np.arctan2(DEFAULT_AY * w**2, G)), rel=1e-8)
    # independent numerical thrust route
    assert p.peak_thrust == pytest.approx(dense_extremum(independent_thrust, T0, +1), rel=PEAK_RTOL)
    assert p.min_thrust == pytest.approx(dense_extremum(independent_thrust, T0, -1), rel=PEAK_RTOL)
    # distance to the yaw singularity: an angle-like quantity, compared in absolute terms
    assert p.min_yaw_margin == pytest.approx(dense_extremum(independent_yaw_margin, T0, -1),
                                             abs=1e-8)


def test_trends_with_period(sweep):
    # shorter period -> more aggressive (Fig. 3): peak thrust, min tension, peak cable angle and
    # tilt all grow monotonically as T0 goes from 10 s to 1 s
    for name in ("peak_thrust", "min_tension", "peak_cable_angle_deg", "peak_tilt_deg",
                 "peak_body_rate"):
        v = getattr(sweep, name)
        assert np.all(np.diff(v) > 0), name
    # ... and the thrust axis closes in on b1d = e1 (the map's yaw singularity): at T0 = 1 s
    # |b3 x b1d| < 0.01 and the body rate exceeds 1000 rad/s
    assert np.all(np.diff(sweep.min_yaw_margin) < 0)
    assert sweep.period(1.0).min_yaw_margin < 0.01 and sweep.period(1.0).peak_body_rate > 1e3
    # slow circle is nearly hover: thrust ~ (m_Q + m_L) g within 0.2 %
    assert sweep.period(10.0).peak_thrust == pytest.approx(P.hover_thrust, rel=2e-3)


def test_flyable_period_brackets_limit():
    thrust_max = 12.0
    res = flyable_period(P, thrust_max, tol=1e-4)
    assert res.success and res.status == "ok"
    assert 1.0 < res.T0 < 2.0                  # from the sweep: 9.19 N at 2 s, 26.9 N at 1 s
    f_at = dense_extremum(independent_thrust, res.T0, +1)
    f_below = dense_extremum(independent_thrust, res.T0 - 2e-4, +1)
    assert f_at < thrust_max <= f_below
    assert res.peak_thrust == pytest.approx(f_at, rel=PEAK_RTOL)


def test_flyable_period_edge_cases():
    never = flyable_period(P, 0.9 * P.hover_thrust, n_scan=4)
    assert not never.success and never.status == "never_flyable" and np.isnan(never.T0)
    always = flyable_period(P, 1e4, T0_min=1.5, n_scan=4)
    assert not always.success and always.status == "always_flyable" and always.T0 == 1.5
    with pytest.raises(InvalidInputError, match="thrust_max"):
        flyable_period(P, -1.0)
    with pytest.raises(InvalidInputError, match="T0_min"):
        flyable_period(P, 12.0, T0_min=3.0, T0_max=2.0)
    with pytest.raises(InvalidInputError, match="T0"):
        circle_sweep(P, [2.0, -1.0])
