"""The trajectory CSV + sidecar JSON format (``shared/spec/interfaces.md``): columns, checks.

A planned trajectory is stored as a pair of files with the same stem:
``OUT.csv`` (one header row, one row per sample, the columns :data:`CSV_COLUMNS`
in that order, then optional extension columns) and ``OUT.json`` (vehicle,
limits, duration, solver report).

:func:`write_trajectory_files` writes both atomically: to temporary files in
the target directory first, read back and validated, then renamed into place;
on any failure (including ``KeyboardInterrupt``) neither target file changes and
no temporary file is left behind.  Floats are written with ``repr`` (the
shortest string that reads back to the identical double), so a write/read round
trip is exact and repeated writes are byte-identical.

:func:`read_trajectory_files` reads and validates a pair; every problem is a
one-line :class:`~dynamics.errors.TrajectoryFileError`.
"""

from __future__ import annotations

import io
import json
import math
import os
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from dynamics.errors import InvalidInputError, TrajectoryFileError
from dynamics.params import VehicleParams

_AX = ("x", "y", "z")
_RIJ = tuple(f"{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3))

#: Sample fields of the spec, in column order: (key, kind) with kind
#: "s" scalar (N,), "v" vector (N,3) -> key_x,key_y,key_z, "m" matrix (N,3,3) -> key_11..key_33.
SPEC_FIELDS: tuple[tuple[str, str], ...] = (
    ("t", "s"), ("xL", "v"), ("vL", "v"), ("aL", "v"), ("xQ", "v"), ("vQ", "v"),
    ("q", "v"), ("omega", "v"), ("R", "m"), ("Omega", "v"), ("f", "s"), ("M", "v"),
    ("tension", "s"), ("psi", "s"),
)

#: Known extension fields, written (when present in ``samples``) in this order
#: after the spec columns; any other extra field follows, sorted by name.
#: jL/sL/cL/pL: 3rd..6th derivatives of x_L; aQ, dq, ddq, domega, dOmega as in the
#: flatness map (dynamics/flatness.py); df/ddf thrust derivatives.
EXTENSION_ORDER: tuple[str, ...] = (
    "jL", "sL", "cL", "pL", "aQ", "dq", "ddq", "domega", "dOmega", "df", "ddf", "dpsi", "ddpsi",
)


def _columns_of(key: str, kind: str) -> list[str]:
    if kind == "s":
        return [key]
    if kind == "v":
        return [f"{key}_{a}" for a in _AX]
    return [f"{key}_{ij}" for ij in _RIJ]


#: The spec columns, exactly in the spec's order.
CSV_COLUMNS: tuple[str, ...] = tuple(c for k, kind in SPEC_FIELDS for c in _columns_of(k, kind))

#: Keys a sidecar JSON must have (nested: "vehicle.quad_mass").
SIDECAR_REQUIRED: tuple[str, ...] = (
    "vehicle", "vehicle.quad_mass", "vehicle.load_mass", "vehicle.cable_length",
    "vehicle.inertia", "vehicle.gravity", "limits", "limits.thrust_min", "limits.thrust_max",
    "limits.tension_min", "duration", "solver", "solver.status", "solver.success",
)

# Tolerances of the consistency checks.  A file written by this module is exact
# (repr floats) and passes with ~1e-12 margins; the spec allows writers with 10
# significant digits, i.e. a relative rounding error of 5e-10 per entry, so:
UNIT_TOL = 1e-6        # | |q| - 1 |, max |R^T R - I|, |det R - 1|: >> 1e-9 from 10 digits
CABLE_TOL = 1e-6       # |x_Q - (x_L - l q)| / max(1, l) in m
TIME_REL_TOL = 1e-6    # step uniformity, relative to the step
TIME_ABS_TOL = 1e-9    # per unit of max(1, duration): 10-digit rounding of t is <= 5e-10 t


@dataclass(frozen=True)
class TrajectoryFile:
    """A validated trajectory read from ``OUT.csv`` + ``OUT.json``.

    Attributes
    ----------
    samples : dict of ndarray
        ``'t'`` (N,), ``'xL' 'vL' 'aL' 'xQ' 'vQ' 'q' 'omega' 'Omega' 'M'`` (N,3),
        ``'R'`` (N,3,3), ``'f' 'tension' 'psi'`` (N,), plus any extension columns
        (``name_x,name_y,name_z`` -> (N,3); ``name_11..name_33`` -> (N,3,3); else (N,)).
    sidecar : dict
        The parsed JSON.
    path : str
        The CSV path.
    """

    samples: dict
    sidecar: dict
    path: str
    #: rows compared with the sidecar's exact spline (``read_trajectory_files(check_rows=
    #: True)``): True passed, False no spline to compare with, None not asked
    rows_checked: bool | None = None

    @property
    def duration(self) -> float:
        """Trajectory duration in s (the sidecar's, equal to the last ``t``)."""
        return float(self.sidecar["duration"])

    @property
    def t(self) -> np.ndarray:
        """Sample times in s, (N,)."""
        return self.samples["t"]

    @property
    def vehicle(self) -> VehicleParams:
        """The sidecar's vehicle as :class:`~dynamics.params.VehicleParams`."""
        return VehicleParams.from_mapping(self.sidecar["vehicle"])

    @property
    def json_path(self) -> str:
        """Path of the sidecar JSON."""
        return sidecar_path(self.path)


def sidecar_path(csv_path: str | os.PathLike) -> str:
    """``OUT.json`` next to ``OUT.csv`` (same stem)."""
    root, _ = os.path.splitext(os.fspath(csv_path))
    return root + ".json"


# ---------------------------------------------------------------------------
# layout helpers
# ---------------------------------------------------------------------------

def _kind_of(key: str, arr: np.ndarray, n: int) -> str:
    if arr.shape == (n,):
        return "s"
    if arr.shape == (n, 3):
        return "v"
    if arr.shape == (n, 3, 3):
        return "m"
    raise TrajectoryFileError(
        f"samples[{key!r}] must have shape ({n},), ({n}, 3) or ({n}, 3, 3), got {arr.shape}")


def _layout(samples: Mapping[str, Any]) -> list[tuple[str, str, np.ndarray]]:
    """(key, kind, array) in column order: spec fields, known extensions, others sorted."""
    missing = [k for k, _ in SPEC_FIELDS if k not in samples]
    if missing:
        raise TrajectoryFileError(f"samples is missing {missing[0]!r} (required: "
                                  f"{', '.join(k for k, _ in SPEC_FIELDS)})")
    arrays: dict[str, np.ndarray] = {}
    for key, value in samples.items():
        if not isinstance(key, str) or not key or any(c in key for c in ",\"\r\n "):
            raise TrajectoryFileError(f"samples key {key!r} is not a valid column name")
        try:
            arrays[key] = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise TrajectoryFileError(f"samples[{key!r}] is not numeric") from None
    t = arrays["t"]
    if t.ndim != 1:
        raise TrajectoryFileError(f"samples['t'] must be 1-D, got shape {t.shape}")
    n = t.shape[0]
    out = []
    for key, kind in SPEC_FIELDS:
        want_shape = {"s": (n,), "v": (n, 3), "m": (n, 3, 3)}[kind]
        if arrays[key].shape != want_shape:
            want = {"s": f"({n},)", "v": f"({n}, 3)", "m": f"({n}, 3, 3)"}[kind]
            raise TrajectoryFileError(
                f"samples[{key!r}] must have shape {want}, got {arrays[key].shape}")
        out.append((key, kind, arrays[key]))
    spec_keys = {k for k, _ in SPEC_FIELDS}
    extras = [k for k in EXTENSION_ORDER if k in arrays]
    extras += sorted(k for k in arrays if k not in spec_keys and k not in EXTENSION_ORDER)
    for key in extras:
        out.append((key, _kind_of(key, arrays[key], n), arrays[key]))
    names = [c for key, kind, _ in out for c in _columns_of(key, kind)]
    if len(set(names)) != len(names):
        dup = next(c for c in names if names.count(c) > 1)
        raise TrajectoryFileError(f"samples produce the column {dup!r} twice")
    return out


def _group_columns(header: list[str]) -> list[tuple[str, str, list[int]]]:
    """Group extension columns back into fields: (key, kind, column indices)."""
    groups = []
    i = 0
    while i < len(header):
        name = header[i]
        stem = name.rsplit("_", 1)[0] if "_" in name else None
        if stem and header[i:i + 9] == [f"{stem}_{ij}" for ij in _RIJ]:
            groups.append((stem, "m", list(range(i, i + 9))))
            i += 9
        elif stem and header[i:i + 3] == [f"{stem}_{a}" for a in _AX]:
            groups.append((stem, "v", list(range(i, i + 3))))
            i += 3
        else:
            groups.append((name, "s", [i]))
            i += 1
    return groups


# ---------------------------------------------------------------------------
# validation shared by writer and reader
# ---------------------------------------------------------------------------

def _get(d: Mapping[str, Any], dotted: str) -> Any:
    cur: Any = d
    for part in dotted.split("."):
        if not isinstance(cur, Mapping) or part not in cur:
            raise KeyError(dotted)
        cur = cur[part]
    return cur


def _check_sidecar(sidecar: Any, where: str) -> tuple[float, VehicleParams]:
    if not isinstance(sidecar, Mapping):
        raise TrajectoryFileError(f"{where}: sidecar must be a JSON object, "
                                  f"got {type(sidecar).__name__}")
    for key in SIDECAR_REQUIRED:
        try:
            _get(sidecar, key)
        except KeyError:
            raise TrajectoryFileError(f"{where}: sidecar is missing the key {key!r}") from None
    for key in ("vehicle", "limits", "solver"):
        if not isinstance(sidecar[key], Mapping):
            raise TrajectoryFileError(f"{where}: sidecar {key!r} must be an object, "
                                      f"got {sidecar[key]!r}")
    duration = sidecar["duration"]
    if (isinstance(duration, bool) or not isinstance(duration, (int, float, np.number))
            or not math.isfinite(float(duration)) or float(duration) <= 0.0):
        raise TrajectoryFileError(f"{where}: sidecar duration must be a positive number, "
                                  f"got {duration!r}")
    try:
        vehicle = VehicleParams.from_mapping(sidecar["vehicle"])
    except InvalidInputError as exc:
        raise TrajectoryFileError(f"{where}: sidecar {exc}") from None
    for key in ("thrust_min", "thrust_max", "tension_min"):
        v = sidecar["limits"][key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise TrajectoryFileError(f"{where}: sidecar limits.{key} must be a finite number, "
                                      f"got {v!r}")
    if not isinstance(sidecar["solver"]["success"], bool):
        raise TrajectoryFileError(f"{where}: sidecar solver.success must be true or false, "
                                  f"got {sidecar['solver']['success']!r}")
    return float(duration), vehicle


def _namers(columns: Mapping[str, int] | None, offset: int = 0):
    def col(name: str) -> str:
        return f"column {name!r}" + (f" (column {columns[name]})" if columns else "")

    def row(i: int) -> str:
        i += offset
        return f"row {i + 2}" if columns else f"sample {i}"  # header is row 1

    return col, row


def _check_samples(s: Mapping[str, np.ndarray], duration: float, vehicle: VehicleParams,
                   where: str, columns: Mapping[str, int] | None = None) -> None:
    """Finite values, uniform t from 0 to ``duration``, unit q, rotation R, x_Q = x_L - l q.

    ``columns`` maps a column name to its 1-based CSV column (for messages), when
    checking a file.
    """
    _check_finite(s, where, columns)
    _check_times(s["t"], duration, where, columns)
    _check_rows(s, vehicle, where, columns)


def _check_finite(s: Mapping[str, np.ndarray], where: str,
                  columns: Mapping[str, int] | None = None, offset: int = 0) -> None:
    """Every spec column finite (``offset``: index of the first sample, for messages)."""
    col, row = _namers(columns, offset)
    for key, kind in SPEC_FIELDS:
        a = s[key]
        bad = ~np.isfinite(a)
        if bad.any():
            idx = np.argwhere(bad)[0]
            name = _columns_of(key, kind)[0 if kind == "s" else (
                int(idx[1]) if kind == "v" else 3 * int(idx[1]) + int(idx[2]))]
            raise TrajectoryFileError(f"{where}: {row(int(idx[0]))} {col(name)} is not finite "
                                      f"({float(a[tuple(idx)])!r})")


def _check_times(t: np.ndarray, duration: float, where: str,
                 columns: Mapping[str, int] | None = None) -> None:
    """``t`` (all rows) uniform from 0 to ``duration``."""
    _, row = _namers(columns)
    n = t.shape[0]
    if n < 2:
        raise TrajectoryFileError(f"{where}: needs at least 2 samples, got {n}")
    scale = max(1.0, abs(float(t[-1])), duration)
    if abs(t[0]) > TIME_ABS_TOL * scale:
        raise TrajectoryFileError(f"{where}: t must start at 0, got {float(t[0])!r}")
    dt = np.diff(t)
    if np.any(dt <= 0.0):
        i = int(np.argmax(dt <= 0.0)) + 1
        raise TrajectoryFileError(f"{where}: t is not increasing at {row(i)} "
                                  f"(t = {float(t[i])!r} after {float(t[i - 1])!r})")
    step = float(t[-1] - t[0]) / (n - 1)
    dev = np.abs(dt - step)
    tol = TIME_REL_TOL * step + TIME_ABS_TOL * scale
    if np.any(dev > tol):
        i = int(np.argmax(dev)) + 1
        raise TrajectoryFileError(f"{where}: time step is not uniform at {row(i)} (column 't': "
                                  f"step {float(dt[i - 1])!r}, mean step {step!r})")
    if abs(float(t[-1]) - duration) > TIME_ABS_TOL * scale + TIME_REL_TOL * step:
        raise TrajectoryFileError(f"{where}: last t = {float(t[-1])!r} does not match the sidecar "
                                  f"duration {duration!r}")


def _check_rows(s: Mapping[str, np.ndarray], vehicle: VehicleParams, where: str,
                columns: Mapping[str, int] | None = None, offset: int = 0) -> None:
    """Row by row: unit q, rotation R, x_Q = x_L - l q (``offset`` as :func:`_check_finite`)."""
    _, row = _namers(columns, offset)
    qn = np.linalg.norm(s["q"], axis=1)
    bad = np.abs(qn - 1.0) > UNIT_TOL
    if bad.any():
        i = int(np.argmax(bad))
        raise TrajectoryFileError(f"{where}: {row(i)}: |q| = {float(qn[i])!r} is not 1 "
                                  f"(tolerance {UNIT_TOL:g})")
    R = s["R"]
    orth = np.max(np.abs(np.einsum("nki,nkj->nij", R, R) - np.eye(3)), axis=(1, 2))
    det = np.linalg.det(R)
    bad = (orth > UNIT_TOL) | (np.abs(det - 1.0) > UNIT_TOL)
    if bad.any():
        i = int(np.argmax(bad))
        raise TrajectoryFileError(
            f"{where}: {row(i)}: R is not a rotation (max |R^T R - I| = {orth[i]:.3g}, "
            f"det R = {det[i]:.6g}; tolerance {UNIT_TOL:g})")
    l = vehicle.cable_length
    err = np.linalg.norm(s["xQ"] - (s["xL"] - l * s["q"]), axis=1)
    bad = err > CABLE_TOL * max(1.0, l)
    if bad.any():
        i = int(np.argmax(bad))
        raise TrajectoryFileError(
            f"{where}: {row(i)}: xQ is not xL - l q (off by {err[i]:.3g} m with l = {l:g} m "
            "from the sidecar)")


# ---------------------------------------------------------------------------
# writing
# ---------------------------------------------------------------------------

def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"sidecar value of type {type(obj).__name__} is not JSON serialisable")


def _header_of(layout: list[tuple[str, str, np.ndarray]]) -> list[str]:
    return [c for key, kind, _ in layout for c in _columns_of(key, kind)]


def _csv_text(layout: list[tuple[str, str, np.ndarray]], header: bool = True) -> str:
    """The CSV text of ``layout``'s rows (with the header line unless ``header=False``:
    the chunks after the first of a streamed file)."""
    n = layout[0][2].shape[0]
    block = np.concatenate([a.reshape(n, -1) for _, _, a in layout], axis=1)
    buf = io.StringIO()
    if header:
        buf.write(",".join(_header_of(layout)) + "\n")
    rep = float.__repr__
    for r in block.tolist():
        buf.write(",".join(map(rep, r)))
        buf.write("\n")
    return buf.getvalue()


def sidecar_text(sidecar: Mapping[str, Any]) -> str:
    """The sidecar JSON text as written (2-space indent, keys in insertion order)."""
    try:
        return json.dumps(sidecar, indent=2, allow_nan=False, default=_json_default) + "\n"
    except (TypeError, ValueError) as exc:
        raise TrajectoryFileError(f"sidecar cannot be written as JSON: {exc}") from None
