"""Ipopt settings of the flat NLPs (:mod:`planner.nlp`, :mod:`planner.segnlp`): the base
options of every solve and the filter / barrier settings of the stages, each with what it
was measured on (docs/mintime.md has the tables).
"""

from __future__ import annotations

__all__ = ["FIXED_THETA_MAX_FACT", "PASSAGE_THETA_MAX_FACT", "PASSAGE_WATCHDOG_TRIGGER",
           "WARM_START_OPTIONS"]

#: Ipopt's ``theta_max_fact`` in the solves with free passage times (``Structure.passage``):
#: its filter rejects every trial point whose constraint violation exceeds this times
#: ``max(1, violation at the start)`` (Ipopt's default 1e4). Those solves start from a
#: (nearly) feasible optimum of the previous stage, and with the default one accepted step
#: that traded feasibility for objective (8 random waypoints, seed 12: the violation 4e-3 ->
#: 169 at iteration 5; its restart 2e-4 -> 91 at iteration 24) sent the barrier parameter to
#: 1e2 and the regularisation to 1e7-1e10, where every iteration cost 0.2-1.6 s and the stage
#: ran out of iterations. Measured (``benchmarks.ensemble_ab``, docs/mintime.md, fifth session
#: of 2026-12-24): random 16-waypoint missions seeds 0-10 all planned with a converged free
#: stage or polish in 11-41 s CPU (main: 11-545 s, three of them over 130 s), every duration
#: the same or shorter (seed 1 11.661 -> 7.192 s, seed 7 7.480 -> 7.024 s); 8 waypoints
#: seeds 0-19: the free stage's first solve failed on 1 mission instead of 5, 3 plans
#: shorter (-1.3 / -5.3 / -0.4 %), 2 longer (+0.6 / +0.4 %), CPU geometric mean 0.56. 1
#: measured close to 10 on the failing missions, with more restarts.
PASSAGE_THETA_MAX_FACT = 10.0
#: Ipopt's ``watchdog_shortened_iter_trigger`` in the same solves: 0 turns the watchdog off
#: (Ipopt's default 10: after 10 consecutive shortened steps it accepts one full trial step
#: without the filter's test). Measured (docs/mintime.md, third session of 2026-12-25): on
#: 16 random waypoints with the examples' rotor rows (seed 0) the free stage's first solve,
#: nearly feasible (violation 3e-2) at iteration 65, accepted a watchdog step to violation 15,
#: went to the restoration phase and never came back (objective 0.47 -> 33, the
#: regularisation at 1e5-1e9, > 10 s per iteration, > 400 s in all); without the watchdog it
#: converged in 152 iterations (9.1477 s plan, 60 s CPU). On random 8 waypoints seed 10 the
#: free stage's first solve ran out of its 250 iterations (57 s CPU), without the watchdog
#: it converged in 136 (27 s, the same plan). The 8-waypoint ensembles with and without
#: rotor rows (seeds 0-19, 0-11) and 16 waypoints seeds 0-10 otherwise gave the same
#: iterations (the watchdog never fired there).
PASSAGE_WATCHDOG_TRIGGER = 0

# Ipopt settings: measured on this machine, MUMPS stalls at tiny steps unless
# mumps_scaling = 0; single-threaded linear algebra is faster on 2 cores.
_IPOPT_BASE = {
    "mumps_scaling": 0,
    "nlp_scaling_method": "gradient-based",
    "sb": "yes",
    # default L-BFGS: on rest-to-rest moves the exact Hessians of the flatness constraints
    # stall Ipopt in tiny regularised steps while L-BFGS converges in ~20 iterations;
    # multi-waypoint min_time uses the exact Hessian (Structure.hessian, measured)
    "hessian_approximation": "limited-memory",
    # the L-BFGS update as extra rows/columns of the augmented system (one factorisation,
    # one backsolve per solve) instead of Ipopt's default Sherman-Morrison form (~13
    # backsolves per iteration with the history of 6). Measured, same-process A/B of cold
    # plans (branch h-coarse, docs/mintime.md "h-coarse"): rest_to_rest with rotor rows
    # 1.43-1.91 -> 1.01-1.15 s CPU, the same 33 iterations and duration (1.868815 s)
    "limited_memory_aug_solver": "extended",
    # AMF at every size: MUMPS's own choice up to ~1e4 KKT rows, then PORD, 1.5-2.9x slower
    # per factorisation (zig-zag 32 / 64; docs/mintime.md, fifth session of 2026-12-25)
    "mumps_pivot_order": 2,
}

#: Ipopt's ``theta_max_fact`` in the exact-Hessian solves with fixed passage times (the
#: min_time cascade's first stage, fixed_time's, their refined re-solves). With Ipopt's
#: default (1e4) the first stage, started from the feasible min-snap guess, took full Newton
#: steps of the (unregularised) model out to a violation of ~50 in its first iterations and
#: spent the next ~100 coming back (16 zig-zag waypoints: the objective 1.01 -> 0.81 -> 1.80
#: -> 0.66, 160 iterations, 6.5 s CPU). Measured (docs/mintime.md, sixth session of
#: 2026-12-25), first stage alone: zig-zag 16 / 32 / 64 waypoints 160 / 168 / 111 -> 70 / 48 /
#: 66 iterations, the same optimum (to 1e-8; 64: 1e-5 lower); 100 gave 53 / 103, 1 gave
#: 111 / 125.
FIXED_THETA_MAX_FACT = 10.0

#: Ipopt options of the warm-started solvers (``get_solver(..., warm=True)``): the re-solve of
#: a refined sample grid from the coarser grid's primal and dual solution.
WARM_START_OPTIONS = {"warm_start_init_point": "yes", "mu_init": 1e-5,
                      "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6}
