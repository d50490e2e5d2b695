"""The controller components: a sampled ``Controller`` over a control law's
``update``/``output`` pair (uvms.control.shared, fbl, smc, l1), one subclass per law.
The protocol is uvms.component's; the registry of every component is uvms.components."""

from __future__ import annotations

import copy

import numpy as np

from .. import steps
from ..component import Component
from ..model import Model
from ..parameter_table import table


class Controller(Component):
    """A sampled controller: at each sample instant (every Ts, which must be a whole
    multiple of the communication step) it reads the inputs, advances its state and
    computes the command, held until the next sample. The command is also computed at
    initialisation, from the inputs set then."""

    kind = "controller"
    INITIAL_OUTPUTS_READ_INPUTS = True       # the command at t0, from the inputs then
    INPUTS = ("eta", "eta_dot", "eta_d", "eta_d_dot", "eta_d_ddot")
    OUTPUTS = ("tau", "tau_unsat")
    LAW = None
    #: the law's parameter dataclass whose param() fields are component parameters
    LAW_PARAMS = None

    def __init__(self, preset: str):
        from .shared import ControllerSettings
        self.PARAMETERS = table(ControllerSettings, preset) + (
            table(self.LAW_PARAMS, preset) if self.LAW_PARAMS else ())
        super().__init__(preset)

    def _nominal_model(self) -> Model:
        import dataclasses
        m = Model.from_preset(self.preset_name,
                              rho=self._scalar_param("rho_nominal", nonnegative=True),
                              mass_scale=self.parameters["mass_scale_nominal"])
        tau_max = self._vector_param("tau_max")
        if np.any(tau_max <= 0):
            raise ValueError(f"parameter tau_max = {tau_max.tolist()}: every limit must be > 0")
        preset = dataclasses.replace(m.preset, tau_max=tuple(tau_max))
        return Model(preset, m.environment, m.scaling)

    def _inputs(self):
        """The controller's view of its inputs (one object over the input arrays, which
        are updated in place)."""
        u = self.__dict__.get("_inputs_view")
        if u is None:
            from .shared import Inputs
            i = self.inputs
            u = self._inputs_view = Inputs(i["eta"], i["eta_dot"], i["eta_d"],
                                           i["eta_d_dot"], i["eta_d_ddot"])
        return u

    #: the sample time used for the initial command when Ts = 0 (every communication
    #: step) and no step has been taken yet; the first step's size replaces it
    TS_BEFORE_FIRST_STEP = 1e-3

    # the sampling clock lives in the compiled step's clock array (uvms.steps)
    Ts = property(lambda self: float(self._clock[steps.TS]),
                  lambda self, v: self._clock.__setitem__(steps.TS, v),
                  doc="the sample time, s")
    next_sample = property(lambda self: float(self._clock[steps.NEXT_SAMPLE]),
                           lambda self, v: self._clock.__setitem__(steps.NEXT_SAMPLE, v),
                           doc="when the next sample is due, s")
    _Ts_fixed = property(lambda self: bool(self._clock[steps.TS_FIXED]),
                         lambda self, v: self._clock.__setitem__(steps.TS_FIXED, float(v)))

    #: the law's own scratch in the compiled step's work array, in multiples of N and
    #: of N x N
    WORK_EXTRA = (0, 0)

    def initialize(self, t0: float = 0.0) -> None:
        self._step_fn = None        # until the new arrays are bound (a refusal keeps it off)
        from .shared import check_sample_time
        ts = self._scalar_param("Ts", nonnegative=True)
        self._Ts_auto = ts == 0.0
        self.Ts = self.TS_BEFORE_FIRST_STEP if self._Ts_auto else check_sample_time(ts)
        self._Ts_fixed = not self._Ts_auto
        self._model = self._nominal_model()
        self.law_params = self._make_params(self._model)
        self.time = float(t0)
        self._check_inputs()
        self.state = self._initial_state()
        self.next_sample = float(t0)
        self._command()
        from .shared import work_array
        self._work = work_array(self.ndof, self.WORK_EXTRA)
        self._bind_kernel()

    def _kernel_arrays(self):
        P, ws = self._model.kernel_data()
        return (self.signal_block, self._clock, P, ws, self._model.tau_max, self._work)

    def _initial_state(self):
        return None

    def _command(self) -> None:
        cmd = self.LAW.output(self.time, self.state, self._inputs(), self.law_params)
        self.outputs["tau"][:] = cmd.tau
        self.outputs["tau_unsat"][:] = cmd.tau_unsat

    def check_step(self, h: float) -> None:
        """The sampling rule (uvms.steps.ts_fits), with its message."""
        if not self._Ts_fixed:        # Ts = 0: any step; the first one becomes Ts
            return
        if not steps.ts_fits(self.Ts, float(h)):
            raise ValueError(f"parameter Ts = {self.Ts!r} s is not allowed with the "
                             f"communication step h = {h!r} s: Ts must be a whole multiple "
                             "of h")

    def _python_step(self, t: float, h: float) -> None:
        if not self._Ts_fixed:                    # Ts = 0: the first step's size
            from .shared import check_sample_time
            if self.Ts != h:
                self.Ts = check_sample_time(float(h))
                self.law_params = self._make_params(self._model)
                self._bind_kernel()
            self._Ts_fixed = True
        self.check_step(h)
        if steps.sample_due(self._clock, float(t)):
            self._check_inputs()
            state = self._advance(t)
            self.time = t
            old = copy.deepcopy(self.state)
            self.state = state
            try:
                self._command()
            except Exception:
                self.state = old
                raise
            self.next_sample = t + self.Ts
        self.time = t + h

    def _advance(self, t: float):
        return self.state

    def _state(self):
        return (self.time, self.next_sample, self.state, self.Ts, self._Ts_fixed)

    def _restore(self, state) -> None:
        self.time, self.next_sample, self.state, Ts, self._Ts_fixed = state
        if Ts != self.Ts:
            self.Ts = Ts
            self.law_params = self._make_params(self._model)
            self._bind_kernel()
        self._command()


class ControllerFBL(Controller):
    """Feedback linearisation (uvms.control.fbl)."""

    kind = "controller_fbl"

    def __init__(self, preset: str):
        from . import fbl
        self.LAW = fbl
        super().__init__(preset)

    def _make_params(self, model):
        return self.LAW.FBLParams(model, self._vector_param("Kp"), self._vector_param("Kd"))

    def _kernel_arrays(self):
        p = self.law_params
        return super()._kernel_arrays() + (p.Kp, p.Kd)


class ControllerSMC(Controller):
    """Sliding mode with boundary layer (uvms.control.smc)."""

    kind = "controller_smc"

    def __init__(self, preset: str):
        from . import smc
        self.LAW, self.LAW_PARAMS, self.WORK_EXTRA = smc, smc.SMCParams, smc.WORK_EXTRA
        super().__init__(preset)

    def _make_params(self, model):
        p = self.parameters
        return self.LAW.SMCParams(model, self._vector_param("Lambda"), self._vector_param("kD"),
                                  self._vector_param("Phi"), beta_M=float(p["beta_M"]),
                                  beta_rho=float(p["beta_rho"]), gamma=float(p["gamma"]),
                                  switching=self._choice("switching"))

    def _kernel_arrays(self):
        p = self.law_params
        P_r, ws_r = p.rigid_model.kernel_data()
        return super()._kernel_arrays() + (P_r, ws_r, p.gains)


class ControllerL1(Controller):
    """L1 adaptive control (uvms.control.l1); also outputs its estimates."""

    kind = "controller_l1"
    OUTPUTS = ("tau", "tau_unsat", "omega_hat", "theta_hat", "sigma_hat", "x_tilde_norm")

    def __init__(self, preset: str):
        from . import l1
        self.LAW, self.LAW_PARAMS = l1, l1.L1Params
        super().__init__(preset)
        self._allocate_state()

    def _make_params(self, model):
        p = self.parameters
        return self.LAW.L1Params(
            model, self._vector_param("Kp"), self._vector_param("Kd"), Ts=self.Ts,
            law=self._choice("law"),
            omega_c=float(p["omega_c"]), a_s=float(p["a_s"]), k=float(p["k"]),
            gamma=float(p["gamma"]), substeps=int(p["substeps"]),
            omega_bounds=(float(p["omega_lower"]), float(p["omega_upper"])),
            theta_max=float(p["theta_max"]), sigma_max=float(p["sigma_max"]),
            eps=float(p["eps"]),
            scalar_omega=bool(self._int_param("scalar_omega", {0, 1})))

    WORK_EXTRA = (5, 0)        # xs (2 N), u_n, the projection's two scratch vectors

    def _allocate_state(self) -> None:
        n = self.ndof
        # the adaptive state, then a scratch copy the compiled step computes a sample in
        # (layout: uvms.control.l1, L1_STATE); self.state is a view of the first half
        self._state_array = np.zeros(2 * (self.LAW.L1_STATE * n + 1))

    @property
    def state(self):
        """The adaptive state (uvms.control.l1.L1State) over the fixed state array."""
        n, a = self.ndof, self._state_array
        return self.LAW.L1State(a[0:2 * n].reshape(n, 2), a[2 * n:3 * n], a[3 * n:4 * n],
                                a[4 * n:5 * n], a[5 * n:6 * n], a[6 * n:7 * n],
                                float(a[7 * n]))

    @state.setter
    def state(self, s) -> None:
        n, a = self.ndof, self._state_array
        a[0:2 * n] = np.asarray(s.x_hat).reshape(-1)
        for k, v in enumerate((s.omega_hat, s.theta_hat, s.sigma_hat, s.sigma_um, s.u_ad)):
            a[(2 + k) * n:(3 + k) * n] = v
        a[7 * n] = s.x_tilde_norm

    def _kernel_arrays(self):
        p, d = self.law_params, self.law_params.derived
        return super()._kernel_arrays() + (p.Kp, p.Kd, d["scalars"], d["Am"], d["Ad"], d["Bd"],
                                           d["Pb"], self._state_array)

    def _initial_state(self):
        return self.LAW.initial_state(self._inputs(), self.law_params)

    def _advance(self, t: float):
        return self.LAW.update(t, self.state, self._inputs(), self.law_params)

    def _command(self) -> None:
        super()._command()
        o, s = self.outputs, self.state
        o["omega_hat"][:] = s.omega_hat
        o["theta_hat"][:] = s.theta_hat
        o["sigma_hat"][:] = s.sigma_hat
        o["x_tilde_norm"][0] = s.x_tilde_norm
