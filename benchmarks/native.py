"""Compiled per-sample Functions against CasADi's VM: CPU of whole ``plan`` calls.

``python -m benchmarks.native [--missions LIST] [--rotors yes,no] [--cap S]`` prints one JSON
line per mission: the CPU seconds of a cold :func:`planner.api.plan` call
(:func:`benchmarks.converged.flat_run`, solver cache cleared, so the NLP build is included)
with ``SLUNG_NATIVE=off`` (the VM) and with the compiled Functions
(:mod:`dynamics.native`, loaded from the disk cache: one warm-up call compiles them first and
is not counted), their ratio, and whether both plans have the same duration to the last bit
(they must: the compiled code is bit-identical). Both runs are in the same process, one after
the other, so the ratio does not depend on the machine's speed.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402

__all__ = ["compare"]

DEFAULT_MISSIONS = "rest_to_rest,waypoints_3d,zigzag_4,zigzag_8,zigzag_16"


def _run(mission, mode: str, cap: float) -> dict:
    from dynamics.native import NATIVE_ENV

    from .converged import flat_run

    old = os.environ.get(NATIVE_ENV)
    os.environ[NATIVE_ENV] = mode
    try:
        return flat_run(mission, {}, cap)
    finally:
        if old is None:
            os.environ.pop(NATIVE_ENV, None)
        else:
            os.environ[NATIVE_ENV] = old


def compare(label: str, mission, cap: float) -> dict:
    """One mission: the VM run, then the compiled run (after a warm-up that compiles)."""
    _run(mission, "require", cap)                   # compile into the disk cache
    vm = _run(mission, "off", cap)
    nat = _run(mission, "require", cap)
    return {"mission": label, "status": [vm["status"], nat["status"]],
            "cpu_vm_s": round(vm["cpu_s"], 3), "cpu_compiled_s": round(nat["cpu_s"], 3),
            "ratio": round(vm["cpu_s"] / max(nat["cpu_s"], 1e-9), 2),
            "duration_s": nat["duration_s"], "same_duration": vm["duration_s"] == nat["duration_s"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.native", description=__doc__)
    ap.add_argument("--missions", default=DEFAULT_MISSIONS,
                    help=f"comma-separated (default {DEFAULT_MISSIONS})")
    ap.add_argument("--rotors", default="yes,no", help="rotor variants: yes,no (default both)")
    ap.add_argument("--cap", type=float, default=600.0, help="CPU cap per plan call (s)")
    args = ap.parse_args(argv)
    from .converged import reference_missions

    rot = tuple({"yes": True, "no": False}[v] for v in args.rotors.split(","))
    for label, mission in reference_missions(tuple(args.missions.split(",")), rot):
        print(json.dumps(compare(label, mission, args.cap)), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
