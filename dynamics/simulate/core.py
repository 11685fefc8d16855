"""Single-step hybrid advance: event location and mode switching (paper Section II-C).

Mode switches (guards of the paper's hybrid model) are located *inside* a step by root finding
(Brent's method) on the sub-step length ``s`` of an RK4 step taken from the step start:

- taut -> slack when the tension ``T(x, u)`` (:func:`dynamics.models.taut_tension`, ``u`` held)
  crosses 0; identity map (:func:`dynamics.models.taut_to_slack`);
- slack -> taut when ``|x_L - x_Q|`` crosses ``l`` while separating; inelastic impulse along the
  cable (:func:`dynamics.models.retaut_reset`).

The rest of the step is integrated in the new mode with the same held input. At most
:data:`MAX_EVENTS_PER_STEP` switches are processed per step (chattering guard).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq

from ..models import params_vector, retaut_reset, taut_tension, taut_to_slack
from ..params import VehicleParams
from ..state import MODES, SLACK, TAUT
from .result import Event, _readonly
from .steps import _Buffered, _full_from_native, step_function

__all__ = ["MAX_EVENTS_PER_STEP", "SLACK_TOL_REL", "EVENT_XTOL"]

#: Chattering guard: mode switches processed within one integration step.
MAX_EVENTS_PER_STEP = 8
#: Re-taut hysteresis: the slack -> taut guard needs ``|x_L - x_Q| - l > SLACK_TOL_REL * l``. It
#: keeps round-off (|q| = 1 to ~1e-16) from re-tightening a cable that has just gone slack with
#: zero radial velocity; it shifts no located event (the root is found for ``|x_L - x_Q| = l``).
SLACK_TOL_REL = 1e-12
#: Absolute tolerance (s) of the event root finder.
EVENT_XTOL = 1e-15


class _Core:
    """Single-step hybrid advance shared by the generic and the fast path.

    Parameters
    ----------
    params : VehicleParams
        The simulated vehicle (its parameter vector feeds every casadi Function).
    """

    def __init__(self, params: VehicleParams):
        self.p = params_vector(params)
        self.l = params.cable_length
        self.params = params
        self.step = {m: _Buffered(step_function(m)) for m in MODES}
        self.tension = _Buffered(taut_tension())
        self.tol_g = SLACK_TOL_REL * self.l

    def full(self, x: np.ndarray, mode: str) -> np.ndarray:
        """Full 30-state of a native state (see :func:`dynamics.state.full_state`)."""
        return _full_from_native(x, mode, self.l)

    def T(self, x: np.ndarray, u: np.ndarray) -> float:
        """Cable tension ``T(x, u)`` (N) of a taut state under input ``u``."""
        return float(self.tension(x, u, self.p)[0][0])

    def run_step(self, x, u, h, mode):
        """Projected RK4 step: ``(x_next, g0, r0, g1, r1)`` (see :func:`step_function`)."""
        x1, g0, r0, g1, r1 = self.step[mode](x, u, self.p, h)
        return x1, float(g0[0]), float(r0[0]), float(g1[0]), float(r1[0])

    def _switch(self, x, mode, t, events):
        """Apply the transition map at time ``t``, append the :class:`Event`, return the new
        ``(x, mode)``: taut -> slack is the identity, slack -> taut the re-taut impulse."""
        before = self.full(x, mode)
        if mode == TAUT:
            xn, mn = taut_to_slack(x, self.l), SLACK
        else:
            xn, mn = retaut_reset(x, self.p), TAUT
        after = self.full(xn, mn)
        events.append(Event(float(t), mn, _readonly(before), _readonly(after)))
        return xn, mn

    def start_active(self, g0: float, r0: float, mode: str) -> bool:
        """The guard holds at the step start (taut: ``T < 0``; slack: beyond the hysteresis
        band and separating)."""
        if mode == TAUT:
            return g0 > 0.0
        return g0 > self.tol_g and r0 > 0.0

    def end_active(self, g1: float, mode: str) -> bool:
        """The guard holds at the step end (a crossing lies inside the step)."""
        return g1 > (0.0 if mode == TAUT else self.tol_g)

    def advance(self, x, mode, u, t, h, events):
        """Advance one held-input step of length ``h`` from ``(x, mode)`` at time ``t``.

        Returns ``(x_next, mode_next, x_rec, mode_rec, g_rec)`` where ``(x_rec, mode_rec)`` is the
        state actually integrated from ``t`` (after switches located exactly at ``t``) and
        ``g_rec`` its guard value (``-T`` when taut).
        """
        n_ev = 0
        s_done = 0.0
        rec = None
        res = self.run_step(x, u, h, mode)
        while True:
            x1, g0, r0, g1, r1 = res
            remaining = h - s_done
            if n_ev < MAX_EVENTS_PER_STEP and self.start_active(g0, r0, mode):
                x, mode = self._switch(x, mode, t + s_done, events)
                n_ev += 1
                res = self.run_step(x, u, remaining, mode)
                continue
            if rec is None:
                rec = (x, mode, g0)
            if n_ev < MAX_EVENTS_PER_STEP and np.all(np.isfinite(x1)) \
                    and self.end_active(g1, mode):
                s = self._locate(x, u, mode, remaining, g0)
                xe = self.run_step(x, u, s, mode)[0]
                s_done += s
                x, mode = self._switch(xe, mode, t + s_done, events)
                n_ev += 1
                res = self.run_step(x, u, h - s_done, mode)
                continue
            return x1, mode, rec[0], rec[1], rec[2]

    def _locate(self, x, u, mode, h, g0):
        """Sub-step length ``s`` in ``[0, h]`` where the guard crosses (Brent's method)."""
        step = self.step[mode]
        p = self.p

        def gfun(s):
            return float(step(x, u, p, s)[3][0])

        offset = 0.0
        if g0 >= 0.0:        # degenerate start on the guard (slack within the hysteresis band)
            offset = self.tol_g
        g_lo = g0 - offset
        if g_lo >= 0.0:
            return 0.0
        if gfun(h) - offset <= 0.0:      # crossing within the hysteresis band: at the step end
            return h
        return brentq(lambda s: gfun(s) - offset, 0.0, h, xtol=EVENT_XTOL,
                      rtol=4.0 * np.finfo(float).eps, maxiter=200)
