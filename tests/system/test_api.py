"""The Python API ``orchestrator.run``: the same run from a file, a dict and a Scenario,
the result's signals, the folder it writes and its errors."""

import json

import numpy as np
import pytest

import orchestrator
from orchestrator import scenario as scn

FILE = "scenarios/examples/mares_l1_helix.toml"


def test_file_dict_and_scenario_give_the_same_run(tmp_path):
    """One scenario three ways: bit-identical recorded data (the same arithmetic in the same
    order), the L1 design's lambda in the metrics, and a folder when ``out`` is given."""
    import tomllib
    from pathlib import Path
    as_dict = tomllib.loads(Path(FILE).read_text())
    runs = [orchestrator.run(s, duration=1.0, backend="direct", keep_data=True,
                             progress=False)
            for s in (FILE, as_dict, scn.load(FILE))]
    assert [r.status for r in runs] == ["completed"] * 3
    for r in runs[1:]:
        np.testing.assert_array_equal(r.data, runs[0].data)
    r = runs[0]
    assert r.steps == 1000 and r.sim_time == pytest.approx(1.0, rel=1e-12)
    eta, t = r.signal("eta"), r.signal("time")
    assert eta.shape == (len(t), 6) and t[0] == 0.0 and t[-1] == pytest.approx(1.0)
    assert r.metrics["l1"]["lambda"] > 0               # analysis.l1_check, passed in
    out = tmp_path / "run"
    w = orchestrator.run(FILE, duration=0.2, backend="direct", out=out, figures=False,
                         progress=False, l1_design=False)
    meta = json.loads((out / "run.json").read_text())
    assert w.out == out and meta["status"] == "completed"
    assert json.loads((out / "metrics.json").read_text())["l1"]["lambda"] is None


def test_errors_name_what_is_wrong():
    with pytest.raises(TypeError, match="a file path, a dict or a Scenario is required"):
        orchestrator.run(42)
    with pytest.raises(scn.ScenarioError, match="preset"):
        orchestrator.run({"duration": 1.0, "controller": {"type": "fbl"}})
    r = orchestrator.run(FILE, duration=0.01, backend="direct", progress=False)
    with pytest.raises(ValueError, match="keep_data=True"):
        r.signal("eta")
    r = orchestrator.run(FILE, duration=0.01, backend="direct", progress=False,
                         keep_data=True, l1_design=False)
    with pytest.raises(KeyError, match="'nope' was not recorded"):
        r.signal("nope")


def test_any_working_directory_uses_the_project_and_records_absolute_paths(tmp_path):
    """From a folder outside the project, with relative paths: the FMU folder defaults to the
    project's (never ./build where the command stands; UVMS_COSIM_FMU_DIR moves it), and
    run.json records the scenario file, the run folder and the FMU folder absolutely."""
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    from orchestrator.defaults import DEFAULT_FMU_DIR, PROJECT_ROOT
    (tmp_path / "sc").mkdir()
    shutil.copy(FILE, tmp_path / "sc" / "s.toml")
    env = {k: v for k, v in os.environ.items() if k != "UVMS_COSIM_FMU_DIR"}
    probe = ("from orchestrator.defaults import DEFAULT_FMU_DIR as d; "
             "from orchestrator.cli import build_parser as b; "
             "print(d); print(b().parse_args(['run', 'x']).fmu_dir)")
    r = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env,
                       capture_output=True, text=True, check=True)
    assert r.stdout.split() == [str(PROJECT_ROOT / "build" / "fmus")] * 2
    assert DEFAULT_FMU_DIR.is_absolute()
    r = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path,
                       env={**env, "UVMS_COSIM_FMU_DIR": str(tmp_path / "f")},
                       capture_output=True, text=True, check=True)
    assert r.stdout.split() == [str(tmp_path / "f")] * 2
    r = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run", "sc/s.toml",
                        "--backend", "direct", "--duration", "0.05", "--out", "r",
                        "--no-figures", "--quiet"], cwd=tmp_path, env=env,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    meta = json.loads((tmp_path / "r" / "run.json").read_text())
    assert meta["source"] == str((tmp_path / "sc" / "s.toml").resolve())
    assert meta["out"] == str((tmp_path / "r").resolve())
    assert not (tmp_path / "build").exists()
    assert Path(meta["source"]).is_absolute()
