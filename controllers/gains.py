r"""Validated gains and options of the geometric controllers (paper Section IV).

Every class is a frozen dataclass whose ``__post_init__`` checks each field; a bad value raises
:class:`dynamics.errors.InvalidInputError` naming the gain and its allowed range.

Default gains (reference vehicle: m_Q = 0.5 kg, m_L = 0.087 kg, l = 1 m,
J = diag(2.32e-3, 2.32e-3, 4e-3) kg m^2) were chosen for a clear time-scale separation
of the cascade of Fig. 2 (singular-perturbation argument of Props. 2-3):

- attitude (21): ``k_R = 0.0145 N m``, ``k_Omega = 0.0093 N m s``, ``eps = 0.1``; the effective
  gains ``k_R/eps^2 = 1.45 N m/rad`` and ``k_Omega/eps = 0.093 N m s/rad`` give a natural
  frequency ``sqrt(1.45 / 2.32e-3) = 25 rad/s`` with damping ratio 0.8 about the body x, y axes
  (19 rad/s, 0.61 about z);
- load attitude (29): ``k_q = 18 N``, ``k_omega = 4.8 N s``, i.e. ``m_Q l q'' = -k_q e_q -
  k_omega e_q'`` has ``sqrt(18 / 0.5) = 6 rad/s``, damping ratio 0.8;
- load position (37): ``k_x = 2.3 N/m``, ``k_v = 2.0 N s/m`` on the total mass 0.587 kg:
  2.0 rad/s, damping ratio 0.85;
- quadrotor position (Lee et al. 2010, slack cable): ``k_x = 4.5 N/m``, ``k_v = 2.7 N s/m``
  on m_Q = 0.5 kg: 3 rad/s, damping ratio 0.9.

The frequencies 2 < 6 < 25 rad/s realise the inner-outer separation the proofs rely on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dynamics.errors import InvalidInputError

__all__ = [
    "AttitudeGains", "LoadAttitudeGains", "LoadPositionGains", "QuadPositionGains",
    "ControllerOptions", "DERIVATIVE_MODES", "Q_COMMANDS",
]

#: Allowed values of :attr:`ControllerOptions.derivatives`.
DERIVATIVE_MODES = ("nominal", "computed", "model")
#: Allowed values of :attr:`ControllerOptions.q_command`.
Q_COMMANDS = ("load_force", "paper")


def _positive(owner: str, name: str, value, *, upper: float | None = None) -> float:
    rng = f"(0, {upper:g})" if upper is not None else "(0, inf)"
    if isinstance(value, bool):
        raise InvalidInputError(f"{owner}.{name} must be a number in {rng}, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidInputError(
            f"{owner}.{name} must be a number in {rng}, got {value!r}") from None
    if not math.isfinite(v) or v <= 0.0 or (upper is not None and v >= upper):
        raise InvalidInputError(f"{owner}.{name} must be in {rng}, got {value!r}")
    return v


@dataclass(frozen=True)
class AttitudeGains:
    """Gains of the quadrotor attitude controller, eq. (21).

    Parameters
    ----------
    k_R : float
        Attitude gain, N m (> 0); the moment uses ``k_R / eps^2``.
    k_Omega : float
        Angular-rate gain, N m s (> 0); the moment uses ``k_Omega / eps``.
    eps : float
        Time-scale parameter ``0 < eps < 1`` of Props. 1-3.
    """

    k_R: float = 0.0145
    k_Omega: float = 0.0093
    eps: float = 0.1

    def __post_init__(self):
        object.__setattr__(self, "k_R", _positive("AttitudeGains", "k_R", self.k_R))
        object.__setattr__(self, "k_Omega",
                           _positive("AttitudeGains", "k_Omega", self.k_Omega))
        object.__setattr__(self, "eps", _positive("AttitudeGains", "eps", self.eps, upper=1.0))

    @property
    def k_R_eff(self) -> float:
        """``k_R / eps^2`` in N m/rad."""
        return self.k_R / self.eps ** 2

    @property
    def k_Omega_eff(self) -> float:
        """``k_Omega / eps`` in N m s/rad."""
        return self.k_Omega / self.eps


@dataclass(frozen=True)
class LoadAttitudeGains:
    """Gains of the load attitude controller, eq. (29): ``F_pd = -k_q e_q - k_omega e_q'``.

    Parameters
    ----------
    k_q : float
        N (> 0).
    k_omega : float
        N s (> 0).
    """

    k_q: float = 18.0
    k_omega: float = 4.8

    def __post_init__(self):
        object.__setattr__(self, "k_q", _positive("LoadAttitudeGains", "k_q", self.k_q))
        object.__setattr__(self, "k_omega",
                           _positive("LoadAttitudeGains", "k_omega", self.k_omega))


@dataclass(frozen=True)
class LoadPositionGains:
    """Gains of the load position controller, eq. (37): ``A = -k_x e_x - k_v e_v + ...``.

    Parameters
    ----------
    k_x : float
        N/m (> 0).
    k_v : float
        N s/m (> 0).
    """

    k_x: float = 2.3
    k_v: float = 2.0

    def __post_init__(self):
        object.__setattr__(self, "k_x", _positive("LoadPositionGains", "k_x", self.k_x))
        object.__setattr__(self, "k_v", _positive("LoadPositionGains", "k_v", self.k_v))


@dataclass(frozen=True)
class QuadPositionGains:
    """Gains of the quadrotor position controller of Lee, Leok, McClamroch (2010), used with a
    slack cable: ``F = -k_x e_x - k_v e_v + m_Q g e3 + m_Q a_d``.

    Parameters
    ----------
    k_x : float
        N/m (> 0).
    k_v : float
        N s/m (> 0).
    """

    k_x: float = 4.5
    k_v: float = 2.7

    def __post_init__(self):
        object.__setattr__(self, "k_x", _positive("QuadPositionGains", "k_x", self.k_x))
        object.__setattr__(self, "k_v", _positive("QuadPositionGains", "k_v", self.k_v))


@dataclass(frozen=True)
class ControllerOptions:
    """Implementation choices shared by the controllers.

    Parameters
    ----------
    derivatives : {"nominal", "computed", "model"}
        How the command derivatives of ``q_c`` and ``R_c`` (``q_c'``, ``q_c''``, ``Omega_c``,
        ``Omega_c'``) are obtained (see :mod:`controllers.core`). ``"nominal"``: the nominal
        values of the reference from the flatness map (what the paper's simulation did,
        Section V-B); about 4x cheaper to evaluate. ``"computed"`` (default): exact time
        derivatives of the computed commands along the slow model (attitude loop ideal,
        thrust vector = commanded force), taken symbolically, two fixed-point passes.
        ``"model"``: time derivatives along the full model with an estimated input jet; exact
        at zero error, but it feeds the measured ``Omega`` back into ``Omega_c``.
        Far from the reference both are blended with the nominal values (``blend_width``).
    saturate : bool
        Clip the thrust to ``[thrust_min, thrust_max]`` (default ``True``: with the default
        limits the commanded thrust is ``f >= 0``, since propellers cannot push; with a known
        ``thrust_max`` also ``f <= thrust_max``). ``saturate=False`` is the explicit opt-out:
        the raw ``f = F . R e3`` of eq. (32), negative when the vehicle is flipped. The
        monitors always report the unsaturated command.
    thrust_min, thrust_max : float
        Thrust limits in N (``0 <= thrust_min < thrust_max``; default ``0`` and ``inf``), used
        when ``saturate``.
    q_command : {"load_force", "paper"}
        Load position mode: ``"paper"`` uses eq. (36), ``q_c = -A/|A|``; ``"load_force"``
        (default) drops the ``m_Q l |q'|^2 q`` term of (37) from the direction (kept in
        ``F_n``, eq. 38), see :mod:`controllers.load_position`.
    blend_width : float or None
        ``"computed"``/``"model"`` only: the computed derivatives are trusted near the slow
        manifold and blended with the nominal ones by ``exp(-(Psi/width)^2)`` (``Psi_q`` for
        ``q_c'``, ``q_c''``; ``Psi_q`` and ``Psi_R`` for ``Omega_c``, ``Omega_c'``); default
        0.05 (about 18 deg). At zero error the weight is 1 (exact); far from the reference
        (flip recovery, re-taut impacts) the bounded nominal values are used, which keeps the
        commands bounded. ``None``: always the computed values.
    position_error_limit : float or None
        Position controllers only: ``None`` uses ``e_x`` as in (37) and Lee et al.; a value
        ``s > 0`` (m) feeds back the smoothly saturated error
        ``e_x / sqrt(1 + |e_x|^2 / s^2)`` (magnitude below ``s``, identical to first order
        near zero), which bounds ``A`` away from 0 for large initial errors (Prop. 3 assumes
        ``|e_x| < e_xmax``, eq. 40).
    normal_force : float or None
        Load-attitude mode only: ``None`` uses eq. (28), ``F_n = -(q_d . q) q`` (1 N scale);
        a value ``c > 0`` (N) uses ``F_n = -c q`` (allowed by Remark 6), which keeps the cable
        taut, ``T = m_L/(m_Q+m_L) (c + m_Q l |q'|^2) > 0``.
    """

    derivatives: str = "computed"
    saturate: bool = True
    thrust_min: float = 0.0
    thrust_max: float = math.inf
    position_error_limit: float | None = None
    blend_width: float | None = 0.05
    q_command: str = "load_force"
    normal_force: float | None = None

    def __post_init__(self):
        if self.derivatives not in DERIVATIVE_MODES:
            raise InvalidInputError(
                f"ControllerOptions.derivatives must be one of {', '.join(DERIVATIVE_MODES)}, "
                f"got {self.derivatives!r}")
        if not isinstance(self.saturate, bool):
            raise InvalidInputError(
                f"ControllerOptions.saturate must be True or False, got {self.saturate!r}")
        try:
            lo, hi = float(self.thrust_min), float(self.thrust_max)
        except (TypeError, ValueError):
            raise InvalidInputError("ControllerOptions.thrust_min/thrust_max must be numbers, "
                                    f"got {self.thrust_min!r}, {self.thrust_max!r}") from None
        if not (math.isfinite(lo) and lo >= 0.0):
            raise InvalidInputError(
                f"ControllerOptions.thrust_min must be finite and >= 0, got {self.thrust_min!r}")
        if not hi > lo or math.isnan(hi):
            raise InvalidInputError(
                f"ControllerOptions.thrust_max must be > thrust_min = {lo:g}, "
                f"got {self.thrust_max!r}")
        object.__setattr__(self, "thrust_min", lo)
        object.__setattr__(self, "thrust_max", hi)
        if self.q_command not in Q_COMMANDS:
            raise InvalidInputError(
                f"ControllerOptions.q_command must be one of {', '.join(Q_COMMANDS)}, "
                f"got {self.q_command!r}")
        if self.blend_width is not None:
            object.__setattr__(self, "blend_width",
                               _positive("ControllerOptions", "blend_width", self.blend_width))
        if self.position_error_limit is not None:
            object.__setattr__(self, "position_error_limit",
                               _positive("ControllerOptions", "position_error_limit",
                                         self.position_error_limit))
        if self.normal_force is not None:
            object.__setattr__(self, "normal_force",
                               _positive("ControllerOptions", "normal_force", self.normal_force))
