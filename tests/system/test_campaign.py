"""Robustness campaigns on Dask (orchestrator.batch): validation before anything runs,
the smoke campaign on 2 local worker processes, resume, failed and timed-out samples, and a
worker SIGKILLed mid-campaign. The FMUs are loaded only in the worker processes; this
process hosts the client and the local cluster's scheduler."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from orchestrator import batch
from orchestrator.batch import BatchError

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "campaigns" / "smoke.toml"
BASE = ROOT / "scenarios" / "examples" / "mares_fbl_helix.toml"


def _rows(out):
    with open(Path(out) / "runs.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _base(**over):
    d = {"base": str(BASE), "duration": 0.5, "scenario": {"settling_time": 0.2},
         "samples": 2, "seed": 3,
         "factors": {"uncertainty": {"delta_rho": {"uniform": [0.0, 0.2]}}}}
    d.update(over)
    return d


BAD = [
    ({"sample": 3}, "unknown campaign key sample; allowed keys"),
    ({"samples": 0}, "campaign key samples = 0: must be >= 1"),
    ({"seed": -1}, "campaign key seed = -1: must be >= 0"),
    ({"timeout": 0}, "campaign key timeout = 0: must be > 0"),
    ({"base": "nope.toml"}, "campaign key base = 'nope.toml': cannot read"),
    ({"factors": {"uncertainty": {"delta_rho": 0.1}}},
     "campaign key factors.uncertainty.delta_rho = 0.1: a factor is a table"),
    ({"factors": {"uncertainty.delta_rho": {"uniform": [0.3, 0.1]}}},
     "campaign key factors.uncertainty.delta_rho.uniform = [0.3, 0.1]: low must be <= high"),
    ({"factors": {"plant": {"drag_scale": {"uniform": [1, 2], "grid": [1, 2]}}}},
     "campaign key factors.plant.drag_scale = "),
    ({"factors": {"plant": {"drag_scale": {"normal": [1.0, -0.1]}}}},
     "factors.plant.drag_scale.normal = [1.0, -0.1]: std must be >= 0"),
    ({"factors": {"plant": {"current": {"uniform": [[0, 0], [0.1, 0.1, 0]]}}}},
     "factors.plant.current.uniform = [[0, 0], [0.1, 0.1, 0]]: both bounds must have the "
     "same length"),
    ({"factors": {"controller": {"type": {"grid": []}}}},
     "campaign key factors.controller.type.grid = []: a non-empty list"),
    ({"factors": {"duration": {"grid": [1, 2]}}}, "campaign key factors.duration: 'duration'"),
    ({"factors": {"outputs": {"interval": {"grid": [0.01]}}}},
     "campaign key factors.outputs.interval: 'outputs' is not a scenario key that a factor"),
    # every expanded sample must be a valid scenario: the first failing sample is named
    ({"factors": {"uncertainty": {"delta_M": {"normal": [0.0, 2.0]}}}},
     "sample 0000-00 (uncertainty.delta_M = -1.71244518676151"),
    ({"factors": {"plant": {"drag_sclae": {"grid": [1.0]}}}},
     "unknown scenario key plant.drag_sclae"),
    ({"factors": {"controller": {"type": {"grid": ["fbl", "mpc"]}}}},
     "sample 0000-01 (controller.type = mpc) is not a valid scenario: scenario key "
     "controller.type = 'mpc': allowed values are 'fbl', 'smc', 'l1', 'pid'"),
    ({"scenario": {}}, "scenario key settling_time = 10 s >= duration = 0.5 s"),
]


@pytest.mark.parametrize("over,message", BAD, ids=[m[:40] for _, m in BAD])
def test_invalid_campaigns_name_the_key(over, message):
    with pytest.raises(BatchError) as exc:
        batch.campaign_from_dict(_base(**over), name="bad")
    assert message in str(exc.value)
    assert isinstance(exc.value, ValueError)          # the CLI's exit code 2


def test_file_errors_and_reproducible_plan(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("samples = [")
    with pytest.raises(BatchError, match="not valid TOML"):
        batch.load_campaign(p)
    with pytest.raises(BatchError, match="cannot read campaign file"):
        batch.load_campaign(tmp_path / "missing.toml")
    a = batch.load_campaign(SMOKE)
    assert len(a.tasks) == 12 and a.grid_points == 6
    assert len({s.id for s in a.tasks}) == 12
    assert [s.hash for s in a.tasks] == [s.hash for s in batch.load_campaign(SMOKE).tasks]
    # common random numbers: every grid point of a draw sees the same sampled values
    d0 = [s for s in a.tasks if s.draw == 0]
    assert len({s.factors["uncertainty.delta_rho"] for s in d0}) == 1
    assert {s.controller for s in d0} == {"fbl", "smc", "l1"}
    # a factor added or more samples: the existing draws stay the same
    more = batch.campaign_from_dict(_base(samples=3, factors={
        "uncertainty": {"delta_rho": {"uniform": [0.0, 0.2]}},
        "plant": {"current": {"uniform": [[0, 0, 0], [0.2, 0.1, 0]]}}}))
    base = batch.campaign_from_dict(_base())
    assert [s.factors["uncertainty.delta_rho"] for s in more.tasks[:2]] == \
        [s.factors["uncertainty.delta_rho"] for s in base.tasks]
    assert len(more.tasks[0].factors["plant.current"]) == 3


def test_smoke_campaign_completes_then_resumes(fmu_dir, tmp_path):
    """campaigns/smoke.toml on 2 worker processes: every sample recorded once with its
    metrics; rerunning runs nothing; a campaign whose rows are partly lost runs only the
    missing ones; a changed campaign is refused instead of mixed."""
    out = tmp_path / "smoke"
    c = batch.load_campaign(SMOKE)
    lines = []

    def log(msg):
        lines.append(msg)
        print(msg)

    t0 = time.perf_counter()
    r = batch.run_batch(c, out=out, workers=2, fmu_dir=fmu_dir, progress=False, log=log)
    print(f"[smoke: {len(c.tasks)} samples on 2 workers in {time.perf_counter() - t0:.1f} s]")
    assert r["status"] == "completed" and r["ran"] == 12 and r["completed"] == 12
    rows = _rows(out)
    assert sorted(x["sample_id"] for x in rows) == sorted(s.id for s in c.tasks)
    assert all(x["status"] == "completed" for x in rows)
    assert all(float(x["rms_position"]) > 0 and float(x["peak_tau"]) > 0 for x in rows)
    assert all(x["x_tilde_inf"] != "" for x in rows if x["controller"] == "l1")
    assert len({x["worker"] for x in rows}) == 2             # both workers took tasks
    # the same uncertainty draw, nominal vs 25 % mass error: the runs differ
    by = {x["sample_id"]: x for x in rows}
    assert by["0000-00"]["rms_position"] != by["0000-01"]["rms_position"]
    meta = json.loads((out / "campaign.json").read_text())
    assert meta["status"] == "completed" and meta["counts"]["recorded"] == 12
    assert meta["sessions"][-1]["versions"]["distributed"]
    summary = list(csv.DictReader(open(out / "summary.csv")))
    groups = {(s["controller"], s["condition"]) for s in summary}
    assert len(groups) == 6 and all(s["samples"] == "2" for s in summary)
    assert {"rms_position", "peak_tau", "saturated"} <= {s["metric"] for s in summary}
    assert "rms_joints" not in {s["metric"] for s in summary}       # MARES has no arm
    for m in ("rms_position", "peak_tau", "x_tilde_inf"):
        assert (out / f"box_{m}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    worst = list(csv.DictReader(open(out / "worst.csv")))
    assert worst[0]["metric"] == "rms_position" and worst[0]["rank"] == "1"
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 12
    assert any("worst rms_position" in x for x in lines)

    # resume: nothing to run, nothing written twice
    before = (out / "runs.csv").read_bytes()
    r2 = batch.run_batch(batch.load_campaign(SMOKE), out=out, fmu_dir=fmu_dir, progress=False,
                          log=log)
    assert r2["ran"] == 0 and r2["recorded"] == 12 and r2["status"] == "completed"
    assert (out / "runs.csv").read_bytes() == before
    assert any("nothing to run" in x for x in lines)
    assert len(json.loads((out / "campaign.json").read_text())["sessions"]) == 2

    # a session killed after 10 rows, the last one half written: only the rest runs
    text = before.decode().splitlines(keepends=True)
    (out / "runs.csv").write_text("".join(text[:11]) + text[11][:30])
    r3 = batch.run_batch(batch.load_campaign(SMOKE), out=out, fmu_dir=fmu_dir, progress=False,
                          log=log)
    assert r3["ran"] == 2 and r3["recorded"] == 12
    rows = _rows(out)
    assert sorted(x["sample_id"] for x in rows) == sorted(s.id for s in c.tasks)
    assert any("incomplete last line" in x for x in lines)
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 12

    # another definition of the samples: refused, not mixed
    changed = tmp_path / "changed.toml"
    changed.write_text(SMOKE.read_text().replace("uniform = [0.0, 0.15]",
                                                 "uniform = [0.0, 0.3]")
                       .replace('"../scenarios/', f'"{ROOT}/scenarios/'))
    with pytest.raises(BatchError, match="run with another definition"):
        batch.run_batch(batch.load_campaign(changed), out=out, fmu_dir=fmu_dir, progress=False,
                         log=log)
    with pytest.raises(BatchError, match="backend"):
        batch.run_batch(c, out=out, fmu_dir=fmu_dir, backend="direct", progress=False,
                         log=log)
    assert (out / "runs.csv").read_text().count("\n") == 13
    # a folder uvms-cosim did not write (this test's own files): refused, even with force
    from orchestrator.folders import FolderError
    for force in (False, True):
        with pytest.raises(FolderError, match="not empty and was not written by uvms-cosim"):
            batch.run_batch(c, out=tmp_path, fmu_dir=fmu_dir, progress=False, log=log,
                             force=force)
    assert (tmp_path / "changed.toml").is_file()


FAILING = """
# Jason + PUMA, FBL: a constant pitch moment of 20 kN m (10x the thrusters) turns the
# vehicle to 90 deg pitch at t = 0.393 s (the plant refuses the step; test_orchestrator's
# failed run); a 1 us base step (the smallest allowed; the controller samples at it) makes
# 1000x the steps: slower than real time (about 8 us a step: 0.393 s would take 3 s),
# stopped by the timeout first (1 s: about 0.12 s simulated; the 1 ms samples take a few
# ms, their units made at the worker's set-up)
duration = 0.5
samples = 2
timeout = 1.0
[scenario]
preset = "jason_puma"
settling_time = 0.1
plant.eta0 = [0, 0, 0, 0, 0, 0, 0, 0, 0]    # the zero pose, as measured (0.393 s)
controller.type = "fbl"
disturbance.mode = "constant"
disturbance.gain = [0, 0, 0, 0, 1, 0, 0, 0, 0]
outputs.interval = 0.1
[factors]
disturbance.mean = {grid = [0.0, 20000.0]}
step = {grid = [0.001, 1e-6]}
"""


def test_failed_and_timed_out_samples_are_recorded(fmu_dir, tmp_path):
    """A sample the plant refuses and samples over the timeout are recorded as failed with
    their message; the others complete, on the same workers' reused units, bit for bit
    like their first run."""
    p = tmp_path / "failing.toml"
    p.write_text(FAILING)
    c = batch.load_campaign(p)
    assert len(c.tasks) == 8
    r = batch.run_batch(c, out=tmp_path / "out", workers=2, fmu_dir=fmu_dir,
                         progress=False, log=print)
    assert r["status"] == "completed" and r["recorded"] == 8
    assert r["completed"] == 2 and r["failed"] == 6
    rows = {x["sample_id"]: x for x in _rows(tmp_path / "out")}
    assert len(rows) == 8
    for d in ("0000", "0001"):
        ok, refused = rows[f"{d}-00"], rows[f"{d}-02"]
        assert ok["status"] == "completed" and ok["message"] == ""
        assert refused["status"] == "failed"
        assert "plant at t = 0.393 s" in refused["message"]
        assert "Euler-angle singularity" in refused["message"]
        assert float(refused["sim_time"]) == pytest.approx(0.393)
        for g in ("01", "03"):
            slow = rows[f"{d}-{g}"]
            assert slow["status"] == "failed"
            assert slow["message"].startswith("timeout: stopped after 1 s of wall time")
            assert 0 < float(slow["sim_time"]) < 0.393
    # identical samples, possibly on a worker whose units had failed or timed out before
    metrics = [k for k in batch.METRICS if k not in ("rtf", "wall_time")]
    assert [rows["0000-00"][k] for k in metrics] == [rows["0001-00"][k] for k in metrics]
    worst = list(csv.DictReader(open(tmp_path / "out" / "worst.csv")))
    assert sum(1 for w in worst if w["metric"] == "failed") == 6


_KILL = r"""
import json, sys
from orchestrator.batch import load_campaign, run_batch
if __name__ == "__main__":
    c = load_campaign(sys.argv[1])
    r = run_batch(c, out=sys.argv[2], workers=2, fmu_dir=sys.argv[3], progress=False)
    print(json.dumps({k: r[k] for k in ("status", "ran", "recorded", "completed",
                                        "failed")}))
"""


def test_worker_killed_mid_campaign(fmu_dir, tmp_path):
    """SIGKILL a worker process while it runs a sample: its nanny restarts it, the sample
    is retried elsewhere, and every sample is recorded exactly once, completed."""
    spec = tmp_path / "kill.toml"
    # 200 s a sample: about 0.7 s of wall time (MARES runs at ~300x real time), so the
    # worker that has just recorded a sample is still running the next one 0.3 s later
    spec.write_text(f'base = "{BASE}"\nduration = 200.0\nsamples = 8\nseed = 5\n'
                    "[scenario]\nsettling_time = 0.5\n[factors]\n"
                    "uncertainty.delta_rho = {uniform = [0.0, 0.2]}\n")
    out = tmp_path / "out"
    script = tmp_path / "kill.py"
    script.write_text(_KILL)
    proc = subprocess.Popen([sys.executable, str(script), str(spec), str(out), str(fmu_dir)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT)
    killed = None
    deadline = time.time() + 120
    try:
        while time.time() < deadline and killed is None and proc.poll() is None:
            time.sleep(0.05)
            rows = _rows(out) if (out / "runs.csv").is_file() else []
            if not rows:
                continue
            # the worker that just finished a sample is now running the next one
            pid = int(rows[0]["worker"].rsplit("pid ", 1)[1].rstrip(")"))
            time.sleep(0.3)
            ours = {c.pid for c in psutil.Process(proc.pid).children(recursive=True)}
            assert pid in ours                       # a worker of the campaign we started
            os.kill(pid, signal.SIGKILL)
            killed = (pid, len(rows))
        stdout, stderr = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert killed is not None, "the campaign ended before a worker could be killed"
    assert proc.returncode == 0, stderr
    result = json.loads(stdout.strip().splitlines()[-1])
    rows = _rows(out)
    ids = [x["sample_id"] for x in rows]
    pids = [x["worker"].rsplit("pid ", 1)[1].rstrip(")") for x in rows]
    print(f"\n[killed worker pid {killed[0]} after {killed[1]} rows; rows by pid: "
          + ", ".join(f"{p}: {pids.count(p)}" for p in dict.fromkeys(pids)) + "]")
    assert sorted(ids) == sorted(f"{d:04d}-00" for d in range(8))      # each exactly once
    assert all(x["status"] == "completed" for x in rows), [x["message"] for x in rows]
    assert result == {"status": "completed", "ran": 8, "recorded": 8, "completed": 8,
                      "failed": 0}
    assert "corrupted" not in stderr                 # workers end without the exit abort


_WARM = r"""
import json, sys, time
from pathlib import Path
from orchestrator import runner
from orchestrator.batch import load_campaign, worker
from orchestrator.batch.execute import _structures
spec, fmu_dir, scratch = sys.argv[1:4]
c = load_campaign(spec)
plugin = worker.BatchPlugin("warm", fmu_dir=fmu_dir, warm=_structures(c.tasks, "fmu"),
                            backend="fmu")
plugin.setup(type("W", (), {"local_directory": scratch})())
state = plugin.state
made = {k: {n: (u, u.instance) for n, u in units.items()} for k, units in state.units.items()}
out = {"structures": len(made),
       "kinds": sorted(kind for k in made for n, kind, *_ in k[2] if n == "controller"),
       "samples": []}
for s in c.tasks:
    task = {"scenario": s.scenario, "backend": "fmu", "timeout": None, "fmus": {},
            "out": None}
    row = worker._run_sample(task, state, "here", time.perf_counter())
    fresh = runner.run(s.scenario, backend="fmu", fmu_dir=Path(fmu_dir), progress=False,
                       figures=False, log=lambda m: None)
    same = lambda m: {k: v for k, v in m.items() if k != "wall_per_sim_s"}
    out["samples"].append({"status": row["status"], "message": row["message"],
                           "same": same(row["metrics"]) == same(fresh.metrics)})
out["reused"] = all(state.units[k][n] is u and u.instance is i
                    for k, units in made.items() for n, (u, i) in units.items())
out["same_set"] = sorted(map(repr, state.units)) == sorted(map(repr, made))
plugin.teardown(None)
print(json.dumps(out))
"""


def test_worker_makes_units_at_setup_and_reuses_them(fmu_dir, tmp_path):
    """A batch worker makes the units of every structure of the batch at its set-up (one
    set per controller here), then every sample resets and reuses those instances (no new
    one), with the metrics of a run on fresh instances, bit for bit."""
    spec = tmp_path / "warm.toml"
    spec.write_text(f'base = "{BASE}"\nduration = 0.3\nsamples = 2\nseed = 4\n'
                    "[scenario]\nsettling_time = 0.1\n[factors]\n"
                    'controller.type = {grid = ["fbl", "l1"]}\n'
                    "uncertainty.delta_M = {uniform = [0.0, 0.5]}\n")
    r = subprocess.run([sys.executable, "-c", _WARM, str(spec), str(fmu_dir), str(tmp_path)],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout.strip().splitlines()[-1])
    assert d["structures"] == 2 and d["kinds"] == ["controller_fbl", "controller_l1"]
    assert [x["status"] for x in d["samples"]] == ["completed"] * 4, d["samples"]
    assert all(x["same"] for x in d["samples"])
    assert d["reused"] and d["same_set"]


def test_a_batch_checks_each_fmu_once(fmu_dir, tmp_path, monkeypatch):
    """fmu_set builds and checks every FMU of the plan; nothing checks them again before
    the samples run (the workers compare each sample's FMUs with the recorded digests)."""
    from orchestrator import fmu_file
    from orchestrator.batch import fmus as batch_fmus
    from orchestrator.batch import load_campaign, run_batch, session
    checked = []
    real = fmu_file.check_fmu

    def check_fmu(path, *a, **kw):
        checked.append(Path(path).name)
        return real(path, *a, **kw)
    monkeypatch.setattr(fmu_file, "check_fmu", check_fmu)
    monkeypatch.setattr(session, "execute", lambda *a, **kw: "completed")
    plan = load_campaign(ROOT / "campaigns" / "smoke.toml")
    run_batch(plan, out=tmp_path / "c", workers=1, fmu_dir=fmu_dir, backend="fmu",
              progress=False, log=lambda msg: None)
    assert len(checked) == len(batch_fmus.needed(plan)), checked
