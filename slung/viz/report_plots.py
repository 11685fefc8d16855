"""Figures of a closed-loop verification (matplotlib; figures are returned, never shown)."""

from __future__ import annotations

import numpy as np

__all__ = ["tracking_error_figure", "paths_figure"]


def tracking_error_figure(report):
    """Load position error, configuration errors and thrust along a verification flight.

    Parameters
    ----------
    report : VerificationReport

    Returns
    -------
    matplotlib.figure.Figure
        Three panels: ``|x_L - x_L^d|`` (mm, log scale), ``Psi_R`` and ``Psi_q`` (log
        scale), thrust (N) with the slack intervals shaded.
    """
    from matplotlib.figure import Figure

    sim = report.simulation
    t = report.t
    fig = Figure(figsize=(8, 8), layout="constrained")
    ax = fig.subplots(3, 1, sharex=True)
    floor = 1e-16
    ax[0].semilogy(t, np.maximum(report.load_error * 1e3, floor), color="C0")
    ax[0].axhline(report.options.max_error * 1e3, color="C3", ls="--", lw=1,
                  label="max_error")
    ax[0].set_ylabel("load error (mm)")
    ax[0].legend(loc="upper right")
    ax[1].semilogy(t, np.maximum(report.monitor["Psi_R"], floor), label=r"$\Psi_R$")
    ax[1].semilogy(t, np.maximum(report.monitor["Psi_q"], floor), label=r"$\Psi_q$")
    ax[1].set_ylabel("configuration error")
    ax[1].legend(loc="upper right")
    ax[2].plot(t, sim.inputs[:, 0], label="thrust f")
    ax[2].plot(t, sim.tension, label="tension T")
    slack = ~sim.taut
    if np.any(slack):
        ax[2].fill_between(t, 0, 1, where=slack, transform=ax[2].get_xaxis_transform(),
                           color="0.8", alpha=0.6, label="slack")
    ax[2].set_ylabel("N")
    ax[2].set_xlabel("t (s)")
    ax[2].legend(loc="upper right")
    fig.suptitle(f"verification {report.status}: {report.message}", fontsize=9)
    return fig


def paths_figure(report, planned_xL=None, planned_xQ=None):
    """3D flown vs planned paths of the load and the quadrotor.

    Parameters
    ----------
    report : VerificationReport
    planned_xL, planned_xQ : ndarray (N, 3), optional
        Planned load / quadrotor positions (default: the reference load positions).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    sim = report.simulation
    fig = Figure(figsize=(7, 6), layout="constrained")
    ax = fig.add_subplot(projection="3d")
    pl = report.reference_xL if planned_xL is None else np.asarray(planned_xL)
    ax.plot(*pl.T, "k--", lw=1, label="planned load")
    if planned_xQ is not None:
        ax.plot(*np.asarray(planned_xQ).T, color="0.5", ls="--", lw=1, label="planned quadrotor")
    ax.plot(*sim.x_L.T, color="C0", label="flown load")
    ax.plot(*sim.x_Q.T, color="C1", label="flown quadrotor")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=8)
    return fig
