"""The transport delays (uvms.delay): the ring buffer's semantics, its compiled step
against the Python one, state restore and refusals; the scenario's [delay] section (the
wiring it inserts, its checks) and the closed-loop semantics it promises, with delays of
0 giving the run without the section bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from orchestrator import scenario as scn
from orchestrator.results import by_signal
from orchestrator.runner import run
from orchestrator.wiring import wire
from uvms.components import COMPONENTS
from uvms.delay import MAX_DELAY_STEPS

KINDS = ("delay_sensor", "delay_actuator")


def _delay(kind, k, compiled=True, preset="mares"):
    c = COMPONENTS[kind](preset)
    c.COMPILED = compiled
    c.set_parameters({"steps": k})
    c.signal_block[:c.n_input_values] = 7.0          # the input at initialisation
    c.initialize(0.0)
    return c


def _samples(c, n, seed=0):
    return np.random.default_rng(seed).standard_normal((n, c.n_input_values))


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("k", [0, 1, 4])
def test_output_is_the_input_k_steps_back_with_the_fill_before(kind, k, compiled):
    """After step m the output is sample m - k; before (m < k) the sensor repeats its first
    sample (the state at t0), the actuator gives zeros. Exact: values are copied."""
    c = _delay(kind, k, compiled)
    assert (c.step_address != 0) == compiled
    n_in = c.n_input_values
    fill_first = kind == "delay_sensor"
    assert np.array_equal(c.signal_block[n_in:], np.full(n_in, 7.0 if fill_first else 0.0))
    x = _samples(c, 12)
    for m in range(12):
        c.signal_block[:n_in] = x[m]
        c.do_step(m * 1e-4, 1e-4)
        want = x[m - k] if m >= k else (x[0] if fill_first else np.zeros(n_in))
        assert np.array_equal(c.signal_block[n_in:], want)
    assert c.time == pytest.approx(12e-4, rel=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_compiled_and_python_steps_agree_and_states_restore_bit_for_bit(kind):
    a, b = _delay(kind, 3, True, "jason_puma"), _delay(kind, 3, False, "jason_puma")
    x = _samples(a, 20, seed=1)
    saved = None
    for m in range(20):
        for c in (a, b):
            c.signal_block[:c.n_input_values] = x[m]
            c.do_step(m * 1e-3, 1e-3)
        assert np.array_equal(a.signal_block, b.signal_block)
        if m == 9:
            saved = a.get_state()
            tail = [a.signal_block.copy()]
        elif saved is not None:
            tail.append(a.signal_block.copy())
    a.set_state(saved)                                 # back to after step 9, compiled on
    assert np.array_equal(a.signal_block[a.n_input_values:], tail[0][a.n_input_values:])
    for j, m in enumerate(range(10, 20)):
        a.signal_block[:a.n_input_values] = x[m]
        a.do_step(m * 1e-3, 1e-3)
        assert np.array_equal(a.signal_block, tail[j + 1])
    other = _delay(kind, 2)
    n9, n6 = a.n_input_values, other.n_input_values         # jason_puma's, mares's
    with pytest.raises(ValueError, match=f"delay of 3 steps over {n9} values cannot be "
                       f"restored into one of 2 steps over {n6}"):
        other.set_state(saved)


@pytest.mark.parametrize("kind", KINDS)
def test_refusals_name_the_problem_and_change_nothing(kind):
    for bad, match in ((-1, "parameter steps = -1"), (1.5, "parameter steps = 1.5"),
                       (MAX_DELAY_STEPS + 1, f"from 0 to {MAX_DELAY_STEPS}")):
        c = COMPONENTS[kind]("mares")
        c.set_parameters({"steps": bad})
        with pytest.raises(ValueError, match=match):
            c.initialize(0.0)
    c = _delay(kind, 2)
    c.signal_block[:c.n_input_values] = 1.0
    c.do_step(0.0, 1e-3)
    before = c.get_state()
    c.signal_block[0] = np.nan
    with pytest.raises(ValueError, match=r"\[1\] = nan is not finite"):
        c.do_step(1e-3, 1e-3)
    c.signal_block[0] = 1.0
    with pytest.raises(ValueError, match="same step at every call"):
        c.do_step(1e-3, 2e-3)
    after = c.get_state()
    assert after[:2] == before[:2] and all(np.array_equal(p, q) for p, q in
                                           zip(after[2:], before[2:]))


# ---- the scenario's [delay] ---------------------------------------------------------------
BASE = {"preset": "mares", "duration": 0.3, "step": 1e-3, "seed": 2, "name": "d",
        "controller": {"type": "l1", "law": "projection"},
        "uncertainty": {"delta_rho": 0.1, "delta_M": 0.25},
        "plant": {"eta0": [0.2, -0.1, 0.3, 0.05, -0.05, 0.1]},
        "disturbance": {"mode": "filtered"},
        "outputs": {"interval": 1e-3, "figures": False}}


def _run(extra=None, **top):
    sc = scn.from_dict({**BASE, **top, **(extra or {})})
    r = run(sc, backend="direct", progress=False, figures=False, keep_data=True)
    assert r.status == "completed", r.message
    return r, by_signal(r.data, r.signals)


def test_delay_section_inserts_and_rewires_the_two_delays():
    sc = scn.from_dict({**BASE, "delay": {"sensor_steps": 3, "actuator_steps": 2}})
    assert sc.order == ("sensor_delay", "controller", "actuator_delay", "plant",
                        "reference", "disturbance")
    links = {(l.dst, l.input): (l.src, l.output) for l in wire(sc)}
    assert links[("sensor_delay", "eta")] == ("plant", "eta")
    assert links[("sensor_delay", "eta_dot")] == ("plant", "eta_dot")
    assert links[("controller", "eta")] == ("sensor_delay", "eta_delayed")
    assert links[("controller", "eta_dot")] == ("sensor_delay", "eta_dot_delayed")
    assert links[("actuator_delay", "tau")] == ("controller", "tau")
    assert links[("plant", "tau")] == ("actuator_delay", "tau_delayed")
    assert sc.resolved["delay"] == {"sensor_steps": 3, "sensor_delay": 0.003,
                                    "actuator_steps": 2, "actuator_delay": 0.002}
    assert "sensor_delay" not in scn.from_dict(BASE).order


@pytest.mark.parametrize("delay,match", [
    ({"rate": 2}, "delay.rate = 2: not allowed"),
    ({"sensor_steps": -1}, "delay.sensor_steps = -1: an integer from 0 to 10000"),
    ({"actuator_steps": 0.5}, "delay.actuator_steps = 0.5: an integer is required"),
    ({"sensor": 1}, "unknown scenario key delay.sensor; allowed keys in \\[delay\\]"),
    ("3", "delay"),
])
def test_bad_delay_sections_are_refused_with_the_key(delay, match):
    with pytest.raises(scn.ScenarioError, match=match):
        scn.from_dict({**BASE, "delay": delay})


def test_an_order_without_the_delays_is_refused():
    with pytest.raises(scn.ScenarioError, match="sensor_delay, actuator_delay once"):
        scn.from_dict({**BASE, "delay": {"sensor_steps": 1},
                       "order": ["controller", "plant", "reference", "disturbance"]})


def test_zero_delays_reproduce_the_run_without_them_bit_for_bit():
    _, a = _run()
    _, b = _run({"delay": {"sensor_steps": 0, "actuator_steps": 0}})
    for name in a:
        assert np.array_equal(a[name], b[name]), name
    assert np.array_equal(b["eta_delayed"][1:], b["eta"][:-1])
    assert np.array_equal(b["tau_delayed"][1:], b["tau"][1:])   # row 0: before any step
    assert np.abs(a["tau"]).max() > 1.0                       # the loop did something


def test_with_jacobi_a_zero_delay_unit_still_adds_a_step():
    """Jacobi: every unit reads the outputs of the previous step (the docstring's caveat)."""
    _, a = _run(algorithm="jacobi")
    _, b = _run({"delay": {"sensor_steps": 0, "actuator_steps": 0}}, algorithm="jacobi")
    assert not np.array_equal(a["eta"][-1], b["eta"][-1])


def test_closed_loop_delays_are_the_promised_shifts():
    """Rows are the outputs after each step (row j: t_j). The controller's sample at t_m
    sees eta(t_{m-k_s}) (the sensor delay's output after its step at t_m, recorded at row
    m + 1); the plant applies over [t_m, t_{m+1}] the command computed at t_{m-k_a}
    (recorded with the step that ends at t_{m+1}, as the controller's own tau is)."""
    ks, ka = 3, 2
    _, r = _run({"delay": {"sensor_steps": ks, "actuator_steps": ka}})
    eta, eta_s, tau, tau_a = r["eta"], r["eta_delayed"], r["tau"], r["tau_delayed"]
    n = len(eta)
    for j in range(1, n):
        assert np.array_equal(eta_s[j], eta[max(j - 1 - ks, 0)]), j
        assert np.array_equal(tau_a[j], tau[j - ka] if j - ka >= 1 else np.zeros(6)), j
    _, no = _run()
    assert not np.array_equal(no["eta"][-1], eta[-1])             # and it changed the run
