"""PID control with gravity-and-buoyancy compensation: the industry baseline for ROVs and
AUVs [Fossen 2021, *Handbook of Marine Craft Hydrodynamics and Motion Control*, 2nd ed.,
§15.3 "PID control with gravity compensation"; anti-windup by conditional integration,
Åström & Hägglund 2006, *Advanced PID Control*, §3.5].

Earth-frame gains per DOF in the ideal (ISA) form, scaled by a *constant* inertia:
``a = -K_p (e + z / T_i) - K_d e_dot``, ``tau_e = M0 a + g_e_hat(eta)``, ``tau = sat(J^T
tau_e)``, with ``e = eta - eta_d`` (angles wrapped), ``z`` the integral of ``e``,
``M0 = diag(M_e_hat(0))`` the nominal earth-frame inertia at the zero pose (so that the
gains K_p [1/s2] and K_d [1/s] shared with the other controllers mean the same error
dynamics, ``e_ddot + K_d e_dot + K_p e + (K_p / T_i) z = 0`` per DOF, for a decoupled
vehicle at rest; the physical gains are ``M0 K_p`` in N/m, N.m/rad) and ``g_e_hat(eta) =
n_e_hat(eta, 0)`` the nominal restoring forces (weight and buoyancy of the vehicle and the
links) in the earth frame: the nominal model has no current, and at zero velocity its
Coriolis and drag terms vanish. Unlike FBL, nothing else of the model is used: no
inertia at the current pose, no Coriolis, no drag, no acceleration feedforward.

Integration (per sample of period T_s, backward rectangle): ``z_k = z_(k-1) + T_s e_k``,
except at a sample where the command held since the previous one was saturated in any DOF
(``tau != tau_unsat``): then z is held (conditional integration; the body-frame command
mixes the DOFs through J^T, so the whole integrator is held).

Here are the law (its compiled kernels ``integrate`` and ``sample``, which its Python
``update`` and ``output`` and the compiled step both run), its component and its compiled
step with its C entry point: the table of kinds (uvms.kinds) names all three.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import numpy as np

from .. import dynamics as dyn
from .._cfuncs import SIGNATURE, table
from .._jit import cfunc, njit
from ..model import Model
from ..parameter_table import param
from ..steps import DEFER, N_INPUTS, TS, _due, _end, arg, controller_arrays
from . import shared
from .components import Controller
from .shared import Command, Inputs, check_positive_vector, default_gains

#: T_i = INTEGRAL_FACTOR / K_d by default: the PID's characteristic polynomial per DOF,
#: s^3 + K_d s^2 + K_p s + K_p / T_i, is stable iff T_i K_d > 1 (Routh); a factor of 10
#: puts the integral's pole about ten times slower than the PD pair (-0.05 vs -0.5 rad/s
#: for the vehicle's default w_n = 0.5 rad/s) [A]
INTEGRAL_FACTOR = 10.0


def _default_Ti(preset) -> tuple:
    return tuple(INTEGRAL_FACTOR / default_gains(preset.ndof)[1])


@dataclass(frozen=True)
class PIDParams:
    model: Model
    """The controller's nominal model."""
    Kp: np.ndarray
    """Proportional gains, 1/s^2 (per DOF, > 0; ControllerSettings)."""
    Kd: np.ndarray
    """Derivative gains, 1/s (per DOF, > 0; ControllerSettings)."""
    Ti: np.ndarray = param("integral times T_i (> 0; stable for T_i K_d > 1, default 10 / "
                           "K_d)", "s", size="N", value=_default_Ti)
    Ts: float = 1e-3
    """The sample time, s (the component's)."""
    M0: np.ndarray = field(init=False, repr=False, compare=False)
    """Derived: diag(M_e_hat(0)), the constant inertia scaling the gains."""

    def __post_init__(self):
        n = self.model.ndof
        for name in ("Kp", "Kd", "Ti"):
            object.__setattr__(self, name, check_positive_vector(name, getattr(self, name), n))
        zero = np.zeros(n)
        object.__setattr__(self, "M0", np.ascontiguousarray(
            np.diag(self.model.earth_frame(zero, zero)[0])))


def initial_state(n: int) -> np.ndarray:
    """The integral of the error starts at zero."""
    return np.zeros(n)


#: the law's scratch in the work array (shared.work_array): a zero velocity (the
#: restoring forces are n_e(eta, 0))
WORK_EXTRA = (1, 0)


def update(t: float, z: np.ndarray, u: Inputs, p: PIDParams, saturated: bool) -> np.ndarray:
    """The integral at a sample (held while the previous command was saturated:
    ``saturated``; the compiled kernel ``integrate``)."""
    z_new = np.empty_like(z)
    work = shared.work_array(p.model.ndof, WORK_EXTRA)
    integrate(u.packed(), z, p.Ts, saturated, work, z_new)
    return z_new


def output(t: float, z: np.ndarray, u: Inputs, p: PIDParams) -> Command:
    """The command at a sample (``sample``, the compiled kernel the component's compiled
    step runs too)."""
    work = shared.work_array(p.model.ndof, WORK_EXTRA)
    P, ws = p.model.kernel_data()
    status = sample(u.packed(), z, p.Kp, p.Kd, p.Ti, p.M0, P, ws, p.model.tau_max, work)
    return shared.finish(status, work, u, (p.model, np.zeros_like(u.eta)))


@njit
def saturated(tau, tau_unsat):
    """Whether a command was saturated in any DOF (the integral is then held)."""
    for i in range(tau.shape[0]):
        if tau[i] != tau_unsat[i]:
            return True
    return False


@njit
def integrate(u, z, Ts, held, work, z_new):
    """z_new = z + T_s e (the backward rectangle rule), or z if ``held``."""
    N = z.shape[0]
    e = shared.errors(u, work, N)[0]
    for i in range(N):
        z_new[i] = z[i] if held else z[i] + Ts * e[i]


@njit
def sample(u, z, Kp, Kd, Ti, M0, P, ws, tau_max, work):
    """One sample from the packed inputs ``u`` and the integral ``z`` into ``work``
    (uvms.control.shared; the law's scratch WORK_EXTRA): acc = -K_p (e + z / T_i) -
    K_d e_dot, tau_e = M0 acc + g_e(eta) and the body command. 0, or the status of the
    kernel that refused."""
    N = tau_max.shape[0]
    M, n_e, tau_e, e, e_dot, acc, tau, tau_u = shared.work_views(work, N)
    zero = shared.law_scratch(work, N)[0:N]
    shared.errors(u, work, N)
    for i in range(N):
        acc[i] = -(Kp[i] * (e[i] + z[i] / Ti[i]) + Kd[i] * e_dot[i])
        zero[i] = 0.0
    status = dyn.earth_frame(P, shared.split_inputs(u, N)[0], zero, ws, M, n_e)
    if status:
        return status
    for i in range(N):
        tau_e[i] = M0[i] * acc[i] + n_e[i]
    return shared.body_command(u, tau_max, work)


class ControllerPID(Controller):
    """PID with gravity-and-buoyancy compensation (uvms.control.pid)."""

    kind = "controller_pid"
    LAW = sys.modules[__name__]
    LAW_PARAMS = PIDParams

    def __init__(self, preset: str):
        super().__init__(preset)
        # the integral, then a scratch copy the compiled step computes a sample in;
        # self.state is a view of the first half
        self._state_array = np.zeros(2 * self.ndof)

    WORK_EXTRA = WORK_EXTRA

    def _make_params(self, model):
        return PIDParams(model, self._vector_param("Kp"), self._vector_param("Kd"),
                         self._vector_param("Ti"), Ts=self.Ts)

    @property
    def state(self):
        return self._state_array[:self.ndof]

    @state.setter
    def state(self, z) -> None:
        self._state_array[:self.ndof] = z

    def _initial_state(self):
        return initial_state(self.ndof)

    def _advance(self, t: float):
        o = self.outputs
        return update(t, self.state, self._inputs(), self.law_params,
                      saturated(o["tau"], o["tau_unsat"]))

    def _state(self):               # a copy: self.state is a view of the state array
        time, next_sample, z, Ts, fixed = super()._state()
        return (time, next_sample, z.copy(), Ts, fixed)

    def _kernel_arrays(self):           # uvms.kinds: controller_pid's args
        p = self.law_params
        return super()._kernel_arrays() + (p.Kp, p.Kd, p.Ti, p.M0, self._state_array)


@njit
def pid_step(args, t, h):
    """ControllerPID.do_step: at a sample, the integral (held if the command was
    saturated: ``integrate``), then the command (``sample``)."""
    blk, clock, P, ws, tau_max, work, N = controller_arrays(args)
    Kp, Kd, Ti, M0, state = arg(args, 6), arg(args, 7), arg(args, 8), arg(args, 9), arg(args, 10)
    due = _due(clock, blk, N, t, h)
    if due < 0:
        return DEFER
    if due == 1:
        u, o = blk[:N_INPUTS * N], N_INPUTS * N
        cur, new = state[0:N], state[N:2 * N]
        integrate(u, cur, clock[TS], saturated(blk[o:o + N], blk[o + N:o + 2 * N]), work, new)
        if sample(u, new, Kp, Kd, Ti, M0, P, ws, tau_max, work):
            return DEFER
        cur[:] = new
    return _end(blk, clock, work, N, t, h, due)


def entry():
    """The C entry point of ``pid_step`` (uvms._cfuncs)."""
    @cfunc(SIGNATURE)
    def controller_pid(args, t, h):
        return pid_step(table(args), t, h)
    return controller_pid
