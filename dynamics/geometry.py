"""Geometry helpers in casadi shared by the planners' NLPs.

The numpy twin of :func:`segment_distance_sq_ca` is :func:`planner.constraints.segment_distance`
(the post-solve check); both use the same closest-point parameter, clipped to the segment.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["segment_distance_sq_ca"]


def segment_distance_sq_ca(c, a, d):
    """Squared Euclidean distance from the point ``c`` to the segment from ``a`` to ``a + d``.

    The closest point is ``a + s d`` with ``s = (c - a).d / |d|^2`` clipped to ``[0, 1]``; the
    squared distance is C^1 in ``a``, ``d`` and ``c`` (unlike the distance at 0).  The segment
    is given by its start and direction (not its two end points) so that a caller holding the
    direction (the cable ``l q``) does not round it through ``(a + d) - a``.

    Parameters
    ----------
    c, a, d : casadi SX/MX/DM, 3x1
        The point, the segment's start and its direction (``d != 0``: no guard for a
        degenerate segment).

    Returns
    -------
    casadi SX/MX/DM, 1x1
        ``|c - a - s d|^2``.
    """
    s = ca.fmin(ca.fmax(ca.dot(c - a, d) / ca.sumsqr(d), 0), 1)
    return ca.sumsqr(c - a - s * d)
