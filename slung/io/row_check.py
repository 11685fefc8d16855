"""Check a trajectory CSV's rows against the sidecar's exact spline (issue 14).

``slung verify`` flies the sidecar's ``"trajectory"`` (the exact spline), not the CSV rows,
so a CSV edited after planning would still verify. :func:`check_rows` rebuilds the spline
(:meth:`planner.trajectory.FlatTrajectory.from_dict`), evaluates the flatness map
(:meth:`dynamics.flatness.FlatnessMap.at`, the sidecar's vehicle: rotor columns included when
it has a rotor model) at the CSV's own times, chunk by chunk, and compares every column the
map produces (the spec columns, the rotor columns and the map's other extension columns;
columns of other tools are not checked).

Tolerance: :data:`REL_TOL` = 1e-9 of each field's scale (the largest magnitude of the
expected values of that field over the file: of the vector for ``vL_x, vL_y, vL_z``, of R
for ``R_11 .. R_33``, of the column itself for scalars), at least :data:`ABS_TOL`. Why:
``slung plan`` writes every float with ``repr``, which reads back to the identical double, and
evaluating the same spline again gives the same floats (measured: differences exactly 0), or
~1e-15 relative on another numpy/BLAS build (summation order); a writer with the spec's
minimum of 10 significant digits errs by <= 5e-10 relative. 1e-9 admits all of these and
catches any edit larger than a billionth of the field's range (an edited vL_y cell off by
1 m/s is 1e9 times over the tolerance of a 1 m/s trajectory).
"""

from __future__ import annotations

import numpy as np

from dynamics.errors import TrajectoryFileError

__all__ = ["RowMismatchError", "check_rows", "REL_TOL", "ABS_TOL"]

#: Tolerance relative to each field's scale (see the module docstring).
REL_TOL = 1e-9
#: Absolute floor (SI units) for fields that are identically zero (e.g. a constant yaw of 0).
ABS_TOL = 1e-12


class RowMismatchError(TrajectoryFileError):
    """A CSV row differs from the sidecar's exact spline (the CSV was changed)."""


def _columns(key: str, a: np.ndarray) -> list[str]:
    if a.ndim == 1:
        return [key]
    if a.ndim == 2:
        return [f"{key}_{c}" for c in "xyz"]
    return [f"{key}_{i}{j}" for i in (1, 2, 3) for j in (1, 2, 3)]


def check_rows(tf, path: str | None = None) -> bool:
    """Compare every row of the trajectory file ``tf`` with the sidecar's spline.

    Parameters
    ----------
    tf : slung.io.trajectory_files.TrajectoryFile
    path : str, optional
        The name used in messages (default ``tf.path``).

    Returns
    -------
    bool
        True when checked, False when the sidecar has no exact spline (a collocation plan or
        another tool's file: nothing to compare with).

    Raises
    ------
    RowMismatchError
        One line naming the row (as numbered in the file: the header is row 1), the column,
        both values, the difference and the tolerance; the largest relative mismatch is
        reported.
    TrajectoryFileError
        A malformed ``trajectory`` entry.
    """
    from dynamics.flatness import FlatnessMap, chunk_slices
    from planner.trajectory import FlatTrajectory

    path = str(tf.path if path is None else path)
    entry = tf.sidecar.get("trajectory") if isinstance(tf.sidecar, dict) else None
    if entry is None:
        return False
    try:
        traj = FlatTrajectory.from_dict(entry)
    except TrajectoryFileError as exc:
        raise TrajectoryFileError(f"{path}: sidecar {exc}") from None
    fmap = FlatnessMap(tf.vehicle)
    s = tf.samples
    t = np.asarray(s["t"])
    header = [c for k, a in s.items() for c in _columns(k, np.asarray(a))]
    scale: dict = {}
    worst: dict = {}    # key -> (max |diff|, row index, flat component index)
    for sl in chunk_slices(t.size):
        exp = fmap.at(traj, t[sl])
        for key, a in s.items():
            if key == "t" or key not in exp:
                continue
            e = np.asarray(exp[key]).reshape(sl.stop - sl.start, -1)
            got = np.asarray(a[sl])
            if got.size != e.size:      # a column group of another shape: not the map's
                continue
            got = got.reshape(e.shape)
            scale[key] = max(scale.get(key, 0.0), float(np.max(np.abs(e))))
            d = np.abs(got - e)
            i = int(np.argmax(d))
            r, c = divmod(i, e.shape[1])
            if key not in worst or d.flat[i] > worst[key][0]:
                worst[key] = (float(d.flat[i]), sl.start + r, c, float(e[r, c]))
    bad = None
    for key, (diff, row, comp, expected) in worst.items():
        tol = max(REL_TOL * scale[key], ABS_TOL)
        if diff > tol and (bad is None or diff / tol > bad[0]):
            bad = (diff / tol, key, row, comp, expected, diff, tol)
    if bad is None:
        return True
    _, key, row, comp, expected, diff, tol = bad
    name = _columns(key, np.asarray(s[key]))[comp]
    got = float(np.asarray(s[key]).reshape(t.size, -1)[row, comp])
    raise RowMismatchError(
        f"{path}: row {row + 2} column {name!r} (column {header.index(name) + 1}) is {got!r} "
        f"but the sidecar's exact trajectory gives {expected!r} at t = {float(t[row])!r} s "
        f"(difference {diff:.3g} > tolerance {tol:.3g} = {REL_TOL:g} x max |{key}| = "
        f"{scale[key]:.3g}); the CSV was changed after planning or belongs to another plan")
