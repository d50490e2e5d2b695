"""The master's compiled loop (orchestrator.compiled_loop) against its Python loop, on the
direct path: recorded rows bit for bit equal (Gauss-Seidel, Jacobi, multi-rate), a step a
component declines run by Python and the loop resumed within the base step, the same
StepError at the same step, an interruption that leaves consistent rows.

Two kinds of unit: scripted toys whose compiled step is a numba cfunc of this file (it
declines every third call and any non-finite input; the Python step does the same
arithmetic), and the real components with a compiled step that always declines (every
step then runs in Python, through the compiled loop's resume)."""

import numba
import numpy as np
import pytest
from numba import types

from orchestrator import scenario as scn
from orchestrator.compiled_loop import DIRECT, Native, address
from orchestrator.master import Master
from orchestrator.results import Recorder
from orchestrator.units import StepError, Unit, make_units
from orchestrator.wiring import signature, wire
from uvms._jit import pointer

#: kernel_args of a toy: block address, inputs, outputs, calls so far, decline every
BLOCK, N_IN, N_OUT, CALLS, EVERY = range(5)


@numba.cfunc(types.int32(types.CPointer(types.int64), types.float64, types.float64))
def toy_step(args, t, h):
    n_in, n_out = args[N_IN], args[N_OUT]
    block = numba.carray(pointer(args[BLOCK], numba.float64), n_in + n_out)
    args[CALLS] += 1
    s = 0.0
    for j in range(n_in):
        if not np.isfinite(block[j]):
            return 1                    # the Python step says why
        s += block[j]
    if args[CALLS] % args[EVERY] == 0:
        return 2                        # declined: the Python step does it
    if n_in:
        s = s / n_in
    for j in range(n_out):
        block[n_in + j] = 0.5 * block[n_in + j] + 0.25 * s + t + h * (j + 1)
    return 0


@numba.cfunc(types.int32(types.CPointer(types.int64), types.float64, types.float64))
def always_decline(args, t, h):
    return 1


class Toy(Unit):
    """Outputs y_j <- y_j / 2 + mean(inputs) / 4 + t + (j + 1) h, in a signal block (inputs
    first), stepped by ``toy_step`` or, when it declines, by ``do_step`` (same floats)."""

    def __init__(self, name, input_names, output_names, sizes, every=3):
        self.name = name
        self.input_names, self.output_names = tuple(input_names), tuple(output_names)
        self.in_slices, self.out_slices = _layout(self.input_names, sizes), \
            _layout(self.output_names, sizes)
        n_in = sum(sizes[n] for n in self.input_names)
        n_out = sum(sizes[n] for n in self.output_names)
        self.inputs, self.outputs = np.zeros(n_in), np.zeros(n_out)
        self.block = np.zeros(n_in + n_out)
        self.in_idx = np.arange(n_in, dtype=np.int64)
        self.out_idx = np.arange(n_in, n_in + n_out, dtype=np.int64)
        self.args = np.array([address(self.block), n_in, n_out, 0, every], dtype=np.int64)
        self.python_steps = 0

    def initialize(self, t0, parameters, inputs, before_exit=None):
        self.block[self.out_idx] = np.arange(1.0, self.out_idx.size + 1)
        if before_exit:
            before_exit(self)

    def write_inputs(self):
        self.block[self.in_idx] = self.inputs

    def read_outputs(self):
        self.outputs[:] = self.block[self.out_idx]
        return self.outputs

    def do_step(self, t, h):
        self.python_steps += 1
        values = [float(v) for v in self.block[self.in_idx]]
        s = 0.0
        for j, v in enumerate(values):
            if not np.isfinite(v):
                raise StepError(self.name, t, f"input {j + 1} = {v!r} is not finite")
            s += v
        if values:
            s = s / len(values)
        for j, k in enumerate(self.out_idx):
            self.block[k] = 0.5 * float(self.block[k]) + 0.25 * s + t + h * (j + 1)

    def native(self):
        return Native(DIRECT, address(self.inputs), self.inputs.size, address(self.outputs),
                      self.outputs.size, step=toy_step.address, args=address(self.args),
                      block=address(self.block), in_idx=address(self.in_idx),
                      out_idx=address(self.out_idx))


def _layout(names, sizes):
    out, off = {}, 0
    for n in names:
        out[n] = slice(off, off + sizes[n])
        off += sizes[n]
    return out


def _scenario(algorithm="gauss-seidel", duration=0.5, rates=None, **extra):
    data = {"preset": "mares", "duration": duration, "step": 1e-3, "algorithm": algorithm,
            "controller": {"type": "fbl"}, "outputs": {"interval": 1e-3}, **extra}
    for name, r in (rates or {}).items():
        data.setdefault(name, {})["rate"] = r
    if rates and "controller" in rates:
        data["controller"]["Ts"] = 1e-3 * rates["controller"]
    return scn.from_dict(data)


def _toys(sc):
    links = wire(sc)
    units = {}
    for inst in sc.instances:
        ins, outs = signature(inst.kind, sc.preset)
        used = [l.input for l in links if l.dst == inst.name]
        units[inst.name] = Toy(inst.name, used, list(outs), {**ins, **outs})
    return units, links


def _record(sc, units, links, loop, *, should_stop=None, until=None):
    """Initialise and run; (master, recorded rows, the StepError or None)."""
    m = Master(sc, units, links, loop=loop)
    m.initialize()
    rec = Recorder(m, None)
    rec(0)
    error = None
    try:
        m.run(rec, should_stop=should_stop, until=until)
    except StepError as exc:
        error = exc
    return m, rec.data(), error


@pytest.mark.parametrize("algorithm,rates", [("gauss-seidel", None), ("jacobi", None),
                                             ("gauss-seidel", {"controller": 10}),
                                             ("jacobi", {"controller": 10, "reference": 5})])
def test_toys_compiled_equals_python(algorithm, rates):
    """Every third call of each toy's compiled step declines (Python steps it, the loop
    resumes with the next unit of the base step): the rows are identical to the Python
    loop's, and both loops took as many Python steps as declined."""
    sc = _scenario(algorithm, rates=rates)
    runs = {}
    for loop in ("python", "compiled"):
        units, links = _toys(sc)
        m, data, error = _record(sc, units, links, loop)
        assert error is None and m.compiled == (loop == "compiled")
        runs[loop] = (data, units)
    (py, py_units), (cc, cc_units) = runs["python"], runs["compiled"]
    assert py.shape == (sc.steps() + 1, py.shape[1]) and np.array_equal(py, cc)
    for name, u in cc_units.items():
        calls = int(u.args[CALLS])
        assert calls == py_units[name].python_steps > 0
        assert u.python_steps == calls // 3            # the declined calls, run in Python


def test_toy_nan_input_same_error_same_step():
    """A non-finite value reaching the plant at step 123: both loops raise the same
    StepError there, record the same rows, and the failed unit is not called again."""
    sc = _scenario(duration=0.3)
    results = {}
    for loop in ("python", "compiled"):
        units, links = _toys(sc)
        ctrl = units["controller"]
        original = ctrl.do_step

        def poisoned(t, h, ctrl=ctrl, original=original):
            original(t, h)
            if round(t * 1e3) == 123:
                ctrl.block[ctrl.out_idx[0]] = np.nan
        ctrl.do_step = poisoned
        ctrl.args[EVERY] = 1            # every controller step in Python (poisoned)
        m, data, error = _record(sc, units, links, loop)
        assert error is not None
        plant = units["plant"]
        calls = (int(plant.args[CALLS]), plant.python_steps)
        with pytest.raises(StepError) as again:
            m.run()
        assert (int(plant.args[CALLS]), plant.python_steps) == calls
        assert again.value is error
        results[loop] = (str(error), error.status, error.time, m.step_done, data)
    py, cc = results["python"], results["compiled"]
    # traced to the output that produced it (issue 25), then the plant's own refusal
    assert py[0].startswith("controller.tau[1] = nan at t = 0.124 s, feeding plant.tau[1]")
    assert "(then plant at t = 0.123 s: input" in py[0] and "nan is not finite" in py[0]
    assert py[:4] == cc[:4] and py[3] == 123
    assert np.array_equal(py[4], cc[4]) and len(py[4]) == 124


def test_interruption_leaves_consistent_rows():
    """``should_stop`` polled between calls of the compiled loop: it stops at the end of a
    base step, every completed step recorded, the rows those of the Python loop."""
    sc = _scenario(duration=5.0)
    polls = []

    def stop_soon():
        polls.append(1)
        return len(polls) >= 3
    units, links = _toys(sc)
    m, data, error = _record(sc, units, links, "compiled", should_stop=stop_soon)
    n = m.step_done
    assert error is None and 0 < n < sc.steps() and len(polls) == 3
    assert len(data) == n + 1 and data[-1, 0] == m.time(n)
    units, links = _toys(sc)
    _, ref, _ = _record(sc, units, links, "python", until=n)
    assert np.array_equal(data, ref)


def test_resume_after_until_and_a_plain_observer():
    """Runs split by ``until`` and a plain observer (one call per step) give the rows of
    one run."""
    sc = _scenario(duration=0.2, algorithm="jacobi")
    units, links = _toys(sc)
    _, whole, _ = _record(sc, units, links, "python")
    units, links = _toys(sc)
    m = Master(sc, units, links, loop="compiled")
    m.initialize()
    rec = Recorder(m, None)
    rec(0)
    for until in (7, 8, 64, 200):
        m.run(rec, until=until)
    seen = []
    assert m.step_done == 200 and np.array_equal(rec.data(), whole)
    units, links = _toys(sc)
    m = Master(sc, units, links, loop="compiled")
    m.initialize()
    m.run(lambda k: seen.append((k, units["plant"].outputs.copy())))
    assert [k for k, _ in seen] == list(range(1, 201))
    cols = {u.name: sl for u, sl in rec.unit_columns()}["plant"]
    assert all(np.array_equal(o, whole[k, cols]) for k, o in seen)


def test_loop_choice():
    """``auto`` takes the compiled loop when every unit has native calls (``prepare``
    loads it without stepping), the Python loop when one has none; ``compiled`` then
    refuses; a bad name is refused."""
    sc = _scenario(duration=0.01)
    units, links = _toys(sc)
    m = Master(sc, units, links)
    m.initialize()
    assert m.prepare() is True and m.step_done == 0      # loaded, nothing stepped
    units, links = _toys(sc)
    units["plant"].native = lambda: None
    m = Master(sc, units, links)
    m.initialize()
    m.run()
    assert m.compiled is False and m.step_done == 10
    m = Master(sc, units, links, loop="compiled")
    with pytest.raises(ValueError, match="plant cannot be driven by the compiled loop"):
        m.run()
    with pytest.raises(ValueError, match="loop 'fast'"):
        Master(sc, units, links, loop="fast")


@pytest.mark.parametrize("algorithm,rates", [("gauss-seidel", None),
                                             ("jacobi", {"controller": 10})])
def test_real_components_declining_every_step(algorithm, rates, monkeypatch):
    """The direct backend's components, each given a compiled step that always declines:
    the compiled loop copies inputs and outputs, Python steps every unit, and the rows
    equal the Python loop's bit for bit."""
    sc = _scenario(algorithm, duration=0.3, rates=rates,
                   disturbance={"mode": "filtered"})
    links = wire(sc)
    rows = {}
    for loop in ("python", "compiled"):
        units = make_units(sc, links, "direct")
        for u in units.values():      # the master's entry point declines; do_step works
            monkeypatch.setattr(type(u.component), "step_address",
                                property(lambda self: always_decline.address))
        m, rows[loop], error = _record(sc, units, links, loop)
        assert error is None and m.compiled == (loop == "compiled")
    assert np.array_equal(rows["python"], rows["compiled"])
    assert np.ptp(rows["python"][:, 1]) > 0           # the plant moved
