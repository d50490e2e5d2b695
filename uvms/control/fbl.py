"""Feedback linearisation (computed torque) [Fossen 2021 ch. 12; thesis §6.1 corrected:
the sign of eq. 6.3 and the earth-frame terms, CONTROL.md §1 and §6].

``u = eta_d_ddot - K_d e_dot - K_p e``, ``tau_e = M_e_hat u + n_e_hat(eta, eta_dot)``:
with an exact model the error obeys ``e_ddot + K_d e_dot + K_p e = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model import Model
from .shared import Command, Inputs, body_command, check_positive_vector, tracking_error


@dataclass(frozen=True)
class FBLParams:
    model: Model
    """The controller's nominal model."""
    Kp: np.ndarray
    """Proportional gains, 1/s^2 (per DOF, > 0)."""
    Kd: np.ndarray
    """Derivative gains, 1/s (per DOF, > 0)."""

    def __post_init__(self):
        n = self.model.ndof
        object.__setattr__(self, "Kp", check_positive_vector("Kp", self.Kp, n))
        object.__setattr__(self, "Kd", check_positive_vector("Kd", self.Kd, n))


def output(t: float, x, u: Inputs, p: FBLParams) -> Command:
    e, e_dot = tracking_error(u)
    acc = u.eta_d_ddot - p.Kd * e_dot - p.Kp * e
    M_e, n_e = p.model.earth_frame(u.eta, u.eta_dot)
    return body_command(p.model, u.eta, M_e @ acc + n_e)
