r"""Spline bases of the planner: clamped B-splines for the load position, a C^2 yaw profile.

The load position is a clamped B-spline of degree ``d >= 7`` in the normalised time
:math:`\tau = t / T \in [0, 1]`,

.. math::

    x_L(t) = \sum_i P_i B_{i,d}(\tau), \qquad
    x_L^{(k)}(t) = T^{-k} \sum_i P_i B^{(k)}_{i,d}(\tau),

so :math:`x_L` is :math:`C^{d-1} \supseteq C^6` everywhere (uniform simple interior knots),
which is what the flatness map of paper Section III needs (the moment M uses
:math:`x_L^{(6)}`). With a clamped knot vector the k-th derivative at
:math:`\tau = 0` (resp. 1) depends only on the first (last) ``k + 1`` control points.

Everything here is plain numpy and deterministic: the same floats in give the same
floats out (the trajectory sidecar relies on it to reproduce samples bit-for-bit).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .cache import LRUCache

__all__ = ["clamped_uniform_knots", "basis_matrix", "basis_stack", "shared_basis_stack",
           "derivative_gram",
           "bspline_eval", "deboor_derivatives", "distinct_sorted", "yaw_profile"]


def distinct_sorted(a) -> np.ndarray:
    """The distinct values of ``a`` in increasing order (``np.unique`` for finite floats).

    ``np.unique`` imports ``numpy.ma`` on its first call (7 ms of CPU, measured, in a
    ``slung plan`` that needs nothing else from it).
    """
    a = np.sort(np.asarray(a, dtype=float).ravel())
    return a[np.concatenate([[True], a[1:] != a[:-1]])] if a.size else a


def clamped_uniform_knots(n_ctrl: int, degree: int) -> np.ndarray:
    """Clamped knot vector on [0, 1] with uniform simple interior knots.

    Parameters
    ----------
    n_ctrl : int
        Number of control points, ``>= degree + 1``.
    degree : int
        Polynomial degree ``d``.

    Returns
    -------
    ndarray, shape (n_ctrl + degree + 1,)
        ``d + 1`` zeros, ``n_ctrl - d - 1`` uniform interior knots, ``d + 1`` ones.
    """
    if degree < 1 or n_ctrl < degree + 1:
        raise ValueError(f"need degree >= 1 and n_ctrl >= degree + 1, got {n_ctrl}, {degree}")
    n_int = n_ctrl - degree - 1
    interior = np.arange(1, n_int + 1, dtype=float) / (n_int + 1)
    return np.concatenate([np.zeros(degree + 1), interior, np.ones(degree + 1)])


def basis_matrix(knots: np.ndarray, degree: int, tau, deriv: int = 0) -> np.ndarray:
    """Matrix of the ``deriv``-th derivative of the B-spline basis at ``tau``.

    Returns ``B`` with ``B[j, i] = d^deriv B_{i,d}/dtau^deriv (tau_j)``, shape (N, n_ctrl),
    so ``B @ P`` is the derivative of the curve with control points ``P``. Derivatives
    above the degree are zero. ``tau`` is clipped to [0, 1].
    """
    knots = np.asarray(knots, dtype=float)
    n = knots.size - degree - 1
    tau = np.clip(np.atleast_1d(np.asarray(tau, dtype=float)), 0.0, 1.0)
    if deriv > degree:
        return np.zeros((tau.size, n))
    return np.ascontiguousarray(_basis_derivative(knots, degree, tau, deriv))


def _safe_div(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """``num / den`` with the B-spline convention 0/0 = 0 (den == 0 only on repeated knots)."""
    out = np.zeros(np.broadcast(num, den).shape)
    nz = np.broadcast_to(den != 0.0, out.shape)
    np.divide(num, np.broadcast_to(den, out.shape), out=out, where=nz)
    return out


def _basis_of_degree(knots: np.ndarray, p: int, tau: np.ndarray) -> np.ndarray:
    """Cox-de Boor: ``B[j, i] = B_{i,p}(tau_j)``, shape (N, knots.size - p - 1).

    Spans are half-open ``[t_i, t_{i+1})`` except the last non-empty span, which also
    holds its right end (so ``tau = 1`` evaluates the clamped end correctly).
    """
    t = knots
    N = tau.size
    B = ((t[None, :-1] <= tau[:, None]) & (tau[:, None] < t[None, 1:])).astype(float)
    last = np.nonzero(t[:-1] < t[1:])[0][-1]
    B[tau >= t[last + 1], :] = 0.0
    B[tau >= t[last + 1], last] = 1.0
    for q in range(1, p + 1):
        m = t.size - q - 1
        i = np.arange(m)
        left = _safe_div(tau[:, None] - t[None, i], (t[i + q] - t[i])[None, :]) * B[:, :m]
        right = _safe_div(t[None, i + q + 1] - tau[:, None],
                          (t[i + q + 1] - t[i + 1])[None, :]) * B[:, 1:m + 1]
        B = left + right
    assert B.shape == (N, t.size - p - 1)
    return B


def _basis_derivative(knots: np.ndarray, p: int, tau: np.ndarray, k: int) -> np.ndarray:
    r"""``k``-th derivative of the degree-``p`` basis by the derivative recursion
    :math:`B'_{i,p} = p\,[B_{i,p-1}/(t_{i+p}-t_i) - B_{i+1,p-1}/(t_{i+p+1}-t_{i+1})]`."""
    if k == 0:
        return _basis_of_degree(knots, p, tau)
    lower = _basis_derivative(knots, p - 1, tau, k - 1)
    t = knots
    m = t.size - p - 1
    i = np.arange(m)
    return p * (_safe_div(lower[:, :m], (t[i + p] - t[i])[None, :])
                - _safe_div(lower[:, 1:m + 1], (t[i + p + 1] - t[i + 1])[None, :]))


def basis_stack(knots: np.ndarray, degree: int, tau, n_derivs: int = 7) -> np.ndarray:
    """All basis derivatives 0..n_derivs-1 at ``tau``: shape (n_derivs, N, n_ctrl)."""
    return np.stack([basis_matrix(knots, degree, tau, k) for k in range(n_derivs)])


#: The stacks of the last sample grids (:func:`shared_basis_stack`): a plan's first, free
#: and polish stages share one grid (3 of the 5 NLP builds at 64 zig-zag waypoints: 1.1 s
#: each).
_STACKS = LRUCache(2)


def shared_basis_stack(knots: np.ndarray, degree: int, tau: np.ndarray) -> np.ndarray:
    """:func:`basis_stack` of the derivatives 0..6, read-only and shared by the callers with
    the same knots, degree and samples (:data:`_STACKS`)."""
    knots, tau = np.asarray(knots, dtype=float), np.asarray(tau, dtype=float)
    key = (knots.tobytes(), int(degree), tau.tobytes())
    B = _STACKS.hit(key)
    if B is None:
        B = basis_stack(knots, degree, tau)
        B.setflags(write=False)
        B = _STACKS.put(key, B)
    return B


def bspline_eval(knots, degree, ctrl, tau, n_derivs: int = 7) -> np.ndarray:
    """Curve derivatives in tau: ``out[j, :, k] = d^k/dtau^k sum_i P_i B_i(tau_j)``.

    Parameters
    ----------
    ctrl : ndarray, shape (n_ctrl, 3)
    tau : array_like, shape (N,)

    Returns
    -------
    ndarray, shape (N, 3, n_derivs)
    """
    ctrl = np.asarray(ctrl, dtype=float)
    S = basis_stack(knots, degree, tau, n_derivs)          # (K, N, n)
    return np.einsum("knc,cd->ndk", S, ctrl)


def deboor_derivatives(knots: np.ndarray, degree: int, ctrl, tau, n_derivs: int) -> np.ndarray:
    r"""Curve derivatives by local de Boor: ``out[k, j] = d^k/dtau^k sum_i c_i B_i(tau_j)``.

    Only the ``degree + 1`` basis functions that are non-zero on the span of each sample
    enter, so the cost is :math:`O(N d^2)` whatever the number of control points (the dense
    :func:`bspline_eval` costs :math:`O(N n d^2)`). Sample ``j`` lies in span ``l``,
    :math:`t_l \le \tau_j < t_{l+1}` (the last non-empty span also holds :math:`\tau = 1`);
    ``d - k`` Cox-de Boor steps give the degree-``(d - k)`` basis values on the span, and
    ``k`` steps of the derivative recursion
    :math:`B'_{i,p} = p\,[B_{i,p-1}/(t_{i+p}-t_i) - B_{i+1,p-1}/(t_{i+p+1}-t_{i+1})]` turn them
    into :math:`B^{(k)}_{i,d}(\tau_j)`, :math:`i = l-d..l`. The floating-point operations and
    their order are those of scipy's ``BSpline(knots, ctrl, d)(tau, nu=k)`` (``_deBoor_D``,
    then the sum over the span's coefficients in increasing index), so the results are the
    same bit for bit (``tests/test_spline.py``) without importing scipy (~0.2 s, the
    largest import of ``slung plan``). Every step is vectorised over the samples, the
    basis functions of the span and the derivative orders.

    Parameters
    ----------
    knots : ndarray, shape (n_ctrl + degree + 1,)
        Clamped, non-decreasing knot vector on [0, 1].
    degree : int
        Polynomial degree ``d >= 1``.
    ctrl : array_like, shape (n_ctrl,) or (n_ctrl, m)
        Control points (any unit u).
    tau : array_like, shape (N,)
        Normalised times; clipped to [0, 1].
    n_derivs : int
        Derivatives ``0 .. n_derivs - 1`` are returned (those above ``degree`` are 0).

    Returns
    -------
    ndarray, shape (n_derivs, N) + ctrl.shape[1:]
        ``out[k]`` in u per unit of tau^k.
    """
    t = np.asarray(knots, dtype=float)
    c = np.asarray(ctrl, dtype=float)
    x = np.clip(np.atleast_1d(np.asarray(tau, dtype=float)), 0.0, 1.0)
    out = np.zeros((int(n_derivs), x.size) + c.shape[1:])
    for i in range(0, x.size, DEBOOR_CHUNK):
        sl = slice(i, i + DEBOOR_CHUNK)
        _deboor_chunk(t, int(degree), c, x[sl], out[:, sl])
    return out


#: Samples per block of :func:`deboor_derivatives` (its ~(d+1)^2 work arrays stay in cache;
#: measured: 20000 samples in one block took 2x as long as in blocks of 2048).
DEBOOR_CHUNK = 2048


def _deboor_chunk(t: np.ndarray, d: int, c: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """:func:`deboor_derivatives` on one block of clipped samples ``x``, into ``out``."""
    n = t.size - d - 1
    n_derivs = out.shape[0]
    ell = np.clip(np.searchsorted(t, x, side="right") - 1, d, n - 1)
    tk = t[np.arange(1 - d, d + 1)[:, None] + ell]       # tk[d - 1 + i] = t_{l+i}, (2d, N)
    K = min(n_derivs, d + 1)
    # every den below is > 0 when the samples' spans are non-empty (t_l < t_{l+1}); a knot
    # vector with an empty end span takes scipy's 0/0 = 0 (its xb == xa branch)
    div = np.divide if np.all(tk[d] > tk[d - 1]) else _safe_div
    S = np.ones((1, x.size))            # degree-j basis values on the span after step j
    D = None                            # derivative chains k = 1 .. d-j+1 (the started ones)
    for j in range(1, d + 1):
        xb, xa = tk[d:d + j], tk[d - j:d]               # t_{l+i}, t_{l+i-j}, i = 1..j
        den = xb - xa
        if 1 <= d - j + 1 < K:                           # chain k = d-j+1 leaves Cox-de Boor
            D = S[None] if D is None else np.concatenate([S[None], D])
        if D is not None:                                # derivative step (degree j)
            W = div(j * D, den)
            D = np.concatenate([0.0 - W[:, :1], W[:, :-1] - W[:, 1:], W[:, -1:]], axis=1)
        W = div(S, den)                                  # Cox-de Boor step
        left, right = W * (xb - x), W * (x - xa)
        S = np.concatenate([0.0 + left[:1], right[:-1] + left[1:], right[-1:]])
    H = S[None] if D is None else np.concatenate([S[None], D])   # (K, d+1, N): B^(k)_{l-d+a}
    C = c[np.arange(-d, 1)[:, None] + ell]               # (d+1, N, ...): c_{l-d+a}
    acc = out[:K]                                        # zeros: the sum starts at 0.0
    trail = (Ellipsis,) + (None,) * (c.ndim - 1)
    for a in range(d + 1):                               # increasing index, as scipy
        acc += C[a] * H[:, a][trail]


def derivative_gram(knots: np.ndarray, degree: int, order: int) -> np.ndarray:
    r"""Gram matrix :math:`G_{ij} = \int_0^1 B^{(r)}_i(\tau) B^{(r)}_j(\tau)\, d\tau`.

    Exact (Gauss-Legendre with ``degree - order + 1`` nodes per knot span integrates the
    degree ``2 (degree - order)`` products exactly). Then
    :math:`\int_0^T \|x_L^{(r)}\|^2 dt = T^{1-2r}\,\mathrm{tr}(P^T G P)`.
    Computed once per knot vector, degree and order (the last 8; a copy is returned): every
    NLP of a plan and its guess use the same ones (0.7 s each at 64 waypoints).
    """
    knots = np.asarray(knots, dtype=float)
    return _derivative_gram(knots.tobytes(), int(degree), int(order)).copy()


@lru_cache(maxsize=8)
def _derivative_gram(knots_bytes: bytes, degree: int, order: int) -> np.ndarray:
    knots = np.frombuffer(knots_bytes, dtype=float)
    n = knots.size - degree - 1
    if order > degree:
        return np.zeros((n, n))
    m = degree - order + 1
    xg, wg = np.polynomial.legendre.leggauss(m)
    brk = distinct_sorted(knots)
    a, b = brk[:-1, None], brk[1:, None]                 # the knot spans
    x = 0.5 * (b - a) * xg + 0.5 * (a + b)               # (spans, m) nodes
    w = 0.5 * (b - a) * wg
    B_all = basis_matrix(knots, degree, x.ravel(), order)  # one call: rows are independent
    G = np.zeros((n, n))
    for s in range(brk.size - 1):
        B = B_all[s * m:(s + 1) * m]
        G += (B * w[s][:, None]).T @ B
    return 0.5 * (G + G.T)


# -------------------------------------------------------------------------- yaw ---------

@lru_cache(maxsize=1)
def _smoothstep_coeffs():
    # s(u) = 10u^3 - 15u^4 + 6u^5: s(0)=0, s(1)=1, s' = s'' = 0 at both ends (C^2 joins)
    return np.array([0.0, 0.0, 0.0, 10.0, -15.0, 6.0])


def yaw_profile(breaks, values, tau) -> np.ndarray:
    r"""C^2 yaw :math:`\psi(\tau)` through ``values`` at ``breaks`` (quintic smoothstep).

    Between consecutive breakpoints the yaw moves as
    :math:`\psi = \psi_i + (\psi_{i+1} - \psi_i)\, s(u)`, :math:`s = 10u^3 - 15u^4 + 6u^5`,
    whose first and second derivatives vanish at every breakpoint: the profile is C^2 and
    holds still at each waypoint (yaw rate and acceleration zero there).

    Parameters
    ----------
    breaks : array_like, shape (K,)
        Increasing normalised times in [0, 1] (first 0, last 1).
    values : array_like, shape (K,)
        Yaw (rad) at the breakpoints.
    tau : array_like, shape (N,)

    Returns
    -------
    ndarray, shape (N, 3)
        :math:`(\psi, d\psi/d\tau, d^2\psi/d\tau^2)`.
    """
    breaks = np.asarray(breaks, dtype=float)
    values = np.asarray(values, dtype=float)
    tau = np.clip(np.atleast_1d(np.asarray(tau, dtype=float)), 0.0, 1.0)
    out = np.zeros((tau.size, 3))
    if breaks.size < 2 or np.all(values == values[0]):
        out[:, 0] = values[0] if values.size else 0.0
        return out
    idx = np.clip(np.searchsorted(breaks, tau, side="right") - 1, 0, breaks.size - 2)
    a, b = breaks[idx], breaks[idx + 1]
    h = b - a
    u = (tau - a) / h
    dv = values[idx + 1] - values[idx]
    c = _smoothstep_coeffs()
    s = ((((c[5] * u + c[4]) * u + c[3]) * u) * u) * u
    ds = (((5 * c[5] * u + 4 * c[4]) * u + 3 * c[3]) * u) * u
    dds = ((20 * c[5] * u + 12 * c[4]) * u + 6 * c[3]) * u
    out[:, 0] = values[idx] + dv * s
    out[:, 1] = dv * ds / h
    out[:, 2] = dv * dds / (h * h)
    return out

