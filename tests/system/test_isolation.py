"""Foreign FMUs that misbehave (issue 25): a controller written in plain C
(tests/foreign/iso_controller.c, built with cc at test time) that hangs or segfaults in
fmi2DoStep, run in its own process (``isolate = true``: orchestrator.isolation) or in the
host's. Our plant, reference and disturbance run on the direct backend (their compiled
steps), so the master runs its compiled loop and calls the foreign FMU's functions (or the
isolation proxy's) by address: the path every FMU of a user takes."""

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from orchestrator import batch, runner, scenario

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "foreign"))
import build_iso  # noqa: E402

#: the misbehaviours of iso_controller.c (its parameter ``misbehave``)
HANG, SEGFAULT, HANG_IN_TERMINATE = 1, 2, 4


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    d = tmp_path_factory.mktemp("foreign")
    build_iso.build(d)
    return d


def write(folder: Path, name: str, *, isolate: bool, misbehave: int = 0, t_bad: float = 1.0,
          busy: float = 0.0, duration: float = 2.0, algorithm: str = "gauss-seidel") -> Path:
    path = folder / f"{name}.toml"
    path.write_text(f'''name = "{name}"
preset = "mares"
duration = {duration}
step = 0.001
algorithm = "{algorithm}"

[controller]
type = "mine"

[controllers.mine]
fmu = "iso_controller.fmu"
isolate = {str(isolate).lower()}
parameters = {{kp = 60.0, kd = 80.0, misbehave = {misbehave}, t_bad = {t_bad}, busy = {busy}}}

[reference]
vehicle_path = "helix"

[disturbance]
mode = "off"

[outputs]
figures = false
''')
    return path


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT, **kw)


def rows(path: Path) -> np.ndarray:
    with open(path, newline="") as fh:
        data = list(csv.reader(fh))[1:]
    return np.array(data, dtype=float).reshape(len(data), -1)


def good_rows(folder: Path, tmp_path: Path) -> np.ndarray:
    """The well-behaved controller's results.csv, in-process (the reference run)."""
    sc = scenario.load(write(folder, "good", isolate=False))
    res = runner.run(sc, out=tmp_path / "good", backend="direct", progress=False,
                     log=lambda m: None)
    assert res.status == "completed", res.message
    return rows(tmp_path / "good" / "results.csv")


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_an_isolated_fmu_gives_the_in_process_run_bit_for_bit(foreign, algorithm):
    """The same FMU in the host's process and in its own: identical rows (tolerance 0: the
    same binary does the same float arithmetic on the same inputs; the values cross the
    shared page as raw doubles)."""
    out = {}
    for isolate in (False, True):
        sc = scenario.load(write(foreign, f"same_{isolate}", isolate=isolate,
                                 algorithm=algorithm))
        res = runner.run(sc, backend="direct", keep_data=True, progress=False,
                         log=lambda m: None)
        assert res.status == "completed", res.message
        out[isolate] = res
    assert out[True].steps == out[False].steps == 2000
    np.testing.assert_array_equal(out[True].data, out[False].data)
    assert np.abs(out[True].signal("tau")).max() > 0        # the controller acted
    assert sc.resolved["controller"]["isolate"] is True


def test_a_crash_in_an_isolated_fmu_fails_the_run_naming_it_and_keeps_every_row(
        foreign, tmp_path):
    """A segfault in the isolated controller's fmi2DoStep at t = 1 s: the run fails (exit
    1) naming the instance, the time and the signal; every row up to t = 1 s is kept, equal
    to the well-behaved run's."""
    good = good_rows(foreign, tmp_path)
    path = write(foreign, "crash_isolated", isolate=True, misbehave=SEGFAULT)
    r = cli("run", path, "--backend", "direct", "--out", tmp_path / "run", "--quiet")
    print(r.stdout, r.stderr)
    assert r.returncode == 1, r.stderr
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["status"] == "failed"
    assert run["message"] == ("controller at t = 1 s: the FMU's process died (signal 11 "
                              "SIGSEGV, core dumped) in fmi2DoStep") or \
        run["message"] == ("controller at t = 1 s: the FMU's process died (signal 11 "
                           "SIGSEGV) in fmi2DoStep")
    assert run["error"]["instance"] == "controller" and run["error"]["time"] == 1.0
    kept = rows(tmp_path / "run" / "results.csv")
    assert kept[-1, 0] == 1.0 and len(kept) == 101          # t = 0, 0.01, ..., 1.0
    np.testing.assert_array_equal(kept, good[:len(kept)])
    assert "SIGSEGV" in r.stdout + r.stderr


def test_a_hang_in_an_isolated_fmu_ends_at_the_timeout(foreign, tmp_path):
    """fmi2DoStep never returns from t = 0.5 s: `run --timeout 3` ends the run within the
    timeout + 1 s (run.json's wall time, set-up included), failed with a timeout message,
    the rows up to the hang kept."""
    path = write(foreign, "hang_timeout", isolate=True, misbehave=HANG, t_bad=0.5)
    t0 = time.monotonic()
    r = cli("run", path, "--backend", "direct", "--out", tmp_path / "run", "--quiet",
            "--timeout", 3, timeout=120)
    wall = time.monotonic() - t0
    print(r.stdout, r.stderr, f"[whole command {wall:.2f} s]")
    assert r.returncode == 1
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["status"] == "failed"
    assert run["message"].startswith("timeout: stopped after 3 s of wall time at t = 0.5 s")
    assert "fmi2DoStep was still running at the run's timeout" in run["message"]
    assert run["wall_time"] < 3 + 1.0
    assert rows(tmp_path / "run" / "results.csv")[-1, 0] == 0.5


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_stops_a_run_stuck_in_an_isolated_fmu_within_a_second(foreign, tmp_path,
                                                                       sig):
    """SIGTERM (or SIGHUP) while the isolated controller hangs in fmi2DoStep: the run is
    interrupted (exit 130) within about 1 s of the signal (the call is given 0.5 s, then
    its process is killed), and run.json says interrupted by that signal, not running.
    SIGHUP is signal 1: it was taken for the proxy's timeout code, then formatted with no
    timeout (an internal error, run.json left running)."""
    path = write(foreign, f"hang_{sig.name}", isolate=True, misbehave=HANG, t_bad=0.2)
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "run", str(path),
                             "--backend", "direct", "--out", str(out), "--quiet"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        partial = out / "results.partial.csv"
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:     # stepping: the row at t0 on disk
            if partial.is_file() and partial.read_text().count("\n") >= 2:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the run never stepped")
        time.sleep(1.5)       # t = 0.2 s is reached in well under 0.1 s: stuck since
        assert proc.poll() is None
        t0 = time.monotonic()
        proc.send_signal(sig)
        stopped = None          # run.json no longer "running": the run has stopped
        while proc.poll() is None and time.monotonic() - t0 < 30:
            try:
                if json.loads((out / "run.json").read_text())["status"] != "running":
                    stopped = stopped or time.monotonic() - t0
            except ValueError:   # being replaced (an atomic rename: never half read)
                pass
            time.sleep(0.01)
        stdout, stderr = proc.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
    print(stdout, stderr, f"[stopped {stopped} s, exited {took:.2f} s after {sig.name}]")
    assert proc.returncode == 130
    # the 0.5 s the call is given, the kill, the first files; then results.mat is
    # written before the process exits (signals never cut a file short)
    assert stopped is not None and stopped < 1.0
    run = json.loads((out / "run.json").read_text())
    assert run["status"] == "interrupted"
    assert run["message"].startswith(f"interrupted by {sig.name} at t = 0.2 s")
    assert f"0.5 s after {sig.name}; the FMU's process was killed" in run["message"]
    assert rows(out / "results.csv")[-1, 0] == 0.2


def test_a_campaign_with_a_timeout_records_the_hung_isolated_sample_as_timed_out(
        foreign, tmp_path):
    """A campaign (timeout = 4 s per sample) whose factor makes one sample's isolated FMU
    hang: that sample is recorded failed with the timeout message, the other completes,
    and the campaign ends (before the fix it was hung with 0 samples recorded)."""
    write(foreign, "base", isolate=True, t_bad=0.3, duration=1.0)
    spec = foreign / "campaign.toml"
    spec.write_text('''name = "hang"
base = "base.toml"
samples = 1
timeout = 4.0

[scenario]
settling_time = 0.2

[factors]
"controllers.mine.parameters.misbehave" = {grid = [0, 1]}
''')
    plan = batch.load_campaign(spec)
    t0 = time.monotonic()
    r = batch.run_batch(plan, out=tmp_path / "c", workers=1, backend="direct",
                        progress=False, log=print)
    print(f"[campaign {time.monotonic() - t0:.1f} s]")
    with open(tmp_path / "c" / "runs.csv", newline="") as fh:
        got = {row["sample_id"]: row for row in csv.DictReader(fh)}
    assert len(got) == 2
    status = sorted((row["status"], row["message"]) for row in got.values())
    assert status[0][0] == "completed"
    assert status[1][0] == "failed"
    assert status[1][1].startswith("timeout: stopped after 4 s of wall time at t = 0.3 s")
    assert r["recorded"] == 2


def test_an_in_process_segfault_prints_where_and_keeps_the_rows_before_it(foreign,
                                                                           tmp_path):
    """The same crash in the host's process (isolate = false) kills the run: exit by
    SIGSEGV, faulthandler's trace on stderr (it names the Python frame of the master), and
    the rows streamed before it on disk: the first step's at once, then at least every
    0.5 s of wall time (the controller spends 1.5 ms per step, so the crash at t = 1 s
    comes after more than 1.5 s of wall time: at least two timed flushes)."""
    good = good_rows(foreign, tmp_path)
    path = write(foreign, "crash_in_process", isolate=False, misbehave=SEGFAULT,
                 busy=0.0015)
    out = tmp_path / "run"
    r = cli("run", path, "--backend", "direct", "--out", out, "--quiet", timeout=120)
    print(r.stderr[-2000:])
    assert r.returncode == -signal.SIGSEGV
    assert "Fatal Python error: Segmentation fault" in r.stderr
    assert "orchestrator/master.py" in r.stderr              # where: the master's loop
    assert json.loads((out / "run.json").read_text())["status"] == "running"   # killed
    kept = rows(out / "results.partial.csv")
    print(f"[rows on disk: {len(kept)}, up to t = {kept[-1, 0]} s]")
    assert kept[0, 0] == 0.0 and kept[-1, 0] >= 0.1 and kept[-1, 0] <= 1.0
    np.testing.assert_array_equal(kept, good[:len(kept)])


@pytest.mark.parametrize("table, says", [
    ({"fmu": "iso_controller.fmu", "isolate": "yes"},
     "controllers.mine.isolate = 'yes': true or false is required"),
    ({"python": "pd_law.py:PDLaw", "isolate": True},
     "only an FMU can run in its own process"),
])
def test_a_bad_isolate_key_is_refused_naming_it(foreign, tmp_path, table, says):
    """isolate takes true or false, and only for an FMU: otherwise bad input (exit 2), the
    key named, what is allowed said."""
    import shutil
    shutil.copy(ROOT / "examples" / "own_controller" / "pd_law.py", foreign / "pd_law.py")
    data = {"preset": "mares", "duration": 1.0, "controller": {"type": "mine"},
            "controllers": {"mine": table}}
    with pytest.raises(scenario.ScenarioError, match=says.replace("(", r"\(")):
        scenario.from_dict(data, base_dir=foreign)
    value = '"yes"' if table["isolate"] == "yes" else "true"
    src = 'fmu = "iso_controller.fmu"' if "fmu" in table else 'python = "pd_law.py:PDLaw"'
    path = foreign / "bad.toml"
    path.write_text(f'preset = "mares"\nduration = 1.0\n[controller]\ntype = "mine"\n'
                    f'[controllers.mine]\n{src}\nisolate = {value}\n')
    r = cli("check", path)
    assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_the_python_loop_drives_an_isolated_unit_as_the_compiled_loop_does(foreign):
    """Without the compiled loop (a Python class in the system, or loop="python") the
    isolated unit's bound calls (writer/reader/stepper over the proxy) give the same rows
    (tolerance 0: the same floats in the same order)."""
    from orchestrator.master import Master
    from orchestrator.results import Recorder
    from orchestrator.units import make_units
    from orchestrator.wiring import wire
    sc = scenario.load(write(foreign, "loops", isolate=True, duration=0.5))
    links = wire(sc)
    data = {}
    for loop in ("python", "compiled"):
        units = make_units(sc, links, "direct")
        try:
            master = Master(sc, units, links, loop=loop)
            master.initialize()
            rec = Recorder(master)
            rec(0)
            assert master.run(rec) == 500
            data[loop] = rec.data()
        finally:
            for u in units.values():
                u.close()
    assert master.compiled
    np.testing.assert_array_equal(data["python"], data["compiled"])


def test_a_killed_host_leaves_no_fmu_process_behind(foreign, tmp_path):
    """SIGKILL of the host while its isolated FMU hangs in a call: the FMU's process ends
    too (its watch thread sees it re-parented within 0.2 s), so nothing stays behind."""
    path = write(foreign, "orphan", isolate=True, misbehave=HANG, t_bad=0.1)
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "orchestrator.cli", "run", str(path),
                             "--backend", "direct", "--out", str(out), "--quiet"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 90
        while not (out / "results.partial.csv").is_file():
            assert time.monotonic() < deadline, "the run never stepped"
            time.sleep(0.05)
        time.sleep(1.0)                         # stuck in fmi2DoStep since t = 0.1 s
        children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
        servers = [int(c) for c in children
                   if b"iso_server" in Path(f"/proc/{c}/cmdline").read_bytes()]
        assert len(servers) == 1
    finally:
        proc.kill()
        proc.wait()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 5:
        try:
            state = Path(f"/proc/{servers[0]}/stat").read_text().split()[2]
        except OSError:                         # gone and collected
            break
        if state == "Z":                        # ended, not yet collected by init
            break
        time.sleep(0.05)
    print(f"[FMU process gone {time.monotonic() - t0:.2f} s after the host]")
    assert time.monotonic() - t0 < 1.0


@pytest.mark.parametrize("isolate", [False, True])
def test_an_error_status_reads_the_same_isolated_or_not(foreign, isolate):
    """fmi2Error from fmi2DoStep at t = 1 s (misbehave = 3), with the FMU's logged
    message: the same failure, the same message, in either process."""
    sc = scenario.load(write(foreign, f"error_{isolate}", isolate=isolate, misbehave=3))
    res = runner.run(sc, backend="direct", progress=False, log=lambda m: None)
    assert res.status == "failed" and res.steps == 1000
    assert res.message == ("controller at t = 1 s: fmi2DoStep returned error: "
                           "iso_controller: the error asked for by misbehave = 3")


def test_an_isolated_unit_reads_fresh_outputs_after_a_reset(foreign):
    """The server prefetches a unit's outputs after each step; a reset and a new
    initialisation must not leave them to the next read: with a reference of 1 the step's
    tau is 60 (kp 60), after fmi2Reset and initialisation at rest it is 0, isolated as
    in-process (before: the isolated read returned the old step's 60s)."""
    from orchestrator.fmi import Instance
    from orchestrator.isolation import IsolatedInstance
    got = {}
    for cls in (Instance, IsolatedInstance):
        inst = cls(str(foreign / "iso_controller.fmu"), f"fresh_{cls.__name__}")
        try:
            tau = inst.port("tau")
            inst.initialize(0.0, {"eta_d": np.ones(6)})
            inst.get_port(tau)                      # the outputs a step prefetches
            inst.do_step(0.0, 1e-3)
            stepped = inst.get_port(tau).copy()
            inst.reset()
            inst.initialize(0.0)
            got[cls.__name__] = (stepped, inst.get_port(tau).copy())
        finally:
            inst.close()
    np.testing.assert_array_equal(got["IsolatedInstance"], got["Instance"])
    np.testing.assert_array_equal(got["Instance"][0], np.full(6, 60.0))
    np.testing.assert_array_equal(got["Instance"][1], np.zeros(6))


def test_closing_an_isolated_unit_stuck_in_fmi2terminate_ends_within_the_quit_wait(
        foreign):
    """close() outside any guard (a campaign's worker) of a unit whose fmi2Terminate never
    returns: its calls are given QUIT_WAIT seconds, then the server is killed and
    collected (before: close waited forever)."""
    from orchestrator.isolation import QUIT_WAIT, IsolatedInstance
    inst = IsolatedInstance(str(foreign / "iso_controller.fmu"), "stuck_close")
    inst.initialize(0.0, {"misbehave": HANG_IN_TERMINATE})
    inst.do_step(0.0, 1e-3)
    proc = inst.process
    t0 = time.monotonic()
    inst.close()
    took = time.monotonic() - t0
    print(f"[closed in {took:.2f} s]")
    assert QUIT_WAIT - 0.1 < took < QUIT_WAIT + 1.0
    assert proc.returncode == -signal.SIGKILL           # killed and collected: no zombie


def test_an_isolated_unit_that_is_closed_quits_at_once(foreign):
    """A healthy unit's close: fmi2Terminate, fmi2FreeInstance, then the server quits
    (exit 0) well within the QUIT_WAIT it is given."""
    from orchestrator.isolation import IsolatedInstance
    inst = IsolatedInstance(str(foreign / "iso_controller.fmu"), "quits")
    inst.initialize(0.0)
    proc = inst.process
    t0 = time.monotonic()
    inst.close()
    assert time.monotonic() - t0 < 0.5 and proc.returncode == 0


def test_a_unit_whose_setup_fails_after_instantiation_frees_its_instance(foreign,
                                                                         monkeypatch):
    """FMUUnit instantiates, then binds its ports: a signal the FMU does not have fails
    that second step; the instance is closed, not leaked (isolated: its process ended and
    collected)."""
    from orchestrator import isolation
    from orchestrator.units import FMUUnit
    started, real = [], isolation.IsolatedInstance.__init__

    def spy(self, *args, **kw):
        started.append(self)
        real(self, *args, **kw)
    monkeypatch.setattr(isolation.IsolatedInstance, "__init__", spy)
    with pytest.raises(KeyError):
        FMUUnit("leaky", foreign / "iso_controller.fmu", ["eta"], ["no_such_signal"],
                isolate=True)
    (inst,) = started
    assert inst.process is None and inst.dead        # closed: its server quit
