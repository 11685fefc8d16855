r"""Differential-flatness map of the quadrotor with a cable-suspended load (paper Section III).

The flat outputs are the load position :math:`x_L(t)` and the quadrotor yaw
:math:`\psi(t)` (Lemma 1).  With the cable taut, every state and input follows
algebraically from :math:`x_L, \dots, x_L^{(6)}` and :math:`\psi, \dot\psi, \ddot\psi`:

.. math::

    T q &= -m_L (\ddot x_L + g e_3)  &&\Rightarrow\ q = -\frac{\ddot x_L + g e_3}
        {\|\ddot x_L + g e_3\|},\quad T = m_L \|\ddot x_L + g e_3\| \\
    x_Q &= x_L - l q && \text{(1)} \\
    f R e_3 &= m_Q (\ddot x_Q + g e_3) - T q && \text{(quadrotor Newton, equivalent to (6), (8))} \\
    b_3 &= \frac{f R e_3}{\|f R e_3\|},\ b_2 = \frac{b_3 \times b_{1d}}{\|b_3 \times b_{1d}\|},\
        b_1 = b_2 \times b_3, && b_{1d} = (\cos\psi, \sin\psi, 0) \\
    \hat\Omega &= R^T \dot R && \text{(9)} \\
    M &= J_Q \dot\Omega + \Omega \times J_Q \Omega && \text{(10)}

Time derivatives are taken symbolically with the jet operator
:math:`D(e) = \sum_k \frac{\partial e}{\partial y^{(k)}} y^{(k+1)}` (one forward-mode
``jtimes`` on the stacked flat-output jet); no finite differences are involved.
:math:`q` needs :math:`x_L^{(2)}`, :math:`\ddot q` (hence :math:`f`) needs :math:`x_L^{(4)}`,
:math:`\Omega` needs :math:`x_L^{(5)}` and :math:`\dot\Omega` (hence :math:`M`) needs
:math:`x_L^{(6)}` and :math:`\ddot\psi`.

The map is singular where :math:`\ddot x_L + g e_3 = 0` (no tension: the cable would
go slack, :math:`q` undefined), where :math:`f = 0`, and where :math:`R e_3 \parallel b_{1d}`.
"""

from __future__ import annotations

from functools import lru_cache

import casadi as ca
import numpy as np

from .models import N_PARAMS, params_vector, unpack_params
from .params import VehicleParams
from .rotors import rotor_columns

#: Names of the outputs of :func:`flatness_function`, in order.
OUTPUT_NAMES = ("xL", "vL", "aL", "xQ", "vQ", "aQ", "q", "dq", "ddq", "omega", "domega",
                "R", "Omega", "dOmega", "f", "M", "tension")

#: Number of load-position derivatives the map consumes (0..6).
N_XL_DERIVS = 7
#: Number of yaw derivatives the map consumes (0..2).
N_PSI_DERIVS = 3
#: Number of quadrotor-position (and cable) derivatives of :func:`quadrotor_jet_function` (0..4).
N_XQ_DERIVS = 5
#: Names of the outputs of :func:`quadrotor_jet_function`, in order.
JET_OUTPUT_NAMES = ("xQ_d", "q_d")


def _vee(S):
    return ca.vertcat(S[2, 1], S[0, 2], S[1, 0])


def rotation_from_thrust_axis(b3, psi):
    """:math:`R = [b_1\\ b_2\\ b_3]` from the thrust axis and the yaw flat output (spec convention).

    ``b1d = (cos psi, sin psi, 0)``, ``b2 = (b3 x b1d)/|b3 x b1d|``, ``b1 = b2 x b3``.
    Works on casadi SX/MX expressions.
    """
    b1d = ca.vertcat(ca.cos(psi), ca.sin(psi), 0)
    c = ca.cross(b3, b1d)
    b2 = c / ca.norm_2(c)
    b1 = ca.cross(b2, b3)
    return ca.horzcat(b1, b2, b3)


def _symbols():
    """``(X, P, p, D)``: the flat-output jet symbols, the parameters and the jet operator."""
    X = ca.SX.sym("xL_d", 3, N_XL_DERIVS)
    P = ca.SX.sym("psi_d", 1, N_PSI_DERIVS)
    p = ca.SX.sym("p", N_PARAMS)
    # jet: y = (x_L..x_L^(5), psi, psi'), ydot = (x_L'..x_L^(6), psi', psi'')
    y = ca.vertcat(ca.vec(X[:, 0:6]), P[0], P[1])
    ydot = ca.vertcat(ca.vec(X[:, 1:7]), P[1], P[2])

    def D(e):
        return ca.jtimes(e, y, ydot)

    return X, P, p, D


@lru_cache(maxsize=None)
def quadrotor_jet_function() -> ca.Function:
    r"""Quadrotor position and cable direction with their derivatives 0..4 (``quad_jet``).

    Same inputs as :func:`flatness_function`. :math:`q^{(k)}` is :math:`D^k q` with the same
    jet operator (:math:`q^{(3)}` needs :math:`x_L^{(5)}`, :math:`q^{(4)}` needs
    :math:`x_L^{(6)}`), and :math:`x_Q^{(k)} = x_L^{(k)} - l\, q^{(k)}` (eq. 1 differentiated).

    Outputs
    -------
    xQ_d : 3x5
        Column ``k`` is :math:`x_Q^{(k)}` (position, velocity, acceleration, jerk, snap).
    q_d : 3x5
        Column ``k`` is :math:`q^{(k)}` (columns 0..2 equal the map's ``q, dq, ddq``).
    """
    X, P, p, D = _symbols()
    _, _, l, g, _ = unpack_params(p)
    a_g = X[:, 2] + g * ca.DM([0, 0, 1])
    qs = [-a_g / ca.norm_2(a_g)]
    for _ in range(N_XQ_DERIVS - 1):
        qs.append(D(qs[-1]))
    xQ = [X[:, k] - l * qs[k] for k in range(N_XQ_DERIVS)]
    return ca.Function("quad_jet", [X, P, p], [ca.horzcat(*xQ), ca.horzcat(*qs)],
                       ["xL_d", "psi_d", "p"], list(JET_OUTPUT_NAMES), {"cse": True})


@lru_cache(maxsize=None)
def flatness_function() -> ca.Function:
    """The flatness map as one named SX ``casadi.Function`` ``flat_map`` (built once, cached).

    Inputs
    ------
    xL_d : 3x7
        Column ``k`` is :math:`x_L^{(k)}` (m/s^k), ``k = 0..6``.
    psi_d : 1x3
        :math:`(\\psi, \\dot\\psi, \\ddot\\psi)` (rad, rad/s, rad/s^2).
    p : 10x1
        Vehicle parameters, :func:`params_vector`.

    Outputs
    -------
    xL, vL, aL : 3x1
        Load position, velocity, acceleration (copied from the input jet).
    xQ, vQ, aQ : 3x1
        Quadrotor position, velocity, acceleration, eq. (1) and its derivatives.
    q, dq, ddq : 3x1
        Cable direction (quadrotor to load) and its first two time derivatives.
    omega, domega : 3x1
        Cable angular velocity :math:`\\omega = q \\times \\dot q` (eq. 7 with
        :math:`\\omega \\cdot q = 0`) and its derivative :math:`q \\times \\ddot q`.
    R : 9x1
        Attitude, row-major.
    Omega, dOmega : 3x1
        Body angular velocity (eq. 9) and acceleration.
    f : 1x1
        Thrust magnitude (N).
    M : 3x1
        Body moment (N m), eq. (10).
    tension : 1x1
        Cable tension :math:`T = m_L \\|\\ddot x_L + g e_3\\|` (N).
    """
    X, P, p, D = _symbols()
    mQ, mL, l, g, J = unpack_params(p)

    e3 = ca.DM([0, 0, 1])
    xL, vL, aL = X[:, 0], X[:, 1], X[:, 2]
    a_g = aL + g * e3
    n = ca.norm_2(a_g)
    q = -a_g / n
    T = mL * n
    dq = D(q)
    ddq = D(dq)
    xQ = xL - l * q
    vQ = vL - l * dq
    aQ = aL - l * ddq
    thrust_vec = mQ * (aQ + g * e3) - T * q
    f = ca.norm_2(thrust_vec)
    b3 = thrust_vec / f
    R = rotation_from_thrust_axis(b3, P[0])
    Rdot = D(R)
    Omega = _vee(ca.mtimes(R.T, Rdot))
    dOmega = D(Omega)
    M = ca.mtimes(J, dOmega) + ca.cross(Omega, ca.mtimes(J, Omega))
    omega = ca.cross(q, dq)
    domega = ca.cross(q, ddq)
    R_rowmajor = ca.vec(R.T)

    outs = [xL, vL, aL, xQ, vQ, aQ, q, dq, ddq, omega, domega, R_rowmajor, Omega, dOmega,
            f, M, T]
    return ca.Function("flat_map", [X, P, p], outs, ["xL_d", "psi_d", "p"], list(OUTPUT_NAMES),
                       {"cse": True})


#: Points per evaluation of the chunked (bounded-memory) evaluations: CSV rows, the dense
#: check, the row check. A normal mission's CSV (up to ~40 s at 10 ms) is one chunk.
CHUNK = 4096


def chunk_slices(n: int, chunk: int = CHUNK, min_tail: int = 64) -> list[slice]:
    """Consecutive slices covering ``range(n)``, each of ``chunk`` points (the last one up to
    ``chunk + min_tail - 1``: a tail shorter than ``min_tail`` joins the previous slice).

    Evaluating the flatness map (and the spline, :class:`planner.trajectory.FlatTrajectory`)
    slice by slice gives the same floats as one evaluation of all points (measured on every
    column for slices of 7 points and more; a single point can differ in the last bit of the
    rotor columns: a different BLAS kernel for a 1-row product), hence the tail rule.
    """
    n, chunk = int(n), max(int(chunk), 1)
    starts = list(range(0, n, chunk)) or [0]
    if len(starts) > 1 and n - starts[-1] < min_tail:
        starts.pop()
    return [slice(a, b) for a, b in zip(starts, starts[1:] + [n])]


@lru_cache(maxsize=64)
def _mapped(n: int) -> ca.Function:
    return flatness_function().map(n, "serial")


@lru_cache(maxsize=64)
def _mapped_jet(n: int) -> ca.Function:
    return quadrotor_jet_function().map(n, "serial")


def _as_derivs(xL_derivs, psi_derivs):
    X = np.asarray(xL_derivs, dtype=float)
    if X.ndim == 2:
        X = X[None]
    if X.ndim != 3 or X.shape[1:] != (3, N_XL_DERIVS):
        raise ValueError(f"xL_derivs must have shape (N, 3, 7), got {np.shape(xL_derivs)}")
    P = np.asarray(psi_derivs, dtype=float)
    if P.ndim == 1:
        P = P[None]
    if P.shape != (X.shape[0], N_PSI_DERIVS):
        raise ValueError(
            f"psi_derivs must have shape ({X.shape[0]}, 3), got {np.shape(psi_derivs)}")
    return X, P


class FlatnessMap:
    """Numpy front end of :func:`flatness_function` for one vehicle.

    Parameters
    ----------
    params : VehicleParams
        The vehicle.

    Examples
    --------
    >>> fm = FlatnessMap(VehicleParams.reference())
    >>> X = np.zeros((1, 3, 7)); out = fm.evaluate(X, np.zeros((1, 3)))
    >>> round(float(out["f"][0]), 5)   # hover thrust (m_Q + m_L) g
    5.75847
    """

    def __init__(self, params: VehicleParams):
        self.params = params
        self.p = params_vector(params)
        self.function = flatness_function()

    def evaluate(self, xL_derivs, psi_derivs) -> dict:
        """Evaluate the map at ``N`` points.

        Parameters
        ----------
        xL_derivs : ndarray, shape (N, 3, 7)
            ``xL_derivs[i, :, k]`` is :math:`x_L^{(k)}` at point ``i``.
        psi_derivs : ndarray, shape (N, 3)
            :math:`(\\psi, \\dot\\psi, \\ddot\\psi)` at each point.

        Returns
        -------
        dict
            One entry per output of :func:`flatness_function`: 3-vectors as (N, 3),
            ``R`` as (N, 3, 3), ``f`` and ``tension`` as (N,); with a rotor model
            (``params.rotors``) also ``rotor_1`` .. ``rotor_4`` (N,): each rotor's thrust
            :math:`A^{-1} (f, M)` (N, :mod:`dynamics.rotors`).
        """
        N, args = self._inputs(xL_derivs, psi_derivs)
        res = _mapped(N)(*args)
        out = {}
        for name, val in zip(OUTPUT_NAMES, res):
            a = np.array(val)
            if name == "R":
                out[name] = a.T.reshape(N, 3, 3)
            elif a.shape[0] == 1:
                out[name] = a.ravel()
            else:
                out[name] = a.T.copy()
        out.update(rotor_columns(self.params.rotors, out["f"], out["M"]))
        return out

    def _inputs(self, xL_derivs, psi_derivs):
        X, P = _as_derivs(xL_derivs, psi_derivs)
        N = X.shape[0]
        if N == 0:
            raise ValueError("evaluate needs at least one point")
        Xin = np.transpose(X, (1, 0, 2)).reshape(3, N_XL_DERIVS * N)
        Pin = P.reshape(1, N_PSI_DERIVS * N)
        pin = np.repeat(self.p[:, None], N, axis=1)
        return N, (Xin, Pin, pin)

    def quadrotor_jet(self, xL_derivs, psi_derivs) -> dict:
        """:func:`quadrotor_jet_function` at ``N`` points (inputs as :meth:`evaluate`).

        Returns
        -------
        dict
            ``"xQ_d"`` and ``"q_d"``, each (N, 3, 5): ``[:, :, k]`` is the k-th derivative.
        """
        N, args = self._inputs(xL_derivs, psi_derivs)
        res = _mapped_jet(N)(*args)
        return {name: np.array(val).reshape(3, N, N_XQ_DERIVS).transpose(1, 0, 2).copy()
                for name, val in zip(JET_OUTPUT_NAMES, res)}

    def quadrotor_jet_at(self, reference, t) -> dict:
        """:meth:`quadrotor_jet` along a flat reference at times ``t``."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return self.quadrotor_jet(*reference.flat_derivatives(t))

    def at_chunks(self, reference, t, chunk: int = CHUNK):
        """:meth:`at` on consecutive slices of ``t`` (:func:`chunk_slices`): yields one dict
        per slice, so memory is bounded by the chunk, not by ``len(t)``."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        for sl in chunk_slices(t.size, chunk):
            yield self.at(reference, t[sl])

    def at(self, reference, t) -> dict:
        """Evaluate along a flat reference (``reference.flat_derivatives(t)``) at times ``t``."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        X, P = reference.flat_derivatives(t)
        out = self.evaluate(X, P)
        out["t"] = t
        out["psi"] = np.asarray(P)[:, 0].copy()
        return out
