"""A user's own units (orchestrator.user_units): the worked example of examples/own_controller
(a PD controller built with pythonfmu, and the same law as a Python class), any FMU as a
unit (ours, read as a stranger's FMU), a unit added between controller and plant, the
checks before anything runs, and user controllers in grids and campaigns."""

import copy
import csv
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from orchestrator import runner, scenario
from orchestrator.scenario import ScenarioError, from_dict, merge

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "scenarios" / "examples"


def _toml(path: Path) -> dict:
    return tomllib.loads(Path(path).read_text())


def _run(sc, backend, fmu_dir, **kw):
    res = runner.run(sc, backend=backend, fmu_dir=fmu_dir, keep_data=True, progress=False,
                     log=lambda m: None, **kw)
    assert res.status == "completed", res.message
    return res


def test_the_users_fmu_and_class_run_the_same_law(own_example, fmu_dir, tmp_path):
    """The worked example end to end: the user's PD as a pythonfmu FMU (fmu backend, its
    own variable names mapped by ``signals``) and as a Python class (direct backend) give the
    same run, and the run is recorded, measured and drawn under our names.

    Tolerance 0: both evaluate pd_law.pd_force on the same float64 inputs (the FMU's values
    pass through Python floats unchanged) and our plant is the same arithmetic in both
    backends (test_backends_agree: 0.0)."""
    fmu = scenario.load(own_example / "mares_pd.toml").with_overrides(duration=12.0)
    cls = scenario.load(own_example / "mares_pd_python.toml").with_overrides(duration=12.0)
    assert fmu.controller_law == cls.controller_law == "pd"
    assert fmu.instance("controller").source == "fmu"
    assert cls.instance("controller").source == "python"
    assert fmu.instance("controller").kind == cls.instance("controller").kind == ""
    a = _run(fmu, "fmu", fmu_dir, out=tmp_path / "fmu")
    b = _run(cls, "direct", fmu_dir)
    np.testing.assert_array_equal(a.signal("eta"), b.signal("eta"))
    np.testing.assert_array_equal(a.signal("tau"), b.signal("tau"))
    assert a.metrics == {**b.metrics, "wall_per_sim_s": a.metrics["wall_per_sim_s"]}
    err = a.metrics["error"]["after_settling"]["grouped"]["position"]
    print(f"\n[own PD, MARES helix, 12 s] position RMS after settling {err['rms']:.4g} m, "
          f"max {err['max_abs']:.4g} m; peak |tau| {max(a.metrics['command']['peak']):.3g}")
    assert 0 < err["rms"] < 0.5                                 # it tracks the helix
    assert max(a.metrics["command"]["peak"]) <= 50.0             # its own clipping
    # no tau_unsat output: a step is saturated where the command is at the limits
    assert a.metrics["command"]["saturated_counts"].startswith("steps with the command at")
    # the folder: the command under our name, its origin and units in the columns table
    rows = list(csv.DictReader(open(tmp_path / "fmu" / "results.columns.csv")))
    tau = [r for r in rows if r["column"].startswith("tau[")]
    assert [r["unit"] for r in tau] == ["N", "N", "N", "N.m", "N.m", "N.m"]
    assert tau[0]["description"] == "controller.force (tau)"
    assert tau[0]["element"] == "surge force X"
    run = json.loads((tmp_path / "fmu" / "run.json").read_text())
    assert run["fmus"]["controller"]["path"] == str(own_example / "PDController.fmu")
    assert run["scenario"]["controller"]["signals"]["force"] == "tau"
    assert {"path.png", "errors.png", "commands.png"} <= set(run["files"])


def _as_values(params: dict) -> dict:
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in params.items()}


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_any_fmu_as_controller_and_plant_gives_our_run(fmu_dir, algorithm):
    """Our own controller and plant FMUs given as a stranger's FMUs ([controllers.x] and
    [units.plant]: the interface read from their model descriptions, every parameter set by
    variable name) reproduce the scenario run with ours, bit for bit: the generic path
    (interface, wiring by name, parameters, initialisation order, the recorder) changes
    nothing. Tolerance 0: the same binaries with the same values in the same order."""
    base = merge(_toml(EXAMPLES / "mares_fbl_helix.toml"),
                 {"duration": 3.0, "algorithm": algorithm})
    ours = from_dict(base, name="ours")
    ctrl, plant = ours.instance("controller"), ours.instance("plant")
    theirs = copy.deepcopy(base)
    del theirs["uncertainty"]               # the user's plant gets its true values directly
    theirs["controller"] = {"type": "stranger"}
    theirs["controllers"] = {"stranger": {
        "fmu": str(fmu_dir / "mares" / "controller_fbl.fmu"),
        "parameters": _as_values(ctrl.parameters)}}
    theirs["units"] = {"plant": {"fmu": str(fmu_dir / "mares" / "plant.fmu"),
                                 "parameters": _as_values(plant.parameters)}}
    user = from_dict(theirs, name="theirs")
    assert user.instance("plant").source == user.instance("controller").source == "fmu"
    a, b = _run(ours, "fmu", fmu_dir), _run(user, "fmu", fmu_dir)
    assert a.columns == b.columns
    np.testing.assert_array_equal(a.data, b.data)
    assert abs(a.signal("eta")[-1] - a.signal("eta")[0]).max() > 1e-3       # it moved


def _thruster(T: float, duration: float) -> dict:
    d = _toml(ROOT / "examples" / "own_controller" / "mares_fbl_thruster.toml")
    d["units"]["thruster"]["python"] = str(ROOT / "examples" / "own_controller" / "thruster.py"
                                           ) + ":Thruster"
    d["units"]["thruster"]["parameters"] = {"T": T}
    return merge(d, {"duration": duration})


def test_a_unit_added_between_controller_and_plant(fmu_dir):
    """examples/own_controller/mares_fbl_thruster.toml: the user's thruster lag (a Python
    class) steps between our controller and our plant. With T = 0 it passes the command
    through and the run is the run without it, bit for bit; with T = 0.2 s the plant
    receives the command lagged exactly as the class says: over [t_{m-1}, t_m] the thruster
    holds the command the controller computed at t_{m-1}, recorded in row m (the controller
    steps first and its output after the step is that command), so thrust_m = thrust_{m-1}
    + (1 - exp(-h/T)) (tau_m - thrust_{m-1}). Tolerance 1e-12 N: the recursion recomputed
    in float64 from the recorded values (commands up to ~50 N: a few ulp)."""
    sc = from_dict(_thruster(0.0, 3.0), name="thruster0")
    assert sc.order == ("controller", "thruster", "plant", "reference", "disturbance")
    plain = from_dict(merge(_toml(EXAMPLES / "mares_fbl_helix.toml"), {"duration": 3.0}),
                      name="plain")
    a, b = _run(sc, "fmu", fmu_dir), _run(plain, "fmu", fmu_dir)
    np.testing.assert_array_equal(a.signal("eta"), b.signal("eta"))
    np.testing.assert_array_equal(a.signal("thrust")[1:], a.signal("tau")[1:])

    lag = from_dict(merge(_thruster(0.2, 3.0), {"outputs": {"interval": 0.001}}), name="lag")
    r = _run(lag, "fmu", fmu_dir)
    u, y = r.signal("tau"), r.signal("thrust")
    a = 1 - np.exp(-lag.step / 0.2)
    np.testing.assert_allclose(y[1:], y[:-1] + a * (u[1:] - y[:-1]), rtol=0, atol=1e-12)
    assert np.abs(y - u).max() > 0.1                         # it lags
    assert r.metrics["command"]["peak"] == pytest.approx(np.abs(u).max(axis=0).tolist())


# ---- checked before anything runs --------------------------------------------------------
BAD = [
    (lambda d: d["controllers"]["pd"]["parameters"].update(kq=1.0),
     "scenario key controllers.pd.parameters.kq: PDController.fmu has no parameter 'kq'; "
     "its parameters: kp, kd"),
    (lambda d: d["controllers"]["pd"]["parameters"].update(kp=[1.0, 2.0]),
     "scenario key controllers.pd.parameters.kp has 2 values; 1 are required"),
    (lambda d: d["controllers"]["pd"]["signals"].update(pose="tau_x"),
     "scenario key controllers.pd.signals.pose = 'tau_x': one of our signal names is "
     "required: tau, "),
    (lambda d: d["controllers"]["pd"]["signals"].update(speed="eta"),
     "scenario key controllers.pd.signals.speed: PDController.fmu has no input or output "
     "'speed'; its inputs: pose, pose_rate, pose_ref, pose_ref_rate; its outputs: force"),
    (lambda d: d["controllers"]["pd"]["signals"].update(force="energy"),
     "scenario key controllers.pd.signals.force = 'energy': force has 6 elements, energy 1"),
    (lambda d: d["controllers"]["pd"]["signals"].pop("force"),
     "input plant.tau is not connected and has no source"),
    (lambda d: d["controller"].update(Kp=1.0),
     "scenario key controller.Kp: the controller is the user's 'pd' ([controllers.pd]); "
     "its parameters, inputs and rate go in controllers.pd"),
    (lambda d: d["controllers"]["pd"].update(fmu="missing.fmu"),
     "scenario key controllers.pd.fmu = 'missing.fmu': no such file"),
    (lambda d: d["controllers"]["pd"].update(python="pd_law.py:PDLaw"),
     "scenario key controllers.pd: exactly one of fmu"),
    (lambda d: d["controllers"]["pd"].update(colour="red"),
     "unknown scenario key controllers.pd.colour"),
    (lambda d: d["controller"].update(type="pq"),
     "scenario key controller.type = 'pq': allowed values are 'fbl', 'smc', 'l1', 'pid', 'pd'"),
    (lambda d: d.update(connections=[{"from": "plant.eta", "to": "controller.pose_rate"}]),
     "scenario key connections[1]: from = 'plant.eta' to 'controller.pose_rate': eta[1] is "
     "in m, pose_rate[1] in m/s; only signals of the same units connect"),
    (lambda d: d.update(connections=[{"from": "plant.energy", "to": "controller.pose"}]),
     "scenario key connections[1]: plant.energy has 1 values, controller.pose 6"),
    (lambda d: d.update(connections=[{"from": "controller.pose", "to": "plant.tau"}]),
     "scenario key connections[1].from = 'controller.pose': controller has no output "
     "'pose' (it is an input); its outputs: force"),
    (lambda d: d.update(units={"controller": {"fmu": "PDController.fmu"}}),
     "a controller of your own goes in [controllers.<name>]"),
    (lambda d: d.update(units={"plant": {"fmu": "PDController.fmu"}}),
     "scenario key units.plant replaces our plant, so [uncertainty]"),
    (lambda d: d.update(units={"controller_fbl": {"fmu": "PDController.fmu"}}),
     "scenario key units.controller_fbl = '...': a name other than"),
]


@pytest.mark.parametrize("k", range(len(BAD)))
def test_a_users_unit_is_checked_before_anything_runs(own_example, k):
    mutate, message = BAD[k]
    d = _toml(own_example / "mares_pd.toml")
    mutate(d)
    with pytest.raises(ScenarioError) as exc:
        from_dict(d, base_dir=own_example)
    assert message in str(exc.value)


def test_a_damaged_fmu_and_a_failing_class_get_a_message(own_example, tmp_path, fmu_dir):
    (tmp_path / "bad.fmu").write_bytes(b"not a zip")
    d = _toml(own_example / "mares_pd.toml")
    d["controllers"]["pd"]["fmu"] = str(tmp_path / "bad.fmu")
    with pytest.raises(ScenarioError, match=r"controllers.pd.fmu = '.*bad.fmu': .*bad.fmu "
                                            r"is not a usable FMU: "):
        from_dict(d)
    # a class whose step raises: a failed run naming the instance, the time and the error
    (tmp_path / "bad_law.py").write_text(
        "import numpy as np\n"
        "class Bad:\n"
        "    interface = {'inputs': {'eta': 'N'}, 'outputs': {'tau': 'N'}}\n"
        "    def __init__(self, preset):\n"
        "        self.inputs = {'eta': np.zeros(6)}\n"
        "        self.outputs = {'tau': np.zeros(6)}\n"
        "    def initialize(self, t0):\n"
        "        pass\n"
        "    def do_step(self, t, h):\n"
        "        if t >= 0.5:\n"
        "            raise ZeroDivisionError('my law divided by zero')\n")
    d = _toml(own_example / "mares_pd.toml")
    d["controllers"]["pd"] = {"python": str(tmp_path / "bad_law.py") + ":Bad"}
    sc = from_dict(merge(d, {"duration": 2.0}), name="bad")
    res = runner.run(sc, backend="direct", out=tmp_path / "run", progress=False,
                     log=lambda m: None)
    assert res.status == "failed"
    assert res.message == ("controller at t = 0.5 s: step from t = 0.5 s (h = 0.001 s) "
                           "refused: ZeroDivisionError: my law divided by zero")
    assert res.steps == 500                         # what was computed is kept
    assert json.loads((tmp_path / "run" / "run.json").read_text())["status"] == "failed"
    # the CLI: exit code 2 and the message, no traceback
    (tmp_path / "s.toml").write_text((own_example / "mares_pd.toml").read_text()
                                     .replace('kp = 60.0', 'kq = 60.0'))
    (tmp_path / "PDController.fmu").write_bytes((own_example / "PDController.fmu").read_bytes())
    r = subprocess.run([sys.executable, "-m", "orchestrator.cli", "check",
                        str(tmp_path / "s.toml")],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "controllers.pd.parameters.kq: PDController.fmu has no parameter 'kq'" in r.stderr


# ---- grids and campaigns ---------------------------------------------------------------------
def test_the_fair_grid_with_the_users_controller(own_example, fmu_dir, tmp_path):
    """examples/own_controller/grid.toml (12 s instead of 120 s): the user's PD FMU beside
    FBL, SMC and L1 in every condition of the fair grid, the same conditions for each."""
    spec = _toml(own_example / "grid.toml")
    assert spec["conditions"] == "../../scenarios/fair_grid.toml"
    text = (own_example / "grid.toml").read_text().replace("duration = 120.0",
                                                           "duration = 12.0")
    (own_example / "grid_short.toml").write_text(text)
    out = tmp_path / "grid"
    r = subprocess.run([sys.executable, "-m", "orchestrator.cli", "grid",
                        str(own_example / "grid_short.toml"), "--out", str(out),
                        "--fmu-dir", str(fmu_dir), "--quiet", "--format", "svg"],
                       capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    table = (out / "comparison.md").read_text()
    print("\n" + table)
    rows = list(csv.DictReader(open(out / "comparison.csv")))
    fair = _toml(ROOT / "scenarios" / "fair_grid.toml")["conditions"]
    assert {(x["controller"], x["condition"]) for x in rows} == {
        (c, k) for c in ("fbl", "smc", "l1", "pd") for k in fair}
    assert all(x["status"] == "completed" for x in rows), rows
    # the thesis's L1 condition asks for more heave thrust than MARES has: every
    # controller saturates, the PD (clipping its own command) as ours
    assert all(float(x["saturated"]) > 0.1 for x in rows if x["condition"] == "thesis_l1")
    for k in fair:           # the same condition for every controller
        runs = {c: json.loads((out / "cells" / f"mares_{c}_{k}" / "run.json").read_text())
                for c in ("fbl", "pd")}
        for sec in ("uncertainty", "disturbance", "reference", "plant"):
            assert runs["fbl"]["scenario"][sec] == runs["pd"]["scenario"][sec], (k, sec)
    assert "pd" in table


def test_a_campaign_with_the_users_controller(own_example, fmu_dir, tmp_path):
    """A campaign over controller.type = fbl | pd (the user's Python class, direct
    backend) and a random mass error: each draw runs both controllers on the same plant."""
    (own_example / "campaign_short.toml").write_text(
        'name = "own"\nbase = "mares_pd_python.toml"\nduration = 11.0\nsamples = 2\n'
        'seed = 3\n[scenario]\nsettling_time = 10.0\n[factors]\n'
        'controller.type = {grid = ["fbl", "pd"]}\n'
        'uncertainty.delta_M = {uniform = [0.0, 0.25]}\n')
    out = tmp_path / "campaign"
    r = subprocess.run([sys.executable, "-m", "orchestrator.cli", "campaign",
                        str(own_example / "campaign_short.toml"), "--out", str(out), "--backend",
                        "direct", "--workers", "2", "--quiet", "--fmu-dir", str(fmu_dir)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    rows = list(csv.DictReader(open(out / "runs.csv")))
    assert len(rows) == 4 and all(x["status"] == "completed" for x in rows), rows
    by = {(x["sample_id"][:4], x["controller"]): x for x in rows}
    for draw in ("0000", "0001"):
        assert by[(draw, "fbl")]["uncertainty.delta_M"] == by[(draw, "pd")]["uncertainty.delta_M"]
        assert float(by[(draw, "pd")]["rms_position"]) > 0


def test_a_remote_worker_gets_the_users_fmu_shipped(own_example, fmu_dir, tmp_path):
    """With --scheduler the FMUs are shipped to the workers as bytes: the user's FMU goes as
    ``user/<sha256>.fmu`` and a worker where the scenario's path does not exist finds that
    copy (units.user_fmu_path); the digest recorded for the campaign is the file's."""
    import dataclasses

    from orchestrator.batch import fmus, plan
    (own_example / "ship.toml").write_text(
        'name = "ship"\nbase = "mares_pd.toml"\nduration = 11.0\n[scenario]\n'
        'settling_time = 10.0\n[factors]\ncontroller.type = {grid = ["fbl", "pd"]}\n')
    p = plan.load(own_example / "ship.toml")
    inst = next(s for s in p.tasks if s.controller == "pd").scenario.instance("controller")
    key = f"user/{inst.sha256}.fmu"
    shipped = fmus.files(p, fmu_dir)
    assert shipped[key] == (own_example / "PDController.fmu").read_bytes()
    assert fmus.fmu_set(p, fmu_dir, print)[key]["sha256"] == inst.sha256
    folder = tmp_path / "worker"
    (folder / "user").mkdir(parents=True)
    (folder / key).write_bytes(shipped[key])
    from orchestrator.units import user_fmu_path
    elsewhere = dataclasses.replace(inst,
                                    location=str(tmp_path / "not-here" / "PDController.fmu"))
    assert user_fmu_path(elsewhere, folder) == folder / key
    assert user_fmu_path(inst, folder) == Path(inst.location)    # the file itself, when there


BOX = '''
import numpy as np

class Box:
    """A user's plant: six decoupled double integrators of unit mass (semi-implicit
    Euler), in its own names."""

    interface = {
        "inputs": {"force": 6},
        "outputs": {"pose": 6, "velocity": 6},
        "parameters": {"mass": 1.0},
        "units": {"force": ("N", "N", "N", "N.m", "N.m", "N.m"),
                  "pose": ("m", "m", "m", "rad", "rad", "rad"),
                  "velocity": ("m/s", "m/s", "m/s", "rad/s", "rad/s", "rad/s")},
    }

    def __init__(self, preset):
        self.inputs = {"force": np.zeros(6)}
        self.outputs = {"pose": np.zeros(6), "velocity": np.zeros(6)}
        self.parameters = {"mass": 1.0}

    def initialize(self, t0):
        pass

    def do_step(self, t, h):
        v = self.outputs["velocity"]
        v += h * self.inputs["force"] / self.parameters["mass"]
        self.outputs["pose"][:] += h * v
'''


def test_a_users_plant_replaces_ours_and_the_metrics_take_what_exists(tmp_path):
    """[units.plant] with a user's class (units.plant.parameters set by name). Connected by
    instance.variable and without a signals map for its pose, the system has no plant
    output named eta: the run completes, the command is measured and drawn, the tracking
    error is not (metrics.json says why) and no path or error figure is drawn; mapped to
    eta, everything is measured. The recorded rows obey the class's own recursion exactly
    (velocity_m = velocity_{m-1} + h tau_m / mass, then pose; tolerance 1e-12: float64
    round-off of a few steps' sums)."""
    (tmp_path / "box.py").write_text(BOX)
    d = merge(_toml(EXAMPLES / "mares_fbl_helix.toml"), {"duration": 2.0})
    del d["uncertainty"]
    d["disturbance"] = {"mode": "off"}
    d["units"] = {"plant": {"python": "box.py:Box", "parameters": {"mass": 30.0},
                            "signals": {"force": "tau", "velocity": "eta_dot"}}}
    d["connections"] = [{"from": "plant.pose", "to": "controller.eta"}]
    (tmp_path / "box.toml").write_text("")      # the scenario's folder: its base_dir
    sc = from_dict(d, name="box", base_dir=tmp_path)
    r = runner.run(sc, backend="direct", out=tmp_path / "run", keep_data=True,
                   progress=False, log=lambda m: None)
    assert r.status == "completed", r.message
    assert "error" not in r.metrics and "command" in r.metrics
    assert r.metrics["not_measured"].startswith("error: the system has no plant output eta")
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert "commands.png" in run["files"] and "path.png" not in run["files"]
    cols = list(csv.DictReader(open(tmp_path / "run" / "results.columns.csv")))
    assert [c["unit"] for c in cols if c["column"].startswith("pose[")] == \
        ["m", "m", "m", "rad", "rad", "rad"]
    # the recursion, on a record of every base step; the pose mapped to eta
    d["outputs"] = {"interval": 0.001, "figures": False}
    d["units"]["plant"]["signals"]["pose"] = "eta"
    d["connections"] = []
    sc = from_dict(d, name="box_eta", base_dir=tmp_path)
    r = runner.run(sc, backend="direct", keep_data=True, progress=False, log=lambda m: None)
    assert r.status == "completed" and "error" in r.metrics
    pose, vel, tau = r.signal("eta"), r.signal("eta_dot"), r.signal("tau")
    h = sc.step
    np.testing.assert_allclose(vel[1:], vel[:-1] + h * tau[1:] / 30.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(pose[1:], pose[:-1] + h * vel[1:], rtol=0, atol=1e-12)
    assert np.abs(pose[-1]).max() > 1e-3


def test_a_changed_file_is_read_again(own_example, fmu_dir, tmp_path):
    """An FMU replaced by another with the same modification time (cp -p, rsync -t) and a
    class file edited in the same process are read again, not taken from a cache: the
    scenario sees the new interface."""
    import os
    import shutil
    fmu = tmp_path / "ctrl.fmu"
    shutil.copy2(own_example / "PDController.fmu", fmu)
    d = _toml(own_example / "mares_pd.toml")
    d["controllers"]["pd"]["fmu"] = str(fmu)
    from_dict(d)
    st = fmu.stat()
    shutil.copyfile(fmu_dir / "mares" / "controller_fbl.fmu", fmu)
    os.utime(fmu, ns=(st.st_atime_ns, st.st_mtime_ns))
    with pytest.raises(ScenarioError, match="ctrl.fmu has no parameter 'kp'; its parameters: "
                                            "Kp, Kd"):
        from_dict(d)
    law = tmp_path / "law.py"
    law.write_text((own_example / "pd_law.py").read_text())
    d["controllers"]["pd"] = {"python": f"{law}:PDLaw", "parameters": {"kq": 1.0},
                              "signals": d["controllers"]["pd"]["signals"]}
    with pytest.raises(ScenarioError, match="PDLaw has no parameter 'kq'"):
        from_dict(d)
    law.write_text(law.read_text().replace('"kd": 80.0}', '"kd": 80.0, "kq": 0.0}'))
    os.utime(law, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert from_dict(d).instance("controller").parameters == {"kq": 1.0}


def test_l1_check_refuses_a_users_plant_with_a_message(fmu_dir):
    d = _toml(EXAMPLES / "mares_l1_thesis.toml")
    del d["uncertainty"]
    d["units"] = {"plant": {"fmu": str(fmu_dir / "mares" / "plant.fmu")}}
    sc = from_dict(d, name="l1_user_plant")
    from analysis.l1_check import scenario_models
    with pytest.raises(ValueError, match=r"has a plant of the user's \(\[units.plant\]\); "
                                         "l1-check needs our plant"):
        scenario_models(sc)


def test_a_campaign_samples_the_users_own_parameters(own_example):
    """A factor may set a user unit's parameter (controllers.<name>.parameters.<variable>):
    each sample's controller gets its drawn gain, checked like any scenario value."""
    from orchestrator.batch import plan
    from orchestrator.batch.factors import BatchError
    (own_example / "gains.toml").write_text(
        'name = "gains"\nbase = "mares_pd.toml"\nduration = 11.0\nsamples = 3\nseed = 5\n'
        '[factors]\n"controllers.pd.parameters.kp" = {uniform = [40.0, 80.0]}\n')
    p = plan.load(own_example / "gains.toml")
    kp = [s.scenario.instance("controller").parameters["kp"] for s in p.tasks]
    assert kp == [s.factors["controllers.pd.parameters.kp"] for s in p.tasks]
    assert len(set(kp)) == 3 and all(40.0 <= k <= 80.0 for k in kp)
    (own_example / "gains.toml").write_text(
        'name = "gains"\nbase = "mares_pd.toml"\nduration = 11.0\n'
        '[factors]\n"controllers.pd.parameters.kq" = {uniform = [40.0, 80.0]}\n')
    with pytest.raises(BatchError, match="PDController.fmu has no parameter 'kq'"):
        plan.load(own_example / "gains.toml")
    (own_example / "gains.toml").write_text(
        'name = "gains"\nbase = "mares_pd.toml"\nduration = 11.0\n'
        '[factors]\n"controllers.pd.fmu" = {choice = ["a.fmu"]}\n')
    with pytest.raises(BatchError, match="or a value of a user's unit"):
        plan.load(own_example / "gains.toml")
