"""`uvms-cosim l1-check SCENARIO`: verdicts and exit codes (0 holds, 1 fails, 2 bad
input), the JSON report, and the scenario's state box."""

import json

import numpy as np
import pytest

from orchestrator import cli
from orchestrator import scenario as scn
from orchestrator.l1 import BOX_MARGIN, scenario_box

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
    assert code == 2 and "--samples = 0: must be >= 1" in capsys.readouterr().err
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
