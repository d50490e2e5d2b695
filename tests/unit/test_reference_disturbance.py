"""Reference trajectories (analytic derivatives vs finite differences, smooth start, known
geometry) and the disturbance (reproducible, step-independent, right statistics)."""

import math

import numpy as np
import pytest

from uvms.components import Disturbance, Reference
from uvms.reference import ReferenceParams, defaults_for, evaluate


def _eval(p, t, n):
    a, b, c = np.zeros(n), np.zeros(n), np.zeros(n)
    evaluate(p, t, a, b, c)
    return a, b, c


@pytest.mark.parametrize("preset, path", [("mares", 1), ("mares", 2), ("mares", 0),
                                          ("jason_puma", 1), ("jason_puma", 2)])
def test_derivatives_match_finite_differences(preset, path):
    n = 6 if preset == "mares" else 9
    p = ReferenceParams(**{**defaults_for(preset), "vehicle_path": path, "heading": 0.4,
                           "x0": 1.0, "z0": 2.0})
    h = 1e-4
    # times inside the blend, after it, and inside the semicircle's ramp-down (t ~ 65 s)
    for t in (0.5, 3.7, 9.99, 25.0, 63.0, 69.5, 150.0):
        e, ed, edd = _eval(p, t, n)
        ep, edp, _ = _eval(p, t + h, n)
        em, edm, _ = _eval(p, t - h, n)
        # central differences: error O(h^2 |f'''|) < 1e-8 here; bound 1e-7 (position
        # scale 1-10 m); the quintic blend's third derivative is bounded, so this holds
        # across the blend boundaries too
        np.testing.assert_allclose(ed, (ep - em) / (2 * h), atol=1e-7)
        np.testing.assert_allclose(edd, (edp - edm) / (2 * h), atol=1e-7)


def test_smooth_start_and_helix_geometry():
    p = ReferenceParams(**defaults_for("mares"))
    e, ed, edd = _eval(p, 0.0, 6)
    np.testing.assert_array_equal(ed, 0.0)          # starts at rest ...
    np.testing.assert_array_equal(edd, 0.0)         # ... with zero acceleration
    e, ed, edd = _eval(p, 100.0, 6)
    R, W = 5.0, 2 * math.pi / 120
    s = 100.0 - 5.0                                  # blend of 10 s costs half of it
    np.testing.assert_allclose(e[:3], [R * math.sin(W * s), R * (1 - math.cos(W * s)),
                                       0.02 * s], atol=1e-12)
    assert np.hypot(ed[0], ed[1]) == pytest.approx(R * W, rel=1e-12)   # full speed
    assert e[5] == pytest.approx(W * s)             # course = tangent direction
    assert math.atan2(ed[1], ed[0]) == pytest.approx(math.remainder(e[5], 2 * math.pi))
    assert e[4] == pytest.approx(-math.atan(0.02 / (R * W)))   # full speed: climb angle
    assert abs(e[4]) < math.radians(60)
    assert _eval(p, 0.0, 6)[0][4] == 0.0                          # starts level


def test_semicircle_stops_after_half_a_turn():
    p = ReferenceParams(**{**defaults_for("mares"), "vehicle_path": 2})
    t_end = math.pi / p.omega + p.blend
    e, ed, edd = _eval(p, t_end + 5.0, 6)
    np.testing.assert_allclose(e[:2], [0.0, 2 * p.radius], atol=1e-9)  # opposite side
    np.testing.assert_array_equal(ed, 0.0)
    assert e[5] == pytest.approx(math.pi)


def test_joint_trajectory_known_values():
    p = ReferenceParams(**defaults_for("jason_puma"))
    e, ed, _ = _eval(p, 30.0, 9)   # half period: q0 + A
    np.testing.assert_allclose(e[6:], [0.8, 0.8, 0.0], atol=1e-12)
    np.testing.assert_allclose(ed[6:], 0.0, atol=1e-12)


@pytest.mark.parametrize("change, match", [
    ({"vehicle_path": 7}, "vehicle_path = 7 is not allowed"),
    ({"radius": -1.0}, "radius = -1.0 is not allowed"),
    ({"v_z": 1.0}, "path pitch of .* deg; \\|theta_d\\| < 60 deg is required"),
    ({"vehicle_path": 2, "omega": 1.0}, "semicircle: half a turn"),
    ({"period": (60.0, 0.0, 60.0)}, "period = .* must be > 0"),
])
def test_reference_bad_parameters(change, match):
    with pytest.raises(ValueError, match=match):
        ReferenceParams(**{**defaults_for("jason_puma"), **change})


#: the filtered noise (mode 1) these tests measure: the component's default is off
FILTERED = {"mode": 1}


def _run_disturbance(h, duration, **params):
    d = Disturbance("jason_puma")
    d.parameters.update({**FILTERED, **params})
    d.initialize(0.0)
    times = [0.0]
    values = [d.outputs["d"].copy()]
    n = int(round(duration / h))
    for k in range(n):
        d.do_step(k * h, h)
        times.append((k + 1) * h)
        values.append(d.outputs["d"].copy())
    return np.array(times), np.array(values)


def test_disturbance_independent_of_communication_step():
    t1, v1 = _run_disturbance(1e-3, 2.0, seed=4)
    t2, v2 = _run_disturbance(0.02, 2.0, seed=4)
    # every 20th point of the 1 ms run is a point of the 20 ms run: identical values
    np.testing.assert_array_equal(v1[::20], v2)
    t3, v3 = _run_disturbance(0.02, 2.0, seed=5)
    assert np.abs(v3 - v2).max() > 1e-3               # another seed, another sequence


def test_disturbance_statistics():
    """Filtered noise: mean mu = 1, variance sigma_d^2 = 0.3, stationary from t = 0, and
    band-limited (cut-off 0.1 Hz). 9 channels x 2000 s at 0.01 s; the correlation time is
    ~2 s, so each channel has ~1000 independent samples: standard errors ~0.02 on the mean
    and ~0.02 on the variance. Bounds: 5 standard errors."""
    t, v = _run_disturbance(0.01, 2000.0, seed=1)
    assert v.mean() == pytest.approx(1.0, abs=0.05)
    assert v.var() == pytest.approx(0.3, abs=0.06)
    # band limit: successive 10 ms samples are almost equal (white noise would not be)
    dv = np.diff(v, axis=0)
    assert dv.std() < 0.05 * v.std()


def test_disturbance_stationary_from_the_start():
    """Ensemble over 300 seeds x 9 channels (2700 samples) at t = 0 and t = 5 s: mean 1 and
    variance 0.3 already at t = 0 (the filter starts in its stationary distribution; a
    zero start would give variance ~0). Standard errors: 0.011 (mean), 0.008 (variance);
    bounds 5 standard errors."""
    at0, at5 = [], []
    for seed in range(300):
        d = Disturbance("jason_puma")
        d.parameters.update(FILTERED, seed=seed)
        d.initialize(0.0)
        at0.append(d.outputs["d"].copy())
        d.do_step(0.0, 5.0)
        at5.append(d.outputs["d"].copy())
    for v in (np.array(at0), np.array(at5)):
        assert v.mean() == pytest.approx(1.0, abs=0.055)
        assert v.var() == pytest.approx(0.3, abs=0.04)


def test_disturbance_variants():
    _, v = _run_disturbance(0.5, 29.5, mode=2, seed=3)   # held for 10 s: 3 samples
    assert len(np.unique(v[:, 0])) == 3
    np.testing.assert_array_equal(v[0], v[19])
    _, v = _run_disturbance(0.5, 3.0, mode=3)
    np.testing.assert_array_equal(v, 1.0)
    _, v = _run_disturbance(0.5, 3.0, mode=0)
    np.testing.assert_array_equal(v, 0.0)


def test_disturbance_state_restore_is_bit_identical():
    d = Disturbance("mares")
    d.parameters.update(FILTERED)
    d.initialize(0.0)
    for k in range(100):
        d.do_step(k * 0.01, 0.01)
    s = d.get_state()
    run1 = []
    for k in range(100, 200):
        d.do_step(k * 0.01, 0.01)
        run1.append(d.outputs["d"].copy())
    d.set_state(s)
    run2 = []
    for k in range(100, 200):
        d.do_step(k * 0.01, 0.01)
        run2.append(d.outputs["d"].copy())
    np.testing.assert_array_equal(run1, run2)


def test_reference_component_outputs_at_t0():
    r = Reference("jason_puma")
    r.initialize(0.0)
    np.testing.assert_allclose(r.outputs["eta_d"][6:], [0.0, -0.2, -1.0])


def test_butterworth_matches_scipy_and_unit_variance():
    """The hand-written filter equals scipy.signal.butter(2, fc, fs) (coefficients to
    round-off, 1e-12), and the stationary variance equals the sum of the squared impulse
    response (truncated after 20000 samples, where it has decayed below 1e-30)."""
    from scipy import signal

    from uvms.disturbance import butterworth2_state_space, stationary_covariance
    A, B, C, D = butterworth2_state_space(0.1, 100.0)
    num, den = signal.ss2tf(A, B[:, None], C[None, :], np.array([[D]]))
    b_ref, a_ref = signal.butter(2, 0.1, fs=100.0)
    np.testing.assert_allclose(num[0], b_ref, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(den, a_ref, rtol=1e-12, atol=1e-15)
    P = stationary_covariance(A, B)
    imp = signal.lfilter(b_ref, a_ref, np.r_[1.0, np.zeros(19999)])
    # I - kron(A, A) has condition ~1/(1 - |pole|^2)^2 ~ 1e4-1e5 here: rtol 1e-7
    assert float(C @ P @ C + D * D) == pytest.approx(np.sum(imp**2), rel=1e-7)


def test_the_disturbance_modes_say_which_one_the_thesis_scenarios_use():
    """One wording: the thesis scenarios disturb MARES with the filtered noise, and the
    mode's description says so; held is the thesis's text taken literally (not called
    "thesis-faithful" beside scenarios that use another mode)."""
    import tomllib
    from pathlib import Path

    from uvms.components import COMPONENTS
    root = Path(__file__).resolve().parents[2]
    used = {tomllib.loads(f.read_text()).get("disturbance", {}).get("mode", "off")
            for f in (root / "scenarios" / "thesis").glob("*.toml")}
    assert used == {"off", "filtered", "constant"}
    doc = COMPONENTS["disturbance"]("mares").parameter("mode").description
    assert "filtered: the model the thesis scenarios use" in doc
    assert "thesis-faithful" not in doc and "held: the thesis's text taken literally" in doc


@pytest.mark.parametrize("preset, values", [
    ("mares", {}), ("mares", {"vehicle_path": 2, "heading": 0.4, "x0": -3.0}),
    ("jason_puma", {}), ("jason_puma", {"vehicle_path": 0, "q0": [0.1, -0.2, 0.3]})])
def test_the_start_is_the_reference_components_first_output(preset, values):
    """uvms.reference.start, eta_d(0) in one core helper, is bit for bit the component's
    output at initialisation (the scenario layer's default eta0 comes from it)."""
    from uvms.reference import start
    c = Reference(preset)
    c.set_parameters(values)
    c.initialize(0.0)
    np.testing.assert_array_equal(start(values, preset), c.outputs["eta_d"] + 0.0)


def test_the_scenario_layer_takes_the_start_from_the_core(monkeypatch):
    from orchestrator import sections
    seen = []
    monkeypatch.setattr(sections, "reference_start_of",
                        lambda values, preset: seen.append(preset) or np.zeros(6))
    assert sections.reference_start({}, "reference", "mares").tolist() == [0.0] * 6
    assert seen == ["mares"]
