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
import json
import os
import shutil
import tempfile
from typing import Any, Iterable, Mapping

import numpy as np

from dynamics.errors import InvalidInputError, TrajectoryFileError

from .atomic import set_normal_mode
from .csv_format import (  # noqa: F401 - the format's public names, re-exported
    CSV_COLUMNS,
    EXTENSION_ORDER,
    SPEC_FIELDS,
    TrajectoryFile,
    _check_finite,
    _check_rows,
    _check_samples,
    _check_sidecar,
    _check_times,
    _csv_text,
    _group_columns,
    _header_of,
    _layout,
    sidecar_path,
    sidecar_text,
)
from .text import open_binary, read_utf8

__all__ = ["CSV_COLUMNS", "TrajectoryFile", "write_trajectory_files", "read_trajectory_files",
           "write_plan", "sidecar_path"]


def write_plan(result, csv_path: str | os.PathLike) -> tuple[str, str]:
    """Write a planning result (either method) as ``OUT.csv`` + ``OUT.json``, atomically.

    ``result`` is a :class:`planner.result.PlanResult`: its samples (exact flatness-map
    evaluations on the CSV grid) are evaluated and written chunk by chunk
    (``result.iter_samples()``), so the memory does not grow with the duration; the bytes
    are those of one evaluation of all rows. More than ``planner.result_base.MAX_SAMPLES``
    rows is refused
    (:class:`InvalidInputError`, nothing evaluated or written).
    """
    from planner.result_base import sample_grid_error

    msg = sample_grid_error(float(result.duration), result._default_dt())
    if msg:
        raise InvalidInputError(f"refusing to write {os.fspath(csv_path)}: {msg}")
    return _write_chunks(csv_path, result.iter_samples(), result.sidecar())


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
    return _write_chunks(csv_path, [samples], sidecar)


def _write_chunks(csv_path, chunks: Iterable[Mapping[str, Any]],
                  sidecar: Mapping[str, Any]) -> tuple[str, str]:
    """:func:`write_trajectory_files` for samples given as consecutive chunks of rows.

    Each chunk is validated (finite, |q| = 1, R a rotation, x_Q = x_L - l q) and appended to
    the temporary CSV; the times of all rows are checked at the end, then the pair is read
    back, validated and renamed into place. Any failure leaves no file behind.
    """
    csv_path = os.fspath(csv_path)
    json_path = sidecar_path(csv_path)
    if os.path.abspath(csv_path) == os.path.abspath(json_path):
        raise TrajectoryFileError(f"{csv_path}: the CSV path must not end in .json")
    where = f"refusing to write {csv_path}"
    duration, vehicle = _check_sidecar(sidecar, where)
    json_text = sidecar_text(sidecar)

    directory = os.path.dirname(os.path.abspath(csv_path))
    stem = os.path.basename(os.path.splitext(csv_path)[0])
    temps: list[str] = []

    def temp_file(suffix: str):
        fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=suffix, dir=directory)
        temps.append(tmp)
        return tmp, os.fdopen(fd, "w", encoding="utf-8", newline="")

    def write_csv(fh) -> None:
        header, times, offset = None, [], 0
        for chunk in chunks:
            layout = _layout(chunk)
            arrays = {k: a for k, _, a in layout}
            _check_finite(arrays, where, offset=offset)
            if header is None:
                header = _header_of(layout)
            elif _header_of(layout) != header:
                raise TrajectoryFileError(f"{where}: the samples' columns change at sample "
                                          f"{offset}")
            _check_rows(arrays, vehicle, where, offset=offset)
            fh.write(_csv_text(layout, header=offset == 0))
            times.append(arrays["t"])
            offset += arrays["t"].shape[0]
        if header is None:
            raise TrajectoryFileError(f"{where}: no samples")
        _check_times(np.concatenate(times), duration, where)

    backup = None
    json_replaced = False
    try:
        tmp_csv, fh = temp_file(".csv.tmp")
        with fh:
            write_csv(fh)
            fh.flush()
            os.fsync(fh.fileno())
        tmp_json, fh = temp_file(".json.tmp")
        with fh:
            fh.write(json_text)
            fh.flush()
            os.fsync(fh.fileno())
        _validate_pair(tmp_csv, tmp_json, csv_path)  # what we wrote reads back valid
        if os.path.exists(json_path):
            fd, backup = tempfile.mkstemp(prefix=f".{stem}.", suffix=".json.bak", dir=directory)
            temps.append(backup)
            with open(json_path, "rb") as src, os.fdopen(fd, "wb") as dst:
                dst.write(src.read())
            shutil.copymode(json_path, backup)      # a restored sidecar keeps its mode
        set_normal_mode(tmp_json)       # not mkstemp's owner-only 0600
        set_normal_mode(tmp_csv)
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
    return read_utf8(path, what, TrajectoryFileError)


def _open_csv(path: str, shown: str):
    """The CSV as a text stream, after a streaming pre-pass (the file is never held whole):
    missing/unreadable file, empty, not UTF-8 (with the byte offset) or NUL bytes."""
    import codecs

    what = "trajectory CSV"
    fh = open_binary(path, what, TrajectoryFileError)
    dec = codecs.getincrementaldecoder("utf-8-sig")()
    offset, blank, nul = 0, True, None
    with fh:
        try:
            while True:
                block = fh.read(1 << 20)
                pending = len(dec.getstate()[0])
                try:
                    text = dec.decode(block, final=not block)
                except UnicodeDecodeError as exc:
                    raise TrajectoryFileError(f"{path}: {what} is not UTF-8 text (byte "
                                              f"{offset - pending + exc.start})") from None
                if nul is None and b"\x00" in block:
                    nul = offset + block.index(b"\x00")
                offset += len(block)
                blank = blank and not text.strip()
                if not block:
                    break
        except OSError as exc:
            raise TrajectoryFileError(f"{path}: cannot read {what}: {exc.strerror}") from None
    if blank:
        raise TrajectoryFileError(f"{shown}: trajectory CSV is empty")
    if nul is not None:
        raise TrajectoryFileError(f"{shown}: trajectory CSV contains NUL bytes (first at byte "
                                  f"{nul})")
    return open(path, encoding="utf-8-sig", newline="")


def _check_header(header: list[str], path: str) -> None:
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


def _parse_row(r: list[str], i: int, header: list[str], path: str) -> list[float]:
    ncol = len(header)
    if len(r) != ncol:
        raise TrajectoryFileError(f"{path}: row {i + 2} has {len(r)} cells, the header has "
                                  f"{ncol}")
    try:
        vals = [float(c) for c in r]
    except ValueError:
        for j, c in enumerate(r):
            try:
                float(c)
            except ValueError:
                shown = c if len(c) <= 40 else c[:37] + "..."
                raise TrajectoryFileError(
                    f"{path}: row {i + 2} column {j + 1} ({header[j]!r}) is not a number: "
                    f"{shown!r}") from None
    bad = [j for j, v in enumerate(vals) if not (v - v == 0.0)]   # nan or inf
    if bad:
        j = bad[0]
        raise TrajectoryFileError(f"{path}: row {i + 2} column {j + 1} ({header[j]!r}) is "
                                  f"not finite ({r[j].strip()!r})")
    return vals


#: Rows parsed into one numpy block while streaming a CSV.
_BLOCK_ROWS = 8192


def _csv_blocks(stream, path: str):
    """``(header, blocks)``: the checked header and a generator of (rows, columns) arrays of
    consecutive data rows, parsed row by row (memory: one block)."""
    reader = csv.reader(stream)
    try:
        header = [h.strip() for h in next(reader)]
    except csv.Error as exc:
        raise TrajectoryFileError(f"{path}: malformed CSV at line {reader.line_num}: "
                                  f"{exc}") from None
    _check_header(header, path)

    def blocks():
        rows, blanks, i, any_rows = [], [], 0, False
        try:
            for r in reader:
                if not any(c.strip() for c in r):
                    blanks.append((i, r))     # trailing blank lines are tolerated
                    i += 1
                    continue
                if blanks:                    # ... but not blank lines between rows
                    _parse_row(blanks[0][1], blanks[0][0], header, path)
                rows.append(_parse_row(r, i, header, path))
                i += 1
                if len(rows) == _BLOCK_ROWS:
                    any_rows = True
                    yield np.array(rows, dtype=float)
                    rows = []
        except csv.Error as exc:
            raise TrajectoryFileError(f"{path}: malformed CSV at line {reader.line_num}: "
                                      f"{exc}") from None
        if rows:
            yield np.array(rows, dtype=float).reshape(-1, len(header))
        elif not any_rows:
            raise TrajectoryFileError(f"{path}: trajectory CSV has a header but no data rows")

    return header, blocks()


def _parse_csv(stream, path: str) -> tuple[list[str], np.ndarray]:
    """Header and data of a CSV text stream (memory: the numbers, not the text)."""
    header, blocks = _csv_blocks(stream, path)
    parts = list(blocks)
    return header, parts[0] if len(parts) == 1 else np.concatenate(parts)


def _samples_of(header: list[str], data: np.ndarray) -> dict[str, np.ndarray]:
    samples: dict[str, np.ndarray] = {}
    n = data.shape[0]
    for key, kind, idx in _group_columns(header):
        block = data[:, idx]
        samples[key] = block[:, 0].copy() if kind == "s" else (
            block.copy() if kind == "v" else block.reshape(n, 3, 3).copy())
    return samples


def _read_sidecar(json_path: str, json_shown: str):
    text = _read_text(json_path, "sidecar JSON")
    try:
        sidecar = json.loads(text, parse_constant=_reject_constant)
    except (ValueError, RecursionError) as exc:
        msg = " ".join(str(exc).split())
        raise TrajectoryFileError(f"{json_shown}: malformed sidecar JSON: {msg}") from None
    return sidecar, *_check_sidecar(sidecar, json_shown)


def _validate_pair(csv_path: str, json_path: str, label: str) -> None:
    """What :func:`_read_pair` checks, block by block (the writer's read-back: memory does
    not grow with the number of rows)."""
    with _open_csv(csv_path, label) as stream:
        header, blocks = _csv_blocks(stream, label)
        _, duration, vehicle = _read_sidecar(json_path, sidecar_path(label))
        columns = {name: j + 1 for j, name in enumerate(header)}
        times, offset = [], 0
        for data in blocks:
            s = _samples_of(header, data)
            _check_finite(s, label, columns, offset)
            _check_rows(s, vehicle, label, columns, offset)
            times.append(s["t"])
            offset += data.shape[0]
    _check_times(np.concatenate(times), duration, label, columns)


def _read_pair(csv_path: str, json_path: str, *, label: str | None = None) -> TrajectoryFile:
    shown = label or csv_path
    with _open_csv(csv_path, shown) as stream:
        header, data = _parse_csv(stream, shown)
    json_shown = sidecar_path(label) if label else json_path
    sidecar, duration, vehicle = _read_sidecar(json_path, json_shown)
    samples = _samples_of(header, data)
    del data
    _check_samples(samples, duration, vehicle, shown,
                   columns={name: j + 1 for j, name in enumerate(header)})
    for a in samples.values():
        a.setflags(write=False)
    return TrajectoryFile(samples=samples, sidecar=sidecar, path=csv_path)


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not allowed")


def read_trajectory_files(csv_path: str | os.PathLike, *,
                          check_rows: bool = False) -> TrajectoryFile:
    """Read and validate ``OUT.csv`` and its sidecar ``OUT.json``.

    With ``check_rows=True`` every row is also compared with the sidecar's exact spline
    (:func:`slung.io.row_check.check_rows`: a mismatch raises
    :class:`~slung.io.row_check.RowMismatchError`, naming row, column and difference);
    ``rows_checked`` of the result is False when the sidecar has no spline (collocation).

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
    tf = _read_pair(p, sidecar_path(p))
    if not check_rows:
        return tf
    import dataclasses

    from .row_check import check_rows as _check_rows_against_spline

    return dataclasses.replace(tf, rows_checked=_check_rows_against_spline(tf))
