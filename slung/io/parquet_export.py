"""Trajectory CSV + sidecar as one Apache Parquet file (``slung export --format parquet``).

The table has exactly the CSV's columns, in the CSV's order, as float64. The sidecar JSON is
stored in the file's key-value metadata twice:

- ``PANDAS_ATTRS``: ``json.dumps({"sidecar": sidecar})`` -- the key pandas (>= 2.1, pyarrow
  engine) writes for ``DataFrame.attrs`` and reads back into it, so
  ``pandas.read_parquet(path).attrs["sidecar"]`` is the sidecar dict;
- ``slung.sidecar``: the sidecar JSON text as ``slung plan`` writes it, for other readers
  (``pyarrow.parquet.read_schema(path).metadata[b"slung.sidecar"]``).

Only ``pyarrow`` is needed to write (imported when called; a one-line
:class:`~dynamics.errors.MissingDependencyError` when missing).
"""

from __future__ import annotations

import json

import numpy as np

from dynamics.errors import import_optional

from .atomic import write_atomically
from .csv_format import _columns_of, _kind_of, sidecar_text

__all__ = ["write_parquet", "csv_columns", "SIDECAR_KEY", "PANDAS_ATTRS_KEY"]

#: Metadata key of the sidecar JSON text.
SIDECAR_KEY = b"slung.sidecar"
#: Metadata key pandas reads into ``DataFrame.attrs``.
PANDAS_ATTRS_KEY = b"PANDAS_ATTRS"


def csv_columns(samples) -> list[tuple[str, np.ndarray]]:
    """``(column name, values)`` in the CSV's column order (the order of ``samples``)."""
    n = np.asarray(samples["t"]).shape[0]
    out = []
    for key, value in samples.items():
        a = np.asarray(value, dtype=float)
        kind = _kind_of(key, a, n)
        out += list(zip(_columns_of(key, kind), a.reshape(n, -1).T))
    return out


def write_parquet(trajectory_file, path) -> str:
    """Write a :class:`~slung.io.csv_format.TrajectoryFile` as Parquet to ``path``, atomically.

    Returns ``path``.
    """
    pa = import_optional("pyarrow", "pyarrow", "--format parquet")
    pq = import_optional("pyarrow.parquet", "pyarrow", "--format parquet")
    cols = csv_columns(trajectory_file.samples)
    sidecar = trajectory_file.sidecar
    table = pa.table({name: pa.array(np.ascontiguousarray(v), type=pa.float64())
                      for name, v in cols})
    table = table.replace_schema_metadata({
        PANDAS_ATTRS_KEY: json.dumps({"sidecar": sidecar}, allow_nan=False).encode("utf-8"),
        SIDECAR_KEY: sidecar_text(sidecar).encode("utf-8"),
    })
    return write_atomically(path, lambda tmp: pq.write_table(table, tmp))
