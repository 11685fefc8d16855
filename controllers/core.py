r"""Shared machinery of the geometric controllers: reference vector, jets, attitude law.

Reference vector
----------------
Every controller law is ONE SX ``casadi.Function``
``law(t[1], x_full[30], taut[1], ref[24]) -> u[4]`` (the simulator's fast path). ``ref`` is the
flat-output jet of the reference at time ``t``::

    ref = (x_L, x_L', ..., x_L^(6),  psi, psi', psi'')     (21 + 3 = 24 entries)

(``x_L^(k)`` occupies ``ref[3k:3k+3]``). Every nominal quantity the controllers need
(``q_d``, ``R_d``, ``Omega_d``, ``x_Q^d``, ...) is computed *inside* the law from this jet by the
flatness map :func:`dynamics.flatness.flatness_function` -- the single source of truth -- with
the controller's nominal vehicle parameters baked in.

Command derivatives ("computed" mode)
-------------------------------------
The commands (``q_c``, ``R_c``) are functions of the state ``x`` and of the reference jet
``r``. Their time derivatives along the closed loop are Lie derivatives

.. math::
    D(e) = \frac{\partial e}{\partial x} \dot x(x, u) + \sum_k \frac{\partial e}{\partial u^{(k)}}
    u^{(k+1)} + \frac{\partial e}{\partial r} \dot r

taken symbolically (forward-mode ``jtimes``), with :math:`\dot x` the controller's model (the taut
or slack dynamics of :mod:`dynamics.models` with the *nominal* parameters) and :math:`\dot r` the
shift of the jet (``x_L^(k) -> x_L^(k+1)``). Since ``u`` itself depends on the command
derivatives, the input jet is an estimate (no algebraic loop): ``u`` from a first pass of the
"nominal" law at the same state, ``f', f''`` from the flatness map along the reference, and
``f''' = 0``, ``M' = 0``. At zero tracking error every estimate is exact except the last two,
which only enter :math:`\dot\Omega_c` (a feedforward of eq. 21).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from dynamics.cache import BoundedCache
from dynamics.errors import InvalidInputError
from dynamics.flatness import OUTPUT_NAMES, flatness_function, rotation_from_thrust_axis
from dynamics.models import params_vector, slack_dynamics, taut_dynamics, unpack_params
from dynamics.params import VehicleParams
from dynamics.state import N_FULL, TAUT

from .errors_so3_s2 import e_dq, e_Omega, e_q, e_R, hat, psi_R
from .gains import ControllerOptions

__all__ = ["N_REF", "reference_values", "reference_symbols", "nominal_outputs",
           "Jet", "attitude_moment", "thrust_vector_law", "load_attitude_force",
           "saturate_thrust", "blend_weight", "taut_view", "slack_view", "GeometricController"]

#: Names of the monitor outputs (:meth:`GeometricController.monitor`).
MONITOR_NAMES = ("Psi_R", "Psi_q", "e_x", "e_v", "f_cmd", "Omega_c", "dOmega_c")
#: Matching keys of the expression dicts built by the controllers.
MONITOR_KEYS = ("Psi_R", "Psi_q", "e_x", "e_v", "f", "Om_c", "dOm_c")
#: Fixed-point passes of the slow-model derivatives ("computed" mode): pass k differentiates
#: along the slow model driven by the force of pass k-1 (pass 0: nominal derivatives).
SLOW_ITER = 2
#: Length of the reference vector ``ref``.
N_REF = 24
E3 = ca.DM([0.0, 0.0, 1.0])


def reference_values(reference, t) -> np.ndarray:
    """The reference vector at times ``t``: array (24, N), see the module docstring.

    Parameters
    ----------
    reference : FlatReference
        Anything with ``flat_derivatives(t) -> ((N,3,7), (N,3))``.
    t : array_like (N,)
        Times in s.
    """
    t = np.atleast_1d(np.asarray(t, dtype=float))
    X, P = reference.flat_derivatives(t)
    X = np.asarray(X, dtype=float)
    P = np.asarray(P, dtype=float)
    if X.shape != (t.size, 3, 7) or P.shape != (t.size, 3):
        raise InvalidInputError(
            f"reference.flat_derivatives returned shapes {X.shape}, {P.shape}; "
            f"expected ({t.size}, 3, 7) and ({t.size}, 3)")
    return np.concatenate([X.transpose(0, 2, 1).reshape(t.size, 21), P], axis=1).T.copy()


def reference_symbols():
    """``(r, X, P, rdot)``: the SX reference vector, its 3x7 load jet, 1x3 yaw jet, and the jet
    shift :math:`\\dot r` (``x_L^(7)`` and ``psi'''`` truncated to 0)."""
    r = ca.SX.sym("ref", N_REF)
    X = ca.reshape(r[0:21], 3, 7)
    P = r[21:24].T
    rdot = ca.vertcat(r[3:21], ca.SX.zeros(3), r[22], r[23], 0)
    return r, X, P, rdot


def nominal_outputs(X, P, p) -> dict:
    """Flatness-map outputs (symbolic) along the reference jet, as a dict by name."""
    outs = flatness_function()(X, P, p)
    d = dict(zip(OUTPUT_NAMES, outs, strict=True))
    d["R"] = ca.reshape(d["R"], 3, 3).T        # row-major 9 -> 3x3
    return d


def taut_view(x30):
    """Taut 24-layout ``[x_L, v_L, q, omega, R, Omega]`` of a full 30-state expression."""
    return ca.vertcat(x30[0:6], x30[12:30])


def slack_view(x30):
    """Slack 24-layout ``[x_L, v_L, x_Q, v_Q, R, Omega]`` of a full 30-state expression."""
    return ca.vertcat(x30[0:12], x30[18:30])


def rot(x24):
    """3x3 attitude from the row-major entries 12:21 of a taut or slack state."""
    return ca.reshape(x24[12:21], 3, 3).T


class Jet:
    """Lie-derivative operator :math:`D` along a vector field (see module docstring).

    Parameters
    ----------
    x : SX (24,)
        State symbol (taut or slack layout).
    xdot : SX (24,)
        Its time derivative, an expression of ``x``, ``r`` and the input-jet symbols ``U``.
    r, rdot : SX
        Reference vector symbol and its time derivative (jet shift).
    U : list of SX (4,), optional
        Input jet symbols (the input and its first three derivatives) when ``xdot`` depends
        on the input.
    """

    def __init__(self, x, xdot, r, rdot, U=()):
        self.x = x
        self.U = list(U)
        self.r = r
        if self.U:
            self.z = ca.vertcat(x, *self.U[:-1], r)
            self.zdot = ca.vertcat(xdot, *self.U[1:], rdot)
        else:
            self.z = ca.vertcat(x, r)
            self.zdot = ca.vertcat(xdot, rdot)

    @classmethod
    def along_model(cls, mode: str, p, r, rdot) -> "Jet":
        """Jet along the full model (:mod:`dynamics.models`) with input-jet symbols."""
        x = ca.SX.sym("x_" + mode, 24)
        U = [ca.SX.sym(f"u{k}", 4) for k in range(4)]
        dyn = taut_dynamics() if mode == TAUT else slack_dynamics()
        return cls(x, dyn(x, U[0], p), r, rdot, U)

    @classmethod
    def along_slow_model(cls, mode: str, x, F0, s) -> "Jet":
        """Jet along the slow model (attitude loop ideal, ``f R e3 = F0``; Appendix I, eq. 51).

        Taut: ``(m_Q+m_L)(v_L' + g e3) = (q . F0 - m_Q l |q'|^2) q`` (6),
        ``q' = omega x q`` (7), ``m_Q l omega' = -q x F0`` (8); slack: ``m_Q (v_Q' + g e3) = F0``
        (13), ``v_L' = -g e3`` (12). ``R`` and ``Omega`` are frozen (the commands built on
        this jet must not depend on them). ``F0(x, r)`` is the commanded force of the nominal
        pass, so the field is autonomous in ``(x, r)``: no algebraic loop, no input jet.
        """
        mQ, mL, l, g = s["mQ"], s["mL"], s["l"], s["g"]
        z12 = ca.SX.zeros(12)
        if mode == TAUT:
            vL, q, w = x[3:6], x[6:9], x[9:12]
            dq = ca.cross(w, q)
            aL = (ca.dot(q, F0) - mQ * l * ca.dot(dq, dq)) * q / (mQ + mL) - g * E3
            dw = -ca.cross(q, F0) / (mQ * l)
            xdot = ca.vertcat(vL, aL, dq, dw, z12)
        else:
            xdot = ca.vertcat(x[3:6], -g * E3, x[9:12], F0 / mQ - g * E3, z12)
        return cls(x, xdot, s["r"], s["rdot"])

    def D(self, e):
        """Time derivative of ``e`` along the field."""
        return ca.jtimes(e, self.z, self.zdot)


def attitude_moment(R, Om, Rc, Om_c, dOm_c, gains, J):
    """Moment of eq. (21) with the command ``(R_c, Omega_c, Omega_c')`` (N m, body frame).

    .. math::
        M = -\\frac{k_R}{\\epsilon^2} e_R - \\frac{k_\\Omega}{\\epsilon} e_\\Omega
            + \\Omega \\times J\\Omega
            - J(\\hat\\Omega R^T R_c \\Omega_c - R^T R_c \\dot\\Omega_c)
    """
    eR = e_R(R, Rc)
    eOm = e_Omega(R, Om, Rc, Om_c)
    RtRc = ca.mtimes(R.T, Rc)
    return (-gains.k_R_eff * eR - gains.k_Omega_eff * eOm + ca.cross(Om, ca.mtimes(J, Om))
            - ca.mtimes(J, ca.mtimes(hat(Om), ca.mtimes(RtRc, Om_c))
                        - ca.mtimes(RtRc, dOm_c)))


def blend_weight(psi, width):
    """Trust in the computed command derivatives, ``exp(-(psi/width)^2)`` in (0, 1].

    1 at zero configuration error, about 0 once ``psi`` (a ``Psi_q`` or ``Psi_R``) exceeds
    ``2 width``; ``width = None`` gives 1 (always computed)."""
    if width is None:
        return 1.0
    return ca.exp(-(psi / width) ** 2)


def thrust_vector_law(F, psi, R, Om, J, gains, *, jet=None, Om_nom=None, dOm_nom=None,
                      weight=1.0, width=None):
    """Turn a commanded world-frame force ``F`` into ``(f, M, R_c)``.

    ``b3c = F/|F|`` (26), ``R_c`` from ``b3c`` and ``b1d = (cos psi, sin psi, 0)`` (25, 31,
    spec convention), ``f = F . R e3`` (32), ``M`` from (21). With ``jet`` the command
    derivatives are computed (``Omega_c = (R_c^T R_c')^vee``, ``Omega_c' = D Omega_c``);
    otherwise the nominal ``Om_nom``, ``dOm_nom`` are used. The computed values are blended
    with the nominal ones by ``weight * blend_weight(Psi_R(R, R_c), width)``.
    """
    b3c = F / ca.norm_2(F)
    Rc = rotation_from_thrust_axis(b3c, psi)
    f = ca.dot(F, ca.mtimes(R, E3))
    if jet is not None:
        dRc = jet.D(Rc)
        S = ca.mtimes(Rc.T, dRc)
        Om_c = 0.5 * ca.vertcat(S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1])
        dOm_c = jet.D(Om_c)
        w = weight * blend_weight(psi_R(R, Rc), width)
        Om_c = w * Om_c + (1 - w) * Om_nom
        dOm_c = w * dOm_c + (1 - w) * dOm_nom
    else:
        Om_c, dOm_c = Om_nom, dOm_nom
    M = attitude_moment(R, Om, Rc, Om_c, dOm_c, gains, J)
    return f, M, Rc, Om_c, dOm_c


def limit_position_error(ex, options):
    """Smoothly saturated position error ``e_x / sqrt(1 + |e_x|^2/s^2)`` when
    ``options.position_error_limit = s`` is set, else ``e_x``."""
    s = options.position_error_limit
    if s is None:
        return ex
    return ex / ca.sqrt(1.0 + ca.dot(ex, ex) / s ** 2)


def saturate_thrust(f, options):
    """Clip ``f`` to ``[thrust_min, thrust_max]`` when ``options.saturate`` (the default:
    ``f >= 0``, and ``f <= thrust_max`` when finite)."""
    if not options.saturate:
        return f
    hi = options.thrust_max if np.isfinite(options.thrust_max) else 1e300
    return ca.fmin(ca.fmax(f, options.thrust_min), hi)



def load_attitude_force(q, dq, qd, dqd, ddqd, Fn, gains, mQ, l):
    """Commanded force of Prop. 2, eqs. (27)-(30): ``F = F_n - F_pd - F_ff`` (N, world).

    ``F_pd = -k_q e_q - k_omega e_q'`` (29),
    ``F_ff = m_Q l <q, q_d x q_d'> (q x q') + m_Q l (q_d x q_d'') x q`` (30).
    """
    eq = e_q(q, qd)
    edq = e_dq(q, dq, qd, dqd)
    Fpd = -gains.k_q * eq - gains.k_omega * edq
    Fff = (mQ * l * ca.dot(q, ca.cross(qd, dqd)) * ca.cross(q, dq)
           + mQ * l * ca.cross(ca.cross(qd, ddqd), q))
    return Fn - Fpd - Fff


#: The (law, monitor) Functions of the controller configurations in use (a few per process:
#: a configuration is a controller class, a vehicle and its options).
BUILD_CACHE = BoundedCache(maxsize=32)


def _cached_build(builder, key):
    """Build the (law, monitor) Functions once per controller configuration."""
    return BUILD_CACHE.get(key, builder)


class GeometricController:
    """Base class: a control law as ONE SX ``casadi.Function`` plus the reference it tracks.

    Subclasses set ``MODEL`` (``"taut"`` or ``"slack"``: the model whose state the law reads
    and whose dynamics give the command derivatives) and implement
    ``_exprs(xs, s, jet) -> dict`` with keys ``f`` (unsaturated thrust), ``M``, ``Psi_R``,
    ``Psi_q``, ``e_x``, ``e_v`` as SX expressions of the 24-state ``xs`` and the reference
    symbols ``s``; ``jet`` is ``None`` for nominal command derivatives or a :class:`Jet`.

    Parameters
    ----------
    params : VehicleParams
        The controller's (nominal) vehicle model.
    reference : FlatReference
        The reference to track (flat outputs and their derivatives).
    options : ControllerOptions
    """

    MODEL = TAUT
    #: Names of the monitor outputs (see :meth:`monitor`).
    MONITOR_NAMES = MONITOR_NAMES

    def __init__(self, params: VehicleParams, reference, options):
        if not isinstance(params, VehicleParams):
            raise InvalidInputError(
                f"params must be a VehicleParams, got {type(params).__name__}")
        if not callable(getattr(reference, "flat_derivatives", None)):
            raise InvalidInputError(
                "reference must provide flat_derivatives(t) (FlatReference protocol), got "
                f"{type(reference).__name__}")
        if not isinstance(options, ControllerOptions):
            raise InvalidInputError(
                f"options must be a ControllerOptions, got {type(options).__name__}")
        self.params = params
        self.reference = reference
        self.options = options

    # -- to be provided by subclasses -------------------------------------------------------
    def _exprs(self, xs, s, jet):  # pragma: no cover - abstract
        raise NotImplementedError

    def _key(self) -> tuple:
        """Hashable configuration (gains, options): equal keys share the built Functions."""
        return (self.options,)

    # -- symbolic assembly ------------------------------------------------------------------
    @staticmethod
    def _symbols(params) -> dict:
        t = ca.SX.sym("t")
        x = ca.SX.sym("x_full", N_FULL)
        taut = ca.SX.sym("taut")
        r, X, P, rdot = reference_symbols()
        p = ca.DM(params_vector(params))
        mQ, mL, l, g, J = unpack_params(p)
        return {"t": t, "x": x, "taut": taut, "r": r, "X": X, "P": P, "rdot": rdot, "p": p,
                "mQ": float(mQ), "mL": float(mL), "l": float(l), "g": float(g), "J": J,
                "nom": nominal_outputs(X, P, p)}

    def _mode_law(self, s):
        """``(u, monitor)`` of this controller at the full state ``s["x"]``."""
        view = taut_view if self.MODEL == TAUT else slack_view
        xs_full = view(s["x"])
        opts = self.options
        if opts.derivatives == "nominal":
            e = self._exprs(xs_full, s, None)
            u = ca.vertcat(saturate_thrust(e["f"], opts), e["M"])
            return u, [e[k] for k in MONITOR_KEYS]
        if opts.derivatives == "computed":
            # slow model driven by the nominal-pass force F0(x, r): autonomous, exact on the
            # slow manifold R = R_c (and hence at zero tracking error)
            x = ca.SX.sym("x_" + self.MODEL, 24)
            e = self._exprs(x, s, None)
            for _ in range(SLOW_ITER):
                jet = Jet.along_slow_model(self.MODEL, x, e["F"], s)
                e = self._exprs(x, s, jet)
            for k in ("F",):
                if ca.depends_on(e[k], x[12:24]):
                    raise RuntimeError(f"slow-model command {k} depends on R or Omega")
            fun = ca.Function("computed_pass", [x, s["r"]],
                              [ca.vertcat(saturate_thrust(e["f"], opts), e["M"])]
                              + [e[k] for k in MONITOR_KEYS])
            out = fun(xs_full, s["r"])
            return out[0], list(out[1:])
        # "model": first pass (nominal derivatives) gives the input estimate and its
        # derivatives along the full model; second pass uses them in the Lie derivatives.
        jet = Jet.along_model(self.MODEL, s["p"], s["r"], s["rdot"])
        e0 = self._exprs(jet.x, s, None)
        f0 = saturate_thrust(e0["f"], opts)
        u0 = ca.vertcat(f0, e0["M"])
        fd1 = jet.D(f0)
        fd2 = jet.D(fd1)
        first = ca.Function("first_pass", [jet.x, jet.U[0], jet.U[1], jet.r], [u0, fd1, fd2])
        e = self._exprs(jet.x, s, jet)
        second = ca.Function("second_pass", [jet.x] + jet.U + [jet.r],
                             [ca.vertcat(saturate_thrust(e["f"], opts), e["M"])]
                             + [e[k] for k in MONITOR_KEYS])
        z4 = ca.SX.zeros(4)
        z3 = ca.SX.zeros(3)
        u0v = first(xs_full, z4, z4, s["r"])[0]
        fd1v = first(xs_full, u0v, z4, s["r"])[1]
        fd2v = first(xs_full, u0v, ca.vertcat(fd1v, z3), s["r"])[2]
        out = second(xs_full, u0v, ca.vertcat(fd1v, z3), ca.vertcat(fd2v, z3), z4, s["r"])
        return out[0], list(out[1:])

    def _build(self):
        s = self._symbols(self.params)
        u, mon = self._mode_law(s)
        return self._wrap(s, u, mon)

    def _wrap(self, s, u, mon):
        name = type(self).__name__
        args = [s["t"], s["x"], s["taut"], s["r"]]
        names = ["t", "x_full", "taut", "ref"]
        law = ca.Function(name + "_law", args, [u], names, ["u"], {"cse": True})
        monitor = ca.Function(name + "_monitor", args, mon, names, list(self.MONITOR_NAMES),
                              {"cse": True})
        return law, monitor

    def _functions(self):
        return _cached_build(self._build, (type(self), self.params) + self._key())

    def casadi_law(self) -> ca.Function:
        """``law(t[1], x_full[30], taut[1] (1.0/0.0), ref[24]) -> u[4]`` (built once per
        configuration and cached)."""
        return self._functions()[0]

    def monitor_function(self) -> ca.Function:
        """``(t, x_full, taut, ref) -> (Psi_R, Psi_q, e_x[3], e_v[3], f_cmd, Omega_c[3],
        dOmega_c[3])``.

        Configuration errors against the controller's *commands* (``R_c`` and ``q_c`` or the
        desired values), the tracked position and velocity errors (m, m/s), the unsaturated
        thrust command (N) and the commanded body rate and acceleration used in (21)."""
        return self._functions()[1]

    def reference_values(self, t) -> np.ndarray:
        """Reference vector at times ``t`` (24, N), see :func:`reference_values`."""
        return reference_values(self.reference, t)

    # -- numpy front end ----------------------------------------------------------------
    def __call__(self, t: float, state) -> np.ndarray:
        """Input ``u = (f, M)`` for a simulator state (reads ``state.mode`` and
        ``state.full``); same Function as the fast path."""
        taut = 1.0 if getattr(state, "mode", TAUT) == TAUT else 0.0
        full = np.asarray(getattr(state, "full", state), dtype=float)
        ref = self.reference_values([t])[:, 0]
        return np.array(self.casadi_law()(t, full, taut, ref)).ravel()

    def monitor(self, t, full, taut) -> dict:
        """:meth:`monitor_function` along samples ``t`` (N,), ``full`` (N, 30), ``taut`` (N,)
        of 1.0/0.0. Returns a dict of arrays (N,) or (N, 3)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        full = np.atleast_2d(np.asarray(full, dtype=float))
        taut = np.broadcast_to(np.asarray(taut, dtype=float), t.shape)
        fun = self.monitor_function().map(t.size, "serial")
        res = fun(t[None, :], full.T, taut[None, :], self.reference_values(t))
        out = {}
        for name, v in zip(self.MONITOR_NAMES, res, strict=True):
            a = np.array(v)
            out[name] = a.ravel() if a.shape[0] == 1 else a.T.copy()
        return out
