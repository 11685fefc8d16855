"""Trajectory CSV + sidecar JSON I/O (``shared/spec/interfaces.md``).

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

import csv
import io
import json
import math
import os
import tempfile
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


def _check_samples(s: Mapping[str, np.ndarray], duration: float, vehicle: VehicleParams,
                   where: str, columns: Mapping[str, int] | None = None) -> None:
    """Finite values, uniform t from 0 to ``duration``, unit q, rotation R, x_Q = x_L - l q.

    ``columns`` maps a column name to its 1-based CSV column (for messages), when
    checking a file.
    """
    def col(name: str) -> str:
        return f"column {name!r}" + (f" (column {columns[name]})" if columns else "")

    def row(i: int) -> str:
        return f"row {i + 2}" if columns else f"sample {i}"  # header is row 1

    for key, kind in SPEC_FIELDS:
        a = s[key]
        bad = ~np.isfinite(a)
        if bad.any():
            idx = np.argwhere(bad)[0]
            name = _columns_of(key, kind)[0 if kind == "s" else (
                int(idx[1]) if kind == "v" else 3 * int(idx[1]) + int(idx[2]))]
            raise TrajectoryFileError(f"{where}: {row(int(idx[0]))} {col(name)} is not finite "
                                      f"({float(a[tuple(idx)])!r})")
    t = s["t"]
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
        raise TrajectoryFileError(f"{where}: time step is not uniform at {row(i)} "
                                  f"(step {float(dt[i - 1])!r}, mean step {step!r})")
    if abs(float(t[-1]) - duration) > TIME_ABS_TOL * scale + TIME_REL_TOL * step:
        raise TrajectoryFileError(f"{where}: last t = {float(t[-1])!r} does not match the sidecar "
                                  f"duration {duration!r}")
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


def _csv_text(layout: list[tuple[str, str, np.ndarray]]) -> str:
    header = [c for key, kind, _ in layout for c in _columns_of(key, kind)]
    n = layout[0][2].shape[0]
    block = np.concatenate([a.reshape(n, -1) for _, _, a in layout], axis=1)
    buf = io.StringIO()
    buf.write(",".join(header) + "\n")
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


def write_trajectory_files(csv_path: str | os.PathLike, samples: Mapping[str, Any],
                           sidecar: Mapping[str, Any]) -> tuple[str, str]:
    """Write ``OUT.csv`` and ``OUT.json`` atomically.

    Parameters
    ----------
    csv_path : path
        Target CSV; the sidecar goes to the same stem with ``.json``.
    samples : dict of array_like
        ``'t'`` (N,), ``'xL' 'vL' 'aL' 'xQ' 'vQ' 'q' 'omega' 'Omega' 'M'`` (N,3),
        ``'R'`` (N,3,3), ``'f' 'tension' 'psi'`` (N,); extra keys become trailing
        columns (:data:`EXTENSION_ORDER` first, then sorted by name).
    sidecar : dict
        Vehicle, limits, duration, solver (see the spec); numpy scalars/arrays allowed.

    Returns
    -------
    (csv_path, json_path) : tuple of str

    Raises
    ------
    TrajectoryFileError
        The samples/sidecar are inconsistent (see :func:`read_trajectory_files`);
        nothing is written.
    OSError
        The directory is not writable; nothing is changed.
    """
    csv_path = os.fspath(csv_path)
    json_path = sidecar_path(csv_path)
    if os.path.abspath(csv_path) == os.path.abspath(json_path):
        raise TrajectoryFileError(f"{csv_path}: the CSV path must not end in .json")
    where = f"refusing to write {csv_path}"
    duration, vehicle = _check_sidecar(sidecar, where)
    layout = _layout(samples)
    _check_samples({k: a for k, _, a in layout}, duration, vehicle, where)
    csv_text = _csv_text(layout)
    json_text = sidecar_text(sidecar)

    directory = os.path.dirname(os.path.abspath(csv_path))
    stem = os.path.basename(os.path.splitext(csv_path)[0])
    temps: list[str] = []

    def temp_file(suffix: str, text: str) -> str:
        fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=suffix, dir=directory)
        temps.append(tmp)
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        return tmp

    backup = None
    json_replaced = False
    try:
        tmp_csv = temp_file(".csv.tmp", csv_text)
        tmp_json = temp_file(".json.tmp", json_text)
        _read_pair(tmp_csv, tmp_json, label=csv_path)  # what we wrote reads back valid
        if os.path.exists(json_path):
            fd, backup = tempfile.mkstemp(prefix=f".{stem}.", suffix=".json.bak", dir=directory)
            temps.append(backup)
            with open(json_path, "rb") as src, os.fdopen(fd, "wb") as dst:
                dst.write(src.read())
        os.replace(tmp_json, json_path)
        json_replaced = True
        os.replace(tmp_csv, csv_path)
    except BaseException:
        if json_replaced:  # put the earlier sidecar back (or remove the new lone one)
            try:
                if backup is not None:
                    os.replace(backup, json_path)
                else:
                    os.unlink(json_path)
            except OSError:  # pragma: no cover - best effort on a failing disk
                pass
        raise
    finally:
        for tmp in temps:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
            except OSError:  # pragma: no cover
                pass
    return csv_path, json_path


# ---------------------------------------------------------------------------
# reading
# ---------------------------------------------------------------------------

def _read_text(path: str, what: str) -> str:
    try:
        with open(path, "rb") as fh:
            raw = fh.read()
    except FileNotFoundError:
        raise TrajectoryFileError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise TrajectoryFileError(f"{path}: is a directory, not a {what}") from None
    except OSError as exc:
        raise TrajectoryFileError(f"{path}: cannot read {what}: {exc.strerror}") from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise TrajectoryFileError(f"{path}: {what} is not UTF-8 text (byte {exc.start})") from None


def _parse_csv(text: str, path: str) -> tuple[list[str], np.ndarray]:
    if not text.strip():
        raise TrajectoryFileError(f"{path}: trajectory CSV is empty")
    if "\x00" in text:
        raise TrajectoryFileError(f"{path}: trajectory CSV contains NUL bytes")
    try:
        rows = list(csv.reader(io.StringIO(text, newline="")))
    except csv.Error as exc:
        raise TrajectoryFileError(f"{path}: malformed CSV: {exc}") from None
    header = [h.strip() for h in rows[0]]
    for i, expected in enumerate(CSV_COLUMNS):
        got = header[i] if i < len(header) else None
        if got == expected:
            continue
        if expected in header:
            raise TrajectoryFileError(
                f"{path}: column {expected!r} must be column {i + 1} of the header, found it at "
                f"column {header.index(expected) + 1} (spec order: {','.join(CSV_COLUMNS)})")
        raise TrajectoryFileError(
            f"{path}: missing column {expected!r} (expected as column {i + 1} of the header"
            f"{', found ' + repr(got) if got is not None else ''})")
    seen = set()
    for j, name in enumerate(header):
        if not name:
            raise TrajectoryFileError(f"{path}: header column {j + 1} is empty")
        if name in seen:
            raise TrajectoryFileError(f"{path}: header repeats column {name!r} "
                                      f"(column {j + 1})")
        seen.add(name)
    data_rows = rows[1:]
    while data_rows and not any(c.strip() for c in data_rows[-1]):
        data_rows.pop()  # tolerate trailing blank lines
    if not data_rows:
        raise TrajectoryFileError(f"{path}: trajectory CSV has a header but no data rows")
    ncol = len(header)
    out = np.empty((len(data_rows), ncol))
    for i, r in enumerate(data_rows):
        if len(r) != ncol:
            raise TrajectoryFileError(f"{path}: row {i + 2} has {len(r)} cells, the header has "
                                      f"{ncol}")
        try:
            out[i] = [float(c) for c in r]
        except ValueError:
            for j, c in enumerate(r):
                try:
                    float(c)
                except ValueError:
                    shown = c if len(c) <= 40 else c[:37] + "..."
                    raise TrajectoryFileError(
                        f"{path}: row {i + 2} column {j + 1} ({header[j]!r}) is not a number: "
                        f"{shown!r}") from None
        if not np.all(np.isfinite(out[i])):
            j = int(np.argmax(~np.isfinite(out[i])))
            raise TrajectoryFileError(f"{path}: row {i + 2} column {j + 1} ({header[j]!r}) is "
                                      f"not finite ({r[j].strip()!r})")
    return header, out


def _read_pair(csv_path: str, json_path: str, *, label: str | None = None) -> TrajectoryFile:
    shown = label or csv_path
    header, data = _parse_csv(_read_text(csv_path, "trajectory CSV"), shown)
    json_shown = sidecar_path(label) if label else json_path
    text = _read_text(json_path, "sidecar JSON")
    try:
        sidecar = json.loads(text, parse_constant=_reject_constant)
    except (ValueError, RecursionError) as exc:
        msg = " ".join(str(exc).split())
        raise TrajectoryFileError(f"{json_shown}: malformed sidecar JSON: {msg}") from None
    duration, vehicle = _check_sidecar(sidecar, json_shown)
    samples: dict[str, np.ndarray] = {}
    n = data.shape[0]
    for key, kind, idx in _group_columns(header):
        block = data[:, idx]
        samples[key] = block[:, 0].copy() if kind == "s" else (
            block.copy() if kind == "v" else block.reshape(n, 3, 3).copy())
    _check_samples(samples, duration, vehicle, shown,
                   columns={name: j + 1 for j, name in enumerate(header)})
    for a in samples.values():
        a.setflags(write=False)
    return TrajectoryFile(samples=samples, sidecar=sidecar, path=csv_path)


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not allowed")


def read_trajectory_files(csv_path: str | os.PathLike) -> TrajectoryFile:
    """Read and validate ``OUT.csv`` and its sidecar ``OUT.json``.

    Raises
    ------
    TrajectoryFileError
        One line for: a missing/empty/non-UTF-8 file; spec columns missing or out
        of order (the first offending column and its expected position); a
        non-numeric cell (row, column); NaN/inf; fewer than 2 rows; ``t`` not
        starting at 0, not increasing or not uniform; |q| != 1; R not a rotation;
        ``xQ != xL - l q``; a missing or malformed sidecar, missing sidecar keys,
        or a sidecar duration that differs from the last ``t``.
    """
    p = os.fspath(csv_path)
    return _read_pair(p, sidecar_path(p))
