"""Feedback linearisation (computed torque) [Fossen 2021 ch. 12; thesis §6.1 corrected:
the sign of eq. 6.3 and the earth-frame terms, docs/thesis.md#errata].

``u = eta_d_ddot - K_d e_dot - K_p e``, ``tau_e = M_e_hat u + n_e_hat(eta, eta_dot)``:
with an exact model the error obeys ``e_ddot + K_d e_dot + K_p e = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._jit import njit
from ..model import Model
from . import shared
from .shared import Command, Inputs, check_positive_vector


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
    """The command at a sample (``sample``, the compiled kernel the component's compiled
    step runs too)."""
    work = shared.work_array(p.model.ndof)
    P, ws = p.model.kernel_data()
    status = sample(u.packed(), p.Kp, p.Kd, P, ws, p.model.tau_max, work)
    return shared.finish(status, work, u, (p.model, u.eta_dot))


@njit
def sample(u, Kp, Kd, P, ws, tau_max, work):
    """One sample from the packed inputs ``u`` into ``work`` (uvms.control.shared):
    acc = eta_d_ddot - K_d e_dot - K_p e, then tau_e = M_e acc + n_e and the body command.
    0, or the status of the kernel that refused."""
    N = tau_max.shape[0]
    e, e_dot = shared.errors(u, work, N)
    acc = shared.work_views(work, N)[5]
    dd = shared.split_inputs(u, N)[4]
    for i in range(N):
        acc[i] = dd[i] - Kd[i] * e_dot[i] - Kp[i] * e[i]
    return shared.nominal_inversion(P, ws, u, tau_max, work)
