"""The master's coupling logic with scripted fake units (no physics): which instance steps
when, with which step size and which input values; drift-free times; the first error stops
the run and the failed instance is never called again."""

import numpy as np
import pytest

from orchestrator import scenario as scn
from orchestrator.master import Master
from orchestrator.units import StepError, Unit
from orchestrator.wiring import wire


class Fake(Unit):
    """Output = [number of steps taken, last input seen]; records every call."""

    def __init__(self, name, input_names, output_names, sizes, log, fail_at=None):
        self.name = name
        self.input_names, self.output_names = tuple(input_names), tuple(output_names)
        off, self.in_slices = 0, {}
        for n in self.input_names:
            self.in_slices[n] = slice(off, off + sizes[n])
            off += sizes[n]
        self.inputs = np.zeros(off)
        off, self.out_slices = 0, {}
        for n in self.output_names:
            self.out_slices[n] = slice(off, off + sizes[n])
            off += sizes[n]
        self.outputs = np.zeros(off)
        self._state = np.zeros(off)
        self.log, self.fail_at, self.steps, self.seen = log, fail_at, 0, []
        self.fail_status = "error"

    def initialize(self, t0, parameters, inputs, before_exit=None):
        self.log.append(("init", self.name))
        if before_exit:
            before_exit(self)

    def write_inputs(self):
        self.seen.append(self.inputs.copy())

    def read_outputs(self):
        self.outputs[:] = self._state
        return self.outputs

    def do_step(self, t, h):
        self.log.append(("step", self.name, t, h))
        if self.fail_at is not None and self.steps == self.fail_at:
            raise StepError(self.name, t, "scripted failure", self.fail_status)
        self.steps += 1
        self._state[:] = self.steps


def _system(algorithm="gauss-seidel", duration=0.01, rates=None, fail=None):
    data = {"preset": "mares", "duration": duration, "step": 1e-3, "algorithm": algorithm,
            "controller": {"type": "fbl"}}
    for name, r in (rates or {}).items():
        data.setdefault(name, {})["rate"] = r
    if rates and "controller" in rates:
        data["controller"]["Ts"] = 1e-3 * rates["controller"]
    sc = scn.from_dict(data)
    links = wire(sc)
    from orchestrator.wiring import signature
    log = []
    units = {}
    for inst in sc.instances:
        ins, outs = signature(inst.kind, sc.preset)
        used = [l.input for l in links if l.dst == inst.name]
        units[inst.name] = Fake(inst.name, used, list(outs), {**ins, **outs}, log,
                                fail_at=(fail or {}).get(inst.name))
    return sc, Master(sc, units, links), units, log


def test_gauss_seidel_order_and_inputs():
    """Default order: controller, plant, reference, disturbance. The plant sees the
    controller's output of the same base step (k + 1 steps at its k-th step), the
    controller the plant's of the previous one (k)."""
    sc, m, u, log = _system()
    m.initialize()
    assert [e[1] for e in log if e[0] == "init"][-1] == "controller"   # controller last
    m.run()
    steps = [e for e in log if e[0] == "step"]
    assert [e[1] for e in steps[:4]] == ["controller", "plant", "reference", "disturbance"]
    tau = u["plant"].in_slices["tau"]
    eta = u["controller"].in_slices["eta"]
    plant_seen = [s[tau][0] for s in u["plant"].seen[-10:]]
    ctrl_seen = [s[eta][0] for s in u["controller"].seen[-10:]]
    assert plant_seen == list(range(1, 11))
    assert ctrl_seen == list(range(0, 10))


def test_jacobi_uses_outputs_of_the_previous_step():
    sc, m, u, log = _system("jacobi")
    m.initialize()
    m.run()
    tau = u["plant"].in_slices["tau"]
    # at its k-th step (k = 0..9) the plant has the controller's output after k steps
    steps_seen = [s[tau][0] for s in u["plant"].seen]
    # seen[0]: before exit of init, [1]: the transfer after init, then one per step
    assert steps_seen[1:11] == list(range(0, 10))


def test_communication_points_are_drift_free():
    """t_m = m h_ns / 1e9 exactly (never accumulated): after 10^5 steps of 1 ms the
    communication point is 100.0 exactly, where summing 0.001 drifts by ~1e-12."""
    sc, m, u, log = _system(duration=100.0)
    m.initialize()
    m.run()
    t_last = [e for e in log if e[0] == "step"][-1][2]
    assert t_last == 99.999
    assert m.time(100_000) == 100.0
    acc = 0.0
    for _ in range(100_000):
        acc += 0.001
    assert acc != 100.0            # what the master avoids


def test_multi_rate_steps_and_sizes():
    """A controller of rate 5 steps at t = 0, 5 ms, ... with h = 5 ms; the others every
    1 ms."""
    sc, m, u, log = _system(duration=0.02, rates={"controller": 5})
    m.initialize()
    m.run()
    ctrl = [e for e in log if e[0] == "step" and e[1] == "controller"]
    plant = [e for e in log if e[0] == "step" and e[1] == "plant"]
    assert [round(e[2], 9) for e in ctrl] == [0.0, 0.005, 0.01, 0.015]
    # step sizes are differences of the ns clock, t_{m+r} - t_m (libcosim's), so equal to
    # r h up to the rounding of the times (1e-18 s here)
    assert all(abs(e[3] - 0.005) < 1e-15 for e in ctrl)
    assert len(plant) == 20 and all(abs(e[3] - 0.001) < 1e-15 for e in plant)


def test_duration_must_be_whole_number_of_slow_steps():
    """Refused when the scenario is read (exit 2 from the CLI), before anything runs."""
    with pytest.raises(scn.ScenarioError, match=r"controller.rate = 5"):
        _system(duration=0.012, rates={"controller": 5})


def test_first_error_stops_and_failed_instance_is_not_called_again():
    sc, m, u, log = _system(duration=0.01, fail={"plant": 3})
    m.initialize()
    with pytest.raises(StepError, match=r"plant at t = 0.003 s: scripted failure"):
        m.run()
    steps = [e for e in log if e[0] == "step"]
    assert steps[-1][1] == "plant" and steps[-1][2] == 0.003
    assert m.step_done == 3
    n = len(log)
    with pytest.raises(StepError, match="scripted failure"):   # a retry gets the refusal
        m.run()
    assert log[n:] == []                                       # and calls nobody


@pytest.mark.parametrize("status", ["error", "died", "abandoned"])
def test_a_nan_input_is_named_for_a_refusal_but_not_for_a_crash_or_an_abandoned_call(
        status):
    """The controller's outputs are NaN; the plant fails at its fourth step. A refusal
    (error) is traced to the output that fed the NaN (NonFinite); a process that died or
    an abandoned call is not the NaN's doing: it passes through as it is."""
    from orchestrator.master import NonFinite
    sc, m, u, log = _system(duration=0.01, fail={"plant": 3})
    u["plant"].fail_status = status
    ctrl = u["controller"]
    ctrl._state[:] = np.nan
    ctrl.do_step = lambda t, h: None            # its outputs stay NaN
    m.initialize()
    with pytest.raises(StepError) as raised:
        m.run()
    assert isinstance(raised.value, NonFinite) == (status == "error")
    assert raised.value.status == status
    if status != "error":
        assert str(raised.value) == "plant at t = 0.003 s: scripted failure"


@pytest.mark.parametrize("algorithm, computed", [("jacobi", 0.004), ("gauss-seidel", 0.006)])
def test_a_nan_from_a_slower_unit_is_dated_by_the_step_that_published_it(algorithm,
                                                                          computed):
    """The plant (rate 1) refuses its step from 0.005 s while the controller (rate 2)
    is in its step from 0.004 s to 0.006 s. Gauss-Seidel read that step's outputs right
    after it: a NaN it computed is dated 0.006 s. Jacobi publishes a step when it ends:
    the plant saw the outputs of the step that ended at 0.004 s, dated so (before: dated
    by the running step's end, 0.006 s; and by main's rule Gauss-Seidel's at 0.004 s).
    The controller turns NaN from the step that feeds the plant's step in each case."""
    from orchestrator.master import NonFinite
    sc, m, u, log = _system(algorithm=algorithm, duration=0.01, rates={"controller": 2},
                            fail={"plant": 5})
    ctrl, original = u["controller"], u["controller"].do_step

    def poisoned(t, h):
        original(t, h)
        if t >= (0.0035 if algorithm == "gauss-seidel" else 0.0015):
            ctrl._state[:] = np.nan
    ctrl.do_step = poisoned
    m.initialize()
    with pytest.raises(NonFinite) as raised:
        m.run()
    assert str(raised.value).startswith("controller.tau")
    assert f"at t = {computed:g} s, feeding plant.tau" in str(raised.value), raised.value
