"""The thesis scenarios and grid specs validate; a thesis scenario per preset runs through
the FMUs with every artefact; the grid machinery on a tiny grid: cell expansion, the table,
skipping finished cells, --force, bad specs."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator import grid as grid_mod
from orchestrator import scenario as scn
from orchestrator.scenario import ScenarioError

ROOT = Path(__file__).resolve().parents[2]
THESIS = sorted((ROOT / "scenarios" / "thesis").glob("*.toml"))


def test_there_are_thesis_scenarios_for_both_vehicles():
    names = {p.stem for p in THESIS}
    assert len(names) >= 10
    for v in ("mares", "jason"):
        for c in ("fbl", "smc", "l1"):
            assert f"{v}_{c}_nominal" in names and \
                any(n.startswith(f"{v}_{c}_uncertain") for n in names)


@pytest.mark.parametrize("path", THESIS, ids=lambda p: p.stem)
def test_thesis_scenarios_validate_and_cite_their_figures(path):
    sc = scn.load(path)
    text = path.read_text()
    assert "figs." in text or "Not in the thesis" in text
    cond = sc.resolved["uncertainty"]
    if "uncertain" in path.stem:
        expected = ({"delta_rho": 0.25, "delta_M": 1.0} if sc.controller_law == "l1"
                    else {"delta_rho": 0.1, "delta_M": 0.25})
        assert cond == expected
    else:
        assert cond == {"delta_rho": 0.0, "delta_M": 0.0}


@pytest.mark.parametrize("spec", ["fair_grid.toml", "demo_grid.toml"])
def test_grid_specs_validate(spec):
    g = grid_mod.load(ROOT / "scenarios" / spec)
    presets = {c.preset for c in g.cells}
    ctrls = {c.controller for c in g.cells}
    assert len(g.cells) == len(presets) * len(ctrls) * len(g.conditions)
    # the same reference and seed in every cell of a vehicle
    for p in presets:
        cells = [c for c in g.cells if c.preset == p]
        assert len({json.dumps(c.scenario.resolved["reference"]) for c in cells}) == 1
        assert len({c.scenario.seed for c in cells}) == 1
        assert len({c.scenario.duration for c in cells}) == 1


@pytest.mark.parametrize("name", ["mares_l1_uncertain_disturbed", "jason_fbl_nominal"])
def test_a_thesis_scenario_runs_through_the_fmus(name, fmu_dir, tmp_path):
    out = tmp_path / name
    r = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run",
                        str(ROOT / "scenarios" / "thesis" / f"{name}.toml"), "--duration",
                        "0.5", "--fmu-dir", str(fmu_dir), "--out", str(out), "--quiet"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr
    files = {f.name for f in out.iterdir()}
    need = {"results.csv", "results.mat", "metrics.json", "run.json", "path.png",
            "errors.png", "commands.png"}
    if "_l1_" in name:
        need.add("l1_estimates.png")
    assert need <= files
    assert json.loads((out / "run.json").read_text())["status"] == "completed"


TINY = """
name = "tiny"
presets = ["mares"]
controllers = ["fbl", "smc"]
base = "thesis/{vehicle}_{controller}_nominal.toml"
duration = 0.2
settling_time = 0.05
seed = 5
backend = "direct"
[conditions.nominal]
description = "exact"
uncertainty = {delta_rho = 0.0, delta_M = 0.0}
[conditions.heavy]
description = "heavier"
uncertainty = {delta_rho = 0.0, delta_M = 0.5}
plant = {eta0 = [0.5, 0, 0, 0, 0, 0]}
"""


def _spec(tmp_path, text=TINY):
    p = ROOT / "scenarios" / f".test_{tmp_path.name}.toml"   # base paths are relative
    p.write_text(text)
    return p


def test_tiny_grid_expands_runs_skips_and_tabulates(tmp_path):
    spec = _spec(tmp_path)
    try:
        g = grid_mod.load(spec)
        assert [c.name for c in g.cells] == ["mares_fbl_nominal", "mares_smc_nominal",
                                             "mares_fbl_heavy", "mares_smc_heavy"]
        heavy = g.cells[2].scenario
        assert heavy.instance("plant").parameters["mass_scale_true"] == 1.5
        assert heavy.seed == 5 and heavy.duration == 0.2
        logs = []
        rows = grid_mod.run_grid(g, out=tmp_path / "out", jobs=2, log=logs.append)
        assert "4 to run" in logs[0]
        assert [r["status"] for r in rows] == ["completed"] * 4
        table = list(csv.DictReader(open(tmp_path / "out" / "comparison.csv")))
        assert [t["cell"] for t in table] == [c.name for c in g.cells]
        by = {t["cell"]: t for t in table}
        # started 0.5 m off the path, the heavy cells have a position error, nominal none
        assert float(by["mares_fbl_heavy"]["max_position"]) > 0.1
        assert float(by["mares_fbl_nominal"]["max_position"]) < 1e-6
        md = (tmp_path / "out" / "comparison.md").read_text()
        assert "| vehicle | condition | controller | status | position RMS (m)" in md
        assert "**heavy**: heavier" in md
        assert (tmp_path / "out" / "comparison_rms_position.png").exists()
        # a rerun skips the finished cells; a changed cell and --force run again
        logs.clear()
        grid_mod.run_grid(g, out=tmp_path / "out", jobs=2, log=logs.append)
        assert "4 already finished, 0 to run" in logs[0]
        spec.write_text(TINY.replace("delta_M = 0.5", "delta_M = 0.6"))
        logs.clear()
        grid_mod.run_grid(grid_mod.load(spec), out=tmp_path / "out", jobs=2,
                          log=logs.append)
        assert "2 already finished, 2 to run" in logs[0]
        logs.clear()
        grid_mod.run_grid(grid_mod.load(spec), out=tmp_path / "out", jobs=2, force=True,
                          log=logs.append)
        assert "0 already finished, 4 to run" in logs[0]
    finally:
        spec.unlink()


@pytest.mark.parametrize("edit,message", [
    (lambda t: t.replace('presets = ["mares"]', 'presets = ["remus"]'),
     "grid key presets = ['remus']"),
    (lambda t: t.replace("duration = 0.2", "duration = 0.2\njobs = 3"),
     "unknown grid key jobs"),
    (lambda t: t.replace("plant = {eta0", "plnt = {eta0"),
     "unknown grid key conditions.heavy.plnt"),
    (lambda t: t.replace("delta_M = 0.5", "delta_M = -2.0"),
     "grid cell mares_fbl_heavy (base thesis/mares_fbl_nominal.toml + condition heavy): "
     "scenario key uncertainty.delta_M = -2.0: must be > -1"),
    (lambda t: t.replace("{vehicle}_{controller}_nominal", "{vehicle}_nothing"),
     "cannot read"),
])
def test_bad_grid_specs(tmp_path, edit, message):
    spec = _spec(tmp_path, edit(TINY))
    try:
        with pytest.raises(ScenarioError) as err:
            grid_mod.load(spec)
        assert message in str(err.value)
    finally:
        spec.unlink()


def test_grid_cli_bad_spec_exit_2(tmp_path):
    spec = _spec(tmp_path, TINY.replace("seed = 5", "seed = -5"))
    try:
        r = subprocess.run([sys.executable, "-m", "orchestrator.cli", "grid", str(spec)],
                           capture_output=True, text=True, cwd=ROOT, timeout=120)
    finally:
        spec.unlink()
    assert r.returncode == 2 and "seed = -5: must be >= 0" in r.stderr
    assert "Traceback" not in r.stderr
