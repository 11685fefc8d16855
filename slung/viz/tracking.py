"""Tracking-error plots of a simulated flight against its plan (samples dicts, SI units)."""

from __future__ import annotations

from typing import Mapping

import numpy as np
from matplotlib.figure import Figure

from dynamics.errors import InvalidInputError

from .dashboard import LOAD_COLOR, QUAD_COLOR, _arr, _new_figure

__all__ = ["samples_from_simulation", "tracking_errors", "error_plots"]


def samples_from_simulation(result, t_max: float | None = None) -> dict:
    """A samples dict (as the planner's) from a ``dynamics.simulate.SimulationResult``.

    ``t``, ``xL``, ``vL``, ``xQ``, ``vQ``, ``q``, ``omega``, ``R`` (N, 3, 3), ``Omega`` from
    ``result.full`` (layout [x_L, v_L, x_Q, v_Q, q, omega, R row-major, Omega]), ``f`` and
    ``M`` from ``result.inputs`` and ``tension`` (N), so :func:`paths_3d`, :func:`time_series`
    and :func:`animate` draw simulated flights too.  ``t_max`` (s) keeps ``t <= t_max``.
    """
    t = np.asarray(result.t, dtype=float).ravel()
    X = np.asarray(result.full, dtype=float)
    if X.ndim != 2 or X.shape != (t.size, 30):
        raise InvalidInputError(f"result.full must have shape ({t.size}, 30), got {X.shape}")
    keep = slice(None) if t_max is None else t <= float(t_max) + 1e-12
    U = np.asarray(result.inputs, dtype=float)
    out = {"t": t, "xL": X[:, 0:3], "vL": X[:, 3:6], "xQ": X[:, 6:9], "vQ": X[:, 9:12],
           "q": X[:, 12:15], "omega": X[:, 15:18], "R": X[:, 18:27].reshape(-1, 3, 3),
           "Omega": X[:, 27:30], "f": U[:, 0], "M": U[:, 1:4],
           "tension": np.asarray(result.tension, dtype=float).ravel()}
    return {k: v[keep] for k, v in out.items()}


def _project_so3(M: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(M)
    D = np.ones((M.shape[0], 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    return (U * D[:, None, :]) @ Vt


def _reference_at(reference_samples: Mapping, t: np.ndarray) -> dict:
    """Reference xL, q, R at times ``t`` (linear interpolation when the grids differ; q is
    renormalised and R projected back onto SO(3))."""
    tr = np.asarray(reference_samples["t"], dtype=float).ravel()
    xL = _arr(reference_samples, "xL", (3,))
    q = _arr(reference_samples, "q", (3,))
    R = _arr(reference_samples, "R", (3, 3))
    if tr.shape == t.shape and np.allclose(tr, t, rtol=0, atol=1e-12):
        return {"xL": xL, "q": q, "R": R}
    if t.min() < tr[0] - 1e-9 or t.max() > tr[-1] + 1e-9:
        raise InvalidInputError(f"reference samples cover [{tr[0]:g}, {tr[-1]:g}] s, the "
                                f"simulation [{t.min():g}, {t.max():g}] s")

    def interp(a):
        flat = a.reshape(len(tr), -1)
        return np.stack([np.interp(t, tr, flat[:, j]) for j in range(flat.shape[1])],
                        axis=1).reshape((len(t),) + a.shape[1:])

    qi = interp(q)
    qi /= np.linalg.norm(qi, axis=1, keepdims=True)
    return {"xL": interp(xL), "q": qi, "R": _project_so3(interp(R))}


def tracking_errors(result, reference_samples: Mapping) -> dict:
    r"""Tracking errors of a simulation against reference samples.

    Parameters
    ----------
    result : SimulationResult
        ``t`` (N,) and ``full`` (N, 30) = [x_L, v_L, x_Q, v_Q, q, omega, R (row-major), Omega].
    reference_samples : mapping
        ``t``, ``xL``, ``q``, ``R`` of the desired trajectory (e.g. ``FlatnessMap.at`` at the
        simulation times, or on any grid covering them: it is then interpolated).

    Returns
    -------
    dict
        ``t`` (s), ``ex`` (N, 3) = x_L - x_Ld (eq. 19, m), ``ex_norm`` (m),
        ``psi_R`` = 1/2 tr(I - R_d^T R) and ``psi_q`` = 1 - q_d . q (Section IV, both in [0, 2]).
    """
    t = np.asarray(result.t, dtype=float).ravel()
    X = np.asarray(result.full, dtype=float)
    if X.ndim != 2 or X.shape[1] != 30 or X.shape[0] != t.size:
        raise InvalidInputError(f"result.full must have shape ({t.size}, 30), got {X.shape}")
    ref = _reference_at(reference_samples, t)
    xL = X[:, 0:3]
    q = X[:, 12:15]
    R = X[:, 18:27].reshape(-1, 3, 3)
    ex = xL - ref["xL"]
    psi_R = 0.5 * (3.0 - np.einsum("nij,nij->n", ref["R"], R))
    psi_q = 1.0 - np.einsum("ni,ni->n", ref["q"], q)
    return {"t": t, "ex": ex, "ex_norm": np.linalg.norm(ex, axis=1), "psi_R": psi_R,
            "psi_q": psi_q}


def error_plots(result, reference_samples: Mapping, *, title: str | None = None,
                components: bool = True, commanded: Mapping | None = None) -> Figure:
    """Load position error (paper Fig. 5) and the configuration errors Psi_R, Psi_q (Fig. 6).

    Parameters
    ----------
    result : SimulationResult
    reference_samples : mapping
        See :func:`tracking_errors`.
    components : bool
        Also plot the x, y, z components of the position error.
    commanded : mapping, optional
        Errors against the controller's *commands* R_c, q_c (what the paper's Fig. 6 shows),
        e.g. the ``Psi_R``, ``Psi_q`` outputs of a controller's monitor: keys ``t`` (s),
        ``Psi_R``, ``Psi_q`` (N,).  Drawn solid; the errors against the reference's R_d, q_d
        are then drawn dashed.

    Returns
    -------
    Figure
        Three axes: position error (m), Psi_R, Psi_q against time (s).
    """
    e = tracking_errors(result, reference_samples)
    fig = _new_figure((7.5, 7.0))
    axs = fig.subplots(3, 1, sharex=True)
    a = axs[0]
    if components:
        colors = ("tab:blue", "tab:orange", "tab:green")
        for j, (lab, c) in enumerate(zip("xyz", colors, strict=True)):
            a.plot(e["t"], e["ex"][:, j], color=c, lw=0.9, label=f"$e_{{x,{lab}}}$")
    a.plot(e["t"], e["ex_norm"], color="k", lw=1.4, label="$\\|x_L - x_{L,d}\\|$")
    a.set_ylabel("load position error (m)")
    ls = "-"
    if commanded is not None:
        tc = np.asarray(commanded["t"], dtype=float).ravel()
        axs[1].plot(tc, np.asarray(commanded["Psi_R"], dtype=float).ravel(), color=QUAD_COLOR,
                    label="$\\Psi_R(R, R_c)$")
        axs[2].plot(tc, np.asarray(commanded["Psi_q"], dtype=float).ravel(), color=LOAD_COLOR,
                    label="$\\Psi_q(q, q_c)$")
        ls = "--"
    axs[1].plot(e["t"], e["psi_R"], color=QUAD_COLOR, ls=ls, label="$\\Psi_R(R, R_d)$")
    axs[1].set_ylabel("$\\Psi_R$")
    axs[2].plot(e["t"], e["psi_q"], color=LOAD_COLOR, ls=ls, label="$\\Psi_q(q, q_d)$")
    axs[2].set_ylabel("$\\Psi_q$")
    axs[2].set_xlabel("t (s)")
    for a in axs:
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize="small")
    if title:
        fig.suptitle(title)
    return fig
