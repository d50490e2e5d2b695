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

from ..model import Model
from .shared import Command, Inputs, body_command, check_positive_vector, tracking_error


@dataclass(frozen=True)
class SMCParams:
    model: Model
    """The controller's nominal model."""
    Lambda: np.ndarray
    """Sliding-surface slopes, 1/s (per DOF, > 0)."""
    kD: np.ndarray
    """Linear gain on s relative to diag(M_e_hat), 1/s (per DOF, > 0)."""
    Phi: np.ndarray
    """Boundary-layer widths, m/s or rad/s (per DOF, > 0)."""
    beta_M: float = 0.25
    """Assumed bound on the relative inertia error (thesis: 25 % of M)."""
    beta_rho: float = 0.10
    """Assumed bound on the relative density error (thesis: 10 % of rho)."""
    gamma: float = 0.0
    """Extra switching margin, N or N m (>= 0)."""
    switching: str = "sat"
    """"sat" (boundary layer) or "sign" (pure switching)."""
    rigid_model: Model = field(init=False, repr=False, compare=False)
    """Derived: the nominal model at rho = 0 (its bias is the non-hydrodynamic part)."""

    def __post_init__(self):
        n = self.model.ndof
        for name in ("Lambda", "kD", "Phi"):
            object.__setattr__(self, name, check_positive_vector(name, getattr(self, name), n))
        for name in ("beta_M", "beta_rho", "gamma"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{name} = {v!r} is not allowed: a finite value >= 0")
        if self.switching not in ("sat", "sign"):
            raise ValueError(f"switching = {self.switching!r} is not allowed; allowed: "
                             "'sat', 'sign'")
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
    switch = np.clip(s / p.Phi, -1.0, 1.0) if p.switching == "sat" else np.sign(s)
    tau_e = inertial + n_e - p.kD * np.diag(M_e) * s - K * switch
    return body_command(p.model, u.eta, tau_e)
