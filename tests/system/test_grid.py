"""The thesis scenarios and grid specs validate; a thesis scenario per preset runs through
the FMUs with every artefact; grids on the batch engine (orchestrator.batch) on a tiny
grid: cell expansion, the table, the shared resume rule, --force, in-process cells, the
Markdown escaping, bad specs."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator import batch, runner
from orchestrator import scenario as scn
from orchestrator.batch import compare, worker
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
    g = batch.load_grid(ROOT / "scenarios" / spec)
    presets = {c.scenario.preset for c in g.tasks}
    ctrls = {c.controller for c in g.tasks}
    assert len(g.tasks) == len(presets) * len(ctrls) * len(g.conditions)
    assert all(f.gridded for f in g.factors) and g.samples == 1
    # the same reference and seed in every cell of a vehicle
    for p in presets:
        cells = [c for c in g.tasks if c.scenario.preset == p]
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


def test_tiny_grid_expands_runs_resumes_and_tabulates(tmp_path):
    spec = _spec(tmp_path)
    out = tmp_path / "out"
    try:
        g = batch.load_grid(spec)
        assert [c.id for c in g.tasks] == ["mares_fbl_nominal", "mares_smc_nominal",
                                           "mares_fbl_heavy", "mares_smc_heavy"]
        heavy = g.tasks[2].scenario
        assert heavy.instance("plant").parameters["mass_scale_true"] == 1.5
        assert heavy.seed == 5 and heavy.duration == 0.2
        logs = []
        res = batch.run_batch(g, out=out, workers=2, progress=False, log=logs.append)
        assert "4 of 4 cells to run" in logs[0]
        assert res["status"] == "completed" and res["ran"] == 4
        assert [r["status"] for r in res["rows"]] == ["completed"] * 4
        table = list(csv.DictReader(open(out / "comparison.csv")))
        # the sidecar names every column of comparison.csv, in order, with its unit
        units = list(csv.DictReader(open(out / "comparison.columns.csv")))
        assert [u["column"] for u in units] == list(table[0])
        assert {u["column"]: u["unit"] for u in units}["rms_position"] == "m"
        assert [t["cell"] for t in table] == [c.id for c in g.tasks]
        by = {t["cell"]: t for t in table}
        # started 0.5 m off the path, the heavy cells have a position error, nominal none
        assert float(by["mares_fbl_heavy"]["max_position"]) > 0.1
        assert float(by["mares_fbl_nominal"]["max_position"]) < 1e-6
        md = (out / "comparison.md").read_text()
        assert "| vehicle | condition | controller | status | position RMS (m)" in md
        assert "**heavy**: heavier" in md
        for m in ("rms_position", "effort_forces", "chattering"):
            assert (out / f"comparison_{m}.png").read_bytes()[:4] == b"\x89PNG"
        # every cell has its own run folder, with the same numbers as the table
        for c in g.tasks:
            cell = out / "cells" / c.id
            assert json.loads((cell / "run.json").read_text())["status"] == "completed"
            assert {"results.csv", "metrics.json", "errors.png"} <= \
                {f.name for f in cell.iterdir()}
        # a rerun runs nothing; a changed cell is refused, not mixed; --force reruns all
        logs.clear()
        res = batch.run_batch(batch.load_grid(spec), out=out, workers=2, progress=False,
                              log=logs.append)
        assert res["ran"] == 0 and "all 4 cells are recorded" in logs[0]
        spec.write_text(TINY.replace("delta_M = 0.5", "delta_M = 0.6"))
        # (the first heavy cell in runs.csv, which is completion order)
        with pytest.raises(batch.BatchError, match="mares_(fbl|smc)_heavy run with another "
                                                   "definition"):
            batch.run_batch(batch.load_grid(spec), out=out, workers=2, progress=False,
                            log=logs.append)
        logs.clear()
        res = batch.run_batch(batch.load_grid(spec), out=out, workers=2, force=True,
                              progress=False, log=logs.append)
        assert "4 of 4 cells to run" in logs[0] and res["ran"] == 4
    finally:
        spec.unlink()


def test_grid_and_campaign_resume_by_the_same_rule(tmp_path):
    """The one resume rule: a sample recorded for the same definition is not rerun; one
    whose row is lost (a process killed while it ran) runs again; the same for a grid's
    cells and a campaign's samples."""
    spec = _spec(tmp_path, TINY.replace('controllers = ["fbl", "smc"]',
                                        'controllers = ["fbl"]'))
    try:
        plans = {"grid": batch.load_grid(spec),
                 "campaign": batch.campaign_from_dict(
                     {"base": str(ROOT / "scenarios" / "thesis" / "mares_fbl_nominal.toml"),
                      "duration": 0.2, "scenario": {"settling_time": 0.05},
                      "factors": {"uncertainty": {"delta_M": {"grid": [0.0, 0.5]}}}},
                     name="pair")}
        for kind, plan in plans.items():
            out = tmp_path / kind
            first = batch.run_batch(plan, out=out, workers=1, backend="direct",
                                    progress=False, log=lambda m: None, fmt="svg")
            assert first["ran"] == 2 and first["completed"] == 2, kind
            figure = out / ("comparison_rms_position.svg" if kind == "grid"
                            else "box_rms_position.svg")
            assert "<svg" in figure.read_text()[:400], kind           # --format svg
            again = batch.run_batch(plan, out=out, workers=1, backend="direct",
                                    progress=False, log=lambda m: None)
            assert again["ran"] == 0 and again["recorded"] == 2, kind
            lines = (out / "runs.csv").read_text().splitlines(keepends=True)
            (out / "runs.csv").write_text("".join(lines[:2]))       # the last row lost
            third = batch.run_batch(plan, out=out, workers=1, backend="direct",
                                    progress=False, log=lambda m: None)
            assert third["ran"] == 1 and third["recorded"] == 2, kind
            rows = batch.read_runs(out / "runs.csv")
            assert sorted(r["sample_id"] for r in rows) == sorted(s.id for s in plan.tasks)
            assert json.loads((out / "campaign.json").read_text())["kind"] == kind
    finally:
        spec.unlink()


def test_a_grid_cell_runs_in_process_like_runner_run(tmp_path, monkeypatch):
    """A cell is runner.run in the worker's process (no CLI subprocess): run here through
    the worker's task function, its run folder holds the same metrics as a direct
    runner.run of the same scenario."""
    import subprocess as sp
    started = []
    real = sp.Popen.__init__

    def record(self, args, *a, **k):
        started.append(args)
        real(self, args, *a, **k)
    monkeypatch.setattr(sp.Popen, "__init__", record)
    spec = _spec(tmp_path)
    try:
        cell = batch.load_grid(spec).tasks[2]
    finally:
        spec.unlink()
    folder = tmp_path / "cells" / cell.id
    row = worker.run_sample({"scenario": cell.scenario, "backend": "direct", "timeout": None,
                             "plugin": "none", "fmu_dir": str(tmp_path), "fmus": {},
                             "out": str(folder)})
    assert row["status"] == "completed", row["message"]
    # the run record's git revision is the only process started, no Python one
    assert not [a for a in started if sys.executable in a or "orchestrator.cli" in a]
    direct = runner.run(cell.scenario, backend="direct", progress=False, figures=False,
                        log=lambda m: None)
    assert json.loads((folder / "metrics.json").read_text())["error"] == \
        json.loads(json.dumps(direct.metrics["error"]))         # bit for bit: same steps
    assert row["metrics"]["command"] == direct.metrics["command"]


def test_comparison_markdown_escapes_the_pipe(tmp_path):
    spec = _spec(tmp_path)
    try:
        g = batch.load_grid(spec)
    finally:
        spec.unlink()
    rows = [{"vehicle": "mares", "condition": "nominal", "controller": "fbl",
             "cell": "x", "status": "failed", "rms_position": 0.5,
             "message": "plant refused | the step\nsecond line"}]
    md = compare.markdown(g, rows)
    line = next(x for x in md.splitlines() if x.startswith("| mares"))
    assert line.endswith("| plant refused \\| the step second line |")
    header = next(x for x in md.splitlines() if x.startswith("| vehicle"))
    # every row has as many unescaped cell separators as the header
    def unescaped(x):
        return len(x.replace("\\|", "")) - len(x.replace("\\|", "").replace("|", ""))
    assert unescaped(line) == unescaped(header)
    assert "peak \\|τ\\| forces (N)" in header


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
            batch.load_grid(spec)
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


def test_figure_units_come_from_the_metric_descriptions():
    from orchestrator.batch.figures import label, unit
    assert unit("rms_position") == "m" and unit("effort_forces") == "N^2 s"
    assert unit("effort_moments") == "(N.m)^2 s" and unit("effort_joints") == "(N.m)^2 s"
    assert unit("saturated") == "1" and unit("wall_time") == "s"
    assert label("chattering") == r"chattering $\mathrm{TV}(\tau)/T$ (N/s or N·m/s)"


def test_bar_charts_label_every_bar_on_a_log_axis_beyond_three_decades(tmp_path,
                                                                        monkeypatch):
    """The comparison bars: each bar labelled with its value, and a log axis when the
    values span more than 10^3 (L1's 2.7e-06 m next to FBL's 0.43 m: on a linear axis the
    small bar is invisible); a cell without a value has no bar and no label."""
    from types import SimpleNamespace

    from orchestrator.batch import figures
    seen = []
    monkeypatch.setattr(figures, "save", lambda fig, path, fmt: seen.append(fig) or "x")
    plan = SimpleNamespace(name="t", conditions={"c1": ""})
    rows = [{"vehicle": "mares", "condition": "c1", "controller": c, "status": "completed",
             "rms_position": v, "effort_forces": v, "chattering": v, "peak_force": v}
            for c, v in (("fbl", 0.434), ("smc", 0.045), ("l1", 2.67e-6))]
    rows.append({"vehicle": "mares", "condition": "c1", "controller": "x",
                 "status": "failed"})
    figures.bars(plan, rows, tmp_path, "png")
    ax = seen[0].axes[0]
    assert ax.get_yscale() == "log" and ax.get_ylim()[0] < 2.67e-6
    labels = [t.get_text() for t in ax.texts]
    assert labels[:3] == ["0.43", "0.045", "2.7e-06"] and set(labels[3:]) <= {""}
    rows = [dict(r, rms_position=1.0 + r["rms_position"]) if "rms_position" in r else r
            for r in rows]                       # 1.0 to 1.43: linear from zero
    figures.bars(plan, rows, tmp_path, "png")
    assert seen[3].axes[0].get_yscale() == "linear" and seen[3].axes[0].get_ylim()[0] == 0


def test_a_grid_folder_of_the_earlier_layout_is_migrated_with_a_message(tmp_path):
    """A grid folder from before the batch engine (cells/ and specs/, no runs.csv): the
    grid says what happens to it and runs every cell again; nothing else is touched."""
    from orchestrator import batch, folders
    spec = _spec(tmp_path, TINY.replace('controllers = ["fbl", "smc"]',
                                        'controllers = ["fbl"]'))
    out = tmp_path / "out"
    folders.claim(out, "grid").release()         # an earlier grid process made the marker
    (out / "cells" / "old_cell").mkdir(parents=True)
    (out / "specs").mkdir()
    log = []
    try:
        res = batch.run_batch(batch.load_grid(spec), out=out, workers=1, log=log.append,
                              progress=False)
    finally:
        spec.unlink()
    assert res["status"] == "completed" and res["ran"] == 2
    assert any("written by an earlier uvms-cosim (cells/ without runs.csv)" in m
               for m in log), log
    assert (out / "specs").is_dir() and (out / "cells" / "old_cell").is_dir()
