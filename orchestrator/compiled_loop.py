"""The master's compiled loop: ``Master._run`` in numba, over C function addresses.

One call of ``run_steps`` advances the co-simulation by up to ``max_rows`` base steps with no
Python in between: per due unit it copies the connected outputs into the unit's input
buffer and sends them (``fmi2SetReal``, or a copy into a direct component's signal block),
steps it (``fmi2DoStep``, or the component's compiled step) and reads its outputs back
(``fmi2GetReal``, or a copy out of the signal block), in Gauss-Seidel or Jacobi order,
multi-rate, then writes the recorder's row of that base step (time and every unit's
outputs) into the recorder's preallocated chunk. It returns to Python when the rows are
written, at the end, at a status above warning (``FAILED``: Python raises the unit's own
StepError) and when a direct component's step declines (``DEFER``: Python runs that
unit's ``do_step``, and its output read under Gauss-Seidel, and calls again: the loop
resumes with the next unit of the same base step, ``state[POS]``).

Nothing of a particular run is compiled in: every address (functions, FMU components,
buffers) is an argument (an int64 table built by ``plan``), so the on-disk compile cache
(``cache=True``, in this package's ``__pycache__``; uvms._jit's ``njit``, which drops it
when the core's sources change) serves every run and every process.
The calls keep the GIL: an FMU with a Python slave takes it again itself
(``PyGILState_Ensure``), and fmpy's logger is a ctypes callback.

Times are the Python master's, bit for bit: t_m = (m h_ns) / NS from integers, and a unit
of rate r steps by ((m + r) h_ns) / NS - t_m (both operands below 2**53: exact floats), or
by r h_ns / NS at every step when it cannot take a variable step (``fixed_h``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numba
import numpy as np
from llvmlite import ir
from numba import float64, int64, types
from numba.extending import intrinsic

from uvms._jit import njit, pointer

from .scenario import NS

OK, WARNING = 0, 1

#: kinds of unit in the unit table
FMU, DIRECT = 0, 1
#: columns of the unit table (one row per unit; addresses are int64)
(KIND, COMPONENT, SET_REAL, GET_REAL, STEP, ARGS, IN_VR, OUT_VR, IN_BUF, N_IN, OUT_BUF,
 N_OUT, BLOCK, IN_IDX, OUT_IDX, RATE, N_FIELDS) = range(17)
#: what ``run_steps`` returns
DONE, DEFER, FAILED = 0, 1, 2
#: entries of the state array: the base step and the position in its due list to resume
#: at; after FAILED/DEFER the unit (index), the status and the call (CALLS); rows written
M, POS, UNIT, STATUS, CALL, ROWS, N_STATE = range(7)
CALLS = ("fmi2SetReal", "fmi2GetReal", "fmi2DoStep")
SET_CALL, GET_CALL, STEP_CALL = range(3)


# ---- calls at an address (llvmlite: an int64 address becomes a function pointer) ---------
def _pointer(builder, value, pointee):
    return builder.inttoptr(value, pointee.as_pointer())


@intrinsic
def _call_real(typingctx, fn, component, vr, n, values):
    """``fmi2SetReal``/``fmi2GetReal(fmi2Component, const fmi2ValueReference*, size_t,
    fmi2Real*)`` at the address ``fn``: the status."""
    if not all(isinstance(a, types.Integer) for a in (fn, component, vr, n, values)):
        return None

    def codegen(context, builder, signature, args):
        fn, c, vr, n, values = args
        void_p = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.IntType(32), [void_p, ir.IntType(32).as_pointer(),
                                                ir.IntType(64), ir.DoubleType().as_pointer()])
        return builder.call(_pointer(builder, fn, fnty),
                            [builder.inttoptr(c, void_p), _pointer(builder, vr, ir.IntType(32)),
                             n, _pointer(builder, values, ir.DoubleType())])
    return types.int32(fn, component, vr, n, values), codegen


@intrinsic
def _call_do_step(typingctx, fn, component, t, h):
    """``fmi2DoStep(fmi2Component, fmi2Real t, fmi2Real h, fmi2Boolean noSetFMUStatePrior
    ToCurrentPoint = true)`` at the address ``fn``: the status."""
    if not (isinstance(fn, types.Integer) and isinstance(component, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        fn, c, t, h = args
        void_p = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.IntType(32), [void_p, ir.DoubleType(), ir.DoubleType(),
                                                ir.IntType(32)])
        return builder.call(_pointer(builder, fn, fnty),
                            [builder.inttoptr(c, void_p), t, h, ir.Constant(ir.IntType(32), 1)])
    return types.int32(fn, component, types.float64, types.float64), codegen


@intrinsic
def _call_kernel(typingctx, fn, args, t, h):
    """A direct component's ``int32_t step(int64_t *args, double t, double h)`` at ``fn``."""
    if not (isinstance(fn, types.Integer) and isinstance(args, types.Integer)):
        return None

    def codegen(context, builder, signature, llargs):
        fn, a, t, h = llargs
        fnty = ir.FunctionType(ir.IntType(32), [ir.IntType(64).as_pointer(), ir.DoubleType(),
                                                ir.DoubleType()])
        return builder.call(_pointer(builder, fn, fnty), [_pointer(builder, a, ir.IntType(64)),
                                                          t, h])
    return types.int32(fn, args, types.float64, types.float64), codegen


# ---- the loop (njit: the core's, with its on-disk cache and its fallbacks) -------------------
@njit
def _buffer(units, u, which, n):
    return numba.carray(pointer(units[u, which], float64), units[u, n])


@njit
def _gather(units, routes, route_lo, route_hi, u):
    """The Python master's ``_gather``: connected outputs into the input buffer, then
    written to the instance (only when the unit has connections). The status (0 = ok)."""
    if route_hi[u] == route_lo[u]:
        return OK
    dst = _buffer(units, u, IN_BUF, N_IN)
    for q in range(route_lo[u], route_hi[u]):
        src = _buffer(units, routes[q, 2], OUT_BUF, N_OUT)
        d, s = routes[q, 1], routes[q, 3]
        for j in range(routes[q, 4]):
            dst[d + j] = src[s + j]
    if units[u, KIND] == FMU:
        return _call_real(units[u, SET_REAL], units[u, COMPONENT], units[u, IN_VR],
                          units[u, N_IN], units[u, IN_BUF])
    n = units[u, N_IN]
    block = pointer(units[u, BLOCK], float64)
    idx = numba.carray(pointer(units[u, IN_IDX], int64), n)
    for j in range(n):
        block[idx[j]] = dst[j]
    return OK


@njit
def _read(units, u):
    """The unit's ``read_outputs``: the status."""
    if units[u, KIND] == FMU:
        return _call_real(units[u, GET_REAL], units[u, COMPONENT], units[u, OUT_VR],
                          units[u, N_OUT], units[u, OUT_BUF])
    n = units[u, N_OUT]
    out = _buffer(units, u, OUT_BUF, N_OUT)
    block = pointer(units[u, BLOCK], float64)
    idx = numba.carray(pointer(units[u, OUT_IDX], int64), n)
    for j in range(n):
        out[j] = block[idx[j]]
    return OK


@njit
def _step(units, u, t, h):
    """fmi2DoStep (its status) or the component's step (0: stepped, else declined)."""
    if units[u, KIND] == FMU:
        return _call_do_step(units[u, STEP], units[u, COMPONENT], t, h)
    return _call_kernel(units[u, STEP], units[u, ARGS], t, h)


@njit
def _stop(state, code, m, pos, u, status, call, rows):
    state[M], state[POS], state[UNIT] = m, pos, u
    state[STATUS], state[CALL], state[ROWS] = status, call, rows
    return code


@njit
def run_steps(units, routes, route_lo, route_hi, due_lo, due, done_lo, done, records,
              chunk, chunk_m, last_m, fixed_h, state, h_ns, gauss_seidel, end, fill,
              max_rows):
    """Base steps from ``state[M]`` (from the unit at ``state[POS]`` of its due list) until
    ``end`` or ``max_rows`` rows are written at ``chunk[fill:]`` (``records`` empty: none
    are written). ``last_m[u]``: the base step unit u last stepped from; ``fixed_h[u]``:
    the one step of a unit that cannot take a variable one (rate h_ns / NS), 0.0 for the
    clock's. Returns DONE, DEFER or FAILED with ``state`` telling where (see the module
    docstring)."""
    period = len(due_lo) - 1
    m, pos, rows = state[M], state[POS], 0
    while m < end and rows < max_rows:
        t = (m * h_ns) / NS
        p = m % period
        for k in range(due_lo[p] + pos, due_lo[p + 1]):
            u = due[k]
            h = fixed_h[u] if fixed_h[u] > 0.0 else ((m + units[u, RATE]) * h_ns) / NS - t
            if gauss_seidel:
                status = _gather(units, routes, route_lo, route_hi, u)
                if status > WARNING:
                    return _stop(state, FAILED, m, k - due_lo[p], u, status, SET_CALL, rows)
            last_m[u] = m
            status = _step(units, u, t, h)
            if status != OK and units[u, KIND] == DIRECT:
                return _stop(state, DEFER, m, k - due_lo[p], u, status, STEP_CALL, rows)
            if status > WARNING:
                return _stop(state, FAILED, m, k - due_lo[p], u, status, STEP_CALL, rows)
            if gauss_seidel:
                status = _read(units, u)
                if status > WARNING:
                    return _stop(state, FAILED, m, k - due_lo[p], u, status, GET_CALL, rows)
        pos = 0
        if not gauss_seidel:
            # outputs published when a step ends (at t_{m+1}); the units due next take
            # their inputs then (libcosim's transfer)
            for k in range(done_lo[p], done_lo[p + 1]):
                status = _read(units, done[k])
                if status > WARNING:
                    return _stop(state, FAILED, m, 0, done[k], status, GET_CALL, rows)
            for k in range(done_lo[p], done_lo[p + 1]):
                status = _gather(units, routes, route_lo, route_hi, done[k])
                if status > WARNING:
                    return _stop(state, FAILED, m, 0, done[k], status, SET_CALL, rows)
        m += 1
        if len(records):
            row = fill + rows
            chunk[row, 0] = (m * h_ns) / NS
            for q in range(len(records)):
                src = _buffer(units, records[q, 0], OUT_BUF, N_OUT)
                c = records[q, 1]
                for j in range(len(src)):
                    chunk[row, c + j] = src[j]
            chunk_m[row] = m
        rows += 1
    return _stop(state, DONE, m, 0, -1, OK, -1, rows)


# ---- what Python hands the loop --------------------------------------------------------
@dataclass
class Native:
    """A unit's entry points for the compiled loop (``Unit.native()``), all addresses.

    ``inputs``/``outputs``: the unit's input and output buffers (float64, ``n_inputs`` /
    ``n_outputs`` values, the ``Unit.inputs``/``outputs`` arrays). FMU: ``component`` and
    the ``set_real``/``get_real``/``do_step`` functions, the value references ``in_vr``/
    ``out_vr`` (fmi2ValueReference arrays); ``fail(status, call)`` raises the unit's
    StepError. Direct: ``step(args, t, h)`` and its ``args``, the component's
    ``signal_block`` and the int64 index arrays ``in_idx``/``out_idx`` into it (at
    ``block``, ``in_idx``, ``out_idx``). ``keep``: objects that own those addresses."""

    kind: int
    inputs: int
    n_inputs: int
    outputs: int
    n_outputs: int
    component: int = 0
    set_real: int = 0
    get_real: int = 0
    do_step: int = 0
    in_vr: int = 0
    out_vr: int = 0
    fail: object = None
    step: int = 0
    args: int = 0
    block: int = 0
    in_idx: int = 0
    out_idx: int = 0
    keep: tuple = field(default=(), repr=False)


def address(a: np.ndarray) -> int:
    return a.__array_interface__["data"][0]


class Plan:
    """The tables of one master's units for ``run_steps`` (built once, after the units are
    initialised: a direct component's step address is valid from then on).

    ``units``: every unit (index = position), ``natives`` theirs, ``rates`` their rates,
    ``schedule`` the multi-rate schedule of unit indices (``master.schedule``: per base
    step modulo its period, the units due in stepping order and those whose step ends),
    ``routes``: per destination unit its list of
    (destination offset, source unit index, source offset, length) copies, ``records``:
    (unit index, first column) of each unit's outputs in a recorder's row; ``fixed_h``:
    per unit its fixed step (``Master.fixed_h``), 0.0 where it takes the clock's."""

    def __init__(self, units, natives, rates, schedule, routes, h_ns, gauss_seidel, *,
                 fixed_h=None):
        self.units = units
        self.natives = natives
        tab = np.zeros((len(units), N_FIELDS), dtype=np.int64)
        for i, (n, r) in enumerate(zip(natives, rates)):
            tab[i, [KIND, COMPONENT, SET_REAL, GET_REAL, IN_VR, OUT_VR, IN_BUF, N_IN,
                    OUT_BUF, N_OUT, BLOCK, IN_IDX, OUT_IDX, RATE, ARGS]] = (
                n.kind, n.component, n.set_real, n.get_real, n.in_vr, n.out_vr, n.inputs,
                n.n_inputs, n.outputs, n.n_outputs, n.block, n.in_idx, n.out_idx, r, n.args)
            tab[i, STEP] = n.do_step if n.kind == FMU else n.step
        self.table = tab
        rows, lo = [], [0]
        for i in range(len(units)):
            rows += [(i, d, s, so, k) for d, s, so, k in routes[i]]
            lo.append(len(rows))
        self.routes = np.array(rows, dtype=np.int64).reshape(-1, 5)
        self.route_lo = np.array(lo[:-1], dtype=np.int64)
        self.route_hi = np.array(lo[1:], dtype=np.int64)
        # the schedule flattened: entry p's units at due[due_lo[p]:due_lo[p + 1]] (and done)
        due, done, due_lo, done_lo = [], [], [0], [0]
        for due_p, done_p in schedule:
            due += due_p
            done += done_p
            due_lo.append(len(due))
            done_lo.append(len(done))
        self.due, self.done = np.array(due, np.int64), np.array(done, np.int64)
        self.due_lo, self.done_lo = np.array(due_lo, np.int64), np.array(done_lo, np.int64)
        self.rates = [int(r) for r in rates]
        self.last_m = np.full(len(units), -1, dtype=np.int64)
        self.fixed_h = np.array(fixed_h if fixed_h is not None else [0.0] * len(units),
                                dtype=np.float64)
        self.state = np.zeros(N_STATE, dtype=np.int64)
        self.h_ns, self.gauss_seidel = int(h_ns), bool(gauss_seidel)
        self.no_records = np.zeros((0, 2), dtype=np.int64)
        self.scratch = np.zeros((1, 1))
        self.scratch_m = np.zeros(1, dtype=np.int64)

    def records(self, unit_columns) -> np.ndarray:
        """The (unit index, first column) table of a recorder's ``unit_columns()``."""
        index = {id(u): i for i, u in enumerate(self.units)}
        return np.array([(index[id(u)], sl.start) for u, sl in unit_columns],
                        dtype=np.int64).reshape(-1, 2)

    def call(self, records, chunk, chunk_m, end: int, fill: int, max_rows: int) -> int:
        return run_steps(self.table, self.routes, self.route_lo, self.route_hi, self.due_lo,
                         self.due, self.done_lo, self.done, records, chunk, chunk_m,
                         self.last_m, self.fixed_h, self.state, self.h_ns,
                         self.gauss_seidel, end, fill, max_rows)


__all__ = ["Native", "Plan", "run_steps", "address",
           "DONE", "DEFER", "FAILED", "FMU", "DIRECT", "CALLS"]
