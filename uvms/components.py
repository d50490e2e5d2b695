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
from .params import check_scalar
from .presets import get_preset
from .signals import SIGNALS


@dataclass(frozen=True)
class Parameter:
    """A component parameter: name, size (int or "N"), unit, default, description.
    ``kind`` is "real" or "integer"; ``unit`` may be a unit family (signals.UNIT_FAMILIES)."""

    name: str
    size: int | str
    unit: str
    default: object
    description: str
    kind: str = "real"

    def length(self, ndof: int) -> int:
        return ndof if self.size == "N" else int(self.size)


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

    def parameter(self, name: str) -> Parameter:
        for p in self.PARAMETERS:
            if p.name == name:
                return p
        raise KeyError(name)

    def _check_inputs(self) -> None:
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

    def _int_param(self, name: str, allowed) -> int:
        v = self.parameters[name]
        if int(v) != v or int(v) not in allowed:
            raise ValueError(f"parameter {name} = {v!r} is not allowed; allowed: "
                             f"{sorted(allowed)}")
        return int(v)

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
    sliver of a last step); inputs are held constant over the step (zero-order hold).
    """

    kind = "plant"
    INPUTS = ("tau", "tau_ext", "current")
    OUTPUTS = ("eta", "zeta", "eta_dot", "energy")
    PARAMETERS = (
        Parameter("eta0", "N", "pose", 0.0, "initial eta"),
        Parameter("zeta0", "N", "velocity", 0.0, "initial zeta"),
        Parameter("rho", 1, "kg/m3", 1025.0, "nominal water density (>= 0)"),
        Parameter("g", 1, "m/s2", 9.81, "gravitational acceleration (>= 0)"),
        Parameter("mass_scale", 1, "1", 1.0,
                  "true/nominal inertia (rigid + added mass) of an uncertainty study (> 0)"),
        Parameter("rho_scale", 1, "1", 1.0, "true/nominal water density (> 0)"),
        Parameter("drag_scale", 1, "1", 1.0, "multiplier of every drag coefficient (>= 0)"),
        Parameter("h_max", 1, "s", 2e-3,
                  "largest internal RK4 substep (> 0; <= 2 ms keeps the 9-DOF model stable)"),
    )

    def initialize(self, t0: float = 0.0) -> None:
        p = self.parameters
        eta0, zeta0 = self._vector_param("eta0"), self._vector_param("zeta0")
        self.h_max = self._scalar_param("h_max", positive=True)
        self.model = Model.from_preset(
            self.preset_name, rho=self._scalar_param("rho", nonnegative=True),
            g=self._scalar_param("g", nonnegative=True),
            mass_scale=p["mass_scale"], rho_scale=p["rho_scale"], drag_scale=p["drag_scale"])
        self.model.kinematics(eta0, zeta0)    # refuses a singular initial attitude
        self.eta, self.zeta = eta0.copy(), zeta0.copy()
        self.time = float(t0)
        self._update_outputs()

    def _update_outputs(self) -> None:
        o = self.outputs
        o["eta"][:] = self.eta
        o["zeta"][:] = self.zeta
        o["eta_dot"][:] = self.model.kinematics(self.eta, self.zeta)
        o["energy"][0] = self.model.energy(self.eta, self.zeta)

    def do_step(self, t: float, h: float) -> None:
        self._check_inputs()
        n = max(1, math.ceil(h / self.h_max - 1e-9))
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
        defaults = ref_mod.defaults_for(preset)
        self.PARAMETERS = ref_mod.parameter_table(defaults, Parameter)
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
    PARAMETERS = DisturbanceParams.parameter_table(Parameter)

    def initialize(self, t0: float = 0.0) -> None:
        params = DisturbanceParams.from_mapping(self.parameters, self.ndof)
        self.generator = DisturbanceGenerator(params, self.ndof)
        self.time = float(t0)
        self.generator.value(self.time, self.outputs["d"])

    def do_step(self, t: float, h: float) -> None:
        self.time = t + h
        self.generator.value(self.time, self.outputs["d"])

    def _state(self):
        return (self.time, self.generator.get_state())

    def _restore(self, state) -> None:
        self.time, gen = state
        self.generator.set_state(gen)
        self.generator.value(self.time, self.outputs["d"])


COMPONENTS = {"plant": Plant, "reference": Reference, "disturbance": Disturbance}
