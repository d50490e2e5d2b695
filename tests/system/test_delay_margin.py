"""The L1 design's time-delay margin checked by simulation (docs/l1-analysis.md, "Time
delays, checked by simulation"): the thesis's design at Ts = 0.1 ms
(scenarios/delay/mares_l1.toml), 2 s, with a loop delay below (0.3 ms) and above (1.5
ms) the 0.78 ms that ``uvms-cosim l1-check`` computes for it; and the fmu backend runs
the delays as the direct one does."""

import tomllib
from pathlib import Path

import numpy as np
import pytest

from orchestrator import scenario as scn
from orchestrator.runner import run

ROOT = Path(__file__).resolve().parents[2]
L1 = ROOT / "scenarios" / "delay" / "mares_l1.toml"
SURGE = 0


def _run(sensor, actuator, duration=2.0, **options):
    data = tomllib.loads(L1.read_text())
    data.update(duration=duration, delay={"sensor_steps": sensor, "actuator_steps": actuator})
    data["outputs"] = {"interval": 1e-4 if duration < 0.1 else 0.01, "figures": False}
    r = run(scn.from_dict(data, name="delay_test"), progress=False, figures=False,
            keep_data=True, **{"backend": "direct", **options})
    assert r.status == "completed", r.message
    return r


def test_below_the_margin_the_command_is_smooth_above_it_oscillates_into_saturation():
    """Measured over these 2 s (every base step counted): at 0.3 ms the surge command
    varies by 4.8 N/s and never saturates, the attitude error stays below 3.5e-6 rad; at
    1.5 ms a limit cycle has grown: 1.2e3 N/s, surge saturated 9 % of the steps, attitude
    error 2.1e-4 rad (over 60 s: 0.8 against 3.3e3 N/s, 0 against 28 %). The thresholds
    sit about 10x above the smooth case and 4x below the oscillating one."""
    below, above = _run(2, 1), _run(10, 5)
    for r, smooth in ((below, True), (above, False)):
        c = r.metrics["command"]
        tv, sat = c["tv_per_s"][SURGE], c["saturated_fraction"][SURGE]
        att = r.metrics["error"]["whole_run"]["grouped"]["attitude"]["max_abs"]
        if smooth:
            assert tv < 50.0 and sat == 0.0 and att < 3.5e-5, (tv, sat, att)
        else:
            assert tv > 300.0 and sat > 0.02 and att > 5e-5, (tv, sat, att)


@pytest.mark.fmu
def test_fmu_and_direct_backends_agree_with_delays(fmu_dir):
    """The delay FMUs (and the others) against the in-process components over 0.05 s of
    0.1 ms steps: every recorded value agrees to 1e-9 (as tests/system/test_orchestrator's
    comparison; the copies are exact)."""
    direct = _run(3, 2, duration=0.05)
    fmu = _run(3, 2, duration=0.05, backend="fmu", fmu_dir=fmu_dir)
    assert fmu.columns == direct.columns
    assert "eta_delayed[1]" in direct.columns and "tau_delayed[1]" in direct.columns
    assert float(np.abs(fmu.data - direct.data).max()) <= 1e-9
