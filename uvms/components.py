"""Co-simulation components: plain objects with named vector inputs, outputs and parameters.

Every co-simulation unit is a component; an FMU is a thin slave that registers the
component's signals and copies values in and out, and the orchestrator's direct backend
drives the same objects in-process. The protocol:

* ``inputs``, ``outputs``: dicts name -> preallocated float64 array (write inputs in place,
  read outputs in place; the arrays are never replaced). They are consecutive views of one
  flat ``signal_block`` (inputs first, in ``INPUTS`` order, then outputs), so a wrapper can
  move all signals with one vectorised copy.
* ``parameters``: dict name -> value (float, int or float64 array), set before
  ``initialize``; ``PARAMETERS`` describes each (size, unit, default, description).
* ``initialize(t0)`` validates the parameters (``ValueError`` naming the parameter, the
  value and what is allowed), builds the internal objects and computes the outputs at t0.
* ``check_step(h)`` (after ``initialize``) raises ``ValueError`` if the communication step
  h is not allowed with the parameters (a controller's ``Ts`` not a multiple of h, more
  plant substeps or noise samples per step than bounded); ``do_step`` checks the same.
* ``do_step(t, h)`` advances from t to t + h and updates the outputs; it raises
  ``ValueError`` (bad input) or ``FloatingPointError`` / ``AttitudeSingularityError``
  (the state cannot be continued). After an exception the component is unchanged.
* ``get_state()`` / ``set_state(s)``: a deep copy of everything that evolves.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from . import reference as ref_mod
from .disturbance import DisturbanceGenerator, DisturbanceParams
from .model import Model
from .parameters import Parameter, param, table  # noqa: F401  (components.Parameter)
from .params import check_scalar
from .presets import get_preset
from .signals import SIGNALS

#: most RK4 substeps per plant communication step (ceil(h / h_max)): one substep costs
#: ~2-10 us (MARES, 9-DOF Jason), so a step stays under ~10 ms of wall time; h_max = 2 ms
#: already keeps the models stable, and RK4's error falls as h_max^4, so a thousandth of the
#: step is below float precision anyway. A smaller h_max is a typo, not more accuracy.
MAX_SUBSTEPS = 1000


@dataclass(frozen=True)
class PlantSettings:
    """The plant component's parameters (the table of uvms.parameters): the *true* system
    of a study; the controllers hold the nominal one (spec/CONTROL.md §5)."""

    eta0: tuple = param("initial eta", "pose", size="N", value=0.0)
    zeta0: tuple = param("initial zeta", "velocity", size="N", value=0.0)
    rho_true: float = param("true water density (>= 0; a scenario sets it to (1 + "
                            "uncertainty.delta_rho) x nominal.rho)", "kg/m3", default=1025.0)
    g: float = param("gravitational acceleration (>= 0)", "m/s2", default=9.81)
    mass_scale_true: float = param(
        "true inertia (rigid + added mass) relative to the preset's (> 0; a scenario sets it "
        "to (1 + uncertainty.delta_M) x nominal.mass_scale)", default=1.0)
    drag_scale: float = param("multiplier of every drag coefficient (>= 0)", default=1.0)
    h_max: float = param("largest internal RK4 substep (> 0; <= 2 ms keeps the 9-DOF model "
                         "stable)", "s", default=2e-3)


def _default_value(p: Parameter, ndof: int):
    n = p.length(ndof)
    if p.kind == "integer":
        return int(p.default)
    if n == 1 and p.size == 1:
        return float(p.default)
    return np.broadcast_to(np.asarray(p.default, dtype=float), (n,)).copy()


class Component:
    """Base class: signal and parameter bookkeeping shared by every component."""

    kind = "component"
    INPUTS: tuple[str, ...] = ()
    OUTPUTS: tuple[str, ...] = ()
    PARAMETERS: tuple[Parameter, ...] = ()

    def __init__(self, preset: str):
        self.preset_name = preset
        self.ndof = get_preset(preset).ndof
        names = self.INPUTS + self.OUTPUTS
        sizes = [SIGNALS[n].length(self.ndof) for n in names]
        self.signal_block = np.zeros(sum(sizes))
        offsets = np.concatenate([[0], np.cumsum(sizes)])
        views = {n: self.signal_block[offsets[k]:offsets[k + 1]] for k, n in enumerate(names)}
        self.inputs = {n: views[n] for n in self.INPUTS}
        self.outputs = {n: views[n] for n in self.OUTPUTS}
        self.n_input_values = int(offsets[len(self.INPUTS)])
        self.parameters = {p.name: _default_value(p, self.ndof) for p in self.PARAMETERS}
        self.time = 0.0

    def set_parameters(self, values: dict) -> None:
        """Set parameters by name; vector parameters are written in place (an FMU's setters
        hold those arrays). Unknown names raise KeyError; values are checked by
        ``initialize``."""
        for k, v in values.items():
            cur = self.parameters[k]
            if isinstance(cur, np.ndarray):
                cur[:] = v
            else:
                self.parameters[k] = v

    def parameter(self, name: str) -> Parameter:
        for p in self.PARAMETERS:
            if p.name == name:
                return p
        raise KeyError(name)

    def _check_inputs(self) -> None:
        if np.isfinite(self.signal_block[:self.n_input_values]).all():   # one call: fast path
            return
        for name, a in self.inputs.items():
            if not np.all(np.isfinite(a)):
                i = int(np.flatnonzero(~np.isfinite(a))[0])
                raise ValueError(f"input {name}[{i + 1}] = {float(a[i])!r} is not finite; "
                                 "finite reals are required")

    def _vector_param(self, name: str) -> np.ndarray:
        p = self.parameter(name)
        v = np.asarray(self.parameters[name], dtype=float).reshape(-1)
        n = p.length(self.ndof)
        if v.shape != (n,):
            raise ValueError(f"parameter {name} has {v.size} elements; {n} are required")
        if not np.all(np.isfinite(v)):
            i = int(np.flatnonzero(~np.isfinite(v))[0])
            raise ValueError(f"parameter {name}[{i + 1}] = {float(v[i])!r} is not finite")
        return v

    def _scalar_param(self, name: str, **rule) -> float:
        return check_scalar(f"parameter {name}", self.parameters[name], **rule)

    def _choice(self, name: str) -> str:
        """The name of an enumeration parameter's code (Parameter.choices)."""
        choices = self.parameter(name).choices
        return choices[self._int_param(name, range(len(choices)))]

    def _int_param(self, name: str, allowed) -> int:
        v = self.parameters[name]
        if int(v) != v or int(v) not in allowed:
            raise ValueError(f"parameter {name} = {v!r} is not allowed; allowed: "
                             f"{list(allowed)}")
        return int(v)

    def check_step(self, h: float) -> None:
        """Raise ValueError if the communication step ``h`` (s) is not allowed with the
        parameters (call after ``initialize``). Any step > 0 by default."""

    def get_state(self):
        return copy.deepcopy(self._state())

    def set_state(self, state) -> None:
        self._restore(copy.deepcopy(state))

    def _state(self):
        raise NotImplementedError

    def _restore(self, state) -> None:
        raise NotImplementedError


class Plant(Component):
    """The vehicle (or vehicle-manipulator) plant: RK4 integration of the core model.

    A communication step h is split into n = ceil(h / h_max) equal RK4 substeps (never a
    sliver of a last step, at most MAX_SUBSTEPS); inputs are held constant over the step
    (zero-order hold).
    """

    #: largest |initial state| by element unit (uvms.signals: eta is m / rad, zeta m/s /
    #: rad/s): far beyond any underwater vehicle (MARES and work-class ROVs move at ~2-3
    #: m/s and well under 1 rad/s) and small enough that the quadratic terms of the model
    #: (drag u|u|, Coriolis) stay far from overflow; 100 rad is ~16 turns of an angle
    INITIAL_LIMITS = {"m": 1e5, "rad": 100.0, "m/s": 100.0, "rad/s": 100.0}

    kind = "plant"
    INPUTS = ("tau", "tau_ext", "current")
    OUTPUTS = ("eta", "zeta", "eta_dot", "energy")

    def __init__(self, preset: str):
        self.PARAMETERS = table(PlantSettings, preset)
        super().__init__(preset)

    def initialize(self, t0: float = 0.0) -> None:
        p = self.parameters
        eta0, zeta0 = self._initial("eta0", "eta"), self._initial("zeta0", "zeta")
        self.h_max = self._scalar_param("h_max", positive=True)
        self.model = Model.from_preset(
            self.preset_name, rho=self._scalar_param("rho_true", nonnegative=True),
            g=self._scalar_param("g", nonnegative=True),
            mass_scale=p["mass_scale_true"], drag_scale=p["drag_scale"])
        self.model.kinematics(eta0, zeta0)    # refuses a singular initial attitude
        self.eta, self.zeta = eta0.copy(), zeta0.copy()
        self.time = float(t0)
        self._update_outputs()

    def _initial(self, name: str, signal: str) -> np.ndarray:
        """An initial-state vector, each element within INITIAL_LIMITS of its unit."""
        v = self._vector_param(name)
        sig = SIGNALS[signal]
        for i, x in enumerate(v):
            unit = sig.element_unit(i)
            limit = self.INITIAL_LIMITS[unit]
            if not abs(x) <= limit:
                raise ValueError(f"parameter {name}[{i + 1}] = {float(x)!r} {unit} is out of "
                                 f"range: |{name}[{i + 1}]| <= {limit:g} {unit} is allowed")
        return v

    def check_step(self, h: float) -> None:
        ratio = h / self.h_max
        if not ratio - 1e-9 <= MAX_SUBSTEPS:
            raise ValueError(f"parameter h_max = {self.h_max!r} s would split the "
                             f"communication step h = {h!r} s into {ratio:.4g} RK4 substeps; "
                             f"at most {MAX_SUBSTEPS} are allowed: h_max >= "
                             f"{h / MAX_SUBSTEPS!r} s is required")

    def _update_outputs(self) -> None:
        o = self.outputs
        o["eta"][:] = self.eta
        o["zeta"][:] = self.zeta
        o["eta_dot"][:] = self.model.kinematics(self.eta, self.zeta)
        o["energy"][0] = self.model.energy(self.eta, self.zeta)

    def do_step(self, t: float, h: float) -> None:
        self._check_inputs()
        ratio = h / self.h_max
        if not ratio - 1e-9 <= MAX_SUBSTEPS:
            self.check_step(h)
        n = max(1, math.ceil(ratio - 1e-9))
        self.model.set_current(self.inputs["current"])
        try:
            eta, zeta = self.model.step(self.eta, self.zeta, self.inputs["tau"], h / n,
                                        self.inputs["tau_ext"], nsteps=n)
        except FloatingPointError as exc:
            raise FloatingPointError(f"{exc} during the step from t = {t!r} s; "
                                     f"{self._largest()}") from None
        self.eta, self.zeta, self.time = eta, zeta, t + h
        self._update_outputs()

    def _largest(self) -> str:
        """The largest-magnitude element of the state and of each input, for messages."""
        parts = []
        for name, a in (("zeta", self.zeta), ("tau", self.inputs["tau"]),
                        ("tau_ext", self.inputs["tau_ext"])):
            i = int(np.argmax(np.abs(a)))
            parts.append(f"{name}[{i + 1}] = {float(a[i]):.6g}")
        return "largest: " + ", ".join(parts)

    def _state(self):
        return (self.time, self.eta, self.zeta)

    def _restore(self, state) -> None:
        self.time, self.eta, self.zeta = state
        self._update_outputs()


class Reference(Component):
    """Reference generator: helix / semicircle / hold for the vehicle, raised-cosine joint
    trajectories for an arm (CONTROL.md §5), with analytic first and second derivatives."""

    kind = "reference"
    OUTPUTS = ("eta_d", "eta_d_dot", "eta_d_ddot")

    def __init__(self, preset: str):
        self.PARAMETERS = table(ref_mod.ReferenceParams, preset)
        super().__init__(preset)

    def initialize(self, t0: float = 0.0) -> None:
        self.params = ref_mod.ReferenceParams.from_mapping(self.parameters, self.ndof)
        self.time = float(t0)
        self._update_outputs()

    def _update_outputs(self) -> None:
        o = self.outputs
        ref_mod.evaluate(self.params, self.time, o["eta_d"], o["eta_d_dot"], o["eta_d_ddot"])

    def do_step(self, t: float, h: float) -> None:
        self.time = t + h
        self._update_outputs()

    def _state(self):
        return self.time

    def _restore(self, state) -> None:
        self.time = state
        self._update_outputs()


class Disturbance(Component):
    """Seeded, reproducible disturbance on the generalised forces (CONTROL.md §5)."""

    kind = "disturbance"
    OUTPUTS = ("d",)

    def __init__(self, preset: str):
        self.PARAMETERS = table(DisturbanceParams, preset)
        super().__init__(preset)

    def initialize(self, t0: float = 0.0) -> None:
        params = DisturbanceParams.from_mapping(self.parameters, self.ndof)
        self.generator = DisturbanceGenerator(params, self.ndof)
        self._h_checked = None
        self.time = float(t0)
        self.generator.value(self.time, self.outputs["d"])

    def check_step(self, h: float) -> None:
        self.generator.p.check_step(h)

    def do_step(self, t: float, h: float) -> None:
        if h != self._h_checked:          # a new step size (the host's is usually fixed)
            self.check_step(h)
            self._h_checked = h
        self.time = t + h
        self.generator.value(self.time, self.outputs["d"])

    def _state(self):
        return (self.time, self.generator.get_state())

    def _restore(self, state) -> None:
        self.time, gen = state
        self.generator.set_state(gen)
        self.generator.value(self.time, self.outputs["d"])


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
        from .control.shared import ControllerSettings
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
            from .control.shared import Inputs
            i = self.inputs
            u = self._inputs_view = Inputs(i["eta"], i["eta_dot"], i["eta_d"],
                                           i["eta_d_dot"], i["eta_d_ddot"])
        return u

    #: the sample time used for the initial command when Ts = 0 (every communication
    #: step) and no step has been taken yet; the first step's size replaces it
    TS_BEFORE_FIRST_STEP = 1e-3

    def initialize(self, t0: float = 0.0) -> None:
        from .control.shared import check_sample_time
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
            from .control.shared import check_sample_time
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
        from .control import fbl
        self.LAW = fbl
        super().__init__(preset)

    def _make_params(self, model):
        return self.LAW.FBLParams(model, self._vector_param("Kp"), self._vector_param("Kd"))


class ControllerSMC(Controller):
    """Sliding mode with boundary layer (uvms.control.smc)."""

    kind = "controller_smc"

    def __init__(self, preset: str):
        from .control import smc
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
        from .control import l1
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


COMPONENTS = {"plant": Plant, "reference": Reference, "disturbance": Disturbance,
              "controller_fbl": ControllerFBL, "controller_smc": ControllerSMC,
              "controller_l1": ControllerL1}
