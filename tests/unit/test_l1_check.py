"""`uvms-cosim l1-check SCENARIO`: verdicts and exit codes (0 holds, 1 fails, 2 bad
input), the JSON report, and the scenario's state box."""

import json

import numpy as np
import pytest

from analysis.l1_check import BOX_MARGIN, scenario_box
from orchestrator import cli
from orchestrator import scenario as scn

MARES_PROJECTION = """
preset = "mares"
duration = 60.0
[controller]
type = "l1"
law = "projection"
k = 1000.0
[uncertainty]
delta_rho = 0.25
delta_M = 1.0
"""


def _file(tmp_path, text):
    p = tmp_path / "s.toml"
    p.write_text(text)
    return p


def test_thesis_like_projection_design_holds(tmp_path, capsys):
    """The thesis's fast filter (k = 1000) on MARES under its L1 condition: lambda well
    below 1 (README: about 0.07), exit 0."""
    code = cli.main(["l1-check", str(_file(tmp_path, MARES_PROJECTION)), "--samples", "50",
                     "--json"])
    r = json.loads(capsys.readouterr().out)
    assert code == 0 and r["holds"] and r["lambda"] < 0.2
    assert r["law"] == "projection" and r["bandwidth"] == pytest.approx(0.4 * 1000.0)
    assert r["time_delay_margin"] > 0


def test_default_design_on_jason_fails(capsys):
    """jason_l1_helix (pwc, omega_c = 20 rad/s, 100 % mass error): L ~ 50, lambda ~ 5,
    exit 1 with a readable verdict naming the bandwidth the condition needs."""
    code = cli.main(["l1-check", "scenarios/examples/jason_l1_helix.toml", "--samples", "50"])
    out = capsys.readouterr().out
    assert code == 1
    assert "FAILS: lambda = L ||G||_L1 =" in out and "the condition needs >=" in out
    assert "time-delay margin" in out


def test_bad_input_exit_2(tmp_path, capsys):
    code = cli.main(["l1-check", "scenarios/examples/mares_fbl_helix.toml"])
    assert code == 2 and "l1-check needs 'l1'" in capsys.readouterr().err
    code = cli.main(["l1-check", str(_file(tmp_path, MARES_PROJECTION)), "--samples", "0"])
    assert code == 2 and "--samples '0': a whole number >= 1 is required" in capsys.readouterr().err
    code = cli.main(["l1-check", str(tmp_path / "none.toml")])
    assert code == 2 and "cannot read scenario file" in capsys.readouterr().err


def test_state_box_covers_the_reference_with_margins():
    sc = scn.load("scenarios/examples/mares_l1_helix.toml")
    lo, hi, vlo, vhi = scenario_box(sc)
    # helix R = 5 m, W = 2 pi / 120: after the 10 s quintic blend the path parameter lags
    # t by 5 s, so at t = 60 s: W s = 2 pi 55 / 120 < pi, y = R (1 - cos W s) at its largest
    y_max = 5.0 * (1 - np.cos(2 * np.pi * 55 / 120))
    assert lo[0] == pytest.approx(-BOX_MARGIN["position"], abs=1e-9)
    assert hi[1] == pytest.approx(y_max + BOX_MARGIN["position"], abs=1e-9)
    assert np.all(hi > lo) and np.all(vhi > vlo)
    assert hi[5] > np.pi / 2           # the course angle turns half a circle in 60 s


def test_scenario_models_are_the_runs_models():
    """The L1 check's true and nominal models are the ones the run's plant and controller
    components build: [nominal] mass_scale 2 with delta_M = 0.5 gives a true inertia 3x the
    preset's (not 1.5x), delta_rho = 0.2 a true density 1.2 x the nominal 1000 kg/m3, and the
    plant's current input reaches the model. Checked on the inertia matrix and on the
    restoring and drag terms the Jacobians see."""
    from analysis.l1_check import scenario_models
    from uvms import Model
    sc = scn.from_dict({"preset": "mares", "duration": 1.0,
                        "controller": {"type": "l1"},
                        "nominal": {"rho": 1000.0, "mass_scale": 2.0},
                        "uncertainty": {"delta_rho": 0.2, "delta_M": 0.5},
                        "plant": {"current": [0.3, -0.1, 0.0]}})
    true, nominal = scenario_models(sc)
    preset = Model.from_preset("mares", rho=1000.0)
    eta, zeta = np.r_[1.0, 2.0, 3.0, 0.1, -0.2, 0.3], np.r_[0.5, 0.1, -0.2, 0.05, 0.0, 0.1]
    # rtol 1e-12: the same arithmetic up to the order of the scalings
    np.testing.assert_allclose(nominal.mass_matrix(eta), 2.0 * preset.mass_matrix(eta),
                               rtol=1e-12)
    # the added mass also follows the density: the true model is the preset's at 1.2 x
    # 1000 kg/m3 with 3 x the inertia
    expect = Model.from_preset("mares", rho=1000.0, mass_scale=3.0, rho_scale=1.2)
    expect.set_current(np.r_[0.3, -0.1, 0.0])
    np.testing.assert_allclose(true.mass_matrix(eta), expect.mass_matrix(eta), rtol=1e-12)
    assert not np.allclose(true.mass_matrix(eta), 3.0 * preset.mass_matrix(eta), rtol=1e-3)
    np.testing.assert_allclose(true.earth_frame(eta, true.kinematics(eta, zeta))[1],
                               expect.earth_frame(eta, expect.kinematics(eta, zeta))[1],
                               rtol=1e-12)


def test_runner_does_not_import_the_analysis():
    """The run path never imports the offline analysis (nor python-control): the CLI passes
    the L1 design's figures in. A fresh interpreter imports the runner and the master
    and finds neither module loaded."""
    import subprocess
    import sys
    code = ("import sys, orchestrator.runner, orchestrator.master, orchestrator.units; "
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('analysis', 'control'));"
            "print(bad); raise SystemExit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
