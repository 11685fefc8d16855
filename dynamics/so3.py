"""SO(3) / so(3) helpers in numpy and casadi.

Conventions follow the paper (Sreenath, Lee, Kumar 2013, after eq. 3): the *hat map*
``hat: R^3 -> so(3)`` satisfies ``hat(x) y = x cross y``, and ``vee`` is its inverse.
``R`` maps body to world coordinates.

Numpy functions accept one vector/matrix or a stack (leading batch axes) where stated.
The casadi versions (``*_ca``) accept ``SX``/``MX``/``DM`` 3-vectors and 3x3 matrices.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .errors import InvalidInputError

__all__ = [
    "hat", "vee", "hat_ca", "vee_ca", "project_to_so3", "project_to_so3_ca",
    "rot_x", "rot_y", "rot_z", "expm_so3", "expm_so3_ca", "orthogonality_error",
]


# ----------------------------------------------------------------------------- numpy
def hat(w) -> np.ndarray:
    """Skew-symmetric matrix of a 3-vector (or of a stack ``(..., 3)``), ``hat(w) @ y = w x y``."""
    w = np.asarray(w, dtype=float)
    if w.shape[-1] != 3:
        raise InvalidInputError(f"hat expects vectors of length 3, got shape {w.shape}")
    out = np.zeros(w.shape + (3,))
    out[..., 0, 1] = -w[..., 2]
    out[..., 0, 2] = w[..., 1]
    out[..., 1, 0] = w[..., 2]
    out[..., 1, 2] = -w[..., 0]
    out[..., 2, 0] = -w[..., 1]
    out[..., 2, 1] = w[..., 0]
    return out


def vee(S) -> np.ndarray:
    """Inverse of :func:`hat`: the vector of (the skew part of) a 3x3 matrix or a stack of them.

    Uses the skew-symmetric part ``(S - S^T)/2``, so ``vee(hat(w)) == w`` exactly.
    """
    S = np.asarray(S, dtype=float)
    if S.shape[-2:] != (3, 3):
        raise InvalidInputError(f"vee expects 3x3 matrices, got shape {S.shape}")
    return 0.5 * np.stack([S[..., 2, 1] - S[..., 1, 2],
                           S[..., 0, 2] - S[..., 2, 0],
                           S[..., 1, 0] - S[..., 0, 1]], axis=-1)


def project_to_so3(R) -> np.ndarray:
    """Closest rotation matrix (Frobenius norm) by the polar decomposition, via SVD.

    ``R = U S V^T``  ->  ``U diag(1, 1, det(U V^T)) V^T``. Accepts one matrix or a stack
    ``(..., 3, 3)``.
    """
    R = np.asarray(R, dtype=float)
    if R.shape[-2:] != (3, 3):
        raise InvalidInputError(f"project_to_so3 expects 3x3 matrices, got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise InvalidInputError("project_to_so3: matrix has non-finite entries")
    U, _, Vt = np.linalg.svd(R)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    D = np.ones(R.shape[:-2] + (3,))
    D[..., 2] = d
    return (U * D[..., None, :]) @ Vt


def orthogonality_error(R) -> np.ndarray | float:
    """Frobenius norm ``||R^T R - I||`` (for one matrix or a stack)."""
    R = np.asarray(R, dtype=float)
    E = np.swapaxes(R, -1, -2) @ R - np.eye(3)
    out = np.linalg.norm(E, axis=(-2, -1))
    return float(out) if out.ndim == 0 else out


def rot_x(angle: float) -> np.ndarray:
    """Rotation by ``angle`` (rad) about the x axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    """Rotation by ``angle`` (rad) about the y axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    """Rotation by ``angle`` (rad) about the z axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def expm_so3(w) -> np.ndarray:
    """Matrix exponential of ``hat(w)`` by the Rodrigues formula.

    ``exp(hat(w)) = I + sin(a)/a hat(w) + (1 - cos(a))/a^2 hat(w)^2`` with ``a = |w|``; a Taylor
    expansion is used for ``a < 1e-4`` (truncation error below 1e-20).
    """
    w = np.asarray(w, dtype=float).reshape(3)
    a = float(np.linalg.norm(w))
    W = hat(w)
    if a < 1e-4:
        a2 = a * a
        c1 = 1.0 - a2 / 6.0 + a2 * a2 / 120.0
        c2 = 0.5 - a2 / 24.0 + a2 * a2 / 720.0
    else:
        c1 = np.sin(a) / a
        c2 = (1.0 - np.cos(a)) / (a * a)
    return np.eye(3) + c1 * W + c2 * (W @ W)


# ----------------------------------------------------------------------------- casadi
def hat_ca(w):
    """casadi version of :func:`hat` (``w`` a 3x1 SX/MX/DM)."""
    return ca.vertcat(
        ca.horzcat(0, -w[2], w[1]),
        ca.horzcat(w[2], 0, -w[0]),
        ca.horzcat(-w[1], w[0], 0),
    )


def vee_ca(S):
    """casadi version of :func:`vee` (skew part of a 3x3 matrix)."""
    return 0.5 * ca.vertcat(S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1])


def project_to_so3_ca(R, iterations: int = 2):
    """Polar factor of a nearly-orthogonal 3x3 casadi matrix by Newton-Schulz iterations.

    ``X <- X (3 I - X^T X) / 2`` converges quadratically to the orthogonal polar factor of ``R``
    (the same matrix :func:`project_to_so3` returns) when ``||R^T R - I|| < 1``; an initial error
    ``e`` becomes about ``3/4 e^2`` per iteration, so two iterations take an RK4 step's
    orthogonality drift (far below 1e-6) to machine precision. Not meant for matrices far from
    SO(3) -- use :func:`project_to_so3` (SVD) for those.
    """
    X = R
    I3 = ca.DM.eye(3)
    for _ in range(int(iterations)):
        X = 0.5 * ca.mtimes(X, 3 * I3 - ca.mtimes(X.T, X))
    return X


def expm_so3_ca(w):
    """casadi version of :func:`expm_so3` (Rodrigues, with a Taylor branch near zero)."""
    a2 = ca.dot(w, w)
    small = a2 < 1e-8
    a2s = ca.if_else(small, 1.0, a2)      # safe denominator: no 0/0 in the unused branch
    a = ca.sqrt(a2s)
    c1 = ca.if_else(small, 1 - a2 / 6 + a2 * a2 / 120, ca.sin(a) / a)
    c2 = ca.if_else(small, 0.5 - a2 / 24 + a2 * a2 / 720, (1 - ca.cos(a)) / a2s)
    W = hat_ca(w)
    return ca.DM.eye(3) + c1 * W + c2 * ca.mtimes(W, W)
