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

Dask is imported only when a cluster is used.
"""

from .plans import plan_missions
from .report import SAMPLE_KEYS, json_document, report_text, write_json, write_plot
from .runner import SweepResult, default_batch_size, run_sweep, verify_argv, verify_command
from .sampling import PERTURBATION_FIELDS, FlightSpec, Perturbations, flight_spec, sample_flights
from .stats import clopper_pearson, error_quantiles, worst_flights

__all__ = ["Perturbations", "FlightSpec", "flight_spec", "sample_flights", "PERTURBATION_FIELDS",
           "run_sweep", "SweepResult", "default_batch_size", "verify_argv", "verify_command",
           "clopper_pearson", "error_quantiles", "worst_flights", "report_text",
           "json_document", "write_json", "write_plot", "SAMPLE_KEYS", "plan_missions"]
