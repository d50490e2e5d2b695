"""Math shared by the controllers: tracking error with angle wrapping, the earth-frame
nominal inversion, saturation, body-frame mapping, projection, first-order filters.

Conventions (spec/CONTROL.md): ``e = eta - eta_d`` with every angular entry (index >= 3:
Euler angles and joints) wrapped to (-pi, pi]; ``e_dot = eta_dot - eta_d_dot``. The
controllers compute an earth-frame command ``tau_e`` and send ``tau = J^T tau_e``
(MODEL.md §1), saturated elementwise to the actuator limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import dynamics as dyn
from ..checks import ParameterError
from ..conventions import check_attitude
from ..model import Model
from ..parameter_table import param
from ..physical import RHO_SEAWATER


@dataclass
class Inputs:
    """What every controller reads (NED/Euler/joint coordinates, SI units)."""

    eta: np.ndarray
    eta_dot: np.ndarray
    eta_d: np.ndarray
    eta_d_dot: np.ndarray
    eta_d_ddot: np.ndarray


@dataclass
class Command:
    """A controller's output: the saturated body-frame command and what led to it."""

    tau: np.ndarray          # body frame, saturated (N)
    tau_unsat: np.ndarray    # body frame, before saturation
    tau_e: np.ndarray        # earth frame, before saturation


def tracking_error(u: Inputs) -> tuple[np.ndarray, np.ndarray]:
    """(e, e_dot); angular entries of e (index >= 3) wrapped (``wrap_angle``; one compiled
    call: this runs at every sample of every controller)."""
    e, e_dot = np.empty(u.eta.shape[0]), np.empty(u.eta.shape[0])
    dyn.tracking_error(u.eta, u.eta_dot, u.eta_d, u.eta_d_dot, e, e_dot)
    return e, e_dot


def saturate(tau: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
    return np.clip(tau, -tau_max, tau_max)


def body_command(model: Model, eta: np.ndarray, tau_e: np.ndarray) -> Command:
    """tau = J^T tau_e, saturated to the model's actuator limits (one compiled call, the
    same as ``saturate(J_matrix(eta).T @ tau_e, model.tau_max)`` up to rounding)."""
    n = eta.shape[0]
    tau_unsat, tau = np.empty(n), np.empty(n)
    tau_e = np.ascontiguousarray(tau_e, dtype=np.float64)
    if dyn.body_command(eta, tau_e, model.tau_max, tau_unsat, tau):
        check_attitude(float(eta[4]))       # raises AttitudeSingularityError
    return Command(tau, tau_unsat, tau_e)


def project(theta: np.ndarray, y: np.ndarray, centre: np.ndarray, half_width: np.ndarray,
            eps: float) -> np.ndarray:
    """Elementwise projection operator [Lavretsky & Gibson, arXiv:1112.4232; Hovakimyan &
    Cao 2010, App. B] for scalar parameters in [centre - half_width, centre + half_width]:
    with ``f = ((eps + 1) d^2 - w^2) / (eps w^2)``, ``d = theta - centre``,
    ``Proj = y (1 - min(f, 1))`` where f > 0 and y d > 0, else y. It satisfies
    (theta - theta*) (Proj - y) <= 0 for every theta* with f(theta*) <= 0."""
    d = theta - centre
    w2 = half_width * half_width
    f = ((eps + 1.0) * d * d - w2) / (eps * w2)
    out = y.copy()
    mask = (f > 0.0) & (y * d > 0.0)
    out[mask] = y[mask] * (1.0 - np.minimum(f[mask], 1.0))
    return out


def first_order_coefficient(bandwidth, dt: float):
    """Exact ZOH discretisation of 1/(s/w + 1): y+ = a y + (1 - a) v, a = exp(-w dt)."""
    return np.exp(-np.asarray(bandwidth, dtype=float) * dt)


def lyapunov_2x2(kp: np.ndarray, kd: np.ndarray) -> np.ndarray:
    """P (per DOF, shape (n, 2, 2)) solving A_m^T P + P A_m = -I for
    A_m = [[0, 1], [-kp, -kd]] (closed form)."""
    p12 = 1.0 / (2.0 * kp)
    p22 = (1.0 + 2.0 * p12) / (2.0 * kd)
    p11 = kd * p12 + kp * p22
    P = np.zeros((len(kp), 2, 2))
    P[:, 0, 0], P[:, 0, 1], P[:, 1, 0], P[:, 1, 1] = p11, p12, p12, p22
    return P


def default_gains(ndof: int, zeta: float = 1.0, wn_vehicle: float = 0.5,
                  wn_joint: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """K_p = w_n^2, K_d = 2 zeta w_n per DOF; w_n = 0.5 rad/s (vehicle), 2 rad/s (joints)
    (CONTROL.md §1 [R])."""
    wn = np.full(ndof, wn_vehicle)
    wn[6:] = wn_joint
    return wn * wn, 2.0 * zeta * wn


#: range of a positive gain vector (Kp, Kd, Lambda, kD, Phi): the laws divide by them and
#: square them (the Lyapunov solution has 1 / (2 Kp)); the thesis's gains are 1e-2..1e3
GAIN_RANGE = (1e-9, 1e12)


def check_positive_vector(name: str, v, n: int) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size == 1:
        a = np.full(n, float(a[0]))
    if a.shape != (n,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise ParameterError(name, np.asarray(v).tolist(), f"is not allowed: {n} finite "
                             "values > 0 are required")
    if np.any(a < GAIN_RANGE[0]) or np.any(a > GAIN_RANGE[1]):
        raise ParameterError(name, a.tolist(), f"is not allowed: {n} values from "
                             f"{GAIN_RANGE[0]:g} to {GAIN_RANGE[1]:g} are required")
    return a


#: allowed sample times, s: from 1 us (the smallest base step of a scenario; the
#: discretisations divide by Ts) to 1000 s (a controller sampling less often than every
#: 17 minutes controls nothing in these models)
TS_RANGE = (1e-6, 1e3)


def check_sample_time(Ts: float) -> float:
    if not (isinstance(Ts, (int, float)) and math.isfinite(Ts) and Ts > 0):
        raise ParameterError("Ts", Ts, "is not allowed: the sample time must be > 0 s")
    if not TS_RANGE[0] <= Ts <= TS_RANGE[1]:
        raise ParameterError("Ts", Ts, f"is not allowed: a sample time from "
                             f"{TS_RANGE[0]:g} to {TS_RANGE[1]:g} s is required")
    return float(Ts)


@dataclass(frozen=True)
class ControllerSettings:
    """The parameters every controller component has besides its law's own (the table of
    uvms.parameter_table; the component checks the values): the baseline error dynamics, the
    controller's *nominal* model (the plant holds the true one), the actuator limits and
    the sampling."""

    Kp: tuple = param("proportional gains K_p (> 0)", "1/s2", size="N", default=(),
                      value=lambda preset: tuple(default_gains(preset.ndof)[0]))
    Kd: tuple = param("derivative gains K_d (> 0)", "1/s", size="N", default=(),
                      value=lambda preset: tuple(default_gains(preset.ndof)[1]))
    rho_nominal: float = param("nominal water density rho_hat of the controller's model "
                               "(>= 0)", "kg/m3", default=RHO_SEAWATER, checked_as="rho")
    mass_scale_nominal: float = param("nominal inertia of the controller's model relative "
                                      "to the preset's (> 0)", default=1.0,
                                      checked_as="mass_scale")
    tau_max: tuple = param("actuator limits (> 0)", "force", size="N", default=(),
                           value=lambda preset: preset.tau_max)
    Ts: float = param("sample time: 0 (default) samples at every communication step (Ts is "
                      "then that step, step x rate); > 0 must be a whole multiple of it",
                      "s", default=0.0)
