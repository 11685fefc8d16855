"""Ipopt iteration callback shared by the flat planner and the collocation baseline."""

from __future__ import annotations

import casadi as ca
import numpy as np

from .interrupt import StopRequest

__all__ = ["ProgressCallback"]


class ProgressCallback(StopRequest, ca.Callback):   # StopRequest: Ctrl-C (issue 14)
    """Ipopt iteration callback forwarding ``(iteration, objective, inf_pr)`` to ``target``.

    ``inf_pr`` is the largest violation of ``lbg <= g <= ubg`` (set ``lbg``/``ubg`` to get
    it; 0 otherwise). Shared by the flat planner and the collocation baseline.
    """

    def __init__(self, n_x: int, n_g: int, name: str = "slung_progress"):
        ca.Callback.__init__(self)
        self._sizes = {"x": (n_x, 1), "f": (1, 1), "g": (n_g, 1), "lam_x": (n_x, 1),
                       "lam_g": (n_g, 1), "lam_p": (0, 1)}
        self.target = None
        self.lbg = None
        self.ubg = None
        self.iteration = 0
        #: stop the running solve after this many iterations (None: Ipopt's max_iter only);
        #: ``calls`` counts the iterations of the running solve, ``budget_hit`` whether it stopped
        self.budget = None
        self.calls = 0
        self.budget_hit = False
        #: stop the running solve when the largest bound violation of g exceeds this (None:
        #: never; a warm-started solve that wanders off)
        self.max_violation = None
        #: remember the iterate of least objective among those that violate no row by more
        #: than this (None: off); ``best`` is then ``(objective, x)`` or None. ``best_plan``
        #: is the same among the iterates that also meet every equality row (``lbg == ubg``:
        #: boundary conditions, waypoints) to ``equality_tol``: a plan may be made of it
        self.keep_best = None
        self.best = None
        self.best_plan = None
        self.equality_tol = 0.0
        #: stop the running solve when ``(level, count)``: ``count`` consecutive iterates
        #: violate some row by more than ``level`` (None: never); ``run`` counts them
        self.infeasible_run = None
        self.run = 0
        #: stop the running solve when ``(count, rel)``: ``count`` iterates have passed and
        #: none of them (within ``keep_best`` of every row) had an objective ``rel`` below the
        #: first iterate's (None: never); ``gained`` records whether one had
        self.first_gain = None
        self.gained = False
        self._f_first = None
        self._eq = None                  # the equality rows' mask (lbg == ubg), per solve
        names = ca.nlpsol_out()
        self._i_g, self._i_f, self._i_x = names.index("g"), names.index("f"), names.index("x")
        self.construct(name, {})

    def arm(self, target, lbg, ubg, budget=None, max_violation=None, keep_best=None,
            equality_tol=0.0, infeasible_run=None, first_gain=None):
        """Set the guards and records of the next solve (attributes above) and reset the
        counters."""
        self.target, self.lbg, self.ubg = target, lbg, ubg
        self._eq = None if lbg is None else np.asarray(lbg) == np.asarray(ubg)
        self.iteration = self.calls = self.run = 0
        self.budget, self.budget_hit, self.max_violation = budget, False, max_violation
        self.keep_best, self.best, self.best_plan = keep_best, None, None
        self.equality_tol, self.infeasible_run = equality_tol, infeasible_run
        self.first_gain, self.gained, self._f_first = first_gain, False, None

    def disarm(self) -> tuple:
        """End the solve's guards: ``(stopped by a guard, best x or None, best plan x or
        None)``."""
        out = (self.budget_hit, None if self.best is None else self.best[1],
               None if self.best_plan is None else self.best_plan[1])
        self.target = self.budget = self.max_violation = self.keep_best = None
        self.infeasible_run = self.best = self.best_plan = self.first_gain = None
        return out

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(*self._sizes.get(ca.nlpsol_out(i), (0, 1)))

    def has_eval_buffer(self):
        return True

    def eval_buffer(self, arg, res):
        """:meth:`eval` on CasADi's buffers (zero-copy): ``ca.Callback.eval`` first converts
        all six nlpsol outputs (x, g, multipliers) to DM, ~0.3 ms per iteration (measured:
        10 ms of rest_to_rest's 34 iterations)."""
        g, f, x = arg[self._i_g], arg[self._i_f], arg[self._i_x]
        stop = self._decide(
            lambda: np.frombuffer(g, dtype=float) if self._sizes["g"][0] else np.zeros(0),
            lambda: float(np.frombuffer(f, dtype=float)[0]),
            lambda: np.frombuffer(x, dtype=float).copy())
        np.frombuffer(res[0], dtype=float)[0] = stop
        return 0

    def eval(self, arg):
        names = ca.nlpsol_out()
        return [self._decide(lambda: arg[names.index("g")].full().ravel(),
                             lambda: float(arg[names.index("f")]),
                             lambda: arg[names.index("x")].full().ravel())]

    def _decide(self, g_values, f_value, x_values) -> int:
        """1 to stop Ipopt (Ctrl-C, iteration budget, violation cap, infeasible run, no
        first gain), else 0;
        calls ``target(iteration, objective, inf_pr)``."""
        if StopRequest.stop_now():       # Ctrl-C (issue 14): Ipopt stops, User_Requested_Stop
            return 1
        self.calls += 1
        if self.budget is not None and self.calls > self.budget:
            self.budget_hit = True       # an iteration budget (deterministic, unlike CPU time)
            return 1
        inf_pr = inf_eq = 0.0
        if (self.target is not None or self.max_violation is not None
                or self.keep_best is not None or self.infeasible_run is not None
                or self.first_gain is not None):
            gval = g_values()
            if self.lbg is not None and gval.size:
                viol = np.maximum(self.lbg - gval, gval - self.ubg)
                inf_pr = float(max(0.0, np.max(viol)))
                eq = self._eq
                inf_eq = float(max(0.0, np.max(viol[eq]))) if eq is not None and eq.any() \
                    else 0.0
            if self.max_violation is not None and inf_pr > self.max_violation:
                self.budget_hit = True
                return 1
            if self.infeasible_run is not None:
                self.run = self.run + 1 if inf_pr > self.infeasible_run[0] else 0
                if self.run >= self.infeasible_run[1]:
                    self.budget_hit = True
                    return 1
            if self.first_gain is not None and not self.gained:
                f = f_value()
                if self._f_first is None:
                    self._f_first = f
                self.gained = (inf_pr <= (self.keep_best or 0.0)
                               and f <= self._f_first * (1.0 - self.first_gain[1]))
                if not self.gained and self.calls >= self.first_gain[0]:
                    self.budget_hit = True
                    return 1
            if self.keep_best is not None and inf_pr <= self.keep_best:
                f, x = f_value(), None
                if self.best is None or f < self.best[0]:
                    x = x_values()
                    self.best = (f, x)
                if inf_eq <= self.equality_tol and (self.best_plan is None
                                                    or f < self.best_plan[0]):
                    self.best_plan = (f, x_values() if x is None else x)
        if self.target is not None:
            it = self.iteration
            self.iteration += 1
            self.target(it, f_value(), inf_pr)
        return 0
