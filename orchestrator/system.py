"""A system: component instances, their parameters and rates, and the connections between
them, plus the two backends that run it.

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
from .wiring import signature


class StepError(RuntimeError):
    """An instance refused a call; carries the instance, the time and the message."""

    def __init__(self, instance: str, time: float | None, message: str, status: str = "error"):
        self.instance, self.time, self.message, self.status = instance, time, message, status
        at = f" at t = {time:.6g} s" if time is not None else ""
        super().__init__(f"{instance}{at}: {message}")


class Unit:
    """One instance in a backend. ``inputs``/``outputs``: preallocated float arrays holding
    the instance's connected inputs and its outputs, in ``input_names``/``output_names``
    order (each entry a whole vector signal)."""

    name: str
    input_names: tuple
    output_names: tuple
    inputs: np.ndarray
    outputs: np.ndarray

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
        (``orchestrator.compiled.Native``, valid after ``initialize``), or None: the
        master then runs its Python loop."""
        return None

    def stepped(self, t: float) -> None:
        """The compiled loop stepped this unit from ``t`` last (what ``do_step`` notes)."""


def _layout(names, sizes):
    offsets = np.concatenate([[0], np.cumsum([sizes[n] for n in names])]).astype(int)
    return {n: slice(int(offsets[k]), int(offsets[k + 1])) for k, n in enumerate(names)}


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
        from .compiled import DIRECT, Native, address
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
    one C call and one status test per call, every check in fmi)."""

    def __init__(self, name: str, fmu_path: str | Path, input_names, output_names):
        from .fmi import FMUError, Instance
        self._FMUError = FMUError
        self.name = name
        self.input_names, self.output_names = tuple(input_names), tuple(output_names)
        try:
            self.instance = Instance(str(fmu_path), name)
        except FMUError as exc:
            raise StepError(name, None, str(exc)) from None
        inst = self.instance
        in_port = inst.port(*self.input_names) if self.input_names else None
        out_port = inst.port(*self.output_names)
        self.inputs = in_port.values if in_port else np.zeros(0)
        self.outputs = out_port.values
        # the per-step calls, bound once (no Python frame of this class in the hot loop)
        self.write_inputs = inst.writer(in_port, self._fail) if in_port else (lambda: None)
        self.read_outputs = inst.reader(out_port, self._fail)
        self.do_step = inst.stepper(self._fail)
        sizes = {n: len(inst.names(n)) for n in self.input_names + self.output_names}
        self.in_slices = _layout(self.input_names, sizes)
        self.out_slices = _layout(self.output_names, sizes)
        self._ports = (in_port, out_port)

    def native(self):
        from .compiled import FMU, Native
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
        from .fmi import MESSAGES, STATUS_NAMES, WARNING
        # the messages logged with a non-ok status (the informational ones are left out)
        logged = [m for st, _, m in MESSAGES.get(self.name, []) if st > WARNING] \
            or exc.messages
        msg = "; ".join(logged) if logged else "no message logged"
        return StepError(self.name, exc.time, f"{exc.call} returned "
                         f"{STATUS_NAMES.get(exc.status, exc.status)}: {msg}",
                         STATUS_NAMES.get(exc.status, "error"))

    def initialize(self, t0, parameters, inputs, before_exit=None):
        try:
            self.instance.initialize(
                t0, {**parameters, **inputs},
                before_exit=None if before_exit is None else (lambda: before_exit(self)))
        except self._FMUError as exc:
            raise self._error(exc) from None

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


def fmu_path(fmu_dir: str | Path, preset: str, kind: str) -> Path:
    return Path(fmu_dir) / preset / f"{kind}.fmu"


def make_units(scenario: Scenario, links, backend: str, fmu_dir: str | Path | None = None,
               names=None):
    """One unit per instance (or per instance of ``names``); each reads all its outputs
    and its connected inputs."""
    units = {}
    try:
        for inst in scenario.instances:
            if names is not None and inst.name not in names:
                continue
            ins = [l.input for l in links if l.dst == inst.name]
            outs = list(signature(inst.kind, scenario.preset)[1])
            if backend == "direct":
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
