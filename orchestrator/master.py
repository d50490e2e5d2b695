"""The co-simulation master: fixed base step, Gauss-Seidel or Jacobi coupling, multi-rate.

Backend-agnostic: it drives ``orchestrator.system.Unit`` objects (direct components or
FMUs) through one vectorised input write, one ``do_step`` and one vectorised output read
per instance step; connections are precomputed (slice -> slice copies between the units'
buffers).

Time: the base step h is a whole number of nanoseconds and communication points are
``t_m = m h_ns / 1e9`` (never accumulated, no drift); an instance of rate r steps from t_m
with the step ``t_{m+r} - t_m``: libcosim's integer nanosecond clock, bit for bit.

Initialisation: instances are initialised with the controller last; before each one
leaves initialisation mode its connected inputs are set from the instances already
initialised (so the controller's first command is computed from the plant's initial state
and the reference at t0). Then every connected input is set once (the plant receives that
first command).

Coupling within a base step m (at t_m), among the instances due (m divisible by rate):
* Gauss-Seidel (default): in ``order``, each instance takes its inputs from the current
  outputs of its sources (already at t_{m+1} if the source stepped earlier in this base
  step), steps, and publishes its outputs. With the default order (controller, plant,
  reference, disturbance) the controller samples the plant at t_m and the plant applies
  that command over [t_m, t_{m+1}].
* Jacobi: every due instance steps from inputs set at t_m; the outputs of the instances
  whose step ends at t_{m+1} are read, and the inputs of the instances due next are set
  (libcosim's fixed-step algorithm: a slower instance publishes when its step is done).

Errors: the first discard, error or fatal status (or a refused direct call) stops the run;
``StepError`` names the instance, the time and its logged message. A failed instance is
never called again except to be freed (orchestrator.fmi).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


from .scenario import NS, Scenario
from .system import StepError, Unit


@dataclass
class Route:
    """Copies into one unit's input buffer: (destination slice, source unit, source slice)."""

    dst: Unit
    parts: list


class Master:
    def __init__(self, scenario: Scenario, units: dict[str, Unit], links):
        self.scenario = scenario
        self.units = units
        self.links = tuple(links)
        self.rates = {i.name: i.rate for i in scenario.instances}
        self.specs = {i.name: i for i in scenario.instances}
        self.routes = {}
        for name, u in units.items():
            parts = []
            for l in self.links:
                if l.dst == name:
                    src = units[l.src]
                    parts.append((u.in_slices[l.input], src, src.out_slices[l.output]))
            self.routes[name] = Route(u, parts)
        self.order = [units[n] for n in scenario.order]
        self.h_ns = round(scenario.step * NS)
        self.n_steps = scenario.steps()
        for name, r in self.rates.items():
            if self.n_steps % r:
                raise ValueError(f"duration {scenario.duration!r} s is {self.n_steps} base "
                                 f"steps, not a whole number of {name}'s steps (rate {r})")
        self.step_done = 0          # base steps completed
        self.failed: StepError | None = None
        self._initialised: set[str] = set()

    # ---- helpers -------------------------------------------------------------------------
    def time(self, m: int) -> float:
        return (m * self.h_ns) / NS

    def _gather(self, unit: Unit, only_initialised: bool = False) -> None:
        route = self.routes[unit.name]
        if not route.parts:
            return
        buf = unit.inputs
        for dst_sl, src, src_sl in route.parts:
            if only_initialised and src.name not in self._initialised:
                continue
            buf[dst_sl] = src.outputs[src_sl]
        unit.write_inputs()

    # ---- life cycle ----------------------------------------------------------------------
    def initialize(self) -> None:
        names = sorted(self.units, key=lambda n: self.specs[n].kind.startswith("controller"))
        for name in names:
            u, spec = self.units[name], self.specs[name]
            try:
                u.initialize(0.0, spec.parameters, spec.inputs,
                             before_exit=lambda unit: self._gather(unit,
                                                                   only_initialised=True))
            except StepError as exc:
                self.failed = exc
                raise
            self._initialised.add(name)
            u.read_outputs()
        for u in self.units.values():
            self._gather(u)

    def run(self, observe=None, *, until: int | None = None, should_stop=None) -> int:
        """Advance base steps until ``until`` (default: the scenario's end). ``observe(m)``
        is called after each base step m (outputs at t_m). ``should_stop()`` is polled
        every step (interruption). Returns the number of base steps completed."""
        if self.failed is not None:     # never call the instances again after a failure
            raise self.failed
        try:
            return self._run(observe, until, should_stop)
        except StepError as exc:
            self.failed = exc
            raise

    def _run(self, observe, until, should_stop) -> int:
        end = self.n_steps if until is None else min(until, self.n_steps)
        gauss_seidel = self.scenario.algorithm == "gauss-seidel"
        order = self.order
        rates = [self.rates[u.name] for u in order]
        gather = self._gather
        h_ns = self.h_ns
        # who steps at base step m, and whose step ends at m + 1, depend only on m modulo
        # the least common multiple of the rates (built once, not per step; one entry when
        # every instance steps every base step)
        period = math.lcm(*rates)
        schedule = [([(u, r) for u, r in zip(order, rates) if p % r == 0],
                     [u for u, r in zip(order, rates) if (p + 1) % r == 0])
                    for p in range(period)]
        m = self.step_done
        while m < end:
            t = (m * h_ns) / NS
            due, done = schedule[m % period]
            if gauss_seidel:
                for u, r in due:
                    gather(u)
                    u.do_step(t, ((m + r) * h_ns) / NS - t)   # libcosim's t_{m+r} - t_m
                    u.read_outputs()
            else:
                for u, r in due:
                    u.do_step(t, ((m + r) * h_ns) / NS - t)
                # an instance's outputs are published when its step ends (at t_{m+1}); the
                # instances due next take their inputs then (libcosim's transfer)
                for u in done:
                    u.read_outputs()
                for u in done:
                    gather(u)
            m += 1
            self.step_done = m
            if observe is not None:
                observe(m)
            if should_stop is not None and should_stop():
                break
        return m

    def close(self) -> None:
        for u in self.units.values():
            try:
                u.close()
            except Exception:  # noqa: BLE001 - freeing must go on for the others
                pass


__all__ = ["Master", "StepError"]
