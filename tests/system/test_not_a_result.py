"""Issue 27: a run says when its numbers are not a result. The capsizing scenario (preset
mares, fbl, the old default disturbance given explicitly: mean 1 on every channel, 1 N m on
a roll whose restoring moment is about 1.4 N m/rad) capsizes in under a second, so a 3 s
run with a 1 s settling time shows it (the 60 s run's figures are in the issue's note);
the same scenario with the new defaults tracks. Direct backend (the FMUs' arithmetic is
the same: test_orchestrator's backend agreement)."""

import json
import subprocess
import sys

CAPSIZE = """preset = "mares"
duration = 60.0
settling_time = 1.0
[controller]
type = "fbl"
"""
OLD_DISTURBANCE = """[disturbance]
mode = "filtered"
"""


def _run(tmp_path, text, name):
    p = tmp_path / f"{name}.toml"
    p.write_text(text)
    out = tmp_path / name
    r = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run", str(p), "--backend",
                        "direct", "--duration", "3", "--quiet", "--no-figures", "--out",
                        str(out)], capture_output=True, text=True, timeout=300)
    return r, json.loads((out / "metrics.json").read_text())


def test_the_capsizing_scenario_is_flagged_in_metrics_json_and_the_last_line(tmp_path):
    r, m = _run(tmp_path, CAPSIZE + OLD_DISTURBANCE, "capsize")
    assert r.returncode == 0, r.stderr            # it completed: the numbers exist
    assert [f["flag"] for f in m["flags"]][:1] == ["lost"] and m["flag_code"] & 1
    assert max(m["error"]["after_settling"]["per_dof"]["max_abs"][3:6]) > 1.5708
    last = r.stdout.strip().splitlines()[-1]
    assert last.startswith("  NOT A RESULT: the roll phi error reaches") and "pi/2" in last


def test_the_same_scenario_with_the_new_defaults_is_a_result(tmp_path):
    r, m = _run(tmp_path, CAPSIZE, "calm")
    assert r.returncode == 0, r.stderr
    assert m["flags"] == [] and m["flag_code"] == 0
    # no disturbance, started on the reference: the error stays at round-off level
    # (1e-3 m / rad is far above it and far below any tracking error worth the name)
    grouped = m["error"]["whole_run"]["grouped"]
    assert grouped["position"]["max_abs"] < 1e-3 and grouped["attitude"]["max_abs"] < 1e-3
    assert "NOT A RESULT" not in r.stdout and r.stdout.strip().splitlines()[-1].startswith(
        "  results in")


def test_a_jason_run_given_a_start_off_its_reference_is_flagged(tmp_path):
    """The old default eta0 = 0 against Jason's joint reference q0 = [0, -0.2, -1] rad."""
    text = ('preset = "jason_puma"\nduration = 60.0\n[controller]\ntype = "fbl"\n'
            '[plant]\neta0 = 0.0\n')
    r, m = _run(tmp_path, text, "jason_off")
    assert "far_start" in [f["flag"] for f in m["flags"]]
    assert m["error"]["initial_error"]["joints"] > 0.99        # the 1 rad of joint 3
    assert "starts far from its reference" in r.stdout.strip().splitlines()[-1]
