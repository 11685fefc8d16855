"""Statistics of a sweep: success-rate confidence interval, error quantiles, worst flights."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = ["clopper_pearson", "error_quantiles", "worst_flights", "CONFIDENCE_METHOD",
           "CONFIDENCE_LEVEL", "QUANTILES"]

#: The interval of the success rate: exact binomial (Clopper-Pearson), two-sided.
CONFIDENCE_METHOD = "clopper-pearson"
CONFIDENCE_LEVEL = 0.95
#: Reported quantiles of the per-flight max error (name, probability).
QUANTILES = (("p50", 0.50), ("p90", 0.90), ("p99", 0.99), ("max", 1.0))


def clopper_pearson(passed: int, n: int, level: float = CONFIDENCE_LEVEL) -> tuple[float, float]:
    """Exact two-sided ``level`` confidence interval of a binomial proportion.

    ``lower = Beta(alpha/2; k, n-k+1)``, ``upper = Beta(1-alpha/2; k+1, n-k)`` (0 and 1 at the
    ends): conservative, it covers the true rate with probability >= ``level``. With every one
    of ``n`` flights passed the lower bound is ``(alpha/2)^(1/n)`` (0.99632 for n = 1000).
    """
    from scipy.stats import beta

    if n < 1 or not 0 <= passed <= n:
        raise ValueError(f"need 0 <= passed <= n, n >= 1; got {passed}, {n}")
    alpha = 1.0 - level
    lo = 0.0 if passed == 0 else float(beta.ppf(alpha / 2, passed, n - passed + 1))
    hi = 1.0 if passed == n else float(beta.ppf(1 - alpha / 2, passed + 1, n - passed))
    return lo, hi


def _err(value: float | None) -> float:
    return math.inf if value is None or not math.isfinite(value) else float(value)


def error_quantiles(errors: Sequence[float | None]) -> dict[str, float]:
    """Empirical quantiles of the max errors (m): each is an actual flight's value
    (``numpy.quantile(method="inverted_cdf")``); a flight whose simulation failed counts as
    ``inf``."""
    e = np.array([_err(v) for v in errors], dtype=float)
    return {name: float(np.quantile(e, q, method="inverted_cdf")) for name, q in QUANTILES}


def worst_flights(records: Sequence[dict], k: int) -> list[dict]:
    """The ``k`` flights with the largest max error (failed simulations first), ties by index."""
    order = sorted(records, key=lambda r: (-_err(r.get("max_error")), r["index"]))
    return order[:max(0, int(k))]
