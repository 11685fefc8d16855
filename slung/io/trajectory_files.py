"""Trajectory CSV + sidecar JSON files: written atomically, read and validated.

:func:`write_trajectory_files` writes both atomically: to temporary files in
the target directory first, read back and validated, then renamed into place;
on any failure (including ``KeyboardInterrupt``) neither target file changes and
no temporary file is left behind.  Floats are written with ``repr`` (the
shortest string that reads back to the identical double), so a write/read round
trip is exact and repeated writes are byte-identical.

:func:`read_trajectory_files` reads and validates a pair; every problem is a
one-line :class:`~dynamics.errors.TrajectoryFileError`. The format itself (columns,
checks) is :mod:`slung.io.csv_format`.
"""

from __future__ import annotations

import csv
import io
import json
import os
import tempfile
from typing import Any, Mapping

import numpy as np

from dynamics.errors import TrajectoryFileError

from .csv_format import (  # noqa: F401 - the format's public names, re-exported
    CSV_COLUMNS,
    EXTENSION_ORDER,
    SPEC_FIELDS,
    TrajectoryFile,
    _check_samples,
    _check_sidecar,
    _csv_text,
    _group_columns,
    _layout,
    sidecar_path,
    sidecar_text,
)

__all__ = ["CSV_COLUMNS", "TrajectoryFile", "write_trajectory_files", "read_trajectory_files",
           "write_plan", "sidecar_path"]


def write_plan(result, csv_path: str | os.PathLike) -> tuple[str, str]:
    """Write a planning result (either method) as ``OUT.csv`` + ``OUT.json``, atomically.

    ``result`` is a :class:`planner.result.PlanResult`: its ``samples()`` (exact
    flatness-map evaluations on the CSV grid) and ``sidecar()``.
    """
    return write_trajectory_files(csv_path, result.samples(), result.sidecar())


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
