r"""Export a planned trajectory to the Crazyflie ecosystem (Crazyswarm / uav_trajectories CSV).

The format (``shared/spec/interfaces.md``, "Crazyswarm polynomial file"): header
``Duration,x^0,...,x^7,y^0,...,y^7,z^0,...,z^7,yaw^0,...,yaw^7``, one row per piece,
coefficients of increasing powers of the time since the piece's start (s), SI units, yaw in
rad. The firmware holds degree-7 pieces of 132 bytes (33 float32) in a 4096-byte trajectory
memory: 31 pieces.

Bodies
------
``"load"`` (for a payload controller that tracks the load, e.g. ``controller_lee_payload``):
    the load path :math:`x_L` of the plan is a clamped degree-7 B-spline, so each knot span
    is written exactly (one piece per span, monomial coefficients from the exact B-spline
    derivatives). The yaw is exact where the piece lies inside one yaw segment (the quintic
    smoothstep of :func:`planner.spline.yaw_profile`) and a degree-7 Hermite fit (C^3 with
    its neighbours) on a piece that straddles a yaw breakpoint; such a piece is split at the
    breakpoint (becoming exact) when the fit misses the tolerance.
``"quadrotor"`` (for the ordinary position controllers: mellinger, lee, pid):
    :math:`x_Q = x_L - l q` is not a polynomial. Each piece is the two-point degree-7 Hermite
    interpolant of :math:`x_Q, \dot x_Q, \ddot x_Q, \dddot x_Q` at its ends (so pieces join
    continuously up to the 3rd derivative), starting from the knot spans and halving pieces
    until the dense check against the flatness map meets the tolerance.

Precision
---------
The firmware stores the coefficients as float32 (cflib packs them with ``struct.pack('<f')``)
and evaluates them in float32 (Horner, ``x = x * t + p[i]``). Every piece is checked on a
grid of at most 1 ms (and at least 65 points per piece) of float32-exact local times: in
float64, and with its coefficients rounded to float32 and Horner's rule in float32 (numpy
float32, separate multiply and add; the firmware may fuse them, changing the last bit).
Pieces are halved until both errors are within the tolerance. Reported as well (not bounded
by the tolerance): the error as the firmware's ``piecewise_eval`` flies the file from its
start, with the time since the start in float32 -- it adds the timing jitter of a float32
clock (speed x 2^-24 t, e.g. 2 um at 4 s and 8 m/s); the firmware's clock is float32
*uptime*, whose resolution grows with the uptime (61 us after 17 min).

Timescale
---------
As the Crazyflie firmware's ``start_trajectory(..., timescale)`` (``poly4d_stretchtime``):
every duration is multiplied by ``timescale`` and coefficient k divided by ``timescale^k``,
so the same path is flown ``timescale`` times slower (> 1) or faster (< 1). Exporting with a
timescale bakes it into the file (then fly it with timescale 1). A stretched plan is no
longer the planned motion: the cable angle depends on the acceleration, so a stretched
*quadrotor* path does not carry the load along the planned load path, and limits checked
by the planner do not carry over; re-plan (``fixed_time``) for a slower flight.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from dynamics.errors import InvalidInputError, TrajectoryFileError

from . import piecewise as pw

__all__ = ["BODIES", "BYTES_PER_PIECE", "MEMORY_BYTES", "CSV_HEADER", "CrazyswarmExport",
           "ExportPart", "export_crazyswarm", "load_trajectory", "part_paths"]

#: Which position the export writes.
BODIES = ("load", "quadrotor")
#: Bytes of one piece in the firmware: 4 x 8 float32 coefficients + a float32 duration.
BYTES_PER_PIECE = 4 * 4 * pw.N_COEFFS + 4
#: Size of the Crazyflie's trajectory memory (bytes).
MEMORY_BYTES = 4096
#: Header of the Crazyswarm / uav_trajectories CSV.
CSV_HEADER = ",".join(["Duration"] + [f"{ax}^{k}" for ax in ("x", "y", "z", "yaw")
                                      for k in range(pw.N_COEFFS)])

#: Largest step of the dense check (s of the plan) and fewest points per piece.
CHECK_STEP = 1e-3
CHECK_MIN_POINTS = 65
#: No piece is made shorter than this (s, as written) while refining.
MIN_PIECE_DURATION = 1e-3
#: Refinement stops with an error beyond this many pieces.
MAX_PIECES = 5000


@dataclass(frozen=True)
class ExportPart:
    """One file of a split export: pieces ``first .. first + n_pieces - 1``."""

    index: int          #: 1-based part number
    first: int          #: index of its first piece in the whole export
    n_pieces: int
    start_time: float   #: s, when the part starts within the whole (scaled) trajectory
    duration: float     #: s
    bytes: int          #: firmware memory it needs


@dataclass(frozen=True, eq=False)
class CrazyswarmExport:
    """The pieces of an export and how well they reproduce the plan.

    ``durations`` (n,) and ``coefficients`` (n, 4, 8) (axes x, y, z, yaw; increasing powers
    of the local time) are float64, as written, with ``timescale`` applied. Errors are
    maxima over the dense check: position as the Euclidean distance (m), yaw in rad;
    ``*_float32`` after float32 rounding of the coefficients and float32 evaluation at
    float32 local times (the firmware's arithmetic; what ``tolerance`` bounds).
    ``max_error_firmware`` emulates the firmware's ``piecewise_eval`` from the start of the
    trajectory, so it adds the float32 rounding of the time since the start (a timing jitter
    of about speed x 2^-24 t; informational, not bounded by ``tolerance``).
    """

    body: str
    timescale: float
    tolerance: float
    durations: np.ndarray
    coefficients: np.ndarray
    exact_position: bool            #: every position piece is the plan's polynomial itself
    exact_yaw_pieces: int           #: pieces whose yaw is the plan's polynomial itself
    max_error: float                #: position, float64 evaluation, m
    max_error_float32: float        #: position, float32 (firmware), m
    max_yaw_error: float            #: rad
    max_yaw_error_float32: float    #: rad
    max_error_firmware: float       #: position as the firmware flies it from t = 0, m
    memory_bytes: int
    parts: tuple                    #: ExportPart, one per file (one when not split)
    source: str | None = None

    @property
    def n_pieces(self) -> int:
        return int(self.durations.size)

    @property
    def duration(self) -> float:
        """Total (scaled) duration, s."""
        return float(np.sum(self.durations))

    @property
    def bytes(self) -> int:
        """Firmware memory for all pieces (132 per piece)."""
        return BYTES_PER_PIECE * self.n_pieces

    @property
    def max_pieces(self) -> int:
        """Pieces that fit the trajectory memory (31 for 4096 bytes)."""
        return self.memory_bytes // BYTES_PER_PIECE

    @property
    def fits_memory(self) -> bool:
        return self.n_pieces <= self.max_pieces

    @property
    def split(self) -> bool:
        return len(self.parts) > 1

    def rows(self, part: ExportPart | None = None) -> np.ndarray:
        """The CSV rows ``[duration, x^0..x^7, y^0.., z^0.., yaw^0..]``: (n, 33)."""
        sl = slice(None) if part is None else slice(part.first, part.first + part.n_pieces)
        d = self.durations[sl]
        return np.concatenate([d[:, None], self.coefficients[sl].reshape(d.size, 32)], axis=1)

    def csv_text(self, part: ExportPart | None = None) -> str:
        """The file (all pieces, or one part); floats with ``repr`` (exact round trip)."""
        lines = [CSV_HEADER]
        lines += [",".join(repr(float(v)) for v in row) for row in self.rows(part)]
        return "\n".join(lines) + "\n"

    def write(self, path: str | os.PathLike) -> list[str]:
        """Write the export atomically: ``path``, or ``STEM_part1.csv``, ... when split.

        All files are written to temporary files first and renamed at the end; on any error
        no target changes. Returns the written paths.
        """
        from .atomic import atomic_target, replace_atomically

        targets = part_paths(path, len(self.parts))
        temps: list[tuple[str, str]] = []
        try:
            for part, target in zip(self.parts, targets):
                target, tmp = atomic_target(target)
                temps.append((tmp, target))
                with open(tmp, "w", encoding="utf-8", newline="") as fh:
                    fh.write(self.csv_text(part if self.split else None))
                    fh.flush()
                    os.fsync(fh.fileno())
            for tmp, target in temps:
                replace_atomically(tmp, target)
        finally:
            for tmp, _ in temps:
                if os.path.exists(tmp):
                    os.unlink(tmp)
        return targets


def part_paths(path: str | os.PathLike, n_parts: int) -> list[str]:
    """``[path]``, or ``STEM_part1.EXT`` ... ``STEM_partN.EXT`` for ``n_parts > 1``."""
    path = os.fspath(path)
    if n_parts <= 1:
        return [path]
    stem, ext = os.path.splitext(path)
    return [f"{stem}_part{i}{ext}" for i in range(1, n_parts + 1)]


def load_trajectory(source: Any, vehicle: Any = None):
    """``(FlatTrajectory, VehicleParams or None, label)`` from a path, a TrajectoryFile or a
    FlatTrajectory. A trajectory file must carry the exact spline (sidecar ``trajectory``)."""
    from planner.trajectory import FlatTrajectory

    from .csv_format import TrajectoryFile
    from .trajectory_files import read_trajectory_files

    if isinstance(source, FlatTrajectory):
        return source, vehicle, None
    tf = source if isinstance(source, TrajectoryFile) else read_trajectory_files(source)
    entry = tf.sidecar.get("trajectory") if isinstance(tf.sidecar, dict) else None
    if entry is None:
        raise TrajectoryFileError(
            f"{tf.path}: the sidecar has no exact 'trajectory' entry (a collocation plan or "
            "another tool's CSV); the Crazyswarm export needs the spline written by "
            "'slung plan' (flat method)")
    return (FlatTrajectory.from_dict(entry), vehicle if vehicle is not None else tf.vehicle,
            str(tf.path))


def _positive(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise InvalidInputError(f"{name} must be finite and > 0, got {value!r}")
    return v


class _Refiner:
    """Pieces of one export: build, check (dense, float64 and float32), split."""

    def __init__(self, traj, body, vehicle, tolerance, timescale):
        self.traj, self.body, self.vehicle = traj, body, vehicle
        self.tol, self.s = tolerance, timescale
        self.T = traj.duration
        self.yaw = pw.YawPieces(traj)
        self.exact_pos = body == "load" and traj.degree == pw.DEGREE
        self._fm = None

    # ---------------------------------------------------------------- building -------
    def position(self, ta: np.ndarray, tb: np.ndarray) -> np.ndarray:
        """(N, 3, 8) unscaled coefficients of the exported position on the pieces."""
        if self.exact_pos:
            return pw.exact_load_coefficients(self.traj, ta, tb)
        tau = np.concatenate([ta, tb])
        if self.body == "load":
            J = pw.load_jets(self.traj, tau, 3)
        else:
            J = pw.quadrotor_jets(self.traj, self.vehicle, tau, 3)
        n = ta.size
        return pw.hermite7(J[:n], J[n:], ((tb - ta) * self.T)[:, None])

    def yaw_piece(self, ta: float, tb: float) -> tuple[np.ndarray, bool]:
        a, b = ta * self.T, tb * self.T
        if self.yaw.interior_breaks(ta, tb).size == 0:
            seg = self.yaw.segment(0.5 * (ta + tb), "right")
            return self.yaw.coefficients(seg, a), True
        d0 = self.yaw.jets(self.yaw.segment(ta, "right"), a)
        d1 = self.yaw.jets(self.yaw.segment(tb, "left"), b)
        return pw.hermite7(d0, d1, b - a), False

    # ---------------------------------------------------------------- checking -------
    def grids(self, ta: np.ndarray, tb: np.ndarray) -> list[np.ndarray]:
        """Local (scaled) check times of each piece, exactly representable in float32 (so
        the float32 error is that of the coefficients and the arithmetic, not of the time)."""
        out = []
        for a, b in zip(ta, tb):
            h = (b - a) * self.T
            n = max(CHECK_MIN_POINTS, int(math.ceil(h / CHECK_STEP)) + 1)
            g = np.linspace(0.0, h * self.s, n).astype(np.float32).astype(float)
            out.append(np.minimum(g, h * self.s))
        return out

    def reference(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plan's exported position (N, 3) and yaw (N,) at normalised times ``tau``."""
        from planner.spline import basis_matrix

        psi = self.traj.flat_derivatives(np.asarray(tau) * self.T)[1][:, 0]
        if self.body == "load":
            B = basis_matrix(self.traj.knots, self.traj.degree, tau, 0)
            return B @ self.traj.control_points, psi
        if self._fm is None:
            from dynamics.flatness import FlatnessMap
            self._fm = FlatnessMap(self.vehicle)
        return self._fm.at(self.traj, tau * self.T)["xQ"], psi

    def scaled(self, coef: np.ndarray) -> np.ndarray:
        return coef / self.s ** np.arange(float(pw.N_COEFFS))

    def run(self, ta0: np.ndarray, tb0: np.ndarray) -> list[dict]:
        pending = [(a, b, None) for a, b in zip(ta0.tolist(), tb0.tolist())]
        done: list[dict] = []
        while pending:
            ta = np.array([p[0] for p in pending])
            tb = np.array([p[1] for p in pending])
            pos = self.position(ta, tb)
            grids = self.grids(ta, tb)
            taus = [a + g / (self.s * self.T) for a, g in zip(ta, grids)]
            ref_pos, ref_psi = self.reference(np.concatenate(taus))
            nxt: list[tuple[float, float, Any]] = []
            start = 0
            for i, (a, b, parent) in enumerate(pending):
                g = grids[i]
                sl = slice(start, start + g.size)
                start += g.size
                yaw_c, yaw_exact = self.yaw_piece(a, b)
                coef = self.scaled(np.vstack([pos[i], yaw_c[None, :]]))     # (4, 8)
                e64 = pw.polyval64(coef[:, None, :], g[None, :])              # (4, n)
                e32 = pw.polyval32(coef[:, None, :], g[None, :]).astype(float)
                err = [float(np.max(np.linalg.norm(e[:3].T - ref_pos[sl], axis=1)))
                       for e in (e64, e32)]
                yerr = [float(np.max(np.abs(e[3] - ref_psi[sl]))) for e in (e64, e32)]
                rec = {"ta": a, "tb": b, "coef": coef, "yaw_exact": yaw_exact,
                       "err": err, "yerr": yerr, "grid": g, "ref_pos": ref_pos[sl],
                       "ref_psi": ref_psi[sl]}
                if max(err) <= self.tol and max(yerr) <= self.tol:
                    done.append(rec)
                    continue
                self._check_progress(rec, parent)
                nxt += [(lo, hi, rec) for lo, hi in self._split(rec)]
            if len(done) + len(nxt) > MAX_PIECES:
                raise InvalidInputError(
                    f"tolerance {self.tol:g} needs more than {MAX_PIECES} pieces; use a "
                    "larger --tolerance")
            pending = nxt
        done.sort(key=lambda r: r["ta"])
        return done

    def _check_progress(self, rec: dict, parent: dict | None) -> None:
        """Stop at once when halving no longer helps: the float64 piece meets the tolerance
        but its float32 error did not drop below half its parent's (the float32 rounding of
        the coefficients themselves, which no shorter piece removes)."""
        if parent is None or rec["err"][0] > self.tol or rec["yerr"][0] > self.tol:
            return
        for key, unit in (("err", "m"), ("yerr", "rad")):
            e = rec[key][1]
            if e > self.tol and e > 0.5 * parent[key][1]:
                big = float(np.max(np.abs(rec["ref_pos"] if key == "err" else rec["ref_psi"])))
                raise InvalidInputError(
                    f"cannot reach tolerance {self.tol:g} {unit} in float32: near t = "
                    f"{rec['ta'] * self.T * self.s:.4g} s the float32 coefficients miss by "
                    f"{e:.3g} {unit} however short the pieces (float32 holds {big:.3g} {unit} "
                    f"to about {big * 2.0 ** -24:.1g} {unit}); use a larger --tolerance")

    def _split(self, rec: dict) -> list[tuple[float, float]]:
        a, b = rec["ta"], rec["tb"]
        if (b - a) * self.T * self.s < 2 * MIN_PIECE_DURATION:
            what = "position" if max(rec["err"]) > self.tol else "yaw"
            e = max(rec["err"]) if what == "position" else max(rec["yerr"])
            unit = "m" if what == "position" else "rad"
            raise InvalidInputError(
                f"cannot reach tolerance {self.tol:g}: a {what} piece of "
                f"{(b - a) * self.T * self.s * 1e3:.3g} ms at t = {a * self.T * self.s:.4g} s "
                f"still misses by {e:.3g} {unit} (float32 coefficients); use a larger "
                "--tolerance")
        brk = self.yaw.interior_breaks(a, b)
        if max(rec["yerr"]) > self.tol and brk.size:
            m = float(brk[np.argmin(np.abs(brk - 0.5 * (a + b)))])
        else:
            m = 0.5 * (a + b)
        return [(a, m), (m, b)]


def _firmware_errors(pieces: list[dict], durations: np.ndarray):
    """Position and yaw errors of the firmware's float32 ``piecewise_eval`` from t = 0: the
    time since the start in float32, the piece durations subtracted in float32; includes
    the float32 rounding of the time itself (a timing error, not a shape error)."""
    coef32 = np.stack([p["coef"] for p in pieces]).astype(np.float32)        # (n, 4, 8)
    dur32 = durations.astype(np.float32)
    starts = np.concatenate([[0.0], np.cumsum(durations)[:-1]])
    t = np.concatenate([st + p["grid"] for st, p in zip(starts, pieces)])
    ref_pos = np.concatenate([p["ref_pos"] for p in pieces])
    ref_psi = np.concatenate([p["ref_psi"] for p in pieces])
    rem = t.astype(np.float32)
    idx = np.full(t.size, -1)
    loc = np.zeros(t.size, dtype=np.float32)
    for i, d in enumerate(dur32):
        todo = idx < 0
        hit = todo & (rem <= d)
        idx[hit] = i
        loc[hit] = rem[hit]
        left = todo & ~hit
        rem[left] = rem[left] - d
    if np.any(idx < 0):     # after the end the firmware holds the end of the last piece
        loc[idx < 0] = dur32[-1]
        idx[idx < 0] = len(pieces) - 1
    val = pw.polyval32(coef32[idx], loc[:, None]).astype(float)                # (N, 4)
    return (float(np.max(np.linalg.norm(val[:, :3] - ref_pos, axis=1))),
            float(np.max(np.abs(val[:, 3] - ref_psi))))


def _parts(durations: np.ndarray, max_pieces: int, split: bool) -> tuple:
    n = durations.size
    n_parts = 1 if (not split or n <= max_pieces) else -(-n // max_pieces)
    sizes = [n // n_parts + (1 if i < n % n_parts else 0) for i in range(n_parts)]
    starts = np.concatenate([[0.0], np.cumsum(durations)])
    out, first = [], 0
    for i, k in enumerate(sizes):
        out.append(ExportPart(index=i + 1, first=first, n_pieces=k,
                              start_time=float(starts[first]),
                              duration=float(np.sum(durations[first:first + k])),
                              bytes=BYTES_PER_PIECE * k))
        first += k
    return tuple(out)


def export_crazyswarm(source: Any, *, body: str = "load", tolerance: float = 1e-3,
                      timescale: float = 1.0, split: bool = False, vehicle: Any = None,
                      memory_bytes: int = MEMORY_BYTES) -> CrazyswarmExport:
    """Convert a plan into Crazyswarm polynomial pieces (nothing is written).

    Parameters
    ----------
    source : path, TrajectoryFile or FlatTrajectory
        A plan ``OUT.csv`` (+ ``OUT.json`` with the exact ``trajectory``), or the trajectory.
    body : {"load", "quadrotor"}
        ``load``: the load path, exact pieces (payload controllers); ``quadrotor``:
        :math:`x_Q = x_L - l q`, fitted (ordinary position controllers).
    tolerance : float
        Largest allowed error, in m for the position and rad for the yaw, after float32
        rounding (default 1 mm).
    timescale : float
        Crazyswarm's timescale baked in: durations x timescale (> 1 slower).
    split : bool
        When the pieces exceed ``memory_bytes``, cut them into consecutive parts that fit.
    vehicle : VehicleParams, optional
        Needed for ``body="quadrotor"`` with a FlatTrajectory source (else from the sidecar).
    memory_bytes : int
        Trajectory memory of the firmware (default 4096 = 31 pieces).

    Raises
    ------
    InvalidInputError
        Bad options, a file without the exact spline (TrajectoryFileError), or a tolerance
        that float32 coefficients cannot reach.
    """
    if body not in BODIES:
        raise InvalidInputError(f"body must be one of {', '.join(BODIES)}, got {body!r}")
    tol = _positive("tolerance", tolerance)
    s = _positive("timescale", timescale)
    if isinstance(memory_bytes, bool) or not isinstance(memory_bytes, (int, np.integer)) or \
            memory_bytes < BYTES_PER_PIECE:
        raise InvalidInputError(f"memory must be an integer >= {BYTES_PER_PIECE} bytes (one "
                                f"piece), got {memory_bytes!r}")
    traj, params, label = load_trajectory(source, vehicle)
    if body == "quadrotor" and params is None:
        raise InvalidInputError("body 'quadrotor' needs the vehicle (cable length, gravity)")
    ref = _Refiner(traj, body, params, tol, s)
    knots = np.unique(traj.knots)
    pieces = ref.run(knots[:-1], knots[1:])
    durations = np.array([(p["tb"] - p["ta"]) * traj.duration * s for p in pieces])
    fw_err, _ = _firmware_errors(pieces, durations)
    return CrazyswarmExport(
        body=body, timescale=s, tolerance=tol, durations=durations,
        coefficients=np.stack([p["coef"] for p in pieces]),
        exact_position=ref.exact_pos,
        exact_yaw_pieces=sum(bool(p["yaw_exact"]) for p in pieces),
        max_error=max(p["err"][0] for p in pieces),
        max_error_float32=max(p["err"][1] for p in pieces),
        max_yaw_error=max(p["yerr"][0] for p in pieces),
        max_yaw_error_float32=max(p["yerr"][1] for p in pieces), max_error_firmware=fw_err,
        memory_bytes=int(memory_bytes),
        parts=_parts(durations, int(memory_bytes) // BYTES_PER_PIECE, bool(split)),
        source=label)
