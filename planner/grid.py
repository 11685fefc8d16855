r"""The sample grid of the flat NLP after a failed dense check: where to refine it, and the
multipliers that warm-start the re-solve.

:func:`planner.refine._solve_allocation` re-solves a plan that fails the dense check
(:mod:`planner.constraints`) on a finer grid: by default only the knot spans where the check
fails get more samples (:func:`refined_samples`, ``planner.nlp.Structure.extra_tau``), and
the re-solve starts from the coarser grid's primal and multipliers (:func:`warm_multipliers`). The
switches below are read by :mod:`planner.refine` (which re-exports them).
"""

from __future__ import annotations

import numpy as np

from .constraints import violation_times

__all__ = ["LOCAL_REFINEMENT", "refined_samples", "sample_weights",
           "WARM_START", "WARM_START_HESSIANS", "LOCAL_WARM_HESSIANS", "warm_multipliers"]

#: A failed dense check refines the sample grid only in the knot spans where it finds a
#: margin below 0 (:func:`refined_samples`: the midpoints of their sample intervals are added
#: as rows, planner.nlp.Structure.extra_tau), instead of doubling the samples of every span;
#: when it finds none (the check failed on the equality rows only), the whole grid is doubled.
LOCAL_REFINEMENT = True
#: ... in the failing spans and their neighbours (offsets in spans). Measured with rotor rows
#: at the general backoff: with the failing spans alone the violations moved to the next
#: spans (aggressive: spans 10, then 11, 16 and 20 after 12 spans refined first), three
#: refinements did not pass and the cascade planned again (19 s CPU); with the neighbours one
#: refinement passed (7.3 s, the same 3.6235 s).
REFINE_NEIGHBOURS = (-1, 0, 1)


def refined_samples(pr, traj) -> np.ndarray:
    """The samples (in tau) a local refinement adds: the midpoints of the sample intervals
    of every knot span in which the dense check (:func:`planner.constraints.violation_times`,
    same step) finds some margin below 0, and of their neighbours
    (:data:`REFINE_NEIGHBOURS`); empty when it finds none."""
    st = pr.structure
    t = violation_times(pr.fmap, traj, pr.lim, pr.opts.dense_dt)
    if t.size == 0:
        return np.zeros(0)
    n_sp = st.n_ctrl - st.degree                 # uniform knot spans of the clamped spline
    # (a violation at t = T, the dense grid's last point, lies in the last span)
    failing = np.minimum(np.floor(t / traj.duration * n_sp), n_sp - 1)
    spans = np.unique(np.clip(np.concatenate([failing + k for k in REFINE_NEIGHBOURS]),
                              0, n_sp - 1))
    grid = st.tau_colloc
    mids = 0.5 * (grid[1:] + grid[:-1])
    return mids[np.isin(np.clip(np.floor(mids * n_sp), 0, n_sp - 1), spans)]


#: Which re-solves start from the previous solve's multipliers (:func:`warm_multipliers`)
#: with a warm-started solver (``planner.ipopt_options.WARM_START_OPTIONS``): after a
#: refinement of the sample grid (globally, or locally: "local"), not at the next stage of a
#: free allocation (``planner.refine._stages``; measured: the free stage of a zig-zag of 8
#: took 55 -> 80..250 iterations warm; an interior-point start near the old optimum does not
#: pay when the optimum moves), and when the polish (the last stage: the same NLP with a
#: tenth of the smoothness weight) started cold was given up: it is solved once more from the free
#: stage's optimum, warm ("polish_restart", with :data:`LOCAL_WARM_HESSIANS`). Measured
#: (docs/mintime.md, fourth session of 2026-12-25): on random 8-waypoint missions 6 of 20
#: cold polishes (seeds 0-19; 4 of seeds 20-39) wandered off in the barrier's first steps and
#: were given up after ~150 iterations, the free stage's plan handed on; warm each converges
#: (plans 0.17-1.36 % shorter). Warm from the start instead the polishes were 0.65-0.76x the
#: CPU, but some converged to a worse optimum next to the start that the cold one leaves
#: (8 waypoints with rotor rows seed 9 +1.17 %, 16 waypoints seed 12 +0.79 %).
WARM_START = {"refinement": True, "local": True, "stage": False, "polish_restart": True}
#: With that warm restart behind it, a cold polish is given up after ``count`` consecutive
#: iterates above a violation of ``level`` (``(level, count)``; without it, after
#: ``planner.refine.RESTART_GIVE_UP``'s 80). Measured on the traces of random 8 (seeds 0-39)
#: and 16 waypoints (seeds 0-9; docs/mintime.md, fifth session of 2026-12-25): the cold
#: polishes that converged stayed above 10 for at most 13 iterates in a row, the four that
#: wandered off for 35-79 (at up to 0.4 s per iterate: 8 waypoints seed 24 took 25-35 s instead
#: of 7), each then planned by its warm restart.
COLD_POLISH_GIVE_UP = (10.0, 30)
#: ... and only for these Hessians. Measured (branch h-coarse, same process, docs/mintime.md):
#: the L-BFGS re-solves after a refinement take 35 -> 15 iterations (x5/R), 46 -> 32 (obst/R),
#: 134 -> 60 (rest_to_rest at 8 samples per span); the exact-Hessian ones 76 -> 76
#: (zig-zag of 4 with rotor rows) and 31 -> 138 (zig-zag of 8, 25 -> 56 s CPU).
WARM_START_HESSIANS = ("lbfgs",)
#: ... and after a local refinement (:data:`LOCAL_REFINEMENT`: the same NLP but for the rows
#: of the added samples) for these. Measured on the exact-Hessian polishes (cold -> warm
#: re-solve iterations): zig-zag of 16 20 -> 17, aggressive (rotor rows) 20 + 21 -> 16 +
#: 14, random 8 waypoints seed 8 23 (given up by POLISH_MAX_VIOLATION, the free stage's plan
#: handed on, 3.8066 s) -> 16 + 15 (3.7561 s).
LOCAL_WARM_HESSIANS = ("lbfgs", "exact")


def sample_weights(tau) -> np.ndarray:
    """The trapezoidal weight (the spacing) of every sample of the grid ``tau``."""
    h = np.diff(tau)
    return 0.5 * (np.concatenate([h, [0.0]]) + np.concatenate([[0.0], h]))


def warm_multipliers(sv0, sv1, res0) -> tuple[np.ndarray, np.ndarray]:
    """``(lam_x0, lam_g0)`` for solver ``sv1`` from the solution ``res0`` of solver ``sv0``, the
    same problem up to its sample grid and free passage times: the rows' multipliers by block
    name (a block that is new or changed size starts at 0), the sample rows' interpolated
    linearly in tau and scaled by the ratio of the sample spacings (a sample's multiplier is a
    force density times its spacing: on a locally refined grid the densities over the
    trapezoidal weights of :func:`sample_weights` are interpolated); the bound multipliers of
    ``(P, y, s)`` copied, those of new passage times 0."""
    lam_g0 = np.asarray(res0["lam_g"], dtype=float)
    lam_g = np.zeros(sv1.n_g)
    for name, sl in sv1.g_blocks.items():
        sl0 = sv0.g_blocks.get(name)
        if sl0 is None:
            continue
        if name == "colloc":
            n_con = len(sv0.structure.con_names())
            tc, tf = sv0.structure.tau_colloc, sv1.structure.tau_colloc
            L0 = lam_g0[sl0].reshape(tc.size, n_con)                      # sample-major
            if sv0.structure.extra_tau or sv1.structure.extra_tau:
                # a non-uniform grid: the densities L / w interpolated, times the new weights
                w0, w1 = sample_weights(tc), sample_weights(tf)
                L0, ratio = L0 / w0[:, None], w1[:, None]
            else:
                ratio = (tc.size - 1) / (tf.size - 1)
            lam_g[sl] = (np.stack([np.interp(tf, tc, L0[:, i]) for i in range(n_con)], axis=1)
                         * ratio).reshape(-1)
        elif sl0.stop - sl0.start == sl.stop - sl.start:
            lam_g[sl] = lam_g0[sl0]
    lam_x0 = np.asarray(res0["lam_x"], dtype=float)
    lam_x = np.zeros(sv1.n_x)
    n = min(sv0.n_x, sv1.n_x)
    lam_x[:n] = lam_x0[:n]
    return lam_x, lam_g
