"""Issue 25 §5: messages and metrics with foreign FMUs (plain C, build_fc.py): a Boolean
parameter set from the scenario, a NaN traced to the output that produced it, a failed
instantiation named once, a run with no samples not measured (never 0.0), an error status
of the FMU with its message."""

import json
import xml.etree.ElementTree as ET
import zipfile

import numpy as np
import pytest

from orchestrator import runner
from orchestrator.scenario import from_dict
from orchestrator.ssp import URIS, export_ssp

LISTS = {ours: [f"{b}_{k}" for k in range(1, 7)]
         for b, ours in (("meas", "eta"), ("vel", "eta_dot"), ("ref", "eta_d"), ("u", "tau"))}

#: the disturbance the C controller's tests were written under (the scenario default
#: before issue 27: filtered noise, mean 1 on every channel), so the law has an error to act
#: on and its command is not ~0 (the default now: no disturbance, the plant on its reference)
DISTURBED = {"disturbance": {"mode": "filtered"}}


def _scenario(fmu, duration=0.3, **table) -> dict:
    return {"preset": "mares", **DISTURBED, "duration": duration, "settling_time": 0.1,
            "controller": {"type": "fc"},
            "controllers": {"fc": {"fmu": str(fmu), "signals": LISTS, **table}}}


def _run(d, fmu_dir, backend="fmu", **kw):
    return runner.run(from_dict(d), backend=backend, fmu_dir=fmu_dir, keep_data=True,
                      progress=False, log=lambda m: None, **kw)


def test_a_boolean_parameter_is_set(fc, fmu_dir, tmp_path):
    """enabled = false zeroes the C controller's command; true (its start) leaves the law;
    the .ssv of an exported package carries it as ssv:Boolean."""
    off = _run(_scenario(fc["boolean"], parameters={"enabled": False}), fmu_dir)
    on = _run(_scenario(fc["boolean"], parameters={"enabled": True}), fmu_dir)
    assert off.status == on.status == "completed"
    assert np.all(off.signal("tau") == 0.0) and np.abs(on.signal("tau")).max() > 0.1
    pkg = export_ssp(from_dict(_scenario(fc["boolean"], parameters={"enabled": False})),
                     fmu_dir, tmp_path / "b.ssp")
    with zipfile.ZipFile(pkg) as z:
        pset = ET.fromstring(z.read("resources/controller.ssv"))
    (p,) = [p for p in pset.iter(f"{{{URIS['ssv']}}}Parameter") if p.get("name") == "enabled"]
    (v,) = list(p)
    assert v.tag == f"{{{URIS['ssv']}}}Boolean" and v.get("value") == "false"


@pytest.mark.parametrize("algorithm, backend", [("gauss-seidel", "fmu"), ("jacobi", "fmu"),
                                                ("gauss-seidel", "direct")])
def test_a_nan_is_traced_to_the_output_that_produced_it(fc, fmu_dir, algorithm, backend):
    """The C controller's u_1 is NaN from the step that ends at t = 1 s; our plant refuses
    it. The failure names the controller's output and the plant's input it fed (before:
    ``plant at t = 0.999 s: ... input tau[1] = nan is not finite``), and keeps the plant's
    refusal after it."""
    d = {**_scenario(fc["nan"], duration=1.2), "algorithm": algorithm}
    res = _run(d, fmu_dir, backend)
    assert res.status == "failed"
    assert res.message.startswith("controller.u_1 = nan at t = 1 s, feeding plant.tau[1] "
                                  "(then plant at t = "), res.message
    assert "tau[1] = nan is not finite" in res.message
    assert np.all(np.isfinite(res.signal("eta")))           # what was computed is kept


def test_a_nan_through_an_element_connection_is_named_by_its_elements(fc, fmu_dir):
    d = _scenario(fc["nan"], duration=1.2)
    d["controllers"]["fc"]["signals"] = {k: v for k, v in LISTS.items() if k != "tau"}
    d["connections"] = [{"from": f"controller.u_{k}", "to": f"plant.tau[{k}]"}
                        for k in range(1, 7)]
    res = _run(d, fmu_dir)
    assert res.message.startswith("controller.u_1 = nan at t = 1 s, feeding plant.tau[1] ")


def test_a_failed_instantiation_is_named_once_and_nothing_is_measured(fc, fmu_dir, tmp_path):
    """fmi2Instantiate returns NULL: the message names the instance once (before:
    ``controller: controller: fmi2Instantiate ...``); metrics.json says nothing was
    measured (before: position RMS 0.0 over 0 samples) and run.json is final."""
    res = _run(_scenario(fc["no_instance"]), fmu_dir, out=tmp_path / "run")
    assert res.status == "failed"
    assert res.message == ("controller: fmi2Instantiate returned fatal: no licence for this "
                           "model on this host")
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert "error" not in m and "command" not in m
    assert m["not_measured"].startswith("error and command: the run completed no step")
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["status"] == "failed" and run["error"]["instance"] == "controller"
    assert "0.0" not in json.dumps({k: v for k, v in m.items()
                                    if k not in ("simulated_time", "settling_time")})


def test_an_error_status_names_the_instance_the_time_and_its_message(fc, fmu_dir):
    """fmi2DoStep returns fmi2Error from t = 0.5 s: the run fails at the step from 0.499 s
    with the message the FMU logged; the rows before it are kept and measured."""
    res = _run(_scenario(fc["error"], duration=1.0), fmu_dir)
    assert res.status == "failed" and res.steps == 499
    assert res.message == ("controller at t = 0.499 s: fmi2DoStep returned error: solver "
                           "failed: the model is outside its valid range")
    assert res.metrics["error"]["whole_run"]["samples"] == 499
    assert res.metrics["error"]["after_settling"]["grouped"]["position"]["rms"] > 0


def test_a_vector_parameter_named_from_0_is_set_and_exported_by_its_own_names(
        fc, fmu_dir, tmp_path):
    """kp, kd and limit as one parameter ``gain[0]`` .. ``gain[2]``: the run sets them
    (the command clipped at the limit given), and the .ssv carries gain[0] .. gain[2]
    (before: gain[1] .. gain[3], refused as a mismatched FMU)."""
    signals = {"meas": "eta", "vel": "eta_dot", "ref": "eta_d", "u": "tau"}
    d = _scenario(fc["zero_gains"], parameters={"gain": [20.0, 10.0, 0.25]})
    d["controllers"]["fc"]["signals"] = signals
    res = _run(d, fmu_dir)
    assert res.status == "completed", res.message
    assert np.abs(res.signal("tau")).max() == 0.25            # clipped at limit, exactly
    pkg = export_ssp(from_dict(d), fmu_dir, tmp_path / "g.ssp")
    with zipfile.ZipFile(pkg) as z:
        pset = ET.fromstring(z.read("resources/controller.ssv"))
    got = {p.get("name"): float(list(p)[0].get("value"))
           for p in pset.iter(f"{{{URIS['ssv']}}}Parameter") if p.get("name")[:4] == "gain"}
    assert got == {"gain[0]": 20.0, "gain[1]": 10.0, "gain[2]": 0.25}
