"""The component protocol: plain objects with named vector inputs, outputs and parameters.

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

import numpy as np

from .parameters import Parameter
from .params import check_scalar
from .presets import get_preset
from .signals import SIGNALS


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
