"""Nothing of a user's is destroyed or lost (issue "Reliability"): folder ownership and
--force, one writer per folder, signals during the final write, a full or read-only disk,
killed runs, corrupt campaign records. Runs are short MARES FBL runs on the direct backend
unless the FMUs themselves matter; CLI runs go through a subprocess as a user's would.

The full-disk and read-only cases mount a small tmpfs (CI runs as root); without the
permission to mount they are skipped with that reason, and the fault-injection tests
below them cover the same code paths."""

import csv
import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.io import loadmat

from orchestrator import batch
from orchestrator.batch import store
from orchestrator import folders, preflight
from orchestrator import scenario as scn
from orchestrator.results import OutputError, Stream
from orchestrator.runner import run

ROOT = Path(__file__).resolve().parents[2]
MARES = ROOT / "scenarios" / "examples" / "mares_fbl_helix.toml"
SMOKE = ROOT / "campaigns" / "smoke.toml"


#: a run that outlasts every check made while it runs (each of these tests stops it):
#: 100 minutes simulated, 20 s of wall time or more even at MARES's ~300x real time (the
#: disk check before it starts asks for 1.2 GB of room)
LONG = "6000"

def cli(*args, timeout=300, **kw):
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT, **kw)


def start(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "orchestrator.cli", *map(str, args)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, **kw)


def wait_for(cond, timeout=60.0, what="condition"):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def running(out: Path) -> bool:
    try:
        return json.loads((out / "run.json").read_text()).get("columns") is not None
    except (OSError, ValueError):
        return False


def check_consistent(out: Path) -> dict:
    """Every file run.json lists exists and is whole; no temporary file is left."""
    meta = json.loads((out / "run.json").read_text())
    for f in meta["files"]:
        assert (out / f).is_file(), f
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]
    if "results.csv" in meta["files"]:
        text = (out / "results.csv").read_text()
        assert text.endswith("\n")
        rows = np.loadtxt(out / "results.csv", delimiter=",", skiprows=1, ndmin=2)
        assert rows.shape[1] == len(meta["columns"])
        if "results.mat" in meta["files"]:
            mat = loadmat(out / "results.mat")
            # the CSV carries 12 significant digits of the same rows
            np.testing.assert_allclose(rows[:, 0], mat["time"][:, 0], rtol=1e-11, atol=0)
    for f in ("metrics.json",):
        if f in meta["files"]:
            json.loads((out / f).read_text())
    return meta


# ---- 1. --force deletes only our own folders -------------------------------------------
def test_force_never_touches_a_folder_uvms_cosim_did_not_write(tmp_path):
    victim = tmp_path / "victim"
    (victim / "sub").mkdir(parents=True)
    (victim / "thesis.tex").write_text("years of work")
    (victim / "sub" / "data.csv").write_text("1,2,3")
    (victim / "results.csv").write_text("a user's own results.csv")   # our name, their file
    r = cli("run", MARES, "--backend", "direct", "--duration", "0.01", "--out", victim,
            "--force", "--quiet")
    assert r.returncode == 2, r.stderr
    assert "not written by uvms-cosim" in r.stderr and str(victim) in r.stderr
    assert "Traceback" not in r.stderr
    assert (victim / "thesis.tex").read_text() == "years of work"
    assert (victim / "results.csv").read_text() == "a user's own results.csv"
    assert sorted(p.name for p in victim.iterdir()) == ["results.csv", "sub", "thesis.tex"]
    # the root folder, the home folder: refused before anything is touched
    for path in ("/", Path.home()):
        with pytest.raises(folders.FolderError, match="not written by uvms-cosim"):
            folders.claim(path, "run", force=True)


def test_force_replaces_our_run_and_keeps_what_the_user_put_there(tmp_path):
    out = tmp_path / "run"
    r = cli("run", MARES, "--backend", "direct", "--duration", "0.05", "--out", out,
            "--quiet")
    assert r.returncode == 0, r.stderr
    first = json.loads((out / "run.json").read_text())
    (out / "my_notes.txt").write_text("keep me")
    r = cli("run", MARES, "--backend", "direct", "--duration", "0.05", "--out", out,
            "--quiet")
    assert r.returncode == 2 and "holds a uvms-cosim run (status completed)" in r.stderr
    r = cli("run", MARES, "--backend", "direct", "--duration", "0.02", "--out", out,
            "--quiet", "--force", "--no-figures")
    assert r.returncode == 0, r.stderr
    meta = check_consistent(out)
    assert meta["steps_completed"] == 20 and meta["started"] >= first["started"]
    assert (out / "my_notes.txt").read_text() == "keep me"
    assert not (out / "path.png").exists()          # the old run's figures went with it
    # a folder of another kind is not a run folder
    with pytest.raises(folders.FolderError, match="is a uvms-cosim run folder, not a "
                                                  "campaign folder"):
        folders.claim(out, "campaign", force=True)


def test_a_dangling_symlink_or_a_file_as_out_is_refused(tmp_path):
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "nowhere")
    r = cli("run", MARES, "--backend", "direct", "--duration", "0.01", "--out", link)
    assert r.returncode == 2 and "symbolic link" in r.stderr and "Traceback" not in r.stderr
    f = tmp_path / "file"
    f.write_text("x")
    r = cli("run", MARES, "--backend", "direct", "--duration", "0.01", "--out", f)
    assert r.returncode == 2 and "is not a folder" in r.stderr and f.read_text() == "x"


@pytest.mark.parametrize("name", ["", ".", "..", "../../x", "/abs", "a/b", "x" * 300,
                                  "a\x00b"])
def test_names_must_be_plain_file_names(name):
    """The one name check (orchestrator.inputs.check_name) the scenario, grid and campaign
    readers use: a name can never escape results/ (test_bad_input_cli runs the CLI)."""
    with pytest.raises(ValueError, match="plain file name"):
        scn.check_name("scenario key name", name)


def test_grid_and_campaign_folders_are_claimed(tmp_path):
    (tmp_path / "precious.txt").write_text("x")
    g = batch.load_grid(ROOT / "scenarios" / "demo_grid.toml")
    with pytest.raises(folders.FolderError, match="not written by uvms-cosim"):
        batch.run_batch(g, out=tmp_path, force=True, log=lambda m: None)
    assert (tmp_path / "precious.txt").read_text() == "x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["precious.txt"]


# ---- 5. one writer per folder ------------------------------------------------------------
def test_a_second_writer_of_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "run"
    first = start("run", MARES, "--backend", "direct", "--duration", LONG, "--out", out,
                  "--quiet", "--no-figures")
    try:
        wait_for(lambda: running(out), what="the first run to start")
        for extra in ([], ["--force"]):
            r = cli("run", MARES, "--backend", "direct", "--duration", "0.01", "--out", out,
                    "--quiet", *extra)
            assert r.returncode == 2, r.stderr
            assert f"being written by process {first.pid}" in r.stderr
        assert folders.inspect(out).live
    finally:
        first.send_signal(signal.SIGINT)
        first.communicate(timeout=120)
    assert first.returncode == 130
    meta = check_consistent(out)
    assert meta["status"] == "interrupted" and meta["pid"] == first.pid
    assert not folders.inspect(out).live


# ---- 2. signals at any time ---------------------------------------------------------------
SIGNAL_SCRIPT = """
import os, signal, sys, time
import orchestrator.results as r
from orchestrator.cli import main
n = {"flush": 0}
flush, write_mat = r.Recorder.flush, r.Recorder.write_mat
def flush_then_interrupt(self):
    n["flush"] += 1
    if n["flush"] == 3:                       # the first signal: during the run
        os.kill(os.getpid(), signal.SIGINT)
    return flush(self)
def write_mat_under_fire(self, *a, **k):      # more signals: during the final write
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        os.kill(os.getpid(), sig)
        time.sleep(0.01)
    return write_mat(self, *a, **k)
r.Recorder.flush = flush_then_interrupt
r.Recorder.write_mat = write_mat_under_fire
sys.exit(main(sys.argv[1:]))
"""


def test_signals_during_the_final_write_do_not_cut_it_short(tmp_path):
    script = tmp_path / "fire.py"
    script.write_text(SIGNAL_SCRIPT)
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, script, "run", MARES, "--backend", "direct",
                        "--duration", "30", "--out", out, "--quiet"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 130, r.stderr
    assert f"while the run folder {out} is written; finishing it first" in r.stderr and "Traceback" not in r.stderr
    meta = check_consistent(out)
    assert meta["status"] == "interrupted" and "SIGINT" in meta["message"]
    assert set(meta["files"]) >= {"results.csv", "results.mat", "metrics.json",
                                  "run.json", "path.png", "errors.png", "commands.png"}
    assert 0 < meta["steps_completed"] < meta["steps_planned"]


def test_a_storm_of_signals_from_outside_leaves_a_consistent_folder(tmp_path):
    """SIGINT and SIGTERM every 20 ms from another process, from the start of stepping
    until the run has exited: every file is complete or absent, run.json interrupted."""
    out = tmp_path / "run"
    p = start("run", MARES, "--backend", "direct", "--duration", LONG, "--out", out,
              "--quiet")
    wait_for(lambda: running(out), what="the run to start")
    sent = 0
    while p.poll() is None and sent < 1500:
        p.send_signal((signal.SIGINT, signal.SIGTERM)[sent % 2])
        sent += 1
        time.sleep(0.02)
    p.communicate(timeout=60)
    # 130: the run's own exit code; -2 / -15: a signal that came after the folder was
    # written, while the summary was printed, ends the process the default way (a shell
    # reports 130 / 143). Either way the folder is what matters:
    assert p.returncode in (130, -signal.SIGINT, -signal.SIGTERM) and sent > 1
    meta = check_consistent(out)
    assert meta["status"] == "interrupted"
    assert "results.csv" in meta["files"] and "results.mat" in meta["files"]


# ---- 4. a killed run is recognisable and keeps its data ----------------------------------
def test_a_killed_run_keeps_its_streamed_results_and_is_recognised(tmp_path):
    out = tmp_path / "run"
    p = start("run", MARES, "--backend", "direct", "--duration", LONG, "--out", out,
              "--quiet")
    wait_for(lambda: running(out), what="the run to start")
    partial = out / "results.partial.csv"
    # streamed within FLUSH_WALL = 0.5 s of wall time (plus one chunk): wait for rows
    wait_for(lambda: partial.is_file() and partial.read_text().count("\n") > 100,
             timeout=30, what="streamed rows")
    p.kill()
    p.communicate(timeout=30)
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "running" and meta["pid"] == p.pid
    assert meta["host"] == folders.host()
    state = folders.inspect(out)
    assert state.status == "killed" and not state.live
    assert "no longer running" in state.describe()
    rows = np.loadtxt(partial, delimiter=",", skiprows=1, ndmin=2)
    assert rows.shape[1] == len(meta["columns"]) and rows.shape[0] > 100
    np.testing.assert_allclose(np.diff(rows[:, 0]), 0.01, rtol=0, atol=1e-9)
    raw = np.fromfile(out / "results.partial.f64").reshape(-1, len(meta["columns"]))
    assert len(raw) >= len(rows) - 1024 // 10 and len(raw) > 0
    np.testing.assert_allclose(raw[:len(rows) - 1, 0], rows[:len(raw), 0][:len(rows) - 1],
                               rtol=0, atol=1e-9)
    # readers: a plain rerun says what is there; --force replaces it
    r = cli("run", MARES, "--backend", "direct", "--duration", "0.01", "--out", out)
    assert r.returncode == 2 and "no longer running" in r.stderr
    r = cli("run", MARES, "--backend", "direct", "--duration", "0.01", "--out", out,
            "--force", "--quiet", "--no-figures")
    assert r.returncode == 0 and not partial.exists()
    assert check_consistent(out)["status"] == "completed"


def test_stale_extraction_folders_of_dead_processes_are_removed(tmp_path, fmu_dir):
    from orchestrator import fmi
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()
    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        host = fmi.host_name()
        names = (f"uvms-fmu-{host}-{dead}-abc", f"uvms-fmu-{host}-{sleeper.pid}-def",
                 f"uvms-fmu-otherhost-{dead}-ghi", "unrelated")
        for name in names:
            (tmp_path / name / "resources").mkdir(parents=True)
        removed = fmi.remove_stale_extractions(str(tmp_path))
        assert removed == [str(tmp_path / names[0])]
        assert all((tmp_path / n).is_dir() for n in names[1:])  # alive, other host, not ours
    finally:
        sleeper.kill()
        sleeper.wait()
    # a killed fmu-backend run leaves its extraction; the next run cleans it up
    env = {**os.environ, "TMPDIR": str(tmp_path / "t")}
    (tmp_path / "t").mkdir()
    out = tmp_path / "run"
    p = start("run", MARES, "--duration", LONG, "--out", out, "--fmu-dir", fmu_dir,
              "--quiet", env=env)
    wait_for(lambda: running(out), what="the FMU run to start")
    left = list((tmp_path / "t").glob(f"uvms-fmu-*-{p.pid}-*"))
    assert left
    p.kill()
    p.communicate(timeout=30)
    assert all(d.is_dir() for d in left)
    r = cli("run", MARES, "--duration", "0.01", "--out", tmp_path / "run2", "--fmu-dir",
            fmu_dir, "--quiet", "--no-figures", env=env)
    assert r.returncode == 0, r.stderr
    assert not any(d.exists() for d in left)
    assert not list((tmp_path / "t").glob("uvms-fmu-*"))      # its own, removed at exit


def test_a_run_that_would_not_fit_the_disk_is_refused_before_it_starts(tmp_path):
    from orchestrator import runner
    sc = scn.load(MARES).with_overrides(duration=600.0)
    rows, cols, need = preflight.output_size(sc)
    assert rows == 60002 and cols == 56     # time + tau, tau_unsat, eta, zeta, eta_dot, energy, eta_d, eta_d_dot, eta_d_ddot, d
    # 36 bytes a value (raw 8 + CSV <= 20 + MAT 8) and 1 MB of head room
    assert need == rows * cols * 36 + (1 << 20)
    # recorded sizes are an upper bound of what a run writes (short run, every file)
    out = tmp_path / "small"
    short = scn.load(MARES).with_overrides(duration=2.0)
    run(short, out=out, backend="direct", progress=False)
    written = sum(p.stat().st_size for p in out.iterdir()
                  if p.name.startswith("results"))
    assert written < preflight.output_size(short)[2] - (1 << 20)


# ---- 3. a full or read-only disk ----------------------------------------------------------
@pytest.fixture
def tmpfs(tmp_path):
    """A small tmpfs (16 MB) mounted under tmp_path; unmounted after the test."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()

    def mount(*opts):
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join(("size=16m",) + opts),
                            "tmpfs", str(mnt)], capture_output=True, text=True)
        if r.returncode:
            pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip()}): needs root")
        return mnt
    yield mount
    subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def fill(folder: Path, leave: int) -> Path:
    """Fill the file system of ``folder`` up to ``leave`` bytes free."""
    f = folder / "filler.bin"
    with open(f, "wb") as fh:
        while True:
            free = os.statvfs(folder).f_bavail * os.statvfs(folder).f_frsize
            if free <= leave:
                break
            try:
                fh.write(b"\0" * min(1 << 20, free - leave))
                fh.flush()
            except OSError:
                break
    return f


def test_a_read_only_out_is_a_one_line_failure(tmpfs):
    mnt = tmpfs("ro")
    r = cli("run", MARES, "--backend", "direct", "--duration", "0.01", "--out", mnt / "x")
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Read-only file system" in lines[0] and str(mnt) in lines[0]


def test_a_run_that_fills_the_disk_fails_with_the_path_and_keeps_its_rows(tmpfs, tmp_path):
    mnt = tmpfs()
    script = tmp_path / "fill.py"
    # the disk fills while the run streams: after its 2nd chunk only 64 kB are left, which
    # takes run.json and metrics.json but not the next chunk (~1.5 MB at interval 0.001)
    script.write_text(f"""
import sys
from pathlib import Path
import orchestrator.results as r
from orchestrator.cli import main
sys.path.insert(0, {str(Path(__file__).parent)!r})
from test_data_safety import fill
n = [0]
append = r.Stream.append
def append_then_fill(self, rows):
    append(self, rows)
    n[0] += 1
    if n[0] == 2:
        fill(Path({str(mnt)!r}), 64 * 1024)
r.Stream.append = append_then_fill
sys.exit(main(sys.argv[1:]))
""")
    sc = tmp_path / "s.toml"
    sc.write_text(MARES.read_text().replace("interval = 0.01", "interval = 0.001"))
    out = mnt / "run"
    r = subprocess.run([sys.executable, script, "run", sc, "--backend", "direct",
                        "--duration", "4", "--out", out, "--quiet"],
                       capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 1, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "No space left on device" in lines[0]
    assert str(out) in lines[0] and "Traceback" not in r.stderr
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "failed" and "No space left on device" in meta["message"]
    assert json.loads((out / "metrics.json").read_text())["simulated_time"] > 2.0
    # the rows computed before the disk filled are kept, as whole lines
    kept = [f for f in ("results.csv", "results.partial.csv") if (out / f).is_file()]
    assert kept, list(out.iterdir())
    text = (out / kept[0]).read_text()
    assert text.endswith("\n") and text.count("\n") >= 2 * 1024 + 1
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")]


def test_a_full_disk_fails_a_campaign_which_resumes_once_space_frees(tmpfs, monkeypatch):
    mnt = tmpfs()
    out = mnt / "c"
    c = batch.load_campaign(SMOKE)
    add = store.Appender.add
    n = [0]

    def add_then_fill(self, row, metrics):
        add(self, row, metrics)
        n[0] += 1
        if n[0] == 3:
            fill(mnt, 0)
    monkeypatch.setattr(store.Appender, "add", add_then_fill)
    lines = []
    res = batch.run_batch(c, out=out, workers=1, backend="direct", progress=False,
                           log=lines.append)
    assert res["status"] == "failed" and "No space left on device" in res["write_error"]
    assert str(out) in res["write_error"]
    assert res["recorded"] == 3
    (mnt / "filler.bin").unlink()
    monkeypatch.setattr(store.Appender, "add", add)
    meta = json.loads((out / "campaign.json").read_text())
    assert meta["status"] in ("failed", "running")    # "failed" where it could be written
    res = batch.run_batch(batch.load_campaign(SMOKE), out=out, workers=1, backend="direct",
                           progress=False, log=lines.append)
    assert res["status"] == "completed" and res["recorded"] == 12 and res["ran"] == 9
    rows = batch.read_runs(out / "runs.csv")
    assert sorted(r["sample_id"] for r in rows) == sorted(s.id for s in c.tasks)


def test_a_failed_stream_write_is_cut_back_to_its_last_whole_chunk(tmp_path, monkeypatch):
    """Fault injection (no mount needed): ENOSPC in the middle of a chunk."""
    s = Stream(tmp_path, ["time", "x"])
    s.append(np.array([[0.0, 1.0], [0.01, 2.0]]))
    good = (tmp_path / "results.partial.csv").read_bytes()
    real = os.write
    calls = [0]

    def write(fd, data):
        calls[0] += 1
        if calls[0] == 2:          # the raw file's write of the second chunk
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd, data)
    monkeypatch.setattr(os, "write", write)
    with pytest.raises(OutputError, match="results.partial.f64: No space left on device"):
        s.append(np.array([[0.02, 3.0]]))
    monkeypatch.setattr(os, "write", real)
    assert (tmp_path / "results.partial.csv").read_bytes() == good
    s.append(np.array([[0.02, 3.0]]))
    s.close()
    assert s.data().tolist() == [[0.0, 1.0], [0.01, 2.0], [0.02, 3.0]]


# ---- 9. campaign records that do not parse ------------------------------------------------
def test_runs_csv_lines_that_do_not_parse_are_set_aside_and_rerun(tmp_path):
    out = tmp_path / "c"
    c = batch.load_campaign(SMOKE)
    log = []
    res = batch.run_batch(c, out=out, workers=1, backend="direct", progress=False,
                           log=log.append)
    assert res["status"] == "completed"
    lines = (out / "runs.csv").read_bytes().split(b"\n")
    header = lines[0].decode().split(",")
    k = header.index("rms_position")
    bad_utf8 = lines[3][:20] + b"\xff\xfe" + lines[3][20:]
    fields = lines[5].decode().split(",")
    fields[k] = "1.2.3"
    lines[3], lines[5] = bad_utf8, ",".join(fields).encode()
    lines[7] = lines[7][:40]                                    # too few fields
    (out / "runs.csv").write_bytes(b"\n".join(lines))
    log.clear()
    res = batch.run_batch(batch.load_campaign(SMOKE), out=out, workers=1, backend="direct",
                           progress=False, log=log.append)
    assert res["ran"] == 3 and res["recorded"] == 12 and res["completed"] == 12
    said = "\n".join(log)
    assert f"{out / 'runs.csv'} line 4: not valid UTF-8" in said
    assert "line 6: rms_position = '1.2.3' is not a number" in said
    assert "line 8:" in said and "fields, the header has" in said
    rejected = (out / "runs.rejected.csv").read_bytes()
    assert bad_utf8 in rejected and b"1.2.3" in rejected     # nothing is lost
    rows = batch.read_runs(out / "runs.csv")
    assert len(rows) == 12 and len({r["sample_id"] for r in rows}) == 12
    summary = list(csv.DictReader(open(out / "summary.csv")))
    assert sum(int(s["samples"]) for s in summary if s["metric"] == "rms_position") == 12


def test_a_run_refused_after_its_claim_leaves_no_folder(tmp_path, fmu_dir):
    """A broken FMU is found after the folder is claimed (the lock comes first): the claim
    is undone, so no empty run folder is left behind; an existing folder stays as it was."""
    import shutil
    bad = tmp_path / "fmus"
    shutil.copytree(fmu_dir / "mares", bad / "mares")
    (bad / "mares" / "plant.fmu").write_bytes(b"")
    out = tmp_path / "new" / "run"
    r = cli("run", MARES, "--duration", "0.01", "--out", out, "--fmu-dir", bad)
    assert r.returncode == 2 and "plant.fmu" in r.stderr and "uvms-cosim build" in r.stderr
    assert not out.exists()
    c = batch.load_campaign(SMOKE)
    with pytest.raises(ValueError, match="plant.fmu"):
        batch.run_batch(c, out=tmp_path / "camp", fmu_dir=bad, progress=False,
                         log=lambda m: None)
    assert not (tmp_path / "camp").exists()


def test_force_with_a_refused_run_keeps_the_old_results(tmp_path, fmu_dir):
    """--force deletes the old run's files only once the new run passed its checks: a
    broken FMU refuses the run (exit 2) and the old results stay."""
    import shutil
    out = tmp_path / "run"
    r = cli("run", MARES, "--duration", "0.02", "--out", out, "--fmu-dir", fmu_dir,
            "--quiet", "--no-figures")
    assert r.returncode == 0, r.stderr
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    bad = tmp_path / "fmus"
    shutil.copytree(fmu_dir / "mares", bad / "mares")
    (bad / "mares" / "plant.fmu").write_bytes(b"not a zip")
    r = cli("run", MARES, "--duration", "0.02", "--out", out, "--fmu-dir", bad, "--force")
    assert r.returncode == 2 and "plant.fmu" in r.stderr
    after = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    assert {k: v for k, v in after.items() if k != ".uvms-cosim"} == \
        {k: v for k, v in before.items() if k != ".uvms-cosim"}


def test_a_multi_line_message_stays_one_runs_csv_record():
    assert store.csv_field("first line\nsecond line\r\nthird") == "first line | second line | third"
