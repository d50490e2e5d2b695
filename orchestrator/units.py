"""The co-simulation units of a run (units of simulation, not of measure: those are the
signal table's, uvms.signals): component instances, their parameters and rates, and the
connections between them, plus the two backends that run them.

Connections come from ``orchestrator.wiring`` (``wire``: links by signal name, a
scenario's overrides; ``signature``: a component kind's inputs and outputs).

Backends share one interface (``Unit``), so the master (``orchestrator.master``) does not
know which one it drives:

* ``direct``: the core components (uvms.components) called in-process: the arithmetic the
  FMUs run, without FMI (for speed and debugging);
* ``fmu``: the built FMUs through fmpy's FMI 2.0 C API (orchestrator.fmi).

A unit moves all the signals of one direction in one call: ``write_inputs()`` copies its
input buffer into the instance, ``read_outputs()`` refreshes its output buffer (one
``fmi2SetReal`` / ``fmi2GetReal`` per step for the fmu backend).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uvms.components import COMPONENTS

from .scenario import Scenario
from .wiring import signature_of, user_port_type


class StepError(RuntimeError):
    """An instance refused a call; carries the instance, the time and the message."""

    def __init__(self, instance: str, time: float | None, message: str, status: str = "error"):
        self.instance, self.time, self.message, self.status = instance, time, message, status
        at = f" at t = {time:.6g} s" if time is not None else ""
        super().__init__(f"{instance}{at}: {message}")


class Abandoned(StepError):
    """An isolated unit's call was still running at the run's deadline or after a signal,
    and its process was killed (orchestrator.isolation). ``why``: ``timeout`` or the
    signal's name; the run ends as a timeout or as interrupted, not as the unit's failure."""

    def __init__(self, instance: str, time: float | None, message: str, why: str):
        super().__init__(instance, time, message, "abandoned")
        self.why = why


class Unit:
    """One instance in a backend. ``inputs``/``outputs``: preallocated float arrays holding
    the instance's connected inputs and its outputs, in ``input_names``/``output_names``
    order (each entry a whole vector signal). ``fixed_step``: the unit cannot take a
    variable step (an FMU's ``canHandleVariableCommunicationStepSize`` false): the master
    then passes it the one step ``rate h_ns / NS`` at every call, not the nanosecond
    clock's ``t_{m+r} - t_m`` (which differ in the last bits)."""

    name: str
    input_names: tuple
    output_names: tuple
    inputs: np.ndarray
    outputs: np.ndarray
    fixed_step: bool = False

    def initialize(self, t0: float, parameters: dict, inputs: dict,
                   before_exit=None) -> None:
        """Set parameters and constant inputs, call ``before_exit(self)`` (to set the
        connected inputs from already-initialised sources), then complete initialisation."""
        raise NotImplementedError

    def write_inputs(self) -> None:
        raise NotImplementedError

    def read_outputs(self) -> np.ndarray:
        raise NotImplementedError

    def do_step(self, t: float, h: float) -> None:
        raise NotImplementedError

    def reset(self) -> bool:
        """Back to a fresh, uninitialised instance (parameters at their defaults), to run
        another case without instantiating again. False if that is not possible (a failed
        FMU instance): make a new unit."""
        raise NotImplementedError

    def close(self) -> None:
        pass

    def messages(self) -> list[str]:
        return []

    def native(self):
        """The unit's C entry points for the master's compiled loop
        (``orchestrator.compiled_loop.Native``, valid after ``initialize``), or None: the
        master then runs its Python loop."""
        return None

    def stepped(self, t: float) -> None:
        """The compiled loop stepped this unit from ``t`` last (what ``do_step`` notes)."""


class Layout(dict):
    """Signal -> its slice of a unit buffer; (signal, element) -> that element's slice,
    computed when asked for (an element connection, orchestrator.wiring.Link.in_key /
    out_key)."""

    def __missing__(self, key):
        if isinstance(key, tuple) and len(key) == 2 and key[0] in self:
            whole, i = self[key[0]], key[1]
            if 0 <= i < whole.stop - whole.start:
                return slice(whole.start + i, whole.start + i + 1)
        raise KeyError(key)


def _layout(names, sizes) -> Layout:
    offsets = np.concatenate([[0], np.cumsum([sizes[n] for n in names])]).astype(int)
    return Layout((n, slice(int(offsets[k]), int(offsets[k + 1])))
                  for k, n in enumerate(names))


class DirectUnit(Unit):
    """A core component called in-process."""

    def __init__(self, name: str, kind: str, preset: str, input_names, output_names):
        self.name, self.kind, self.preset = name, kind, preset
        self.input_names, self.output_names = tuple(input_names), tuple(output_names)
        self._bind(COMPONENTS[kind](preset))

    def reset(self) -> bool:
        self._bind(COMPONENTS[self.kind](self.preset))
        return True

    def _bind(self, component) -> None:
        self.component = component
        c = self.component
        ins = {n: a.size for n, a in c.inputs.items()}
        outs = {n: a.size for n, a in c.outputs.items()}
        self.in_slices = _layout(self.input_names, ins)
        self.out_slices = _layout(self.output_names, outs)
        self.inputs = np.zeros(sum(ins[n] for n in self.input_names))
        self.outputs = np.zeros(sum(outs[n] for n in self.output_names))
        # index maps between the unit buffers and the component's signal block
        blk = c.signal_block
        base = blk.__array_interface__["data"][0]

        def block_index(arr):
            start = (arr.__array_interface__["data"][0] - base) // blk.itemsize
            return np.arange(start, start + arr.size)

        self._in_idx = (np.concatenate([block_index(c.inputs[n]) for n in self.input_names])
                        if self.input_names else np.zeros(0, dtype=int))
        self._out_idx = np.concatenate([block_index(c.outputs[n]) for n in self.output_names])
        self._in_slice = _as_slice(self._in_idx)
        self._out_slice = _as_slice(self._out_idx)
        self.time = None

    def initialize(self, t0, parameters, inputs, before_exit=None):
        c = self.component
        self.time = t0
        try:
            c.set_parameters(parameters)
            for k, v in inputs.items():
                c.inputs[k][:] = v
            if before_exit is not None:
                before_exit(self)
            c.initialize(t0)
        except (ValueError, ArithmeticError) as exc:
            raise StepError(self.name, t0, f"initialisation failed: {exc}") from None

    def write_inputs(self):
        self.component.signal_block[self._in_slice] = self.inputs

    def read_outputs(self):
        self.outputs[:] = self.component.signal_block[self._out_slice]
        return self.outputs

    def native(self):
        """The component's compiled step (``step_address``: ``int32_t step(int64_t *args,
        double t, double h)`` over ``kernel_args``; 0 stepped, else not done: the master
        calls ``do_step``), None when it has none."""
        c = self.component
        step = int(getattr(c, "step_address", 0) or 0)
        if not step:
            return None
        from .compiled_loop import DIRECT, Native, address
        args = c.kernel_args
        if not (isinstance(args, np.ndarray) and args.dtype == np.int64
                and args.flags.c_contiguous):
            raise TypeError(f"{self.name}: kernel_args must be a contiguous int64 array")
        in_idx = np.ascontiguousarray(self._in_idx, dtype=np.int64)
        out_idx = np.ascontiguousarray(self._out_idx, dtype=np.int64)
        return Native(DIRECT, address(self.inputs), self.inputs.size, address(self.outputs),
                      self.outputs.size, step=step, args=address(args),
                      block=address(c.signal_block), in_idx=address(in_idx),
                      out_idx=address(out_idx),
                      keep=(args, c.signal_block, in_idx, out_idx, self.inputs, self.outputs))

    def stepped(self, t):
        self.time = t

    def do_step(self, t, h):
        self.time = t
        try:
            self.component.do_step(t, h)
        except (ValueError, ArithmeticError) as exc:
            raise StepError(self.name, t, f"step from t = {t!r} s (h = {h!r} s) refused: "
                            f"{exc}") from None


def _as_slice(idx: np.ndarray):
    """A slice when the indices are consecutive (cheaper copies), else the index array."""
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0] + idx.size))
    return idx


class FMUUnit(Unit):
    """A built FMU through orchestrator.fmi (its bound fmi2SetReal/GetReal/DoStep calls:
    one C call and one status test per call, every check in fmi). ``isolate``: the FMU in
    its own process (orchestrator.isolation: the same calls, forwarded)."""

    def __init__(self, name: str, fmu_path: str | Path, input_names, output_names,
                 groups: dict | None = None, *, isolate: bool = False):
        """``groups``: signal -> the FMU variables of its elements where they are not
        grouped by the FMU's own names (a ``signals`` list: ``eta`` -> ``meas_1`` ..)."""
        from .fmi import FMUError, Instance, Port
        from .fmu_interface import capabilities
        self._FMUError = FMUError
        self.name = name
        self.isolate = isolate
        self.input_names, self.output_names = tuple(input_names), tuple(output_names)
        try:
            if isolate:
                from .isolation import IsolatedInstance
                self.instance = IsolatedInstance(str(fmu_path), name)
            else:
                self.instance = Instance(str(fmu_path), name)
        except FMUError as exc:
            raise self._error(exc) from None
        inst = self.instance
        try:
            # each signal's variables: the instance's grouping (x[1].., x[0]..) or a
            # signals list
            if groups:              # the instance sets and reads them by these names too
                inst.signals = {**inst.signals, **{k: tuple(v) for k, v in groups.items()}}
            self.variables = inst.signals

            def port(names):
                return Port([inst.vr[v] for n in names for v in self.variables[n]])
            in_port = port(self.input_names) if self.input_names else None
            out_port = port(self.output_names)
            self.inputs = in_port.values if in_port else np.zeros(0)
            self.outputs = out_port.values
            # the per-step calls, bound once (no Python frame of this class in the loop)
            self.write_inputs = (inst.writer(in_port, self._fail) if in_port
                                 else (lambda: None))
            self.read_outputs = inst.reader(out_port, self._fail)
            self.do_step = inst.stepper(self._fail)
            self.fixed_step = not capabilities(inst.md)[
                "canHandleVariableCommunicationStepSize"]
            sizes = {n: len(self.variables[n]) for n in self.input_names + self.output_names}
            self.in_slices = _layout(self.input_names, sizes)
            self.out_slices = _layout(self.output_names, sizes)
            self._ports = (in_port, out_port)
        except BaseException:
            inst.close()
            raise

    def native(self):
        from .compiled_loop import FMU, Native
        in_port, out_port = self._ports
        calls = self.instance.native_calls()
        in_vr, in_buf = in_port.addresses() if in_port else (0, 0)
        out_vr, out_buf = out_port.addresses()
        return Native(FMU, in_buf, in_port.n if in_port else 0, out_buf, out_port.n,
                      component=calls["component"], set_real=calls["set_real"],
                      get_real=calls["get_real"], do_step=calls["do_step"], in_vr=in_vr,
                      out_vr=out_vr, fail=self._fail, keep=(in_port, out_port))

    def stepped(self, t):
        self.instance.time = t

    def _error(self, exc) -> StepError:
        """The StepError of an FMUError: its kind and its reason (``FMUError.reason``),
        with the messages logged with a non-ok status (the informational ones left out)."""
        from .fmi import WARNING
        logged = [m for st, _, m in self.instance.logged() if st > WARNING] \
            if hasattr(self, "instance") else []
        text = exc.reason(timed=False, messages=logged)
        if exc.kind == "abandoned":
            return Abandoned(self.name, exc.time, text, exc.why)
        return StepError(self.name, exc.time, text, exc.kind)

    def initialize(self, t0, parameters, inputs, before_exit=None):
        try:
            self.instance.initialize(
                t0, {**parameters, **inputs},
                before_exit=None if before_exit is None else (lambda: before_exit(self)))
        except self._FMUError as exc:
            raise self._error(exc) from None
        except (KeyError, ValueError) as exc:   # a value the FMU has no variable for
            raise StepError(self.name, t0, f"initialisation failed: "
                            f"{exc.args[0] if exc.args else exc}") from None

    def _fail(self, status: int, call: str):
        """Raise the StepError of a discard/error/fatal status (the instance is marked)."""
        try:
            self.instance.check(status, call)
        except self._FMUError as exc:
            raise self._error(exc) from None

    def reset(self) -> bool:
        if self.instance.dead:
            return False
        try:
            self.instance.reset()
        except self._FMUError:
            return False
        return True

    def close(self):
        self.instance.close()

    def messages(self):
        return self.instance.messages()


class PythonUnit(Unit):
    """A user's Python class (orchestrator.user_units: ``Class(preset)`` with ``inputs``,
    ``outputs``, ``initialize``, ``do_step``) called in-process. Here, when a run starts,
    its module is imported and the class constructed (reading the scenario only read its
    declaration), and the instance is held to the interface the system was wired from
    (``declared``). Anything it raises is the instance's refusal (a failed run naming it),
    never a crash of the host."""

    def __init__(self, name: str, location: str, preset: str, input_names, output_names,
                 declared=None):
        self.name, self.location, self.preset = name, location, preset
        self.input_names, self.output_names = tuple(input_names), tuple(output_names)
        self.declared = declared
        self._bind()

    def _bind(self) -> None:
        from .user_units import make_python
        self.time = None
        try:
            self.obj = make_python(self.location, self.preset, self.declared)
        except ValueError as exc:
            raise StepError(self.name, None, str(exc)) from None
        o = self.obj
        sizes = {n: a.size for n, a in {**o.inputs, **o.outputs}.items()}
        self.in_slices = _layout(self.input_names, sizes)
        self.out_slices = _layout(self.output_names, sizes)
        self.inputs = np.zeros(sum(sizes[n] for n in self.input_names))
        self.outputs = np.zeros(sum(sizes[n] for n in self.output_names))
        # by name at every step: a class that replaces an array is still read right
        self._ins = [(n, self.in_slices[n]) for n in self.input_names]
        self._outs = [(n, self.out_slices[n]) for n in self.output_names]

    def reset(self) -> bool:
        try:
            self._bind()
        except StepError:
            return False
        return True

    def _refused(self, t, what: str, exc: BaseException) -> StepError:
        return StepError(self.name, t, f"{what}: {type(exc).__name__}: {exc}")

    def initialize(self, t0, parameters, inputs, before_exit=None):
        o = self.obj
        self.time = t0
        try:
            if parameters:
                if callable(getattr(o, "set_parameters", None)):
                    o.set_parameters(parameters)
                else:
                    o.parameters.update(parameters)
            for k, v in inputs.items():
                o.inputs[k][:] = v
            if before_exit is not None:
                before_exit(self)
            o.initialize(t0)
        except StepError:
            raise
        except Exception as exc:  # noqa: BLE001 - the user's code refused or failed
            raise self._refused(t0, "initialisation failed", exc) from None

    def write_inputs(self):
        ins = self.obj.inputs
        for n, sl in self._ins:
            ins[n][:] = self.inputs[sl]

    def read_outputs(self):
        outs = self.obj.outputs
        try:
            for n, sl in self._outs:
                self.outputs[sl] = outs[n]
        except (KeyError, ValueError, TypeError) as exc:
            raise self._refused(self.time, f"its output {n!r} cannot be read", exc) \
                from None
        return self.outputs

    def do_step(self, t, h):
        self.time = t
        try:
            self.obj.do_step(t, h)
        except Exception as exc:  # noqa: BLE001
            raise self._refused(t, f"step from t = {t:.9g} s (h = {h:.9g} s) refused",
                                exc) from None


def fmu_path(fmu_dir: str | Path, preset: str, kind: str) -> Path:
    return Path(fmu_dir) / preset / f"{kind}.fmu"


def user_fmu_path(inst, fmu_dir: str | Path | None) -> Path:
    """A user's FMU: its file where the scenario named it, else (a campaign's worker on
    another machine) the copy shipped into ``<fmu_dir>/user/<sha256>.fmu``."""
    p = Path(inst.location)
    if p.is_file() or fmu_dir is None:
        return p
    shipped = Path(fmu_dir) / "user" / f"{inst.sha256}.fmu"
    return shipped if shipped.is_file() else p


def _groups(inst, preset: str) -> dict:
    """A user FMU's signals whose elements are the variables its ``signals`` lists name."""
    from .user_units import of
    p = of(inst, preset)
    return {n: q.names for n, q in {**p.inputs, **p.outputs}.items() if q.names}


def unit_outputs(inst, preset: str) -> list[str]:
    """The outputs a unit reads and the recorder keeps: all of ours; a user FMU's Real
    ones (the master moves Real values)."""
    outs = signature_of(inst, preset)[1]
    if inst.source == "fmu":
        return [n for n in outs if user_port_type(inst, n, preset) == "Real"]
    return list(outs)


def make_units(scenario: Scenario, links, backend: str, fmu_dir: str | Path | None = None,
               names=None):
    """One unit per instance (or per instance of ``names``); each reads all its outputs
    and its connected inputs."""
    units = {}
    try:
        for inst in scenario.instances:
            if names is not None and inst.name not in names:
                continue
            ins = list(dict.fromkeys(l.input for l in links if l.dst == inst.name))
            outs = unit_outputs(inst, scenario.preset)
            if backend not in ("direct", "fmu"):
                raise ValueError(f"backend {backend!r}: allowed values are 'fmu', 'direct'")
            if inst.source == "python":     # a user's class: in-process on either backend
                units[inst.name] = PythonUnit(inst.name, inst.location, scenario.preset, ins,
                                              outs, inst.ports)
            elif inst.source == "fmu":      # a user's FMU: through FMI on either backend
                units[inst.name] = FMUUnit(inst.name, user_fmu_path(inst, fmu_dir), ins,
                                           outs, _groups(inst, scenario.preset),
                                           isolate=inst.isolate)
            elif backend == "direct":
                units[inst.name] = DirectUnit(inst.name, inst.kind, scenario.preset, ins, outs)
            elif backend == "fmu":
                path = fmu_path(fmu_dir, scenario.preset, inst.kind)
                if not path.is_file():
                    raise FileNotFoundError(
                        f"FMU {path} not found; build it with `uvms-cosim build --out "
                        f"{fmu_dir}`")
                from .fmu_file import check_fmu
                check_fmu(path, inst.kind, scenario.preset)   # FMUFileError: not this FMU
                units[inst.name] = FMUUnit(inst.name, path, ins, outs)
            else:
                raise ValueError(f"backend {backend!r}: allowed values are 'fmu', 'direct'")
    except BaseException:
        for u in units.values():
            u.close()
        raise
    return units
