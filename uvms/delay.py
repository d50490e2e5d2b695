"""Transport delays of a whole number of communication steps: what the controller measures
(the sensor path) and what the plant receives (the actuator path).

Two component kinds share one ring buffer (``_Delay``):

* ``delay_sensor``: inputs ``eta``, ``eta_dot`` (from the plant), outputs
  ``eta_delayed``, ``eta_dot_delayed`` (to the controller);
* ``delay_actuator``: input ``tau`` (from the controller), output ``tau_delayed`` (to
  the plant).

Two kinds, not one: in a Gauss-Seidel step a unit passes on within the step only what
the units before it produced, and a delay of zero steps must pass the plant's eta on to
the controller (so it steps before the controller) and the controller's command on to
the plant (so it steps between them). One unit cannot be in both places.

Semantics (a component of either kind with ``steps = k``, stepped with a fixed h): the
input held over its m-th step (m = 0, 1, ...) is sample m; after that step the output is
sample m - k, and for m < k the *fill*: the sensor's first sample (the plant's state at
t0: "the initial state before t0"), the actuator's zeros (no command was computed before
t0). So k = 0 passes the input through unchanged: a system with the delays at 0 is
the system without them, bit for bit. In the scenario's default order (sensor delay,
controller, actuator delay, plant, ...; orchestrator.scenario), with Gauss-Seidel, base
step h and t_m = t0 + m h:

* ``sensor_steps = k``: the controller's sample at t_m sees the plant's eta and eta_dot
  at t_{m-k} (at t0 before t0);
* ``actuator_steps = k``: the plant applies over [t_m, t_{m+1}] the command the
  controller computed at t_{m-k} (zero before t0).

A loop delay d = (sensor_steps + actuator_steps) h. With Jacobi every unit reads the
outputs of the previous step, so each delay unit adds one more step (as Jacobi already
delays the command by one step without them).

The step is the same at every call (checked: a delay counted in steps is a time only with
a fixed step); a scenario steps both delays at the base step (rate 1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import steps
from .component import Component
from .parameter_table import param, table

#: most steps of delay: 1 s at a 0.1 ms base step, 10 s at the default 1 ms, far beyond
#: the margins of these loops (ms); the ring holds steps + 1 samples of 2 N values (at
#: most 18 x 8 bytes), so at most ~1.4 MB. More is a typo.
MAX_DELAY_STEPS = 10_000


@dataclass(frozen=True)
class DelaySettings:
    """A delay component's parameter (the table of uvms.parameter_table)."""

    steps: int = param(f"transport delay, in communication steps (0 to {MAX_DELAY_STEPS}; "
                       "0: the input passes through unchanged)", integer=True, default=0)


class _Delay(Component):
    """A ring buffer of the last ``steps + 1`` input samples (see the module docstring)."""

    #: the value of the samples before the first: True the first input, False zeros
    FILL_FIRST = True

    def __init__(self, preset: str):
        self.PARAMETERS = table(DelaySettings, preset)
        super().__init__(preset)

    def initialize(self, t0: float = 0.0) -> None:
        self._step_fn = None        # until the new arrays are bound (a refusal keeps it off)
        v = self.parameters["steps"]
        if int(v) != v or not 0 <= int(v) <= MAX_DELAY_STEPS:
            raise ValueError(f"parameter steps = {v!r} is not allowed; a whole number of "
                             f"communication steps from 0 to {MAX_DELAY_STEPS} is required")
        self.k = int(v)
        n_in = self.n_input_values
        self._params = np.array([self.k, n_in, 1.0 if self.FILL_FIRST else 0.0])
        self._ring = np.zeros((self.k + 1) * n_in)
        self._count = np.array([0.0, math.nan])     # steps taken, the fixed step h
        self.time = float(t0)
        out = self.signal_block[n_in:]
        out[:] = self.signal_block[:n_in] if self.FILL_FIRST else 0.0
        self._bind_kernel()

    def _kernel_arrays(self):
        return (self.signal_block, self._clock, self._params, self._ring, self._count)

    def _python_step(self, t: float, h: float) -> None:
        """The compiled step's kernels (uvms.steps: ``delay_check``, ``delay_advance``),
        with the messages of what they refuse."""
        self._check_inputs()
        refused = steps.delay_check(self._count, h)
        if refused == steps.DELAY_BAD_H:
            raise ValueError(f"communication step h = {h!r} s: > 0 is required")
        if refused:
            raise ValueError(f"communication step h = {h!r} s after steps of "
                             f"{float(self._count[steps.DELAY_H])!r} s: a delay of whole "
                             "steps needs the same step at every call")
        steps.delay_advance(self.signal_block, self._params, self._ring, self._count, h)
        self.time = t + h

    def _state(self):
        return (self.time, self.k, self._ring, self._count,
                self.signal_block[self.n_input_values:])

    def _restore(self, state) -> None:
        self.time, k, ring, count, out = state
        if k != self.k or ring.shape != self._ring.shape:
            raise ValueError(f"a state of a delay of {k} steps over {ring.size // (k + 1)} "
                             f"values cannot be restored into one of {self.k} steps over "
                             f"{self.n_input_values}")
        self._ring[:], self._count[:] = ring, count
        self.signal_block[self.n_input_values:] = out


class SensorDelay(_Delay):
    """What the controller measures, ``steps`` communication steps late (module docstring);
    before t0 the plant's state at t0."""

    kind = "delay_sensor"
    INITIAL_OUTPUTS_READ_INPUTS = True       # filled with the first input
    INPUTS = ("eta", "eta_dot")
    OUTPUTS = ("eta_delayed", "eta_dot_delayed")
    FILL_FIRST = True


class ActuatorDelay(_Delay):
    """The command the plant receives, ``steps`` communication steps late (module
    docstring); zero before t0."""

    kind = "delay_actuator"
    INPUTS = ("tau",)
    OUTPUTS = ("tau_delayed",)
    FILL_FIRST = False
