"""Issue 25 §4: the capability flags of a foreign FMU (plain C, build_fc.py) honoured:
an FMU without the optional state functions loads, runs, is reset and reused by a
campaign, and refuses a state call by its flag; an FMU that cannot take a variable
communication step gets the same step at every call, and a scenario that would step it at
another is refused at check."""

import csv
import subprocess
import sys

import numpy as np
import pytest

from orchestrator import runner
from orchestrator.fmi import FMUError, Instance
from orchestrator.scenario import NS, ScenarioError, from_dict

#: the disturbance the C controller's tests were written under (the scenario default
#: before issue 27: filtered noise, mean 1 on every channel), so the law has an error to act
#: on and its command is not ~0 (the default now: no disturbance, the plant on its reference)
DISTURBED = {"disturbance": {"mode": "filtered"}}


def _scenario(fmu, **top) -> dict:
    lists = {ours: [f"{b}_{k}" for k in range(1, 7)]
             for b, ours in (("meas", "eta"), ("vel", "eta_dot"), ("ref", "eta_d"),
                             ("u", "tau"))}
    return {"preset": "mares", **DISTURBED, "duration": 0.3, "controller": {"type": "fc"},
            "controllers": {"fc": {"fmu": str(fmu), "signals": lists}}, **top}


def test_an_fmu_without_state_functions_loads_and_refuses_state_calls(fc):
    """Its library has no fmi2GetFMUstate ..: loading does not need them (it was
    ``AttributeError: ... undefined symbol: fmi2DeSerializeFMUstate``); a state call is
    refused by the flag, without calling the library, and the instance goes on."""
    inst = Instance(str(fc["no_state"]), "c")
    try:
        assert set(inst.missing_functions) == {
            "fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate",
            "fmi2SerializedFMUstateSize", "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate"}
        inst.initialize(0.0)
        for call in (inst.get_state, lambda: inst.deserialize_state(b"\0" * 8)):
            with pytest.raises(FMUError, match=r"declares canGetAndSetFMUstate=\"false\": its "
                               r"state cannot be saved or restored|declares "
                               r"canSerializeFMUstate=\"false\""):
                call()
        assert not inst.dead
        inst.do_step(0.0, 1e-3)
    finally:
        inst.close()
    # the same C code with its state functions: they work (the refusal is the flag's)
    inst = Instance(str(fc["scalar"]), "d")
    try:
        inst.initialize(0.0)
        inst.set("meas_1", 0.5)
        inst.do_step(0.0, 1e-3)
        saved = inst.deserialize_state(inst.serialize_state(inst.get_state()))
        before = inst.get("u_1")
        inst.set("meas_1", -0.5)
        inst.do_step(1e-3, 1e-3)
        assert inst.get("u_1") != before
        inst.set_state(saved)
        assert inst.get("u_1") == before
    finally:
        inst.close()


def test_an_fmu_without_state_functions_runs_and_a_campaign_reuses_it(fc, fmu_dir, tmp_path):
    """A run completes (before: internal error, run.json left ``running``); a campaign of
    three draws in one worker resets the unit between cases (fmi2Reset, no state
    function) and every case completes."""
    res = runner.run(from_dict(_scenario(fc["no_state"])), backend="fmu", fmu_dir=fmu_dir,
                     progress=False, log=lambda m: None)
    assert res.status == "completed", res.message
    base = tmp_path / "base.toml"
    names = lambda b: ", ".join(f'"{b}_{k}"' for k in range(1, 7))      # noqa: E731
    lists = ", ".join(f"{ours} = [{names(b)}]" for b, ours in (
        ("meas", "eta"), ("vel", "eta_dot"), ("ref", "eta_d"), ("u", "tau")))
    base.write_text('preset = "mares"\nduration = 0.2\nsettling_time = 0.1\n'
                    '[controller]\ntype = "fc"\n'
                    f'[controllers.fc]\nfmu = "{fc["no_state"]}"\nsignals = {{{lists}}}\n')
    (tmp_path / "campaign.toml").write_text(
        'name = "no_state"\nbase = "base.toml"\nsamples = 3\nseed = 1\n[factors]\n'
        'uncertainty.delta_M = {uniform = [0.0, 0.2]}\n')
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "orchestrator.cli", "campaign",
                        str(tmp_path / "campaign.toml"), "--out", str(out), "--workers", "1",
                        "--quiet", "--fmu-dir", str(fmu_dir)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    rows = list(csv.DictReader(open(out / "runs.csv")))
    assert len(rows) == 3 and all(x["status"] == "completed" for x in rows), rows


def test_a_library_without_a_required_function_fails_the_run_with_a_message(fc, fmu_dir):
    res = runner.run(from_dict(_scenario(fc["no_dostep"])), backend="fmu", fmu_dir=fmu_dir,
                     progress=False, log=lambda m: None)
    assert res.status == "failed"
    assert res.message == ("controller: loading the FMU's library returned fatal: it lacks "
                           "fmi2DoStep, which every FMI 2.0 co-simulation FMU exports")


def test_an_fmu_that_cannot_vary_its_step_gets_the_same_step(fc, fmu_dir):
    """canHandleVariableCommunicationStepSize = false: the C FMU refuses any step but
    exactly 0.001 s. The nanosecond clock's steps t_{m+1} - t_m differ from 0.001 in the
    last bits at most steps (so passing them fails at t = 0.008 s: measured); the unit is
    given the one step r h_ns / 1e9 instead, and the run completes."""
    h_ns = 1_000_000
    steps = {((m + 1) * h_ns) / NS - (m * h_ns) / NS for m in range(300)}
    assert len(steps) > 1 and any(h != 0.001 for h in steps)
    res = runner.run(from_dict(_scenario(fc["fixed_step"])), backend="fmu", fmu_dir=fmu_dir,
                     keep_data=True, progress=False, log=lambda m: None)
    assert res.status == "completed", res.message
    ref = runner.run(from_dict(_scenario(fc["scalar"])), backend="fmu", fmu_dir=fmu_dir,
                     keep_data=True, progress=False, log=lambda m: None)
    np.testing.assert_array_equal(res.signal("tau"), ref.signal("tau"))   # h unused by it


def test_a_step_other_than_the_fmus_fixed_one_is_refused_at_check(fc):
    with pytest.raises(ScenarioError, match=r"controller: fixed_step\.fmu declares "
                       r"canHandleVariableCommunicationStepSize=\"false\" and a step of "
                       r"0\.001 s; this scenario steps it every 0\.002 s \(step 0\.002 s x "
                       r"rate 1\)"):
        from_dict(_scenario(fc["fixed_step"], step=0.002, duration=0.3))
    d = _scenario(fc["fixed_step"], step=0.0005, duration=0.3)
    d["controllers"]["fc"]["rate"] = 2                      # 2 x 0.5 ms: its 1 ms
    from_dict(d)


@pytest.mark.parametrize("isolate", [False, True])
def test_a_library_without_optional_functions_runs_and_refuses_only_their_calls(fc,
                                                                               isolate):
    """No fmi2Reset, fmi2Get/SetInteger or fmi2SetBoolean: the FMU loads and steps, in
    process as in its own process (before: the isolation server refused to load it), and
    a reset is fmi2Error with the function named."""
    from orchestrator.isolation import IsolatedInstance
    inst = (IsolatedInstance if isolate else Instance)(str(fc["no_optional"]), "opt")
    try:
        inst.initialize(0.0, {"ref_1": 1.0})
        inst.do_step(0.0, 1e-3)
        assert np.isfinite(inst.get("u_1")).all()
        with pytest.raises(FMUError, match="fmi2Reset returned error") as refused:
            inst.reset()
        assert "fmi2Reset" in " ".join(refused.value.messages)
    finally:
        inst.close()


def test_a_failed_isolated_instantiation_returns_at_once(fc):
    """fmi2Instantiate returns NULL in the isolated instance's process: FMUError with the
    FMU's message, the server told to quit and collected at once (before: 2 s, the
    QUIT_WAIT a server that was never told to quit is given)."""
    import time

    from orchestrator.isolation import QUIT_WAIT, IsolatedInstance
    IsolatedInstance(str(fc["scalar"]), "warm").close()     # the natives compiled
    t0 = time.monotonic()
    with pytest.raises(FMUError, match="fmi2Instantiate returned fatal: no licence"):
        IsolatedInstance(str(fc["no_instance"]), "refused")
    took = time.monotonic() - t0
    assert took < QUIT_WAIT / 4, f"{took:.2f} s"
