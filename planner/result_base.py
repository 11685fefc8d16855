"""What both planning methods return: :class:`PlanResultBase` and the one sidecar writer.

:class:`planner.result.PlanResult` (flat spline) and
:class:`planner.collocation.CollocationResult` (full-state collocation) share this base: the
uniform sample grid, the sidecar dict of ``shared/spec/interfaces.md`` (one writer, extended
per method by :meth:`PlanResultBase._sidecar_method`) and the enforced limits (the limits
table, :mod:`planner.limits`).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["PlanResultBase", "SUCCESS_STATUSES", "MAX_SAMPLES", "MAX_DENSE_POINTS",
           "sample_grid_error"]

#: Ipopt statuses a returned plan may carry.
SUCCESS_STATUSES = ("Solve_Succeeded", "Solved_To_Acceptable_Level")

#: Most rows of the sample grid (the CSV): 2 million rows are ~2.4 GB of CSV text, 5.5 h at
#: the default 10 ms step. Beyond it the user has to ask for a coarser ``sample_dt``.
MAX_SAMPLES = 2_000_000
#: Most points of the planner's dense check (at ~7 us each: about 3 min).
MAX_DENSE_POINTS = 25_000_000


def _suggest(duration: float, limit: int, options: tuple) -> str:
    for dt in options:
        if duration / dt + 1 <= limit:
            return f"{dt:g}"
    return f"{options[-1]:g}"


def sample_grid_error(duration: float, sample_dt: float, dense_dt: float | None = None):
    """One line refusing a ``duration`` whose sample grid (CSV rows) or dense check grid is
    unreasonably large (:data:`MAX_SAMPLES`, :data:`MAX_DENSE_POINTS`), else ``None``."""
    rows = max(int(math.ceil(duration / sample_dt - 1e-9)), 1) + 1
    parts = []
    if rows > MAX_SAMPLES:
        parts.append(f"{duration:g} s at sample_dt {sample_dt:g} s gives {rows:,} CSV rows "
                     f"(at most {MAX_SAMPLES:,}): set a coarser [planner] sample_dt "
                     f"(PlanOptions.sample_dt), e.g. "
                     f"{_suggest(duration, MAX_SAMPLES, (0.02, 0.05, 0.1, 0.2, 0.5, 1.0))} s")
    if dense_dt is not None:
        pts = int(math.ceil(duration / dense_dt)) + 1
        if pts > MAX_DENSE_POINTS:
            parts.append(f"the dense check at dense_dt {dense_dt:g} s needs {pts:,} points (at "
                         f"most {MAX_DENSE_POINTS:,}): set [planner] dense_dt up to 0.01 s")
    return "; ".join(parts) or None


class PlanResultBase:
    """Shared surface of the planning results (frozen dataclasses subclass it).

    Subclasses provide ``success, status, message, stats, duration, mission,
    waypoint_times``, :meth:`sample` and :meth:`_sidecar_method`.
    """

    #: ``solver.method`` in the sidecar.
    METHOD = "?"

    def _default_dt(self) -> float:
        return 0.01

    def _plan_options(self):
        from .options import PlanOptions

        return getattr(self, "options", None) or PlanOptions()

    def sample_times(self, dt: float | None = None) -> np.ndarray:
        """Uniform grid ``0..duration`` with step <= ``dt`` (s; default the plan's CSV step)."""
        from dynamics.errors import InvalidInputError

        dt = self._default_dt() if dt is None else dt
        if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating)) or not (
                math.isfinite(dt) and dt > 0):
            raise InvalidInputError(f"dt must be a positive number of seconds, got {dt!r}")
        n = max(int(math.ceil(self.duration / dt - 1e-9)), 1)
        return np.linspace(0.0, self.duration, n + 1)

    def samples(self, dt: float | None = None) -> dict:
        """:meth:`sample` on the uniform grid ``t = 0..duration`` (step <= ``dt``).

        Evaluated chunk by chunk (:meth:`iter_samples`; the same floats as one evaluation),
        so the memory is that of the result, not of the evaluation's temporaries.
        """
        parts = list(self.iter_samples(dt))
        if len(parts) == 1:
            return parts[0]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def iter_samples(self, dt: float | None = None, chunk: int | None = None):
        """:meth:`samples` as consecutive chunks of rows (dicts), for streaming writers."""
        from dynamics.flatness import CHUNK, chunk_slices

        t = self.sample_times(dt)
        for sl in chunk_slices(t.size, CHUNK if chunk is None else chunk):
            yield self.sample(t[sl])

    def enforced_limits(self) -> dict:
        """Every limit the plan satisfies (SI; angles in degrees), defaults included.

        ``thrust_lower``/``thrust_upper`` are the bounds after ``control_reserve``;
        ``tension_min`` is the mission's value or the default fraction of ``m_L g``;
        ``max_tilt_deg``/``max_cable_angle_deg`` the mission's or the default safety limits;
        ``rotor_lower``/``rotor_upper`` the reserved rotor range (:func:`planner.limits.enforced`).
        """
        from .constraints import resolve_limits
        from .limits import enforced

        return enforced(resolve_limits(self.mission, self._plan_options()))

    def _sidecar_method(self) -> dict:  # pragma: no cover - abstract
        raise NotImplementedError

    def sidecar(self) -> dict:
        """The sidecar JSON dict of ``shared/spec/interfaces.md``, extended.

        Extra keys: ``name``, ``objective`` (mode, duration, smoothness_order), ``waypoints``
        (position, time), ``obstacles`` (center, radius), ``enforced_limits`` and
        ``solver.method``, plus the method's own keys (``trajectory`` for the flat spline,
        ``collocation`` for collocation).
        """
        m, st = self.mission, self.stats
        obj = m.objective
        out = {
            "name": m.name,
            "vehicle": m.vehicle.to_dict(),
            "limits": m.limits.to_dict(),
            "duration": float(self.duration),
            "solver": {"status": self.status, "success": bool(self.success),
                       "iterations": int(st.get("iterations", 0)),
                       "solve_time_s": float(st.get("solve_time_s", 0.0)),
                       "objective": float(st.get("objective", math.nan)),
                       "method": self.METHOD},
            "objective": {"mode": obj.mode,
                          "duration": None if obj.duration is None else float(obj.duration),
                          "smoothness_order": int(obj.smoothness_order)},
            "waypoints": [{"position": [float(v) for v in np.asarray(w.position).reshape(3)],
                           "time": float(t)}
                          for w, t in zip(m.waypoints, self.waypoint_times, strict=True)],
            "obstacles": [{"center": [float(v) for v in np.asarray(o.center).reshape(3)],
                           "radius": float(o.radius)} for o in m.obstacles],
            "enforced_limits": self.enforced_limits(),
        }
        out.update(self._sidecar_method())
        return out
