"""Checks of the differential-flatness map (paper Section III) against independent computations.

Tolerances:
- ``FD_RTOL``: central differences with step ``H`` have truncation error ~ H^2/6 |y'''|
  (~2e-9 relative for the trajectories here, whose frequencies are below ~10 rad/s) and
  round-off ~ eps |y| / H ~ 2e-12; 1e-6 relative to the signal's scale leaves a wide
  margin yet fails for any wrong term (a wrong factor changes outputs at O(1)).
- ``ROUNDOFF``: residuals of the equations of motion evaluated on the map's own outputs
  should vanish to a few hundred ulps of the largest term.
"""

import numpy as np
import pytest

from dynamics.flatness import FlatnessMap, flatness_function, params_vector
from dynamics.params import VehicleParams
from dynamics.references import CircularLoadTrajectory, HoverReference, SumOfSinesTrajectory

H = 1e-4
FD_RTOL = 1e-6
ROUNDOFF = 1e-11

P = VehicleParams.reference()
REFERENCES = {
    "circle_T0_4": CircularLoadTrajectory(Ax=1.0, Ay=1.5, Az=0.5, T0=4.0),
    "circle_T0_2": CircularLoadTrajectory(Ax=1.0, Ay=1.5, Az=0.5, T0=2.0),
    "random_smooth": SumOfSinesTrajectory.random(7),
}


@pytest.fixture(scope="module")
def fm():
    return FlatnessMap(P)


def test_hover_values(fm):
    out = fm.at(HoverReference(position=[1.0, 2.0, 3.0], yaw=0.3), [0.0])
    assert out["f"][0] == pytest.approx(P.hover_thrust, rel=1e-14)
    assert out["tension"][0] == pytest.approx(P.load_mass * P.gravity, rel=1e-14)
    np.testing.assert_allclose(out["q"][0], [0, 0, -1], atol=1e-15)
    np.testing.assert_allclose(out["xQ"][0], [1, 2, 4], atol=1e-15)
    np.testing.assert_allclose(out["M"][0], 0, atol=1e-15)
    c, s = np.cos(0.3), np.sin(0.3)
    np.testing.assert_allclose(out["R"][0], [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-15)


def test_function_is_named_and_cached():
    f = flatness_function()
    assert f is flatness_function()
    assert f.name() == "flat_map"
    assert f.name_in() == ["xL_d", "psi_d", "p"]
    assert "tension" in f.name_out() and "M" in f.name_out()


def _vee(S):
    return np.stack([S[..., 2, 1], S[..., 0, 2], S[..., 1, 0]], axis=-1)


# (derivative output, lower-order output it differentiates)
FD_PAIRS = [("vQ", "xQ"), ("aQ", "vQ"), ("dq", "q"), ("ddq", "dq"), ("domega", "omega"),
            ("dOmega", "Omega")]


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_derivative_outputs_match_finite_differences(fm, name):
    ref = REFERENCES[name]
    t = np.linspace(0.1, min(ref.duration, 4.0) - 0.1, 23)
    o, op, om = fm.at(ref, t), fm.at(ref, t + H), fm.at(ref, t - H)
    for d, lo in FD_PAIRS:
        fd = (op[lo] - om[lo]) / (2 * H)
        scale = np.max(np.abs(o[d])) + 1e-3
        err = np.max(np.abs(fd - o[d]))
        assert err < FD_RTOL * scale * 10 + 1e-9, (d, err, scale)
    # body rate from R: hat(Omega) = R^T dR/dt
    Rdot = (op["R"] - om["R"]) / (2 * H)
    Om_fd = _vee(np.einsum("nji,njk->nik", o["R"], Rdot))
    err = np.max(np.abs(Om_fd - o["Omega"]))
    assert err < FD_RTOL * (np.max(np.abs(o["Omega"])) + 1e-3) * 10 + 1e-9, err


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_equations_of_motion_hold_on_map_outputs(fm, name):
    ref = REFERENCES[name]
    t = np.linspace(0.0, ref.duration, 101)
    o = fm.at(ref, t)
    mQ, mL, l, g = P.quad_mass, P.load_mass, P.cable_length, P.gravity
    e3 = np.array([0, 0, 1.0])
    q, dq, R, f = o["q"], o["dq"], o["R"], o["f"]
    fRe3 = f[:, None] * R[:, :, 2]
    qdq = np.sum(dq * dq, axis=1)
    # eq. (6)
    lhs6 = (mQ + mL) * (o["aL"] + g * e3)
    rhs6 = (np.sum(q * fRe3, axis=1) - mQ * l * qdq)[:, None] * q
    scale6 = np.max(np.abs(lhs6)) + np.max(np.abs(fRe3))
    assert np.max(np.abs(lhs6 - rhs6)) < ROUNDOFF * scale6
    # eq. (8)
    r8 = mQ * l * o["domega"] + np.cross(q, fRe3)
    assert np.max(np.abs(r8)) < ROUNDOFF * (np.max(np.abs(fRe3)) + 1)
    # eq. (11)
    r11 = mQ * l * o["ddq"] + mQ * l * qdq[:, None] * q - np.cross(q, np.cross(q, fRe3))
    assert np.max(np.abs(r11)) < ROUNDOFF * (np.max(np.abs(fRe3)) + 1)
    # eq. (10)
    J = P.inertia
    r10 = o["dOmega"] @ J.T + np.cross(o["Omega"], o["Omega"] @ J.T) - o["M"]
    assert np.max(np.abs(r10)) < ROUNDOFF * (np.max(np.abs(o["M"])) + 1e-3)
    # eq. (1), constraints of the configuration space
    np.testing.assert_allclose(o["xQ"], o["xL"] - l * q, atol=1e-13)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(np.sum(o["omega"] * q, axis=1), 0.0, atol=1e-13)
    RtR = np.einsum("nji,njk->nik", R, R)
    np.testing.assert_allclose(RtR, np.broadcast_to(np.eye(3), RtR.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-14)
    # tension: load Newton  m_L (a_L + g e3) = -T q
    np.testing.assert_allclose(mL * (o["aL"] + g * e3), -o["tension"][:, None] * q, atol=1e-13)
    # yaw convention of the spec: b2 is perpendicular to b1d = (cos psi, sin psi, 0)
    b1d = np.stack([np.cos(o["psi"]), np.sin(o["psi"]), 0 * o["psi"]], axis=1)
    np.testing.assert_allclose(np.sum(R[:, :, 1] * b1d, axis=1), 0.0, atol=1e-14)
    assert np.all(np.sum(R[:, :, 0] * b1d, axis=1) > 0)


def test_vectorised_matches_single_call(fm):
    ref = REFERENCES["random_smooth"]
    t = np.linspace(0, 2, 7)
    X, Ps = ref.flat_derivatives(t)
    batch = fm.evaluate(X, Ps)
    f = flatness_function()
    for i in range(len(t)):
        single = f(xL_d=X[i], psi_d=Ps[i][None, :], p=params_vector(P))
        np.testing.assert_array_equal(np.array(single["f"]).ravel(), batch["f"][i:i + 1])
        np.testing.assert_array_equal(np.array(single["M"]).ravel(), batch["M"][i])


def test_circle_period_scaling_increases_thrust(fm):
    """Faster circles need more thrust (paper Fig. 3): monotone in T0 over 10 s .. 1 s."""
    peaks = []
    for T0 in [10, 6, 4, 3, 2, 1.5]:
        ref = CircularLoadTrajectory(Ax=1.0, Ay=1.5, Az=0.0, T0=T0)
        o = fm.at(ref, np.linspace(0, T0, 200))
        peaks.append(o["f"].max())
    assert all(a < b for a, b in zip(peaks, peaks[1:]))


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_reference_derivatives_are_consistent(name):
    ref = REFERENCES[name]
    t = np.linspace(0.2, 3.0, 9)
    X, Ps = ref.flat_derivatives(t)
    Xp, Pp = ref.flat_derivatives(t + H)
    Xm, Pm = ref.flat_derivatives(t - H)
    fd = (Xp[:, :, :-1] - Xm[:, :, :-1]) / (2 * H)
    scale = np.max(np.abs(X), axis=(0, 1)) + 1e-6
    assert np.all(np.max(np.abs(fd - X[:, :, 1:]), axis=(0, 1)) < FD_RTOL * 10 * scale[1:])
    fdp = (Pp[:, :-1] - Pm[:, :-1]) / (2 * H)
    assert np.max(np.abs(fdp - Ps[:, 1:])) < 1e-6
