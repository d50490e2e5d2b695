"""The controller components: a sampled ``Controller`` over a control law's
``update``/``output`` pair (uvms.control.shared, fbl, smc, l1), one subclass per law.
The protocol is uvms.component's; the registry of every component is uvms.components."""

from __future__ import annotations

import math

import numpy as np

from ..component import Component
from ..model import Model
from ..parameters import table


class Controller(Component):
    """A sampled controller: at each sample instant (every Ts, which must be a whole
    multiple of the communication step) it reads the inputs, advances its state and
    computes the command, held until the next sample. The command is also computed at
    initialisation, from the inputs set then."""

    kind = "controller"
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

    def initialize(self, t0: float = 0.0) -> None:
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

    def _initial_state(self):
        return None

    def _command(self) -> None:
        cmd = self.LAW.output(self.time, self.state, self._inputs(), self.law_params)
        self.outputs["tau"][:] = cmd.tau
        self.outputs["tau_unsat"][:] = cmd.tau_unsat

    def check_step(self, h: float) -> None:
        if not self._Ts_fixed:        # Ts = 0: any step; the first one becomes Ts
            return
        ratio = self.Ts / h
        if not math.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-6 * ratio \
                or round(ratio) < 1:
            raise ValueError(f"parameter Ts = {self.Ts!r} s is not allowed with the "
                             f"communication step h = {h!r} s: Ts must be a whole multiple "
                             "of h")

    def do_step(self, t: float, h: float) -> None:
        if not self._Ts_fixed:                    # Ts = 0: the first step's size
            from .shared import check_sample_time
            if self.Ts != h:
                self.Ts = check_sample_time(float(h))
                self.law_params = self._make_params(self._model)
            self._Ts_fixed = True
        self.check_step(h)
        if t >= self.next_sample - 1e-9 * self.Ts:
            self._check_inputs()
            state = self._advance(t)
            self.time = t
            old = self.state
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


class ControllerSMC(Controller):
    """Sliding mode with boundary layer (uvms.control.smc)."""

    kind = "controller_smc"

    def __init__(self, preset: str):
        from . import smc
        self.LAW, self.LAW_PARAMS = smc, smc.SMCParams
        super().__init__(preset)

    def _make_params(self, model):
        p = self.parameters
        return self.LAW.SMCParams(model, self._vector_param("Lambda"), self._vector_param("kD"),
                                  self._vector_param("Phi"), beta_M=float(p["beta_M"]),
                                  beta_rho=float(p["beta_rho"]), gamma=float(p["gamma"]),
                                  switching=self._choice("switching"))


class ControllerL1(Controller):
    """L1 adaptive control (uvms.control.l1); also outputs its estimates."""

    kind = "controller_l1"
    OUTPUTS = ("tau", "tau_unsat", "omega_hat", "theta_hat", "sigma_hat", "x_tilde_norm")

    def __init__(self, preset: str):
        from . import l1
        self.LAW, self.LAW_PARAMS = l1, l1.L1Params
        super().__init__(preset)

    def _make_params(self, model):
        p = self.parameters
        return self.LAW.L1Params(
            model, self._vector_param("Kp"), self._vector_param("Kd"), Ts=self.Ts,
            law=self._choice("law"),
            omega_c=float(p["omega_c"]), a_s=float(p["a_s"]), k=float(p["k"]),
            gamma=float(p["gamma"]), substeps=int(p["substeps"]),
            omega_bounds=(float(p["omega_lower"]), float(p["omega_upper"])),
            theta_max=float(p["theta_max"]), sigma_max=float(p["sigma_max"]),
            eps=float(p["eps"]), scalar_omega=bool(self._int_param("scalar_omega", {0, 1})))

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
