"""The certified L1 norm (analysis.l1_norm.l1_norm): known answers of CONTROL.md §4,
random MIMO systems against a dense impulse-response reference, norm inequalities, and
clear errors."""

import math

import numpy as np
import pytest

control = pytest.importorskip("control")

from analysis.l1_norm import l1_norm  # noqa: E402

s = control.tf("s")


def _second_order(z):
    return 1 / (s**2 + 2 * z * s + 1)


# CONTROL.md §4; values quoted to 6 significant figures, so the reference itself is known
# to +-5e-6 relative: the certified bracket must contain it within that rounding.
KNOWN = [
    ("1/(s+2)", 1 / (s + 2), 0.5),
    ("1/(s+1)^2", 1 / (s + 1) ** 2, 1.0),
    ("zeta 0.1", _second_order(0.1), 1 / math.tanh(math.pi * 0.1 / (2 * math.sqrt(1 - 0.01)))),
    ("zeta 0.3", _second_order(0.3), 2.18637),
    ("zeta 0.7", _second_order(0.7), 1.09641),
    ("feedthrough (s+2)/(s+1)", (s + 2) / (s + 1), 2.0),
    ("s/((s+1)(s+50))", s / ((s + 1) * (s + 50)), 0.0369307),
]


@pytest.mark.parametrize("name, G, ref", KNOWN, ids=[k[0] for k in KNOWN])
def test_known_answers(name, G, ref):
    est, lo, up = l1_norm(G)
    print(f"\n[l1 norm] {name}: {est:.7f} in [{lo:.7f}, {up:.7f}], reference {ref:.7g}")
    assert (up - lo) <= 1e-4 * up                  # the stated relative gap
    assert lo * (1 - 5e-6) <= ref <= up * (1 + 5e-6)


@pytest.mark.parametrize("z", [0.02, 0.05, 0.2, 0.5, 0.9, 0.98])
def test_underdamped_second_order_matches_the_closed_form(z):
    """||1/(s^2 + 2 z s + 1)||_L1 = coth(pi z / (2 sqrt(1 - z^2))) for 0 < z < 1 (the impulse
    response's lobes form a geometric series; CONTROL.md §4 quotes it at z = 0.1, 0.3, 0.7).
    At z = 0.02 the response rings for ~50 periods: a case the grid refinement must reach.
    The certified bracket must contain the exact value (float round-off, 1e-9 relative)."""
    exact = 1 / math.tanh(math.pi * z / (2 * math.sqrt(1 - z * z)))
    est, lo, up = l1_norm(_second_order(z))
    assert lo * (1 - 1e-9) <= exact <= up * (1 + 1e-9)
    assert (up - lo) <= 1e-4 * up


def _dense_reference(A, B, C, D, T, n=400_001):
    """int |g_ij| by the trapezoid rule on n points of [0, T] plus |d_ij|; error ~1e-7 here."""
    from scipy.linalg import expm
    t = np.linspace(0.0, T, n)
    E = expm(A * (t[1] - t[0]))
    x = B.copy()
    G = np.empty((n,) + (C.shape[0], B.shape[1]))
    for k in range(n):
        G[k] = C @ x
        x = E @ x
    integral = np.trapezoid(np.abs(G), t, axis=0)
    return float((integral + np.abs(D)).sum(axis=1).max())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_stable_mimo_against_dense_reference(seed):
    rng = np.random.default_rng(seed)
    n, m, p = 4, 2, 3
    A = rng.normal(size=(n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + 0.5) * np.eye(n)     # stable, margin 0.5
    B, C, D = rng.normal(size=(n, m)), rng.normal(size=(p, n)), rng.normal(size=(p, m))
    est, lo, up = l1_norm(control.ss(A, B, C, D))
    ref = _dense_reference(A, B, C, D, T=60.0)
    assert (up - lo) <= 1e-4 * up
    # the dense reference carries its own trapezoid error (~1e-6 relative at this grid)
    assert lo * (1 - 1e-5) <= ref <= up * (1 + 1e-5)


@pytest.mark.parametrize("G", [1 / (s + 2), _second_order(0.1), (s + 2) / (s + 1),
                               s / ((s + 1) * (s + 50))])
def test_dc_gain_le_hinf_le_l1(G):
    """|G(0)| <= ||G||_Hinf <= ||G||_L1 (Hinf from a dense frequency sweep that includes
    w = 0: a lower bound of the true Hinf norm, so the second check is conservative)."""
    w = np.concatenate([[0.0], np.logspace(-4, 4, 40001)])
    mag = np.abs(np.asarray(control.frequency_response(G, w).magnitude)).ravel()
    dc = abs(complex(control.evalfr(G, 0)))
    hinf = float(mag.max())
    _, lo, up = l1_norm(G)
    assert dc <= hinf * (1 + 1e-12)
    assert hinf <= up * (1 + 1e-12)


def test_first_order_filter_has_unit_l1_norm():
    w_c = 20.0
    _, lo, up = l1_norm(w_c / (s + w_c))
    assert lo <= 1.0 <= up


def test_bad_systems_are_refused():
    with pytest.raises(ValueError, match=r"not stable .* the L1 norm is infinite"):
        l1_norm(1 / (s - 1))
    with pytest.raises(ValueError, match=r"not stable"):
        l1_norm(1 / (s**2 + 1))                       # marginally stable
    with pytest.raises(ValueError, match=r"discrete-time \(dt = 0.1\)"):
        l1_norm(control.tf([1], [1, -0.5], 0.1))
    with pytest.raises(ValueError, match=r"rtol = 0 is not allowed"):
        l1_norm(1 / (s + 1), rtol=0)


def test_minimum_bandwidth_reference_cases():
    """CONTROL.md §4: k_p = k_d = 4, L = 5 -> w_c,min ~ 5.23 rad/s; scalar a_m = 1, L = 10 ->
    16.7 rad/s (quoted to 3 figures: rel 2e-3)."""
    from analysis.l1_norm import design_G, lowpass, min_bandwidth
    w1 = min_bandwidth(lambda w: design_G(4.0, 4.0, w), 5.0)
    w2 = min_bandwidth(lambda w: control.tf([1], [1, 1]) * (1 - lowpass(w)), 10.0)
    print(f"\n[l1 design] min bandwidth: {w1:.4f} rad/s (ref 5.23), {w2:.4f} rad/s (ref 16.7)")
    assert w1 == pytest.approx(5.23, rel=2e-3)
    assert w2 == pytest.approx(16.7, rel=2e-3)


@pytest.mark.parametrize("k, ref", [(1000.0, 0.785e-3), (50.0, 15.7e-3), (5.0, 150e-3)])
def test_time_delay_margin_reference_cases(k, ref):
    """CONTROL.md §4: k_p = 1, k_d = 2, theta in +-0.5, omega in [0.5, 2] (3 figures)."""
    from analysis.l1_norm import time_delay_margin
    tdm = time_delay_margin(1.0, 2.0, k, 0.5)
    print(f"\n[l1 design] time-delay margin k = {k:g}: {tdm * 1e3:.3f} ms (ref {ref * 1e3:g} ms)")
    assert tdm == pytest.approx(ref, rel=5e-3)


def test_estimate_L_of_the_model_mismatch():
    """Identical plant and nominal models leave no uncertainty (L = 0 to round-off); a
    density mismatch gives L > 0 that grows with the mismatch."""
    from analysis.l1_check import estimate_L
    from uvms import Model
    nom = Model.from_preset("mares")
    box = (np.r_[-5, -1, -1, -0.3, -0.5, -3.0], np.r_[5, 10, 5, 0.3, 0.5, 3.0],
           -0.5 * np.ones(6), 0.5 * np.ones(6))
    same = estimate_L(nom, nom, *box, samples=10)["L"]
    small = estimate_L(nom.scaled(rho=1.1), nom, *box, samples=20)["L"]
    large = estimate_L(nom.scaled(rho=1.25), nom, *box, samples=20)["L"]
    assert same < 1e-6
    assert 0 < small < large


def test_design_check_verdicts():
    """MARES defaults with L = 12 (the sampled L of the thesis's L1 condition, 25 % rho and
    100 % M): the default piecewise-constant design (w_c = 20 rad/s) fails the condition
    (lambda ~ 1.19, the certified minimum bandwidth is ~24.2 rad/s); the thesis-faithful
    projection design (k = 1000, bandwidth w_l k = 400 rad/s) passes with a 0.78 ms
    time-delay margin (the CONTROL.md §4 order of magnitude for k = 1000)."""
    from analysis.l1_check import design_check
    from uvms import Model
    from uvms.control.l1 import L1Params
    from uvms.control.shared import default_gains
    nom = Model.from_preset("mares")
    kp, kd = default_gains(6)
    pwc = design_check(L1Params(nom, kp, kd, law="pwc"), 12.0)
    proj = design_check(L1Params(nom, kp, kd, law="projection", k=1000.0), 12.0)
    print(f"\n[l1 design check] pwc: lambda {pwc['lambda']:.4f}, min bandwidth "
          f"{pwc['min_bandwidth']:.3f} rad/s; projection k=1000: lambda {proj['lambda']:.4f}, "
          f"time-delay margin {proj['time_delay_margin'] * 1e3:.3f} ms")
    assert not pwc["holds"] and pwc["lambda"] > 1
    assert pwc["min_bandwidth"] > pwc["bandwidth"]
    assert proj["holds"] and proj["lambda"] < 0.1
    assert 0.5e-3 < proj["time_delay_margin"] < 1.0e-3
    # the certified minimum bandwidth does satisfy the condition, just
    from analysis.l1_norm import condition
    lam, _ = condition(kp, kd, pwc["min_bandwidth"], 12.0)
    assert lam < 1.0 <= condition(kp, kd, 0.99 * pwc["min_bandwidth"], 12.0)[0]


def test_independent_parts_are_bracketed_separately():
    """A block-diagonal system (two loops with very different time scales, as the DOFs of
    an L1 design) has the norm of its worst block: the parts are found structurally
    (exact zeros) and each bracketed on its own time scale. Known answers: 1/(s + 0.5)
    -> 2, 1/(s+1)^2 -> 1; block 2 also has a second output 3/(s+1)^2 -> 3, so the worst
    row is 3 (relative gap 1e-4 as for every norm)."""
    import control

    from analysis.l1_norm import _decoupled_parts, l1_norm
    g1 = control.ss(control.tf([1.0], [1.0, 0.5]))
    g2 = control.ss(control.tf([1.0], [1.0, 2.0, 1.0]))
    A = np.block([[g1.A, np.zeros((1, 2))], [np.zeros((2, 1)), g2.A]])
    B = np.block([[g1.B, np.zeros((1, 1))], [np.zeros((2, 1)), g2.B]])
    C = np.block([[g1.C, np.zeros((1, 2))], [np.zeros((1, 1)), g2.C],
                  [np.zeros((1, 1)), 3 * g2.C]])
    G = control.ss(A, B, C, np.zeros((3, 2)))
    assert len(_decoupled_parts(A, B, C)) == 2
    est, lo, up = l1_norm(G)
    assert lo <= 3.0 <= up and (up - lo) <= 1e-4 * up
    # coupling the inputs (B of part 1 also drives part 2) joins the rows' sums: row 3 is
    # then ||3/(s+1)^2|| + ||3/(s+1)^2|| = 6 (input 1 now reaches part 2 as well)
    B2 = B.copy()
    B2[1:, 0] = g2.B[:, 0]
    est2, lo2, up2 = l1_norm(control.ss(A, B2, C, np.zeros((3, 2))))
    assert lo2 <= 6.0 <= up2
