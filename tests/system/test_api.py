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
