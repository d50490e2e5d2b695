"""Sliding-mode control with a boundary layer [Slotine & Li 1991 ch. 7 and 9; Fahimi 2008
ch. 5; thesis §6.2, corrected: gains from *assumed* bounds, not the unknown true errors
(CONTROL.md §2, §6)].

``s = e_dot + Lambda e``, ``eta_r_dot = eta_d_dot - Lambda e``,
``tau_e = M_e_hat eta_r_ddot + n_e_hat(eta, eta_dot) - K_D s - K sat(s / Phi)``.
[R] The nominal bias is evaluated at the measured rates (n_e_hat(eta, eta_dot)) rather than
as C(eta_dot) eta_r_dot + D eta_r_dot + g: the core exposes the bias vector, not C; the
difference C(eta_dot) s is absorbed by the K_D s term.
Switching gain, per DOF and per step, from the assumed relative uncertainty bounds:
``K_i = gamma + beta_M |(M_e_hat eta_r_ddot)_i| + beta_rho |(n_e_hat - n_e_hat,rigid)_i|``
where n_e_hat,rigid is the nominal model's bias at rho = 0: everything hydrodynamic
(buoyancy, added-mass Coriolis, drag) is proportional to rho, so a relative density error
beta_rho changes the bias by at most beta_rho times its hydrodynamic part. K_D =
k_D diag(M_e_hat). ``sat`` = clip to [-1, 1] keeps |s_i| <= Phi_i after reaching;
``switching="sign"`` uses sgn instead (to show chattering).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..checks import ParameterError
from ..model import Model
from ..parameter_table import param
from .shared import (
    Command,
    Inputs,
    body_command,
    check_positive_vector,
    default_gains,
    tracking_error,
)

#: the switching term's names, in code order
SWITCHING = ("boundary_layer", "sign")


def _sqrt_kp(preset) -> tuple:
    """Lambda = kD = sqrt(K_p) of the default gains: the surface's pole at the baseline's."""
    return tuple(np.sqrt(default_gains(preset.ndof)[0]))


@dataclass(frozen=True)
class SMCParams:
    model: Model
    """The controller's nominal model."""
    Lambda: np.ndarray = param("sliding-surface slopes (> 0)", "1/s", size="N",
                               value=lambda preset: _sqrt_kp(preset))
    kD: np.ndarray = param("linear gain on s relative to diag(M_e_hat) (> 0)", "1/s",
                           size="N", value=lambda preset: _sqrt_kp(preset))
    Phi: np.ndarray = param("boundary-layer widths (> 0)", "velocity", size="N", value=0.05)
    beta_M: float = param("assumed relative inertia error bound (>= 0; thesis: 25 % of M)",
                          default=0.25)
    beta_rho: float = param("assumed relative density error bound (>= 0; thesis: 10 % of "
                            "rho)", default=0.10)
    gamma: float = param("extra switching margin (>= 0)", "N", default=0.0)
    switching: str = param("switching term: boundary_layer sat(s/Phi), sign pure sgn(s)",
                           default="boundary_layer", choices=SWITCHING)
    rigid_model: Model = field(init=False, repr=False, compare=False)
    """Derived: the nominal model at rho = 0 (its bias is the non-hydrodynamic part)."""

    def __post_init__(self):
        n = self.model.ndof
        for name in ("Lambda", "kD", "Phi"):
            object.__setattr__(self, name, check_positive_vector(name, getattr(self, name), n))
        for name in ("beta_M", "beta_rho", "gamma"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ParameterError(name, v, "is not allowed: a finite value >= 0")
        if self.switching not in SWITCHING:
            raise ParameterError("switching", self.switching, "is not allowed; allowed: "
                                 + ", ".join(map(repr, SWITCHING)))
        m = self.model
        rigid = Model(m.preset, dataclasses.replace(m.environment, rho=0.0), m.scaling)
        object.__setattr__(self, "rigid_model", rigid)


def sliding_variable(u: Inputs, p: SMCParams) -> np.ndarray:
    e, e_dot = tracking_error(u)
    return e_dot + p.Lambda * e


def output(t: float, x, u: Inputs, p: SMCParams) -> Command:
    e, e_dot = tracking_error(u)
    s = e_dot + p.Lambda * e
    eta_r_ddot = u.eta_d_ddot - p.Lambda * e_dot
    M_e, n_e = p.model.earth_frame(u.eta, u.eta_dot)
    inertial = M_e @ eta_r_ddot
    _, n_rigid = p.rigid_model.earth_frame(u.eta, u.eta_dot)
    K = p.gamma + p.beta_M * np.abs(inertial) + p.beta_rho * np.abs(n_e - n_rigid)
    switch = np.clip(s / p.Phi, -1.0, 1.0) if p.switching == "boundary_layer" else np.sign(s)
    tau_e = inertial + n_e - p.kD * np.diag(M_e) * s - K * switch
    return body_command(p.model, u.eta, tau_e)
