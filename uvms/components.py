"""Co-simulation components: the plant, the reference, the disturbance and the registry
``COMPONENTS`` of every FMU kind, derived from the table of kinds uvms.kinds (the
controllers are in uvms.control.components, the transport delays in uvms.delay).

The protocol every component follows (inputs, outputs, parameters, ``initialize``,
``check_step``, ``do_step``, ``get_state`` / ``set_state``) is uvms.component's; this
module re-exports its names and the controllers', so ``uvms.components`` stays the one
place to import any component from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import reference as ref_mod
from . import steps
from .component import Component
from .control.components import Controller, ControllerFBL, ControllerL1, ControllerSMC
from .delay import ActuatorDelay, SensorDelay
from .disturbance import DisturbanceGenerator, DisturbanceParams
from .kinds import KINDS, component_class
from .model import Model
from .parameter_table import Parameter, param, table
from .physical import RHO_SEAWATER
from .signals import SIGNALS

__all__ = ["COMPONENTS", "MAX_SUBSTEPS", "ActuatorDelay", "Component", "Controller",
           "ControllerFBL", "ControllerL1", "ControllerSMC", "Disturbance", "Parameter",
           "Plant", "PlantSettings", "Reference", "SensorDelay"]

#: most RK4 substeps per plant communication step (ceil(h / h_max)): one substep costs
#: ~2-10 us (MARES, 9-DOF Jason), so a step stays under ~10 ms of wall time; h_max = 2 ms
#: already keeps the models stable, and RK4's error falls as h_max^4, so a thousandth of the
#: step is below float precision anyway. A smaller h_max is a typo, not more accuracy.
MAX_SUBSTEPS = 1000


@dataclass(frozen=True)
class PlantSettings:
    """The plant component's parameters (the table of uvms.parameter_table): the *true* system
    of a study; the controllers hold the nominal one (docs/architecture.md, "How data
    flows")."""

    eta0: tuple = param("initial eta", "pose", size="N", value=0.0)
    zeta0: tuple = param("initial zeta", "velocity", size="N", value=0.0)
    rho_true: float = param("true water density (>= 0; a scenario sets it to (1 + "
                            "uncertainty.delta_rho) x nominal.rho)", "kg/m3",
                            default=RHO_SEAWATER, checked_as="rho")
    g: float = param("gravitational acceleration (>= 0)", "m/s2", default=9.81)
    mass_scale_true: float = param(
        "true inertia (rigid + added mass) relative to the preset's (> 0; a scenario sets it "
        "to (1 + uncertainty.delta_M) x nominal.mass_scale)", default=1.0,
        checked_as="mass_scale")
    drag_scale: float = param("multiplier of every drag coefficient (>= 0)", default=1.0)
    h_max: float = param("largest internal RK4 substep (> 0; <= 2 ms keeps the 9-DOF model "
                         "stable)", "s", default=2e-3)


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
        self._step_fn = None        # until the new arrays are bound (a refusal keeps it off)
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
        self._work = np.zeros(steps.plant_work_size(self.ndof))
        self._work[-2:] = self.h_max, MAX_SUBSTEPS
        self._bind_kernel()

    def _kernel_arrays(self):
        P, ws = self.model.kernel_data()
        return (self.signal_block, self._clock, P, ws, self.eta, self.zeta, self._work)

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

    def _python_step(self, t: float, h: float) -> None:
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
        self.eta[:], self.zeta[:], self.time = eta, zeta, t + h     # in place: the kernel's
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
        self.time, eta, zeta = state
        self.eta[:], self.zeta[:] = eta, zeta
        self._update_outputs()


class Reference(Component):
    """Reference generator: helix / semicircle / hold for the vehicle, raised-cosine joint
    trajectories for an arm (docs/fmus.md, "Reference"), with analytic first and second
    derivatives."""

    kind = "reference"
    OUTPUTS = ("eta_d", "eta_d_dot", "eta_d_ddot")

    def __init__(self, preset: str):
        self.PARAMETERS = table(ref_mod.ReferenceParams, preset)
        super().__init__(preset)

    def initialize(self, t0: float = 0.0) -> None:
        self._step_fn = None        # until the new arrays are bound (a refusal keeps it off)
        self.params = ref_mod.ReferenceParams.from_mapping(self.parameters, self.ndof)
        self._packed = ref_mod.pack(self.params)
        self.time = float(t0)
        self._update_outputs()
        self._bind_kernel()

    def _kernel_arrays(self):
        return (self.signal_block, self._clock, self._packed)

    def _update_outputs(self) -> None:
        # the compiled evaluation: the outputs at t0 and after every step are the same code's
        ref_mod.evaluate_packed(self._packed, self.time, self.signal_block, self.ndof)

    def _python_step(self, t: float, h: float) -> None:
        self.time = t + h
        self._update_outputs()

    def _state(self):
        return self.time

    def _restore(self, state) -> None:
        self.time = state
        self._update_outputs()


class Disturbance(Component):
    """Seeded, reproducible disturbance on the generalised forces (docs/fmus.md,
    "Disturbance")."""

    kind = "disturbance"
    OUTPUTS = ("d",)

    def __init__(self, preset: str):
        self.PARAMETERS = table(DisturbanceParams, preset)
        super().__init__(preset)

    def initialize(self, t0: float = 0.0) -> None:
        self._step_fn = None        # until the new arrays are bound (a refusal keeps it off)
        params = DisturbanceParams.from_mapping(self.parameters, self.ndof)
        self.generator = DisturbanceGenerator(params, self.ndof)
        self._clock[steps.H_CHECKED] = math.nan      # no step size checked yet
        self.time = float(t0)
        self.generator.value(self.time, self.outputs["d"])
        self._bind_kernel()

    def _kernel_arrays(self):
        g = self.generator
        return (self.signal_block, self._clock, g.packed, g.state, g.noise)

    def check_step(self, h: float) -> None:
        self.generator.p.check_step(h)

    def _python_step(self, t: float, h: float) -> None:
        if h != self._clock[steps.H_CHECKED]:   # a new step size (a host's is usually fixed)
            self.check_step(h)
            self._clock[steps.H_CHECKED] = h
        self.time = t + h
        self.generator.value(self.time, self.outputs["d"])

    def _state(self):
        return (self.time, self.generator.get_state())

    def _restore(self, state) -> None:
        self.time, gen = state
        self.generator.set_state(gen)
        self.generator.value(self.time, self.outputs["d"])


#: kind -> component class, for every kind of uvms.kinds (the one table of kinds)
COMPONENTS = {kind: component_class(kind) for kind in KINDS}
