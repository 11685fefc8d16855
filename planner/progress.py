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
        self.construct(name, {})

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

    def eval(self, arg):
        if StopRequest.stop_now():       # Ctrl-C (issue 14): Ipopt stops, User_Requested_Stop
            return [1]
        if self.target is not None:
            names = ca.nlpsol_out()
            gval = arg[names.index("g")].full().ravel()
            inf_pr = 0.0
            if self.lbg is not None and gval.size:
                inf_pr = float(max(0.0, np.max(self.lbg - gval), np.max(gval - self.ubg)))
            fval = float(arg[names.index("f")])
            it = self.iteration
            self.iteration += 1
            self.target(it, fval, inf_pr)
        return [0]
