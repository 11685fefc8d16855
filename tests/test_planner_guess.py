"""The min_time initial guess (planner.solve._guess_duration) against the NLP's own samples."""

import numpy as np
import pytest

from benchmarks.cases import scaling_mission
from planner import solve
from planner.constraints import check_samples, resolve_limits
from planner.options import PlanOptions
from planner.prechecks import _min_duration_bound
from planner.spline import derivative_gram


def _guess(n_waypoints):
    mission = scaling_mission(n_waypoints)
    opts = PlanOptions()
    lim = resolve_limits(mission, opts)
    prob = solve._Problem(mission, opts, lim, opts.samples_per_span, "exact")
    st = prob.structure
    gram = derivative_gram(prob.knots, st.degree, st.smoothness_order)
    T_lo = _min_duration_bound(mission, lim, prob.pos, prob.vel)
    T, P, tau_wp = solve._guess_duration(prob, gram, T_lo)
    return prob, lim, T, P, tau_wp


@pytest.mark.parametrize("n_waypoints", [8, 32])
def test_guess_meets_the_limits_at_the_collocation_samples(n_waypoints):
    # at 32 zig-zag waypoints a guess checked on 201 points only (~6 per segment) violated
    # the body-rate row by 84 % at the NLP's samples: Ipopt started infeasible
    prob, lim, T, P, tau_wp = _guess(n_waypoints)
    smp, _ = prob.evaluate(P, T, tau_wp, prob.structure.tau_colloc)
    margins = check_samples(smp, lim)
    worst = min(margins, key=lambda k: margins[k][0])
    assert margins[worst][0] >= 0.0, (worst, margins[worst])


def test_gram_without_building_the_solver_is_the_solvers():
    from planner.nlp import get_solver

    mission = scaling_mission(3)
    opts = PlanOptions()
    prob = solve._Problem(mission, opts, resolve_limits(mission, opts), opts.samples_per_span)
    st = prob.structure
    sv, _ = get_solver(st, opts.print_level, opts.max_iter, opts.tol)
    np.testing.assert_array_equal(derivative_gram(prob.knots, st.degree, st.smoothness_order),
                                  sv.gram)


def test_breakdown_counts_every_solve_and_restores_the_planner():
    import json

    import planner.nlp as nlp
    import planner.refine as refine
    import planner.solve as solve_mod
    from benchmarks.mintime_breakdown import breakdown

    before = (nlp.solve_nlp, refine.solve_nlp, solve_mod._guess_duration, nlp._build)
    lines = []
    out = breakdown(3, echo=lines.append)
    rows = [json.loads(s) for s in lines[:-1]]
    assert rows and sum(r["iterations"] for r in rows) == out["iterations"]
    assert out["build_s"] > 0 and out["guess_s"] > 0 and out["solve_s"] > 0
    assert (nlp.solve_nlp, refine.solve_nlp, solve_mod._guess_duration, nlp._build) == before
