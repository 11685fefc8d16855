"""Typed exceptions shared by every stage of slung.

The hierarchy is small on purpose:

- :class:`SlungError` -- base of everything slung raises on purpose.
- :class:`InvalidInputError` (also a ``ValueError``) -- the user gave something
  malformed or physically impossible: a bad parameter, mission file or CSV.
  :class:`MissionError` and :class:`TrajectoryFileError` refine it;
  :class:`MissingDependencyError` is an optional package (rotorpy, drake, mcap...) that
  is not installed (:func:`import_optional`).
- :class:`InfeasibleError` (also a ``RuntimeError``) -- the input is well formed
  but no trajectory can satisfy it (detected before or after solving).
- :class:`SolverError` (also a ``RuntimeError``) -- the NLP solver failed; it
  carries the solver status and the worst constraint violation.
- :class:`SimulationError` (also a ``RuntimeError``) -- a simulation could not run.

The command line maps these onto distinct exit codes (see ``slung.cli``).
"""

from __future__ import annotations


class SlungError(Exception):
    """Base class of all errors raised deliberately by slung."""


class InvalidInputError(SlungError, ValueError):
    """Malformed or physically impossible input (parameters, mission, CSV)."""


class MissionError(InvalidInputError):
    """A mission file or mission dictionary is invalid."""


class TrajectoryFileError(InvalidInputError):
    """A trajectory CSV or its sidecar JSON is missing, malformed or inconsistent."""


class MissingDependencyError(InvalidInputError):
    """An optional third-party package needed for the requested feature is not installed."""


def import_optional(module: str, package: str, purpose: str):
    """Import the optional ``module`` or raise a one-line :class:`MissingDependencyError`.

    ``package`` is the pip name (``"foxglove-sdk"``), ``purpose`` what it is needed for.
    """
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingDependencyError(
            f"{purpose} needs the optional package '{package}' (module {module!r} could not be "
            f"imported: {exc}); install it with: pip install {package} "
            f"(or pip install 'slung[interop]')") from None


class InfeasibleError(SlungError, RuntimeError):
    """A well-formed mission that no trajectory can satisfy.

    Attributes
    ----------
    status : str or None
        Solver status when the infeasibility was found by the solver.
    worst_violation : dict or None
        ``{"constraint": name, "time": t_s, "amount": value}`` for the worst
        violated constraint, when known.
    """

    def __init__(self, message: str, *, status: str | None = None,
                 worst_violation: dict | None = None):
        super().__init__(message)
        self.status = status
        self.worst_violation = worst_violation


class SolverError(SlungError, RuntimeError):
    """The numerical solver failed; carries its status and the worst violation."""

    def __init__(self, message: str, *, status: str | None = None,
                 worst_violation: dict | None = None, stats: dict | None = None):
        super().__init__(message)
        self.status = status
        self.worst_violation = worst_violation
        self.stats = stats or {}


class SimulationError(SlungError, RuntimeError):
    """A simulation could not be started or continued."""
