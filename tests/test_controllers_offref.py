r"""Control laws at states FAR from the reference vs an independent numpy transcription.

Why: several terms of Section IV vanish on the reference -- the first term of eq. (30)
(``<q, q_d x q_d'> = 0`` at ``q = q_d``), the ``hat(Omega) R^T R_d Omega_d`` feed-forward of
eq. (21) (``Omega x Omega = 0`` at ``R = R_d``), the factor ``R^T R_d`` of ``e_Omega`` (16), the
tangential errors (17), (18) -- so tests that start on the reference or converge to it cannot
see them. Here every law is evaluated at random states (random ``R``, ``Omega``, ``q``,
``omega``, positions and velocities, seeded ``numpy.random.Generator``) against a reference
from the flatness map and compared with the paper's equations written below in plain numpy
(hat/vee, eqs. 15-18, 21, 25-32, 36-38, Lee et al. 2010); the package's casadi helpers are not
used for this math. Only the *reference* (``R_d, Omega_d, q_d, ...`` at time ``t``) comes from
``dynamics.flatness.FlatnessMap``, which the laws also use internally.

Tolerance (named, with the reason):
- ``RTOL = 1e-9`` relative: the package law and the numpy transcription are two
  double-precision evaluations of the same closed form (only the order of the operations
  differs), so they agree to round-off (observed about 1e-14) times the conditioning of the
  expression; the samples are kept away from the law's singularities (``|F|``, ``|A|``,
  ``|b3c x b1d|`` bounded away from 0) so 1e-9 leaves a wide margin, while any wrong sign,
  factor or dropped term gives a relative change of 1e-4 or more (checked by
  ``test_samples_excite_the_terms_that_vanish_on_the_reference``). The scale of a relative
  error is the size of the quantity's ingredients: ``|F|`` for ``f = F . R e3`` and the sum of
  the magnitudes of the terms of (21) for ``M`` (rounding scales with the terms, not with
  their possibly cancelling sum).
- ``BLEND_NEGLIGIBLE = 1e-30``: the "computed"/"model" derivative modes blend the computed
  command derivatives with the nominal ones by ``exp(-(Psi/0.05)^2)`` (``blend_width``);
  where that weight is below 1e-30 they equal the nominal ones to far below ``RTOL``.
"""

from types import SimpleNamespace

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
from dynamics.flatness import FlatnessMap
from dynamics.params import VehicleParams
from dynamics.references import CircularLoadTrajectory, SumOfSinesTrajectory

RTOL = 1e-9
BLEND_NEGLIGIBLE = 1e-30
N_SAMPLES = 24

P = VehicleParams.reference()
MQ, ML, L, G, J = P.quad_mass, P.load_mass, P.cable_length, P.gravity, np.asarray(P.inertia)
E3 = np.array([0.0, 0.0, 1.0])
# moving references: Omega_d, Omega_d', q_d', q_d'' and (sines) the yaw rates are all nonzero
REFS = {
    "circle": CircularLoadTrajectory(Ax=1.0, Ay=1.5, Az=0.5, T0=2.5, duration=5.0),
    "sines": SumOfSinesTrajectory.random(11, duration=5.0),
}
# default gains (frozen dataclasses) for the numpy laws
AG, LG, LPG, QPG = AttitudeGains(), LoadAttitudeGains(), LoadPositionGains(), QuadPositionGains()
NOMINAL = ControllerOptions(derivatives="nominal")
RAW = ControllerOptions(derivatives="nominal", saturate=False)


# ============================================================================ the paper in numpy
def hat(w):
    """``hat(w) y = w x y``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def vee(S):
    """Inverse of :func:`hat` (``S`` skew)."""
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def psi_R(R, Rd):
    return 0.5 * np.trace(np.eye(3) - Rd.T @ R)


def e_R(R, Rd):                                             # (15)
    return 0.5 * vee(Rd.T @ R - R.T @ Rd)


def e_Omega(R, Om, Rd, Om_d):                               # (16)
    return Om - R.T @ Rd @ Om_d


def psi_q(q, qd):
    return 1.0 - qd @ q


def e_q(q, qd):                                             # (17)
    return hat(q) @ hat(q) @ qd


def e_dq(q, dq, qd, dqd):                                   # (18)
    return dq - np.cross(np.cross(qd, dqd), q)


def moment_terms(R, Om, Rd, Om_d, dOm_d, ag: AttitudeGains):
    """The five terms of eq. (21) (their sum is M). The paper prints ``R^T R_d hat(Omega_d)``
    in the last term, a typo for ``R^T R_d Omega_d'`` (Lee et al. 2010, eq. 11)."""
    return [-ag.k_R / ag.eps ** 2 * e_R(R, Rd),
            -ag.k_Omega / ag.eps * e_Omega(R, Om, Rd, Om_d),
            np.cross(Om, J @ Om),
            -J @ (hat(Om) @ R.T @ Rd @ Om_d),
            J @ (R.T @ Rd @ dOm_d)]


def F_pd(q, dq, qd, dqd, lg: LoadAttitudeGains):            # (29)
    return -lg.k_q * e_q(q, qd) - lg.k_omega * e_dq(q, dq, qd, dqd)


def F_ff_terms(q, dq, qd, dqd, ddqd):                       # (30), its two terms
    return (MQ * L * (q @ np.cross(qd, dqd)) * np.cross(q, dq),
            MQ * L * np.cross(np.cross(qd, ddqd), q))


def R_command(F, psi):
    """(26), (31), (25): ``b3c = F/|F|``, ``b1c = -b3c x (b3c x b1d)/|b3c x b1d|``,
    ``R_c = [b1c, b3c x b1c, b3c]`` (columns), ``b1d = (cos psi, sin psi, 0)``."""
    b3 = F / np.linalg.norm(F)
    b1d = np.array([np.cos(psi), np.sin(psi), 0.0])
    b1 = -np.cross(b3, np.cross(b3, b1d)) / np.linalg.norm(np.cross(b3, b1d))
    return np.column_stack([b1, np.cross(b3, b1), b3])


def thrust_and_moment(F, psi, R, Om, Om_c, dOm_c, ag):
    """``f = F . R e3`` (32) and M from (21) with ``R_c`` of ``F``; plus diagnostics."""
    Rc = R_command(F, psi)
    terms = moment_terms(R, Om, Rc, Om_c, dOm_c, ag)
    b3 = F / np.linalg.norm(F)
    b1d = np.array([np.cos(psi), np.sin(psi), 0.0])
    return {"f": F @ R @ E3, "M": sum(terms), "F": F, "Rc": Rc, "Om_c": Om_c, "dOm_c": dOm_c,
            "Psi_R": psi_R(R, Rc), "terms21": terms,
            "scale_f": np.linalg.norm(F),
            "scale_M": sum(np.linalg.norm(t) for t in terms),
            # distance to the singularities of (26) and (31)
            "cond": min(np.linalg.norm(F), np.linalg.norm(np.cross(b3, b1d)))}


def unpack(full):
    """Slots of the 30-entry full state (dynamics.state): x_L v_L x_Q v_Q q omega R Omega."""
    return {"xL": full[0:3], "vL": full[3:6], "xQ": full[6:9], "vQ": full[9:12],
            "q": full[12:15], "w": full[15:18], "R": full[18:27].reshape(3, 3),
            "Om": full[27:30]}


def np_attitude(full, nd, ag=AG):
    """Prop. 1: M from (21) with the nominal (R_d, Omega_d, Omega_d'); f = f_d (open loop)."""
    s = unpack(full)
    terms = moment_terms(s["R"], s["Om"], nd["R"], nd["Omega"], nd["dOmega"], ag)
    return {"f": nd["f"], "M": sum(terms), "terms21": terms, "Om_c": nd["Omega"],
            "dOm_c": nd["dOmega"], "Psi_R": psi_R(s["R"], nd["R"]),
            "Psi_q": psi_q(s["q"], nd["q"]), "e_x": s["xL"] - nd["xL"],
            "e_v": s["vL"] - nd["vL"], "scale_f": abs(nd["f"]),
            "scale_M": sum(np.linalg.norm(t) for t in terms), "cond": 1.0}


def np_load_attitude(full, nd, lg=LG, ag=AG, normal_force=None):
    """Prop. 2: F = F_n - F_pd - F_ff (27)-(30) toward the nominal q_d, then (25)-(32), (21)."""
    s = unpack(full)
    q, R, Om = s["q"], s["R"], s["Om"]
    dq = np.cross(s["w"], q)                                # (7)
    qd, dqd, ddqd = nd["q"], nd["dq"], nd["ddq"]
    Fn = -(qd @ q) * q if normal_force is None else -normal_force * q   # (28) / Remark 6
    ff1, ff2 = F_ff_terms(q, dq, qd, dqd, ddqd)
    F = Fn - F_pd(q, dq, qd, dqd, lg) - (ff1 + ff2)        # (27)
    out = thrust_and_moment(F, nd["psi"], R, Om, nd["Omega"], nd["dOmega"], ag)
    out.update(Psi_q=psi_q(q, qd), e_x=s["xL"] - nd["xL"], e_v=s["vL"] - nd["vL"], ff1=ff1)
    return out


def np_load_position(full, nd, pg=LPG, lg=LG, ag=AG, q_command="load_force",
                     error_limit=None):
    """Prop. 3: A (37), q_c (36), F_n = (A . q) q (38), then Prop. 2 toward q_c with the nominal
    q_d', q_d'' ("nominal" derivatives, the paper's Section V-B)."""
    s = unpack(full)
    q, R, Om = s["q"], s["R"], s["Om"]
    dq = np.cross(s["w"], q)
    ex, ev = s["xL"] - nd["xL"], s["vL"] - nd["vL"]         # (19), (20)
    exs = ex if error_limit is None else ex / np.sqrt(1.0 + ex @ ex / error_limit ** 2)
    Ax = -pg.k_x * exs - pg.k_v * ev + (MQ + ML) * (nd["aL"] + G * E3)
    A = Ax + MQ * L * (dq @ dq) * q                          # (37)
    # (36); "load_force" (package default) drops the m_Q l |q'|^2 q term from the direction
    qc = -A / np.linalg.norm(A) if q_command == "paper" else -Ax / np.linalg.norm(Ax)
    dqc, ddqc = nd["dq"], nd["ddq"]
    Fn = (A @ q) * q                                         # (38)
    ff1, ff2 = F_ff_terms(q, dq, qc, dqc, ddqc)
    F = Fn - F_pd(q, dq, qc, dqc, lg) - (ff1 + ff2)
    out = thrust_and_moment(F, nd["psi"], R, Om, nd["Omega"], nd["dOmega"], ag)
    out.update(Psi_q=psi_q(q, qc), e_x=ex, e_v=ev, ff1=ff1,
               cond=min(out["cond"], np.linalg.norm(A), np.linalg.norm(Ax)))
    return out


def np_quad_position(full, nd, pg=QPG, ag=AG):
    """Lee et al. 2010: F = -k_x e_x - k_v e_v + m_Q g e3 + m_Q x_Q^d'' on x_Q, then (25)-(32),
    (21) (desired values: the nominal x_Q^d of the flatness map)."""
    s = unpack(full)
    ex, ev = s["xQ"] - nd["xQ"], s["vQ"] - nd["vQ"]
    F = -pg.k_x * ex - pg.k_v * ev + MQ * G * E3 + MQ * nd["aQ"]
    out = thrust_and_moment(F, nd["psi"], s["R"], s["Om"], nd["Omega"], nd["dOmega"], ag)
    d = s["xL"] - s["xQ"]
    out.update(Psi_q=psi_q(d / np.linalg.norm(d), nd["q"]), e_x=ex, e_v=ev)
    return out


def np_hybrid(full, nd, taut):
    """Load position law with a taut cable, quadrotor position law with a slack one; the
    monitor's Psi_q, e_x, e_v are the load-position ones in both modes."""
    lp = np_load_position(full, nd)
    if taut:
        return lp
    qp = np_quad_position(full, nd)
    qp.update(Psi_q=lp["Psi_q"], e_x=lp["e_x"], e_v=lp["e_v"])
    return qp


def saturated(f, opts: ControllerOptions):
    return float(np.clip(f, opts.thrust_min, opts.thrust_max)) if opts.saturate else f


# ============================================================================ random states
def random_rotation(rng):
    qw, qx, qy, qz = (v := rng.normal(size=4)) / np.linalg.norm(v)
    return np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qw * qz), 2 * (qx * qz + qw * qy)],
        [2 * (qx * qy + qw * qz), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qw * qx)],
        [2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)]])


def random_samples(ref, seed, n=N_SAMPLES):
    """``n`` (t, full state, nominal values at t): uniform R and q, Omega, omega ~ N(0, 2^2)
    rad/s, positions and velocities ~ 1 m, 1 m/s (each axis) off the reference. Every slot of
    the full state is drawn independently (x_Q is NOT x_L - l q), so a law reading a wrong
    slot is caught too."""
    rng = np.random.default_rng(seed)
    ts = rng.uniform(0.0, ref.duration, n)
    fm = FlatnessMap(P).at(ref, ts)
    out = []
    for i, t in enumerate(ts):
        nd = {k: (v[i] if np.ndim(v) else v) for k, v in fm.items()}
        q = (v := rng.normal(size=3)) / np.linalg.norm(v)
        full = np.concatenate([
            nd["xL"] + rng.normal(size=3), nd["vL"] + rng.normal(size=3),
            nd["xQ"] + rng.normal(size=3), nd["vQ"] + rng.normal(size=3),
            q, 2.0 * rng.normal(size=3), random_rotation(rng).ravel(), 2.0 * rng.normal(size=3)])
        out.append((float(t), full, nd))
    return out


SAMPLES = {name: random_samples(ref, seed) for seed, (name, ref) in enumerate(REFS.items())}


# ============================================================================ comparison
def evaluate(ctrl, t, full, taut=1.0):
    """(u, monitor dict) of the package law at one state."""
    r = ctrl.reference_values([t])[:, 0]
    u = np.array(ctrl.casadi_law()(t, full, taut, r)).ravel()
    mon = ctrl.monitor_function()(t, full, taut, r)
    m = {k: np.array(v).ravel() for k, v in zip(ctrl.MONITOR_NAMES, mon, strict=True)}
    return u, m


def check(ctrl, samples, law, taut=1.0, *, monitor=True, min_cond=0.1):
    """Compare the package law with the numpy ``law(full, nd)`` at every well-conditioned
    sample; returns the number of samples compared."""
    used = 0
    for t, full, nd in samples:
        ref = law(full, nd)
        if ref["cond"] < min_cond:      # near a singularity of (26), (31) or (36)
            continue
        used += 1
        u, m = evaluate(ctrl, t, full, taut)
        where = f"t = {t:.4f}, state {np.array2string(full, precision=3)}"
        f_exp = saturated(ref["f"], ctrl.options)
        assert abs(u[0] - f_exp) <= RTOL * ref["scale_f"], (where, u[0], f_exp)
        np.testing.assert_allclose(u[1:], ref["M"], rtol=0, atol=RTOL * ref["scale_M"],
                                   err_msg=where)
        if monitor:
            # unsaturated thrust command, commanded rates, configuration and position errors
            assert abs(m["f_cmd"][0] - ref["f"]) <= RTOL * ref["scale_f"], where
            for key, name in (("Om_c", "Omega_c"), ("dOm_c", "dOmega_c"),
                              ("e_x", "e_x"), ("e_v", "e_v")):
                np.testing.assert_allclose(m[name], ref[key], rtol=RTOL,
                                           atol=RTOL * np.abs(ref[key]).max(), err_msg=where)
            for name in ("Psi_R", "Psi_q"):
                assert abs(m[name][0] - ref[name]) <= RTOL, (where, name)
    assert used >= 0.8 * len(samples), f"only {used} of {len(samples)} samples usable"
    return used


# ============================================================================ the tests
@pytest.mark.parametrize("ref", REFS)
def test_samples_excite_the_terms_that_vanish_on_the_reference(ref):
    """The samples are far from the reference and the terms that vanish on it are large there
    (relative to the scale of the quantity they enter): otherwise the comparisons below could
    not see a wrong sign or factor in them."""
    ff1, om_ff, rot = [], [], []
    psis = []
    for _, full, nd in SAMPLES[ref]:
        la = np_load_attitude(full, nd)
        lp = np_load_position(full, nd)
        s = unpack(full)
        ff1 += [np.linalg.norm(la["ff1"]) / la["scale_f"],
                np.linalg.norm(lp["ff1"]) / lp["scale_f"]]
        # hat(Omega) R^T R_d Omega_d term of (21) and the R^T R_d factor of (16)
        om_ff.append(np.linalg.norm(la["terms21"][3]) / la["scale_M"])
        rot.append(AG.k_Omega_eff
                   * np.linalg.norm(nd["Omega"] - s["R"].T @ nd["R"] @ nd["Omega"])
                   / la["scale_M"])
        psis.append((psi_R(s["R"], nd["R"]), psi_q(s["q"], nd["q"])))
    psis = np.array(psis)
    assert np.median(psis[:, 0]) > 0.5 and np.median(psis[:, 1]) > 0.5   # far: max is 2
    for name, v in (("F_ff first term", ff1), ("hat(Omega) feed-forward", om_ff),
                    ("R^T R_d in e_Omega", rot)):
        assert np.median(v) > 1e-4, (name, np.median(v))     # >> RTOL = 1e-9


@pytest.mark.parametrize("opts", [AttitudeController(P, REFS["circle"]).options, RAW],
                         ids=["default", "unsaturated"])
@pytest.mark.parametrize("ref", REFS)
def test_attitude_controller_eq21(ref, opts):
    """Prop. 1, eq. (21) toward the nominal R_d, Omega_d, Omega_d'; thrust f_d."""
    check(AttitudeController(P, REFS[ref], options=opts), SAMPLES[ref], np_attitude)


@pytest.mark.parametrize("normal_force", [None, 3.0], ids=["eq28", "remark6"])
@pytest.mark.parametrize("ref", REFS)
def test_load_attitude_controller_eqs25_32(ref, normal_force):
    """Prop. 2, eqs. (25)-(32) + (21), nominal derivatives, unsaturated thrust."""
    lg, ag = LoadAttitudeGains(k_q=11.0, k_omega=3.1), AttitudeGains(k_R=0.02, eps=0.2)
    opts = ControllerOptions(derivatives="nominal", saturate=False, normal_force=normal_force)
    c = LoadAttitudeController(P, REFS[ref], lg, ag, options=opts)
    check(c, SAMPLES[ref], lambda x, nd: np_load_attitude(x, nd, lg, ag, normal_force))


@pytest.mark.parametrize("q_command, limit", [("load_force", None), ("paper", None),
                                              ("load_force", 0.5)],
                         ids=["load_force", "paper_eq36", "error_limit"])
@pytest.mark.parametrize("ref", REFS)
def test_load_position_controller_eqs36_38(ref, q_command, limit):
    """Prop. 3, eqs. (36)-(38) cascaded on (27)-(32), (21); nominal derivatives."""
    pg = LoadPositionGains(k_x=3.0, k_v=1.7)
    opts = ControllerOptions(derivatives="nominal", saturate=False, q_command=q_command,
                             position_error_limit=limit)
    c = LoadPositionController(P, REFS[ref], pg, options=opts)
    check(c, SAMPLES[ref], lambda x, nd: np_load_position(x, nd, pg, q_command=q_command,
                                                          error_limit=limit))


@pytest.mark.parametrize("ref", REFS)
def test_quad_position_controller_lee2010(ref):
    pg = QuadPositionGains(k_x=5.0, k_v=2.2)
    c = QuadPositionController(P, REFS[ref], pg, options=RAW)
    check(c, SAMPLES[ref], lambda x, nd: np_quad_position(x, nd, pg))


@pytest.mark.parametrize("taut", [1.0, 0.0], ids=["taut", "slack"])
@pytest.mark.parametrize("ref", REFS)
def test_hybrid_controller_branches(ref, taut):
    """Taut: load position law; slack: quadrotor position law (same state, same reference);
    with the default saturation f >= 0."""
    c = HybridController(P, REFS[ref], options=NOMINAL)
    check(c, SAMPLES[ref], lambda x, nd: np_hybrid(x, nd, taut), taut)


@pytest.mark.parametrize("derivatives", ["computed", "model"])
@pytest.mark.parametrize("make, law, taut", [
    (LoadAttitudeController, np_load_attitude, 1.0),
    (LoadPositionController, np_load_position, 1.0),
    (QuadPositionController, np_quad_position, 0.0),
    (HybridController, lambda x, nd: np_hybrid(x, nd, True), 1.0),
    (HybridController, lambda x, nd: np_hybrid(x, nd, False), 0.0),
], ids=["load_attitude", "load_position", "quad_position", "hybrid_taut", "hybrid_slack"])
def test_default_derivative_modes_far_from_reference_use_nominal_rates(make, law, taut,
                                                                       derivatives):
    """With the default blend_width the computed command derivatives are blended out far from
    the slow manifold: where the weight exp(-(Psi/0.05)^2) < BLEND_NEGLIGIBLE the law equals
    the nominal-derivative law above (default gains and saturation)."""
    ref = "sines"
    c = make(P, REFS[ref], options=ControllerOptions(derivatives=derivatives))
    width = c.options.blend_width

    def weight(psi):
        return np.exp(-(psi / width) ** 2)

    far = []
    for t, full, nd in SAMPLES[ref]:
        e = law(full, nd)
        # the blend factor of each law (core.thrust_vector_law and load_position._exprs)
        w = weight(e["Psi_R"]) if make is QuadPositionController or not taut else \
            weight(e["Psi_q"]) if make is not LoadAttitudeController else \
            weight(e["Psi_q"]) * weight(e["Psi_R"])
        if w < BLEND_NEGLIGIBLE:
            far.append((t, full, nd))
    assert len(far) >= N_SAMPLES // 2
    check(c, far, law, taut, monitor=False)


def test_numpy_front_end_reads_mode_and_full_state():
    """``controller(t, state)`` (state.mode, state.full) is the same law."""
    c = HybridController(P, REFS["circle"], options=NOMINAL)
    for t, full, nd in SAMPLES["circle"][:4]:
        for mode, taut in (("taut", True), ("slack", False)):
            e = np_hybrid(full, nd, taut)
            u = c(t, SimpleNamespace(mode=mode, full=full))
            assert abs(u[0] - max(e["f"], 0.0)) <= RTOL * e["scale_f"]
            np.testing.assert_allclose(u[1:], e["M"], rtol=0, atol=RTOL * e["scale_M"])


# ============================================================================ thrust saturation
def test_thrust_is_saturated_by_default():
    """A propeller cannot push: by default every law clips f to [thrust_min, thrust_max]
    ([0, inf) unless limits are given); ``saturate=False`` is the explicit opt-out."""
    assert ControllerOptions().saturate is True
    ref = REFS["circle"]
    # a flipped vehicle (R e3 = -e3) under the hybrid law: the raw thrust of (32) is negative
    t0, x0, nd0 = SAMPLES["circle"][0]
    flipped = x0.copy()
    flipped[18:27] = np.diag([1.0, -1.0, -1.0]).ravel()
    assert np_hybrid(flipped, nd0, True)["f"] < -1.0
    for make in (HybridController, LoadPositionController, LoadAttitudeController,
                 QuadPositionController, AttitudeController):
        default = make(P, ref)
        assert default.options.saturate
        raw = make(P, ref, options=ControllerOptions(derivatives=default.options.derivatives,
                                                     saturate=False))
        capped = make(P, ref, options=ControllerOptions(derivatives=default.options.derivatives,
                                                        thrust_max=2.0))
        for t, x, _ in SAMPLES["circle"][:6] + [(t0, flipped, nd0)]:
            taut = 0.0 if make is QuadPositionController else 1.0
            u_def, m = evaluate(default, t, x, taut)
            u_raw, _ = evaluate(raw, t, x, taut)
            u_cap, _ = evaluate(capped, t, x, taut)
            f_cmd = m["f_cmd"][0]                       # monitor: the unsaturated command
            # same closed form in different Functions: equal to round-off
            assert u_raw[0] == pytest.approx(f_cmd, rel=1e-12, abs=1e-12)
            assert u_def[0] == pytest.approx(max(f_cmd, 0.0), rel=1e-12, abs=1e-12)
            assert u_cap[0] == pytest.approx(min(max(f_cmd, 0.0), 2.0), rel=1e-12, abs=1e-12)
            np.testing.assert_allclose(u_def[1:], u_raw[1:], rtol=1e-14, atol=1e-15)  # same M
    # the flipped state really commands a negative thrust without saturation
    assert evaluate(HybridController(P, ref, options=ControllerOptions(saturate=False)),
                    t0, flipped)[0][0] < -1.0
