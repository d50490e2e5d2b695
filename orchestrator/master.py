"""The co-simulation master: fixed base step, Gauss-Seidel or Jacobi coupling, multi-rate.

Backend-agnostic: it drives ``orchestrator.units.Unit`` objects (direct components or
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
never called again except to be freed (orchestrator.fmi). When the refused instance's
inputs hold a non-finite value, the error names the output that produced it instead
(``NonFinite``: ``controller.u_1 = nan at t = 1 s, feeding plant.tau[1] (...)``).

Two loops do the same steps with the same floats (recorded rows bit for bit equal):
* the compiled loop (``orchestrator.compiled_loop``, numba over C function addresses), taken
  when every unit has native calls (``Unit.native()``: an FMU's fmi2SetReal/GetReal/DoStep,
  a direct component's compiled step). Python calls it for a slice of base steps (up to
  the recorder's free rows and about ``SLICE`` s of wall time), and between slices it
  commits the rows to the recorder (``rows_written``: flush, metrics), updates the
  progress and polls ``should_stop``, so an interruption lands within about ``SLICE`` s,
  at the end of a base step. A status above warning ends the slice and Python raises the
  unit's own StepError. A direct component's step that declines (non-zero) ends it too:
  Python runs that unit's ``do_step`` (and, Gauss-Seidel, its output read) and the loop
  resumes with the next unit of the same base step.
* the Python loop (``_run``), for units without native calls (or ``loop="python"``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .scenario import NS, Scenario
from .units import StepError, Unit


@dataclass
class Route:
    """Copies into one unit's input buffer: (destination slice, source unit, source slice)."""

    dst: Unit
    parts: list


class NonFinite(StepError):
    """A refusal traced to its cause: a non-finite output fed to the refused instance. The
    source is the instance blamed; ``cause`` is the refusal as the destination gave it."""

    def __init__(self, cause: StepError, src: str, variable: str, value: float,
                 time: float | None, feeding: str):
        value_text, tail = f"{variable} = {value}", f", feeding {feeding} (then {cause})"
        super().__init__(src, time, value_text + tail, cause.status)
        self.cause = cause
        at = f" at t = {time:.6g} s" if time is not None else ""
        self.args = (f"{src}.{value_text}{at}{tail}",)

    def __str__(self) -> str:
        return self.args[0]


#: the master's loops: ``auto`` (compiled when every unit has native calls), ``python``,
#: ``compiled`` (ValueError when a unit has none)
LOOPS = ("auto", "python", "compiled")
#: wall seconds of stepping per call of the compiled loop (the interruption latency),
#: and the most base steps per call
SLICE = 0.02
CHUNK_MAX = 4096


def schedule(order: list, rates: list[int]) -> list[tuple[list, list]]:
    """The multi-rate schedule both loops follow (``Master._run`` and the compiled loop's
    ``Plan``): per base step m modulo the least common multiple of the rates, the items of
    ``order`` (units, or their indices) due to step at m and those whose step ends at m + 1,
    in that order; ``rates[k]`` is ``order[k]``'s rate. One entry when every instance
    steps every base step."""
    period = math.lcm(*rates)
    return [([u for u, r in zip(order, rates) if p % r == 0],
             [u for u, r in zip(order, rates) if (p + 1) % r == 0]) for p in range(period)]


class Master:
    def __init__(self, scenario: Scenario, units: dict[str, Unit], links, *,
                 loop: str = "auto"):
        if loop not in LOOPS:
            raise ValueError(f"loop {loop!r}: allowed values are "
                             f"{', '.join(map(repr, LOOPS))}")
        self.loop = loop
        self.compiled: bool | None = None      # which loop runs: known at the first run
        self._plan = None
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
                    parts.append((u.in_slices[l.in_key], src, src.out_slices[l.out_key]))
            self.routes[name] = Route(u, parts)
        self.order = [units[n] for n in scenario.order]
        self.h_ns = round(scenario.step * NS)
        self.n_steps = scenario.steps()
        for name, r in self.rates.items():
            if self.n_steps % r:
                raise ValueError(f"duration {scenario.duration!r} s is {self.n_steps} base "
                                 f"steps, not a whole number of {name}'s steps (rate {r})")
        self.step_done = 0          # base steps completed
        #: unit -> the base step it last stepped from (-1: not yet), for ``_traced``
        self.last_m = {name: -1 for name in units}
        #: unit -> the one step it is given when it cannot take a variable one
        #: (``Unit.fixed_step``: rate h_ns / NS exactly), else 0.0 (the clock's steps)
        self.fixed_h = {name: (self.rates[name] * self.h_ns) / NS if u.fixed_step else 0.0
                        for name, u in units.items()}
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
        names = sorted(self.units, key=lambda n: n == "controller"
                       or self.specs[n].kind.startswith("controller"))
        for name in names:
            u, spec = self.units[name], self.specs[name]
            try:
                u.initialize(0.0, spec.parameters, spec.inputs,
                             before_exit=lambda unit: self._gather(unit,
                                                                   only_initialised=True))
            except StepError as exc:
                self.failed = self._traced(exc, 0)
                raise self.failed from None
            self._initialised.add(name)
            u.read_outputs()
        for u in self.units.values():
            self._gather(u)

    def run(self, observe=None, *, until: int | None = None, should_stop=None,
            progress=None) -> int:
        """Advance base steps until ``until`` (default: the scenario's end). ``observe(m)``
        is called after each base step m (outputs at t_m); an observer that takes rows
        (``results.Recorder``: ``rows_written``) has them written by the compiled loop.
        ``should_stop()`` is polled every step (Python loop) or every ``SLICE`` seconds
        (compiled loop); ``progress(m)`` is called every 256 steps or so (Python loop) or once
        per slice (compiled loop). Returns the
        number of base steps completed."""
        if self.failed is not None:     # never call the instances again after a failure
            raise self.failed
        try:
            plan = self._compiled_plan()
            if plan is None:
                return self._run(observe, until, should_stop, progress)
            return self._run_compiled(plan, observe, until, should_stop, progress)
        except StepError as exc:
            self.failed = self._traced(exc, self.step_done)
            if self.failed is exc:
                raise
            raise self.failed from None

    #: the statuses of a refusal (what a non-finite input can explain); an abandoned call
    #: or a process that died is left as it is (the runner tells those apart)
    REFUSALS = ("discard", "error", "fatal")

    def _traced(self, exc: StepError, m: int) -> StepError:
        """``exc``, or, for a refusal, the NonFinite error naming the output that fed a
        non-finite value to the refused instance (its first such input, in link order).
        ``m``: the base step the refusal happened in."""
        from .wiring import element_name
        if isinstance(exc, NonFinite) or exc.instance not in self.units \
                or exc.status not in self.REFUSALS:
            return exc
        preset = self.scenario.preset
        jacobi = self.scenario.algorithm != "gauss-seidel"
        for l in self.links:
            if l.dst != exc.instance or l.src not in self.units:
                continue
            src = self.units[l.src]
            values = src.outputs[src.out_slices[l.out_key]]
            bad = np.flatnonzero(~np.isfinite(values))
            if not bad.size:
                continue
            k = int(bad[0])
            i_out = k if l.out_index is None else l.out_index
            i_in = k if l.in_index is None else l.in_index
            # when those outputs were computed: at the end of the source's last step
            # (its initial outputs if it has not stepped). Gauss-Seidel reads them right
            # after the step; Jacobi publishes a step when it ends, so one still running
            # in base step m (it ends after m) left those of the step before, which ended
            # where it began
            last, r = self.last_m[l.src], self.rates[l.src]
            if last < 0 or exc.time is None:
                t = 0.0
            elif jacobi and last + r > m:
                t = self.time(last)
            else:
                t = self.time(last + r)
            var = element_name(self.specs[l.src], l.output, i_out, preset)
            dst = element_name(self.specs[l.dst], l.input, i_in, preset)
            return NonFinite(exc, l.src, var, float(values[k]), t, f"{l.dst}.{dst}")
        return exc

    def prepare(self) -> bool:
        """Choose the loop (after ``initialize``) and load the compiled one (from numba's
        cache, or compiled: about 4 s once per installation), so that the first ``run``
        does not pay for it. True if the compiled loop runs."""
        plan = self._compiled_plan()
        if plan is not None:
            from .compiled_loop import POS, M
            plan.state[M], plan.state[POS] = self.step_done, 0
            plan.call(plan.no_records, plan.scratch, plan.scratch_m, self.step_done, 0, 0)
        return bool(self.compiled)

    def _compiled_plan(self):
        """The compiled loop's tables (built at the first run, after ``initialize``), or
        None when the Python loop runs."""
        if self.compiled is None:
            natives = {} if self.loop == "python" else \
                {n: u.native() for n, u in self.units.items()}
            missing = [n for n, v in natives.items() if v is None]
            if self.loop == "compiled" and missing:
                raise ValueError(f"loop 'compiled': {', '.join(missing)} cannot be driven "
                                 "by the compiled loop (no native calls)")
            self.compiled = self.loop != "python" and not missing
            if self.compiled:
                try:
                    from .compiled_loop import Plan
                except ImportError:     # no numba/llvmlite here: the Python loop
                    if self.loop == "compiled":
                        raise
                    self.compiled = False
                    return None
                units = list(self.units.values())
                index = {u.name: i for i, u in enumerate(units)}
                routes = [[(d.start, index[src.name], sl.start, sl.stop - sl.start)
                           for d, src, sl in self.routes[u.name].parts] for u in units]
                self._plan = Plan(units, [natives[u.name] for u in units],
                                  [self.rates[u.name] for u in units],
                                  schedule([index[u.name] for u in self.order],
                                           [self.rates[u.name] for u in self.order]),
                                  routes, self.h_ns, self.scenario.algorithm == "gauss-seidel",
                                  fixed_h=[self.fixed_h[u.name] for u in units])
        return self._plan

    def _run_compiled(self, plan, observe, until, should_stop, progress) -> int:
        from .compiled_loop import CALL, CALLS, DEFER, FAILED, POS, ROWS, STATUS, UNIT, M
        end = self.n_steps if until is None else min(until, self.n_steps)
        takes_rows = hasattr(observe, "rows_written")
        records = plan.records(observe.unit_columns()) if takes_rows else plan.no_records
        state, units, h_ns = plan.state, plan.units, self.h_ns
        state[M], state[POS] = self.step_done, 0
        batch = 1                       # the first base step alone (its row reaches the
        #                                 disk at once), then sized to SLICE
        while state[M] < end:
            if takes_rows:
                chunk, chunk_m, fill = observe.chunk, observe.chunk_m, observe.fill
                rows = min(observe.free_rows(), batch)
            else:
                chunk, chunk_m, fill = plan.scratch, plan.scratch_m, 0
                rows = 1 if observe is not None else batch
            t0 = time.perf_counter()
            code = plan.call(records, chunk, chunk_m, end, fill, rows)
            wall = time.perf_counter() - t0
            m, rows = int(state[M]), int(state[ROWS])
            self.step_done = m
            for u, last in zip(units, plan.last_m):
                if last >= 0:
                    self.last_m[u.name] = int(last)
                    u.stepped((int(last) * h_ns) / NS)
            if takes_rows:
                observe.rows_written(rows)
            elif observe is not None and rows:
                observe(m)
            if code == FAILED:          # the unit's own StepError (it raises)
                plan.natives[state[UNIT]].fail(int(state[STATUS]), CALLS[state[CALL]])
                raise RuntimeError(f"status {int(state[STATUS])} not raised")  # not reached
            if code == DEFER:           # the unit's Python step, then on within step m
                u = units[state[UNIT]]
                t = (m * h_ns) / NS
                self.last_m[u.name] = m
                u.do_step(t, self.fixed_h[u.name]
                          or ((m + plan.rates[state[UNIT]]) * h_ns) / NS - t)
                if plan.gauss_seidel:
                    u.read_outputs()
                state[POS] += 1
                continue
            if progress is not None:
                progress(m)
            if should_stop is not None and should_stop():
                break
            if rows:
                batch = max(1, min(CHUNK_MAX, int(SLICE * rows / max(wall, 1e-9))))
        return self.step_done

    def _run(self, observe, until, should_stop, progress) -> int:
        end = self.n_steps if until is None else min(until, self.n_steps)
        gauss_seidel = self.scenario.algorithm == "gauss-seidel"
        gather = self._gather
        h_ns = self.h_ns
        # who steps at base step m, and whose step ends at m + 1 (``schedule``: built once),
        # with each unit's step: libcosim's t_{m+r} - t_m, or its fixed one (``fixed_h``)
        sched = [([(u, self.rates[u.name], self.fixed_h[u.name]) for u in due], done)
                 for due, done in schedule(self.order, [self.rates[u.name] for u in self.order])]
        period = len(sched)
        last_m = self.last_m
        m = self.step_done
        while m < end:
            t = (m * h_ns) / NS
            due, done = sched[m % period]
            if gauss_seidel:
                for u, r, fixed in due:
                    gather(u)
                    last_m[u.name] = m
                    u.do_step(t, fixed or ((m + r) * h_ns) / NS - t)
                    u.read_outputs()
            else:
                for u, r, fixed in due:
                    last_m[u.name] = m
                    u.do_step(t, fixed or ((m + r) * h_ns) / NS - t)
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
            if progress is not None and not m & 255:
                progress(m)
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
