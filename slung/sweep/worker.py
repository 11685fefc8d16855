"""What runs on a Dask worker: fly a batch of flights of one plan.

The plan travels as a :func:`plan_payload` (the bytes of ``PLAN.csv`` and its sidecar, with
their SHA-256), scattered once to every worker; each worker process parses it once
(:func:`load_plan`, cached per process by the digest) and then only flies. A flight is
:func:`slung.verify.verify` with exactly the arguments of ``slung verify PLAN.csv ...``
(:func:`slung.verify.load_flight_file`), without the controller monitor (which does not
change the verdict or the load error) and with the reference evaluations memoised (every
flight of a plan evaluates the same reference at the same step times).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import tempfile
import time
from collections import OrderedDict
from typing import Any

import numpy as np

__all__ = ["plan_payload", "load_plan", "run_batch", "MemoReference", "clear_cache"]

#: digest -> keyword arguments of :func:`slung.verify.verify` (per worker process).
#: A sweep flies the same law thousands of times: it is compiled with gcc -O1 (the default of
#: dynamics.simulate.fused._opt_flag; measured on the aggressive example with rotor
#: allocation: 156x real time at 1 kHz against 95x with -O0).
os.environ.setdefault("SLUNG_JIT_OPT", "-O1")

_PLANS: "OrderedDict[str, dict]" = OrderedDict()
_PLANS_SIZE = 4


def plan_payload(csv_path: str) -> dict:
    """The bytes of ``csv_path`` and its sidecar, with their SHA-256 (the cache key)."""
    from slung.io.trajectory_files import sidecar_path

    with open(csv_path, "rb") as fh:
        csv = fh.read()
    with open(sidecar_path(csv_path), "rb") as fh:
        side = fh.read()
    h = hashlib.sha256()
    for part in (csv, b"\0", side):
        h.update(part)
    return {"digest": h.hexdigest(), "name": os.path.basename(csv_path), "csv": csv,
            "json": side}


class MemoReference:
    """A flat reference whose ``flat_derivatives`` remembers its last few time grids."""

    def __init__(self, reference: Any, size: int = 4):
        self._reference = reference
        self._memo: "OrderedDict[tuple, tuple]" = OrderedDict()
        self._size = size
        self.duration = reference.duration

    def __getattr__(self, name: str) -> Any:
        return getattr(self._reference, name)

    def flat_derivatives(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        key = (t.shape, hashlib.sha1(np.ascontiguousarray(t).tobytes()).digest())
        hit = self._memo.get(key)
        if hit is None:
            X, P = self._reference.flat_derivatives(t)
            hit = (np.array(X, dtype=float), np.array(P, dtype=float))
            self._memo[key] = hit
            while len(self._memo) > self._size:
                self._memo.popitem(last=False)
        else:
            self._memo.move_to_end(key)
        return hit[0].copy(), hit[1].copy()


def load_plan(payload: dict) -> dict:
    """Keyword arguments of :func:`slung.verify.verify` for a payload (cached per process)."""
    from slung.io.trajectory_files import sidecar_path
    from slung.verify import load_flight_file

    key = payload["digest"]
    kw = _PLANS.get(key)
    if kw is not None:
        _PLANS.move_to_end(key)
        return kw
    with tempfile.TemporaryDirectory(prefix="slung-sweep-") as d:
        csv = os.path.join(d, payload["name"])
        with open(csv, "wb") as fh:
            fh.write(payload["csv"])
        with open(sidecar_path(csv), "wb") as fh:
            fh.write(payload["json"])
        with contextlib.redirect_stderr(io.StringIO()):   # the fit note: printed by the client
            kw = load_flight_file(csv)
    kw["reference"] = MemoReference(kw["reference"])
    _PLANS[key] = kw
    while len(_PLANS) > _PLANS_SIZE:
        _PLANS.popitem(last=False)
    return kw


def clear_cache() -> None:
    """Forget the loaded plans of this process."""
    _PLANS.clear()


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def fly(kw: dict, options: Any, flight: dict) -> dict:
    """One flight: the flight's record (its parameters, ``max_error``, ``passed``, ...)."""
    from dynamics.errors import SimulationError
    from slung.verify import verify

    opts = options.replace(**{k: flight[k] for k in flight if k != "index"})
    t0 = time.perf_counter()
    try:
        rep = verify(options=opts, monitor=False, **kw)
        status, message = rep.status, rep.message
        max_error = rep.metrics["load_error_max_settled"]
        final_error = rep.metrics["load_error_final"]
    except SimulationError as exc:
        status, message = "simulation_failed", " ".join(str(exc).split())
        max_error = final_error = float("inf")
    rec = dict(flight)
    rec.update(max_error=_finite(max_error), final_error=_finite(final_error),
               passed=status == "passed", status=status, message=message,
               wall_time=time.perf_counter() - t0)
    return rec


def run_batch(payload: dict, options: dict, flights: list[dict]) -> list[dict]:
    """Fly ``flights`` (dicts of :meth:`FlightSpec.to_dict`) of the plan ``payload`` with the
    base :class:`~slung.verify.VerifyOptions` fields ``options``; one record per flight."""
    from slung.verify import VerifyOptions

    kw = load_plan(payload)
    base = VerifyOptions(**options)
    return [fly(kw, base, f) for f in flights]
