"""Monte-Carlo flight certificates: many perturbed closed-loop flights of one plan, on Dask.

- :class:`Perturbations`, :func:`sample_flights`, :func:`flight_spec` -- the seeded, per-flight
  perturbations (:mod:`slung.sweep.sampling`);
- :func:`run_sweep` -> :class:`SweepResult` -- fly them on a local cluster or an existing
  scheduler (:mod:`slung.sweep.runner`, :mod:`slung.sweep.cluster`,
  :mod:`slung.sweep.worker`);
- :func:`clopper_pearson`, :func:`error_quantiles` -- the statistics (:mod:`slung.sweep.stats`);
- :func:`report_text`, :func:`write_json`, :func:`write_plot` -- the outputs
  (:mod:`slung.sweep.report`);
- :func:`plan_missions` -- batch planning of several missions on the same clusters
  (:mod:`slung.sweep.plans`).

Dask is imported only when a cluster is used. The names below are imported lazily
(PEP 562, as :mod:`slung`): ``slung plan`` reads :func:`slung.sweep.plans.plan_options`
and should not load the statistics, reports and runner with it.
"""

from __future__ import annotations

import importlib
from typing import Any

# public name -> submodule that defines it
_LAZY = {
    "plan_missions": "plans",
    "SAMPLE_KEYS": "report", "json_document": "report", "report_text": "report",
    "write_json": "report", "write_plot": "report",
    "SweepResult": "runner", "default_batch_size": "runner", "run_sweep": "runner",
    "verify_argv": "runner", "verify_command": "runner",
    "PERTURBATION_FIELDS": "sampling", "FlightSpec": "sampling", "Perturbations": "sampling",
    "flight_spec": "sampling", "sample_flights": "sampling",
    "clopper_pearson": "stats", "error_quantiles": "stats", "worst_flights": "stats",
}

__all__ = ["Perturbations", "FlightSpec", "flight_spec", "sample_flights", "PERTURBATION_FIELDS",
           "run_sweep", "SweepResult", "default_batch_size", "verify_argv", "verify_command",
           "clopper_pearson", "error_quantiles", "worst_flights", "report_text",
           "json_document", "write_json", "write_plot", "SAMPLE_KEYS", "plan_missions"]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'slung.sweep' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
