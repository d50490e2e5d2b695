"""Sliding-mode control with a boundary layer [Slotine & Li 1991 ch. 7 and 9; Fahimi 2008
ch. 5; thesis §6.2, corrected: gains from *assumed* bounds, not the unknown true errors
(docs/controllers.md, docs/thesis.md#errata)].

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

from .. import dynamics as dyn
from .._jit import njit
from ..checks import ParameterError
from ..model import Model
from ..parameter_table import param
from . import shared
from .shared import Command, Inputs, check_positive_vector, default_gains

#: the switching term's names, in code order
SWITCHING = ("boundary_layer", "sign")
_SIGN = float(SWITCHING.index("sign"))
#: the law's scratch in the work array (shared.work_array): s and the rigid model's n_e
#: (vectors), its M_e (a matrix)
WORK_EXTRA = (2, 1)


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
    gains: np.ndarray = field(init=False, repr=False, compare=False)
    """Derived: the gains packed as ``sample`` reads them: Lambda, kD, Phi (N each),
    beta_M, beta_rho, gamma, the switching term's code (SWITCHING)."""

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
        object.__setattr__(self, "gains", np.concatenate([self.Lambda, self.kD, self.Phi, [
            self.beta_M, self.beta_rho, self.gamma, float(SWITCHING.index(self.switching))]]))


def output(t: float, x, u: Inputs, p: SMCParams) -> Command:
    """The command at a sample (``sample``, the compiled kernel the component's compiled
    step runs too)."""
    work = shared.work_array(p.model.ndof, WORK_EXTRA)
    P, ws = p.model.kernel_data()
    P_r, ws_r = p.rigid_model.kernel_data()
    status = sample(u.packed(), p.gains, P, ws, P_r, ws_r, p.model.tau_max, work)
    return shared.finish(status, work, u, (p.model, u.eta_dot), (p.rigid_model, u.eta_dot))


@njit
def sample(u, g, P, ws, P_r, ws_r, tau_max, work):
    """One sample from the packed inputs ``u`` into ``work`` (uvms.control.shared; the
    law's scratch WORK_EXTRA): s, eta_r_ddot, the switching gain K per DOF, tau_e (module
    docstring) and the body command; ``g``: SMCParams.gains, (P_r, ws_r): the rigid
    model's kernel data. 0, or the status of the kernel that refused."""
    N = tau_max.shape[0]
    M, n_e, tau_e, e, e_dot, acc, tau, tau_u = shared.work_views(work, N)
    x = shared.law_scratch(work, N)
    s, n_r, M_r = x[0:N], x[N:2 * N], x[2 * N:2 * N + N * N]
    eta, eta_dot, eta_d, eta_d_dot, dd = shared.split_inputs(u, N)
    shared.errors(u, work, N)
    Lam, kD, Phi = g[0:N], g[N:2 * N], g[2 * N:3 * N]
    beta_M, beta_rho, gamma, sign = g[3 * N], g[3 * N + 1], g[3 * N + 2], g[3 * N + 3]
    for i in range(N):
        s[i] = e_dot[i] + Lam[i] * e[i]
        acc[i] = dd[i] - Lam[i] * e_dot[i]              # eta_r_ddot
    status = dyn.earth_frame(P, eta, eta_dot, ws, M, n_e)
    if status:
        return status
    status = dyn.earth_frame(P_r, eta, eta_dot, ws_r, M_r, n_r)
    if status:
        return status
    shared.matvec(M, acc, tau_e)                         # M_e eta_r_ddot
    for i in range(N):
        inertial = tau_e[i]
        K = gamma + beta_M * abs(inertial) + beta_rho * abs(n_e[i] - n_r[i])
        si = s[i]
        if sign != _SIGN:                                  # boundary_layer
            sw = min(max(si / Phi[i], -1.0), 1.0)
        else:
            sw = 1.0 if si > 0.0 else (-1.0 if si < 0.0 else si)
        tau_e[i] = inertial + n_e[i] - kD[i] * M[i * N + i] * si - K * sw
    return shared.body_command(u, tau_max, work)
