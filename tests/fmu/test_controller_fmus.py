"""FMU suite II: controller FMUs in closed loops with the plant and reference FMUs, under
fmpy (both presets, every controller) and libcosim (FBL), their state save/restore and
bad input."""

import json
import re
import subprocess
import sys

import numpy as np
import pytest
from closed_loop import run_loop
from test_fmus import run_host

from uvms.components import COMPONENTS, Reference
from uvms.conventions import wrap_angle
from uvms.kinds import LAWS

#: every controller of the table of kinds (uvms.kinds)
CONTROLLERS = {k: COMPONENTS[k] for k in LAWS.values()}
LINKS = [["plant", "eta", "ctrl", "eta"], ["plant", "eta_dot", "ctrl", "eta_dot"],
         ["ref", "eta_d", "ctrl", "eta_d"], ["ref", "eta_d_dot", "ctrl", "eta_d_dot"],
         ["ref", "eta_d_ddot", "ctrl", "eta_d_ddot"], ["ctrl", "tau", "plant", "tau"]]
T = {"mares": 30.0, "jason_puma": 20.0}   # 20 s resp. 10 s at full speed after the blend
#: the tracking bounds of the helix test, (position m, angle rad): 0.05 / 0.05 for the
#: model-based laws (FBL, SMC, L1: exact nominal model, errors of the smooth start only);
#: the PID has no model of the motion (no inertia at the pose, no Coriolis, no drag, no
#: feedforward), so it lags the helix: measured 0.21 m / 0.078 rad (MARES), 0.12 m /
#: 0.055 rad (Jason) with the default gains; bounds ~40 % above the larger
BOUNDS = {"controller_pid": (0.3, 0.11)}


def start_pose(preset):
    """The reference's pose at t = 0 (the arm's q0): the plant starts there."""
    r = Reference(preset)
    r.initialize(0.0)
    return r.outputs["eta_d"].tolist()


def loop_job(fmu_dir, preset, kind, T, algorithm="gauss-seidel", plant=None):
    plant = {"eta0": start_pose(preset), **(plant or {})}
    return {"fmus": {"ctrl": str(fmu_dir / preset / f"{kind}.fmu"),
                     "plant": str(fmu_dir / preset / "plant.fmu"),
                     "ref": str(fmu_dir / preset / "reference.fmu")},
            "params": {"plant": plant}, "connect": LINKS, "algorithm": algorithm,
            "order": ["ctrl", "plant", "ref"],
            "record": {"plant": ["eta"], "ref": ["eta_d"], "ctrl": ["tau"]},
            "h": 1e-3, "steps": int(round(T / 1e-3))}


@pytest.mark.parametrize("preset", ["mares", "jason_puma"])
@pytest.mark.parametrize("kind", list(CONTROLLERS))
def test_closed_loop_through_fmus_tracks_the_helix(fmu_dir, tmp_path, preset, kind):
    """Plant + reference + controller FMUs under fmpy (Gauss-Seidel: controller, plant,
    reference) reproduce the in-process loop of the same core components to 1e-9 (same
    arithmetic; 1e-9 leaves room for generic-CPU code in the FMUs), and track the helix:
    with the exact nominal model, position error < 0.05 m and attitude/joint error
    < 0.05 rad over the whole run (the reference starts at rest at the initial pose, so the
    errors are the small transients of the smooth start; the PID's bounds: BOUNDS). The
    reference must have moved more than 2 m, so that the tracking is not trivial."""
    res, arr, _ = run_host(tmp_path, loop_job(fmu_dir, preset, kind, T[preset]))
    assert res["status"] == "completed", res
    direct = run_loop(preset, kind, T=T[preset], plant={"eta0": start_pose(preset)})
    np.testing.assert_allclose(arr["plant"], direct["eta"], rtol=1e-9, atol=1e-9)
    e = arr["plant"] - arr["ref"]
    e[:, 3:] = wrap_angle(e[:, 3:])
    pos, ang = np.abs(e[:, :3]).max(), np.abs(e[:, 3:]).max()
    travelled = np.linalg.norm(arr["ref"][-1, :3] - arr["ref"][0, :3])
    assert travelled > 2.0
    print(f"\n[{kind} {preset}] max |position error| = {pos:.2e} m, max |angle error| = "
          f"{ang:.2e} rad over {travelled:.1f} m, max |eta_FMU - eta_direct| = "
          f"{np.abs(arr['plant'] - direct['eta']).max():.1e}")
    bound_pos, bound_ang = BOUNDS.get(kind, (0.05, 0.05))
    assert pos < bound_pos and ang < bound_ang


LIBCOSIM_LOOP = r"""
import json, sys, os
import numpy as np
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver
from libcosimpy.CosimSlave import CosimLocalSlave
job = json.load(open(sys.argv[1]))
log_output_level(CosimLogLevel.ERROR)
exe = CosimExecution.from_step_size(step_size=1_000_000)
idx = {n: exe.add_local_slave(CosimLocalSlave(fmu_path=p, instance_name=n))
       for n, p in job["fmus"].items()}
vr = {n: {v.name.decode(): v.reference for v in exe.slave_variables(i)} for n, i in idx.items()}
for n, params in job["params"].items():
    for name, value in params.items():
        for k, v in enumerate(np.atleast_1d(value)):
            key = name if name in vr[n] else f"{name}[{k + 1}]"
            exe.real_initial_value(idx[n], vr[n][key], float(v))
for a, o, b, i in job["connect"]:
    k = 1
    while f"{o}[{k}]" in vr[a]:
        exe.connect_real_variables(idx[a], vr[a][f"{o}[{k}]"], idx[b], vr[b][f"{i}[{k}]"])
        k += 1
obs = CosimObserver.create_last_value()
exe.add_observer(obs)
n = job["n"]
refs = [vr["plant"][f"eta[{k+1}]"] for k in range(n)]
rows = []
for k in range(1, job["steps"] + 1):
    assert exe.simulate_until(target_time=k * 1_000_000)
    rows.append(obs.last_real_values(idx["plant"], refs))
np.save(sys.argv[2], np.array(rows))
sys.stdout.flush()
"""


def test_fbl_loop_under_libcosim(fmu_dir, tmp_path):
    """libcosim runs plant + reference + FBL (its fixed-step algorithm: every slave steps,
    then values are transferred) and gives the trajectory of the same Jacobi coupling under
    fmpy to 1e-12, tracking the helix (error bounds as above, the one-step delay of the
    Jacobi scheme at 1 ms does not change them)."""
    preset, T_run = "jason_puma", 5.0
    job = loop_job(fmu_dir, preset, "controller_fbl", T_run, algorithm="jacobi")
    res, arr, _ = run_host(tmp_path, job)
    assert res["status"] == "completed", res
    (tmp_path / "lc.json").write_text(json.dumps({**job, "n": 9}))
    (tmp_path / "lc.py").write_text(LIBCOSIM_LOOP)
    r = subprocess.run([sys.executable, "-P", str(tmp_path / "lc.py"), str(tmp_path / "lc.json"),
                        str(tmp_path / "lc.npy")], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    lc = np.load(tmp_path / "lc.npy")
    diff = np.abs(lc - arr["plant"][1:]).max()
    print(f"\n[fbl libcosim vs fmpy, jacobi] max |diff| = {diff:.1e}")
    np.testing.assert_allclose(lc, arr["plant"][1:], rtol=1e-12, atol=1e-12)
    e = arr["plant"] - arr["ref"]
    assert np.abs(e[:, :3]).max() < 0.05 and np.abs(e[:, 3:]).max() < 0.05


@pytest.mark.parametrize("kind, params, bad_input, expect", [
    ("controller_fbl", {}, ["plant", "eta", 2, float("nan")], r"input eta\[3\] = nan"),
    ("controller_smc", {"Phi": [0.0] * 6}, None, r"Phi = .* values > 0 are required"),
    ("controller_l1", {"omega_lower": 1.5}, None, r"0 < lower < 1 < upper"),
    ("controller_l1", {"Ts": 0.0025}, None, r"Ts must be a whole multiple of h"),
    ("controller_fbl", {"rho_nominal": -1.0}, None, r"rho_nominal = -1.0 is not allowed"),
])
def test_controller_bad_input_gives_discard(fmu_dir, tmp_path, kind, params, bad_input, expect):
    job = {"fmus": {"ctrl": str(fmu_dir / "mares" / f"{kind}.fmu")},
           "params": {"ctrl": params}, "record": {"ctrl": ["tau"]}, "h": 1e-3, "steps": 20,
           "inputs": {"ctrl": {"eta": [0.0] * 6}}}
    if bad_input:
        job["bad_input_at"] = [3, "ctrl", bad_input[1], bad_input[2], bad_input[3]]
    res, _, proc = run_host(tmp_path, job)
    # a refused input: fmi2Discard at doStep; a refused parameter: fmi2Error at
    # fmi2ExitInitializationMode (never fatal)
    # (Ts is checked against the step size, known only at fmi2DoStep: discard there)
    assert res["status"] == "failed" and res["error_status"] == (
        2 if bad_input or "Ts" in params else 3), res
    assert re.search(expect, res["error"]), res["error"]
    assert proc.returncode == 0


STATE_SCRIPT = r"""
import json, sys
import numpy as np
from orchestrator.fmi import Instance
path, out = sys.argv[1], sys.argv[2]
rng = np.random.default_rng(1)
with Instance(path, "a") as a, Instance(path, "b") as b:
    for inst in (a, b):
        inst.initialize(0.0, {"law": 1, "gamma": 1000.0})
    def drive(inst, k0, n):
        rows = []
        for k in range(k0, k0 + n):
            t = k * 1e-3
            inst.set("eta", 0.1 * np.sin(t + np.arange(6)))
            inst.set("eta_dot", 0.1 * np.cos(t + np.arange(6)))
            inst.do_step(t, 1e-3)
            rows.append(np.concatenate([inst.get("tau"), inst.get("omega_hat"),
                                        inst.get("sigma_hat")]).tolist())
        return rows
    drive(a, 0, 300)
    s = a.get_state()
    blob = a.serialize_state(s)
    r1 = drive(a, 300, 300)
    a.set_state(s)
    r2 = drive(a, 300, 300)
    b.set_state(b.deserialize_state(blob))
    r3 = drive(b, 300, 300)
json.dump({"r1": r1, "r2": r2, "r3": r3}, open(out, "w"))
"""


def test_l1_fmu_state_restore_is_bit_identical(fmu_dir, tmp_path):
    script = tmp_path / "s.py"
    script.write_text(STATE_SCRIPT)
    r = subprocess.run([sys.executable, "-P", str(script), str(fmu_dir / "mares" /
                        "controller_l1.fmu"), str(tmp_path / "s.json")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((tmp_path / "s.json").read_text())
    np.testing.assert_array_equal(res["r1"], res["r2"])
    np.testing.assert_array_equal(res["r1"], res["r3"])
    est = np.array(res["r1"])[:, 6:12]
    assert np.abs(est - 1.0).max() > 1e-4        # the estimates moved: a real state
