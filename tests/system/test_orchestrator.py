"""The orchestrator end to end: both backends agree, multi-rate and coupling semantics,
the run folder (formats, metadata), a failed run, an interrupted run, no overwrite without
--force. FMU runs go through the CLI in a subprocess, as a user's would."""

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.io import loadmat

from orchestrator import scenario as scn
from orchestrator.runner import run

ROOT = Path(__file__).resolve().parents[2]

CLOSED_LOOP = {
    # the most demanding loop of each preset: uncertainty, disturbance, current
    "mares": """
preset = "mares"
duration = 1.0
seed = 3
[controller]
type = "smc"
[uncertainty]
delta_rho = 0.1
delta_M = 0.25
[plant]
eta0 = [0.2, -0.1, 0.3, 0.05, -0.05, 0.1]
current = [0.1, 0.05, 0.0]
[disturbance]
mode = "filtered"
[outputs]
interval = 0.001
""",
    "jason_puma": """
preset = "jason_puma"
duration = 1.0
seed = 4
[controller]
type = "l1"
[uncertainty]
delta_rho = 0.1
delta_M = 1.0
[plant]
eta0 = [0.2, -0.1, 0.3, 0.05, -0.05, 0.1, 0.1, -0.3, -0.9]
current = [0.1, 0.0, 0.0]
[disturbance]
mode = "filtered"
[outputs]
interval = 0.001
""",
}


def cli(*args, timeout=300, **kw):
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT, **kw)


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("preset", ["mares", "jason_puma"])
def test_fmu_and_direct_backends_agree(preset, fmu_dir, tmp_path):
    """Same components, same order, same arithmetic: the FMUs (through fmpy) and the
    in-process components agree to 1e-9 on every recorded value at every step (measured:
    identical). 1e-9 allows for the FMUs' generic-CPU numba code against host-CPU code."""
    p = _write(tmp_path, CLOSED_LOOP[preset])
    r = cli("run", p, "--backend", "fmu", "--fmu-dir", fmu_dir, "--out", tmp_path / "fmu",
            "--quiet", "--no-figures")
    assert r.returncode == 0, r.stderr
    direct = run(scn.load(p), out=tmp_path / "direct", backend="direct", progress=False,
                 figures=False, keep_data=True)
    assert direct.status == "completed"
    fmu = loadmat(tmp_path / "fmu" / "results.mat")
    cols = [str(np.ravel(c)[0]) for c in fmu["columns"].ravel()]
    assert cols == direct.columns
    n = direct.data.shape[0]
    assert n == 1001
    worst = 0.0
    for name, sl in direct.signals.items():
        worst = max(worst, float(np.abs(fmu[name] - direct.data[:, sl]).max()))
    print(f"\n[{preset}: fmu vs direct backend, 1000 steps] max |diff| = {worst:.1e}")
    assert worst <= 1e-9
    # and the loop did something: the vehicle moved and the command is not trivial
    assert np.abs(direct.data[:, direct.signals["tau"]]).max() > 1.0


def _direct(text, tmp_path=None, **over):
    sc = scn.from_dict({**_toml(text), **over})
    return run(sc, backend="direct", progress=False, figures=False, keep_data=True)


def _toml(text):
    import tomllib
    return tomllib.loads(text)


def test_multi_rate_controller_equals_sampled_controller():
    """A controller stepping every 5 ms (rate 5) and one stepping every 1 ms that samples
    every 5 ms (Ts = 5 ms) are the same sampled-data system: identical trajectories."""
    base = _toml(CLOSED_LOOP["mares"])
    a = dict(base, controller={**base["controller"], "rate": 5})
    b = dict(base, controller={**base["controller"], "Ts": 0.005})
    ra = run(scn.from_dict(a), backend="direct", progress=False, figures=False,
             keep_data=True)
    rb = run(scn.from_dict(b), backend="direct", progress=False, figures=False,
             keep_data=True)
    sl = ra.signals["eta"]
    np.testing.assert_array_equal(ra.data[:, sl], rb.data[:, sl])
    assert ra.metrics["command"]["peak"] == rb.metrics["command"]["peak"]


def test_jacobi_differs_from_gauss_seidel_by_the_one_step_delay():
    """Jacobi feeds the plant the command of the previous step: a 1 ms delay in loops of
    about 1 rad/s bandwidth changes the state by O(h) relative: distinct, within 1e-3."""
    base = _toml(CLOSED_LOOP["jason_puma"])
    gs = run(scn.from_dict(base), backend="direct", progress=False, figures=False,
             keep_data=True)
    ja = run(scn.from_dict({**base, "algorithm": "jacobi"}), backend="direct",
             progress=False, figures=False, keep_data=True)
    sl = gs.signals["eta"]
    d = np.abs(gs.data[:, sl] - ja.data[:, sl]).max()
    print(f"\n[jacobi vs gauss-seidel, jason L1, 1 s] max |d eta| = {d:.2e}")
    assert 0 < d < 1e-3


def test_run_folder_contents(tmp_path):
    p = _write(tmp_path, CLOSED_LOOP["jason_puma"].replace("interval = 0.001",
                                                           "interval = 0.01"))
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run", str(p), "--backend",
                        "direct", "--out", str(out)], capture_output=True, text=True,
                       cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "completed" in r.stdout and "real-time factor" in r.stdout
    assert "\r[" not in r.stderr                    # no progress bar when not a terminal
    files = {f.name for f in out.iterdir()}
    assert {"results.csv", "results.mat", "metrics.json", "run.json", "path.png",
            "errors.png", "commands.png", "l1_estimates.png"} <= files
    assert not [f for f in files if f.endswith(".tmp")]
    for png in ("path.png", "errors.png", "commands.png", "l1_estimates.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    csv = np.genfromtxt(out / "results.csv", delimiter=",", names=True)
    header = (out / "results.csv").read_text().splitlines()[0].split(",")
    assert header[0] == "time" and "eta[9]" in header and "sigma_hat[1]" in header
    mat = loadmat(out / "results.mat")
    assert len(csv) == 101 and mat["time"].shape == (101, 1)
    np.testing.assert_allclose(csv["time"], np.arange(101) * 0.01, rtol=0, atol=1e-15)
    # csv carries 12 significant digits of the full-precision mat data
    np.testing.assert_allclose(np.column_stack([csv[f"eta{i}"] for i in range(1, 10)]),
                               mat["eta"], rtol=1e-11, atol=1e-300)
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "completed" and meta["steps_completed"] == 1000
    assert meta["scenario"]["uncertainty"] == {"delta_rho": 0.1, "delta_M": 1.0}
    assert meta["scenario"]["plant"]["mass_scale_true"] == 2.0
    assert meta["seeds"] == {"disturbance": 4}
    assert meta["real_time_factor"] > 0 and meta["versions"]["numpy"]
    assert "git_revision" in meta and meta["backend"] == "direct"
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["error"]["whole_run"]["grouped"]) == {"position", "attitude", "joints"}
    assert len(metrics["command"]["effort"]) == 9 and metrics["l1"]["x_tilde_inf"] > 0
    # the design's lambda = L ||G||_L1 (analysis.l1_check.scenario_lambda, 50 samples, passed
    # in by the CLI)
    assert metrics["l1"]["lambda"] > 0 and metrics["l1"]["L_samples"] == 50
    # an existing folder is kept unless --force
    r = cli("run", p, "--backend", "direct", "--out", out, "--no-figures")
    assert r.returncode == 2 and "holds a uvms-cosim run (status completed)" in r.stderr
    assert "Traceback" not in r.stderr
    assert json.loads((out / "run.json").read_text())["started"] == meta["started"]
    r = cli("run", p, "--backend", "direct", "--out", out, "--no-figures", "--force",
            "--duration", "0.5")
    assert r.returncode == 0, r.stderr
    assert json.loads((out / "run.json").read_text())["steps_completed"] == 500
    assert not (out / "path.png").exists()          # the old folder was replaced


FAILING = """
# a pitch moment far beyond the thrusters' 2000 N m turns the vehicle to 90 deg pitch
# (from the zero pose, as these tests were measured: t = 0.393 s)
preset = "jason_puma"
duration = 5.0
plant.eta0 = [0, 0, 0, 0, 0, 0, 0, 0, 0]
[controller]
type = "fbl"
[disturbance]
mode = "constant"
mean = 20000.0
gain = [0, 0, 0, 0, 1, 0, 0, 0, 0]
[outputs]
interval = 0.1
"""


def test_failed_run_keeps_what_it_computed(fmu_dir, tmp_path):
    p = _write(tmp_path, FAILING)
    out = tmp_path / "run"
    r = cli("run", p, "--fmu-dir", fmu_dir, "--out", out, "--quiet")
    assert r.returncode == 1, r.stderr
    assert "failed" in r.stdout and "plant at t = 0.393 s" in r.stdout
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "failed"
    err = meta["error"]
    assert err["instance"] == "plant" and err["time"] == pytest.approx(0.393)
    assert err["status"] == "discard" and "Euler-angle singularity" in err["message"]
    assert "uvms 0.1.0 from" not in err["message"]     # only the non-ok messages
    csv = np.genfromtxt(out / "results.csv", delimiter=",", names=True)
    # the output grid (0.1 s) up to the failure, plus the last state computed
    np.testing.assert_allclose(csv["time"], [0, 0.1, 0.2, 0.3, 0.393], atol=1e-12)
    assert abs(csv["eta5"][-1]) > 1.5                   # pitch near 90 deg
    assert json.loads((out / "metrics.json").read_text())["simulated_time"] == \
        pytest.approx(0.393)
    assert (out / "errors.png").exists()


@pytest.mark.parametrize("sig,backend", [(signal.SIGINT, "direct"),
                                         (signal.SIGTERM, "fmu")])
def test_interrupted_run_keeps_what_it_computed(sig, backend, fmu_dir, tmp_path):
    # 6000 s: still stepping 2 s after it started (MARES runs at ~300x real time)
    p = _write(tmp_path, CLOSED_LOOP["mares"].replace("duration = 1.0", "duration = 6000.0")
               .replace("interval = 0.001", "interval = 0.01"))
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "run", str(p),
                             "--backend", backend, "--fmu-dir", str(fmu_dir), "--out",
                             str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT)
    deadline = time.time() + 120
    while time.time() < deadline:        # wait until it is stepping
        try:
            if json.loads((out / "run.json").read_text())["status"] == "running":
                break
        except (OSError, ValueError):
            pass
        time.sleep(0.1)
    time.sleep(2.0)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "interrupted"
    assert f"interrupted by {signal.Signals(sig).name}" in meta["message"]
    n = meta["steps_completed"]
    assert 0 < n < 6_000_000
    csv = np.genfromtxt(out / "results.csv", delimiter=",", names=True)
    assert csv["time"][-1] == pytest.approx(n * 1e-3, abs=1e-12)
    assert len(csv) == n // 10 + 1 + (1 if n % 10 else 0)
    assert json.loads((out / "metrics.json").read_text())["simulated_time"] == \
        pytest.approx(n * 1e-3)
    assert "interrupted" in stdout


def test_progress_bar_reports_time_rtf_and_eta(capsys):
    from orchestrator.runner import Progress
    p = Progress(1000, 1e-3, enabled=True)
    p.next = 0.0
    p.update(500)
    p.close()
    err = capsys.readouterr().err
    assert "t =     0.50 / 1.00 s" in err and "RTF" in err and "ETA" in err


_REUSE = r"""
import json, sys
import numpy as np
from orchestrator import scenario as scn, wiring
from orchestrator.runner import run
from orchestrator.units import make_units
fmu_dir, backend = sys.argv[1], sys.argv[2]
base = {"preset": "mares", "duration": 0.3, "controller": {"type": "smc"},
        "outputs": {"interval": 0.001}, "disturbance": {"mode": "filtered"}}
a = scn.from_dict({**base, "seed": 1, "uncertainty": {"delta_rho": 0.1}})
b = scn.from_dict({**base, "seed": 2, "uncertainty": {"delta_M": 0.5},
                   "controller": {"type": "smc", "Kp": 1.0}})
units = make_units(a, wiring.wire(a), backend, fmu_dir)
kw = dict(backend=backend, fmu_dir=fmu_dir, progress=False, figures=False, keep_data=True)
ra1 = run(a, units=units, **kw)
rb = run(b, units=units, **kw)
ra2 = run(a, units=units, **kw)
rb_fresh = run(b, **kw)
out = {"a": float(np.abs(ra1.data - ra2.data).max()),
       "b": float(np.abs(rb.data - rb_fresh.data).max()),
       "ab": float(np.abs(ra1.data - rb.data).max())}
for u in units.values():
    u.close()
print(json.dumps(out))
"""


@pytest.mark.parametrize("backend", ["fmu", "direct"])
def test_units_are_reset_and_reused_between_runs(backend, fmu_dir):
    """A campaign worker keeps its instances: after fmi2Reset (or a fresh component) a run
    with other parameters, then the first run again, give exactly the results of fresh
    instances (every parameter not set by a scenario is back at its default)."""
    r = subprocess.run([sys.executable, "-c", _REUSE, str(fmu_dir), backend],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout.strip().splitlines()[-1])
    assert d["a"] == 0.0 and d["b"] == 0.0
    assert d["ab"] > 1e-3                  # the two cases really differ


def test_an_internal_error_still_writes_the_folder(tmp_path, monkeypatch):
    """A failure of the host itself (here: the recorder raising when the master's compiled
    loop hands it the rows of base step 250, standing for a bug or a full disk) ends the
    run as failed with the reason, and the folder keeps what was recorded before."""
    from orchestrator import results

    original = results.Recorder.rows_written

    def flaky(self, k):
        if k and self.chunk_m[self.fill + k - 1] >= 250:
            raise OSError("No space left on device (simulated)")
        original(self, k)

    monkeypatch.setattr(results.Recorder, "rows_written", flaky)
    sc = scn.from_dict({"preset": "mares", "duration": 1.0, "controller": {"type": "fbl"},
                        "outputs": {"interval": 0.01}})
    r = run(sc, out=tmp_path / "run", backend="direct", progress=False, figures=False)
    assert r.status == "failed" and re.search(r"internal error at t = [0-9.]+ s: OSError",
                                              r.message), r.message
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    assert meta["status"] == "failed" and "Traceback" in meta["traceback"]
    csv = np.genfromtxt(tmp_path / "run" / "results.csv", delimiter=",", names=True)
    # the rows handed over before the failing ones, on the output grid, then the last
    # row recorded (off the grid: where the failed run ended)
    assert 0.0 < csv["time"][-1] < 0.25
    np.testing.assert_allclose(np.diff(csv["time"][:-1]), 0.01, atol=1e-12)


def test_a_run_past_its_timeout_stops_failed_and_keeps_what_it_computed(tmp_path):
    """runner.run(timeout=...) (what a campaign's per-sample timeout uses): a 6000 s MARES
    scenario (20 s of wall time or more in-process) with a 0.5 s timeout stops after the base
    step where the deadline passed, as failed with the timeout message, and the folder
    holds the steps computed until then. A run that finishes within its timeout is
    completed (the 0.5 s run of the same scenario, 30 s timeout)."""
    sc = scn.from_dict({"preset": "mares", "duration": 6000.0, "controller": {"type": "fbl"},
                        "outputs": {"interval": 0.01}})
    r = run(sc, out=tmp_path / "run", backend="direct", progress=False, figures=False,
            timeout=0.5)
    assert r.status == "failed", r.message
    assert r.message.startswith("timeout: stopped after 0.5 s of wall time at t = ")
    assert r.message.endswith(" s of 6000 s")
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    assert meta["status"] == "failed" and 0 < meta["steps_completed"] < meta["steps_planned"]
    csv = np.genfromtxt(tmp_path / "run" / "results.csv", delimiter=",", names=True)
    assert csv["time"][-1] == pytest.approx(meta["steps_completed"] * 1e-3)
    short = run(sc.with_overrides(duration=0.5), backend="direct", progress=False,
                figures=False, timeout=30.0)
    assert short.status == "completed" and short.message is None


_BAD_INIT = r"""
import json, sys
from orchestrator import scenario as scn, wiring
from orchestrator.units import StepError, make_units
sc = scn.from_dict({"preset": "mares", "duration": 0.1, "controller": {"type": "fbl"}})
units = make_units(sc, wiring.wire(sc), "fmu", sys.argv[1], names=("plant",))
try:
    units["plant"].initialize(0.0, {"h_max": -1.0}, {})
    out = {"raised": False}
except StepError as exc:
    out = {"raised": True, "message": str(exc), "dead": units["plant"].instance.dead}
units["plant"].close()
print(json.dumps(out))
"""


def test_a_parameter_the_fmu_rejects_fails_at_initialisation(fmu_dir):
    """pythonfmu ignores the slave's status when it leaves initialisation mode; the host
    (orchestrator.fmi.Instance.initialize) turns the slave's logged error into the failure
    of that call, naming the instance and the parameter, and the instance is then only
    freed."""
    r = subprocess.run([sys.executable, "-c", _BAD_INIT, str(fmu_dir)], capture_output=True,
                       text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout.strip().splitlines()[-1])
    assert d["raised"] and d["dead"]
    assert "plant at t = 0 s: fmi2ExitInitializationMode returned error" in d["message"]
    assert "h_max" in d["message"]


_LOOPS = r"""
import json, sys, tomllib
import numpy as np
from orchestrator import scenario as scn, wiring
from orchestrator.master import Master
from orchestrator.results import Recorder
from orchestrator.units import StepError, make_units
fmu_dir, failing = sys.argv[1], sys.argv[2]
helix = tomllib.loads(open("scenarios/examples/jason_l1_helix.toml").read())
helix.update(duration=0.5, outputs={"interval": 0.001})
slow = {**helix, "controller": {**helix["controller"], "rate": 10, "Ts": 0.01},
        "reference": {"rate": 5}}
fail = {**tomllib.loads(failing), "outputs": {"interval": 0.001}, "duration": 0.5}
cases = {"gauss-seidel": helix, "jacobi": {**helix, "algorithm": "jacobi"},
         "multi-rate": slow, "multi-rate jacobi": {**slow, "algorithm": "jacobi"},
         "failing": fail, "interrupted": {**helix, "duration": 5.0}}   # outlasts 3 polls
out = {}
for case, data in cases.items():
    sc = scn.from_dict(data)
    links = wiring.wire(sc)
    runs = {}
    # interrupted: the compiled loop stops after its third poll, the Python one runs to there
    for loop in (("compiled", "python") if case == "interrupted" else ("python", "compiled")):
        units = make_units(sc, links, "fmu", fmu_dir)
        m = Master(sc, units, links, loop=loop)
        m.initialize()
        rec = Recorder(m, None)
        rec(0)
        polls, stop, until = [], None, None
        if case == "interrupted" and loop == "compiled":
            stop = lambda: polls.append(1) or len(polls) >= 3
        elif case == "interrupted":
            until = runs["compiled"]["steps"]
        error = None
        try:
            m.run(rec, should_stop=stop, until=until)
        except StepError as exc:
            error = [str(exc), exc.status, exc.time, exc.instance]
        runs[loop] = {"compiled": m.compiled, "steps": m.step_done, "error": error,
                      "data": rec.data()}
        m.close()
    py, cc = runs["python"], runs["compiled"]
    out[case] = {"loops": [py["compiled"], cc["compiled"]], "steps": [py["steps"], cc["steps"]],
                 "errors": [py["error"], cc["error"]], "rows": len(cc["data"]),
                 "equal": bool(np.array_equal(py["data"], cc["data"]))}
print(json.dumps(out))
"""


def test_compiled_and_python_master_loops_agree_through_fmus(fmu_dir):
    """The fmu backend under the compiled master loop and under the Python one, recording
    every step of jason_l1_helix: identical rows (np.array_equal) under Gauss-Seidel,
    Jacobi and multi-rate (controller rate 10, reference rate 5); the failing scenario
    stops both with the same StepError (message, status, time) after the same steps; an
    interrupted compiled run stops at the end of a base step with every step recorded."""
    r = subprocess.run([sys.executable, "-c", _LOOPS, str(fmu_dir), FAILING],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    for case, d in res.items():
        assert d["loops"] == [False, True], case
        assert d["equal"] and d["steps"][0] == d["steps"][1], (case, d)
        assert d["errors"][0] == d["errors"][1], case
        assert d["rows"] == d["steps"][1] + 1, case
    assert res["gauss-seidel"]["steps"][0] == 500 and res["multi-rate"]["steps"][0] == 500
    message, status, t, instance = res["failing"]["errors"][0]
    assert message.startswith("plant at t = 0.393 s: fmi2DoStep returned discard")
    assert (status, instance, res["failing"]["steps"][0]) == ("discard", "plant", 393)
    assert 0 < res["interrupted"]["steps"][1] < 5000
