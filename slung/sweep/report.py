"""Outputs of a sweep: the text report, the JSON document and the figure."""

from __future__ import annotations

import json
import math
from typing import Any

from .sampling import PERTURBATION_FIELDS
from .stats import CONFIDENCE_LEVEL

__all__ = ["report_text", "json_document", "write_json", "sweep_figure", "write_plot",
           "SAMPLE_KEYS"]

#: Keys of every ``samples`` entry of the JSON document, in order.
SAMPLE_KEYS = ("index", "seed") + PERTURBATION_FIELDS + ("max_error", "final_error", "passed",
                                                         "status", "message")

_LABELS = {"load_mass_error": "load mass error", "cable_length_error": "cable length error",
           "inertia_error": "inertia error", "position_offset": "position offset (m)",
           "attitude_offset_deg": "attitude offset (deg)"}


def _mm(value: float | None) -> str:
    return "inf" if value is None or not math.isfinite(value) else f"{value * 1e3:.2f} mm"


def _params(r: dict) -> str:
    parts = [f"load mass {r['load_mass_error']:+.4f}", f"cable {r['cable_length_error']:+.4f}",
             f"inertia {r['inertia_error']:+.4f}", f"offset {r['position_offset']:.4f} m",
             f"attitude {r['attitude_offset_deg']:.3f} deg"]
    return ", ".join(parts)


def report_text(result: Any) -> str:
    """The ``slung sweep`` report (stdout)."""
    s = result.summary
    q = s["max_error_quantiles"]
    tol = s["max_error_tolerance"]
    lines = [
        f"sweep {'PASSED' if result.all_passed else 'FAILED'}: {s['passed']}/{s['flights']} "
        f"flights within {tol * 1e3:g} mm"
        + (f" ({s['simulation_failed']} simulation(s) failed)" if s["simulation_failed"] else ""),
        f"  success rate   {s['success_rate']:.4f}, {CONFIDENCE_LEVEL:.0%} Clopper-Pearson "
        f"(exact binomial) interval [{s['success_rate_lower']:.4f}, "
        f"{s['success_rate_upper']:.4f}]",
        f"  max error      p50 {_mm(q['p50'])}, p90 {_mm(q['p90'])}, p99 {_mm(q['p99'])}, "
        f"max {_mm(q['max'])}",
        "  perturbations  " + ", ".join(f"{k} {v:g}" for k, v in s["perturbations"].items())
        + f" (base seed {s['seed']})",
        f"  throughput     {s['flights']} flights in {s['wall_time_s']:.2f} s wall "
        f"(+ {s['setup_time_s']:.2f} s cluster start): {s['flights_per_second']:.2f} flights/s, "
        f"{s['flights_per_second_per_core']:.2f} flights/s/core on {s['cores']} core(s), "
        f"{s['workers']} worker(s), {s['scheduler']}",
    ]
    if result.worst:
        lines.append("  worst flights  (reproduce one alone with the command below it)")
        by_index = {r["index"]: r for r in result.worst}
        for w in s["worst"]:
            r = by_index[w["index"]]
            lines.append(f"    #{r['index']:<5d} seed {r['seed']:<10d} max error "
                         f"{_mm(r['max_error'])} {r['status']}: {_params(r)}")
            lines.append(f"      {w['command']}")
    return "\n".join(lines)


def _clean(value: Any) -> Any:
    """Strict JSON: non-finite floats become null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def json_document(result: Any) -> dict:
    """``{"summary": ..., "samples": [...]}`` (flights in index = seed order)."""
    samples = [{k: r[k] for k in SAMPLE_KEYS} for r in result.samples]
    return _clean({"summary": result.summary, "samples": samples})


def _atomic_write(path: str, write) -> None:
    from slung.io.atomic import write_atomically

    write_atomically(path, write)


def write_json(result: Any, path: str) -> None:
    """Write :func:`json_document` atomically."""
    text = json.dumps(json_document(result), indent=1, allow_nan=False) + "\n"

    def write(tmp: str) -> None:
        with open(tmp, "w", encoding="utf-8") as fh:
            fh.write(text)

    _atomic_write(path, write)


def sweep_figure(result: Any):
    """Histogram of the max errors, and the max error against each sampled perturbation."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    recs = result.samples
    s = result.summary
    tol = s["max_error_tolerance"] * 1e3
    err = np.array([np.inf if r["max_error"] is None else r["max_error"] for r in recs]) * 1e3
    ok = np.array([r["passed"] for r in recs])
    active = [f for f in PERTURBATION_FIELDS if s["perturbations"][f] > 0]
    cols = max(1, len(active))
    fig, axes = plt.subplots(2, cols, figsize=(3.6 * cols + 1.5, 6.4), squeeze=False)
    gs = axes[0, 0].get_gridspec()
    for ax in axes[0, :]:
        ax.remove()
    hist = fig.add_subplot(gs[0, :])
    fin = err[np.isfinite(err)]
    if fin.size:
        hist.hist(fin, bins=min(60, max(10, fin.size // 10)), color="tab:blue", alpha=0.8)
    hist.axvline(tol, color="tab:red", ls="--", label=f"tolerance {tol:g} mm")
    hist.set_xlabel("max load position error (mm)")
    hist.set_ylabel("flights")
    hist.set_title(f"{s['passed']}/{s['flights']} passed; success rate "
                   f"{s['success_rate']:.3f} (95% CI {s['success_rate_lower']:.3f}.."
                   f"{s['success_rate_upper']:.3f})")
    hist.legend(loc="upper right")
    for j in range(cols):
        ax = axes[1, j]
        if not active:
            ax.set_axis_off()
            ax.text(0.5, 0.5, "no sampled perturbation", ha="center", va="center")
            continue
        f = active[j]
        x = np.array([r[f] for r in recs])
        y = np.where(np.isfinite(err), err, np.nan)
        ax.scatter(x[ok], y[ok], s=8, color="tab:green", label="passed")
        ax.scatter(x[~ok], y[~ok], s=8, color="tab:red", label="failed")
        ax.axhline(tol, color="tab:red", ls="--", lw=0.8)
        ax.set_xlabel(_LABELS[f])
        if j == 0:
            ax.set_ylabel("max error (mm)")
            ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def write_plot(result: Any, path: str) -> None:
    """Save :func:`sweep_figure` as PNG, atomically."""
    import matplotlib.pyplot as plt

    fig = sweep_figure(result)
    try:
        _atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    finally:
        plt.close(fig)
