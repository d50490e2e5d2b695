"""Comparison grids: every controller x every condition x every preset, same references
and seeds, each cell one run in its own process; then one comparison table and figures.

Grid spec (TOML)::

    name = "fair_grid"
    presets = ["mares", "jason_puma"]
    controllers = ["fbl", "smc", "l1"]
    base = "thesis/{vehicle}_{controller}_nominal.toml"   # relative to the spec; gains there
    duration = 120.0          # optional: every cell's duration
    seed = 1                  # optional: every cell's seed
    backend = "fmu"           # optional: fmu (default) | direct
    [conditions.nominal]      # each condition: scenario tables merged into the base
    uncertainty = {delta_rho = 0.0, delta_M = 0.0}
    disturbance = {mode = "off"}

``{vehicle}`` is the preset's short name (``mares``, ``jason``), ``{preset}`` the full one.
A cell ``<preset>_<controller>_<condition>`` is the base scenario with the condition's
tables merged in (key by key), validated like any scenario. Its run folder is
``<out>/cells/<cell>/``; a cell whose run.json says completed or failed for the same
resolved scenario is not run again (``--force`` reruns everything); a cell left
``running`` by a process that died (orchestrator.folders) runs again.

The grid folder is claimed like a run folder (orchestrator.folders, kind ``grid``): one
grid process at a time, and never a folder uvms-cosim did not write.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path

from . import folders
from . import scenario as scn
from .metrics import headline
from .results import OutputError, atomic_write, signals_held, write_json
from .scenario import ScenarioError

from .defaults import BACKENDS, DEFAULT_FMU_DIR, PROJECT_ROOT as ROOT
TOP_KEYS = {"name", "description", "presets", "controllers", "base", "duration", "seed",
            "backend", "conditions", "settling_time"}
CONDITION_KEYS = {"uncertainty", "disturbance", "plant", "reference", "nominal",
                  "description"}
VEHICLE = {"mares": "mares", "jason_puma": "jason"}


@dataclass(frozen=True)
class Cell:
    name: str
    preset: str
    controller: str
    condition: str
    scenario: scn.Scenario
    data: dict
    """The scenario as a dict (what the cell's process loads)."""


@dataclass(frozen=True)
class Grid:
    name: str
    description: str
    cells: tuple
    conditions: dict
    """condition name -> its description."""
    backend: str
    source: str


def load(path: str | Path) -> Grid:
    """Read and validate a grid spec; every cell is validated as a scenario."""
    path = Path(path)
    try:
        data = tomllib.loads(scn.read_text(path, "grid spec"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    for k in data:
        if k not in TOP_KEYS:
            raise ScenarioError(f"unknown grid key {scn.show_key(k)}; allowed keys: "
                                + ", ".join(sorted(TOP_KEYS)))
    for key in ("presets", "controllers", "base", "conditions"):
        if key not in data:
            raise ScenarioError(f"missing grid key {key}")
    presets, controllers = data["presets"], data["controllers"]
    for key, values, allowed in (("presets", presets, tuple(VEHICLE)),
                                 ("controllers", controllers, tuple(scn.LAWS))):
        if not isinstance(values, list) or not values or any(v not in allowed for v in values):
            raise ScenarioError(f"grid key {key} = {values!r}: a non-empty list of "
                                + ", ".join(repr(a) for a in allowed))
    backend = data.get("backend", "fmu")
    if backend not in BACKENDS:
        raise ScenarioError(f"grid key backend = {backend!r}: allowed values are "
                            f"{', '.join(map(repr, BACKENDS))}")
    conditions = data["conditions"]
    if not isinstance(conditions, dict) or not conditions:
        raise ScenarioError("grid key conditions: at least one [conditions.<name>] table")
    if not isinstance(data["base"], str):
        raise ScenarioError(f"grid key base = {data['base']!r}: a path pattern (string)")
    grid_name = scn.check_name("grid key name", data.get("name", path.stem))
    if not isinstance(data.get("description", ""), str):
        raise ScenarioError(f"grid key description = {data['description']!r}: a string is "
                            "required")
    cells, descriptions = [], {}
    for cname, cond in conditions.items():
        if scn.show_key(cname) != cname:
            raise ScenarioError(f"grid key conditions.{scn.show_key(cname)}: a condition name "
                                "of letters, digits, '_' and '-' is required (it is part of "
                                "the cell names)")
        if not isinstance(cond, dict):
            raise ScenarioError(f"grid key conditions.{cname}: a table is required")
        for k in cond:
            if k not in CONDITION_KEYS:
                raise ScenarioError(f"unknown grid key conditions.{cname}.{scn.show_key(k)}; "
                                    "allowed keys: " + ", ".join(sorted(CONDITION_KEYS)))
        descriptions[cname] = cond.get("description", "")
        if not isinstance(descriptions[cname], str):
            raise ScenarioError(f"grid key conditions.{cname}.description = "
                                f"{descriptions[cname]!r}: a string is required")
        over = {k: v for k, v in cond.items() if k != "description"}
        for preset in presets:
            for ctrl in controllers:
                try:
                    rel = data["base"].format(preset=preset, vehicle=VEHICLE[preset],
                                              controller=ctrl)
                except (KeyError, IndexError, ValueError) as exc:
                    raise ScenarioError(f"grid key base = {data['base']!r}: {exc!r} in the "
                                        "pattern; allowed fields: {preset}, {vehicle}, "
                                        "{controller}") from None
                base_path = (path.parent / rel)
                try:
                    base = tomllib.loads(scn.read_text(base_path, "scenario file"))
                except (ScenarioError, tomllib.TOMLDecodeError) as exc:
                    raise ScenarioError(f"grid key base: cell {preset}/{ctrl}: {base_path}: "
                                        f"{exc}") from None
                cell_data = scn.merge(base, over)
                for key in ("duration", "seed", "settling_time"):
                    if key in data:
                        cell_data[key] = data[key]
                name = f"{VEHICLE[preset]}_{ctrl}_{cname}"
                cell_data["name"] = name
                cell_data["description"] = (f"{base.get('description', rel)}; condition "
                                            f"{cname}")
                if cell_data.get("preset") != preset or \
                        cell_data.get("controller", {}).get("type") != ctrl:
                    raise ScenarioError(f"grid cell {name}: base {rel} is not a {preset} "
                                        f"scenario with controller.type = {ctrl!r}")
                try:
                    sc = scn.from_dict(cell_data, name=name, source=str(base_path))
                except ScenarioError as exc:
                    raise ScenarioError(f"grid cell {name} (base {rel} + condition "
                                        f"{cname}): {exc}") from None
                cells.append(Cell(name, preset, ctrl, cname, sc, cell_data))
    return Grid(grid_name, data.get("description", ""), tuple(cells),
                descriptions, backend, str(path))


def _finished(cell: Cell, folder: Path, log) -> bool:
    state = folders.inspect(folder)
    if state.status == "killed":
        log(f"cell {cell.name}: {folder} was {state.describe()}; running it again")
        return False
    try:
        meta = json.loads((folder / "run.json").read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    return (state.status in ("completed", "failed") and isinstance(meta, dict)
            and meta.get("scenario") == json.loads(json.dumps(cell.scenario.resolved)))


def run_grid(grid: Grid, *, out: Path, jobs: int | None = None, force: bool = False,
             fmu_dir: Path = DEFAULT_FMU_DIR, log=print) -> list[dict]:
    """Run every cell not yet finished (each in its own process, ``jobs`` at a time), then
    write comparison.csv, comparison.md and the figures. Returns the table rows."""
    claim = folders.claim(out, "grid", resume=True, what="grid folder",
                          command=f"uvms-cosim grid {grid.source}")
    try:
        return _run_grid(grid, claim.path, jobs, force, fmu_dir, log)
    finally:
        claim.release()


def _run_grid(grid: Grid, out: Path, jobs, force, fmu_dir, log) -> list[dict]:
    try:
        (out / "cells").mkdir(exist_ok=True)
        (out / "specs").mkdir(exist_ok=True)
    except OSError as exc:
        raise OutputError(out, exc) from None
    if grid.backend == "fmu":
        from .runner import ensure_fmus
        for preset in sorted({c.preset for c in grid.cells}):
            ensure_fmus(next(c.scenario for c in grid.cells if c.preset == preset),
                        Path(fmu_dir), log)
    todo = []
    for cell in grid.cells:
        folder = out / "cells" / cell.name
        if not force and _finished(cell, folder, log):
            continue
        spec = out / "specs" / f"{cell.name}.json"
        write_json(spec, cell.data)
        todo.append((cell, spec, folder))
    skipped = len(grid.cells) - len(todo)
    log(f"grid {grid.name}: {len(grid.cells)} cells, {skipped} already finished, "
        f"{len(todo)} to run on {jobs or os.cpu_count()} processes")
    t0 = time.perf_counter()

    def one(item):
        cell, spec, folder = item
        cmd = [sys.executable, "-m", "orchestrator.cli", "run", str(spec), "--out",
               str(folder), "--force", "--quiet", "--backend", grid.backend,
               "--fmu-dir", str(fmu_dir)]
        start = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=os.getcwd())
        return cell, r, time.perf_counter() - start

    with ThreadPoolExecutor(max_workers=jobs or os.cpu_count()) as pool:
        futures = [pool.submit(one, item) for item in todo]
        for k, fut in enumerate(as_completed(futures)):
            cell, r, wall = fut.result()
            status = {0: "completed", 1: "failed", 130: "interrupted"}.get(r.returncode,
                                                                          "error")
            log(f"[{k + 1}/{len(todo)}] {cell.name}: {status} ({wall:.0f} s)"
                + (f": {r.stderr.strip().splitlines()[-1]}" if status == "error"
                   and r.stderr.strip() else ""))
    log(f"grid {grid.name}: ran {len(todo)} cells in {time.perf_counter() - t0:.0f} s")
    rows = table_rows(grid, out)
    with signals_held(f"the comparison in {out}"):
        write_comparison(grid, rows, out)
    return rows


# ---- the comparison --------------------------------------------------------------------
#: the table: (row key, title, unit, display scale); the metrics are
#: orchestrator.metrics.headline of each cell
COLUMNS = [
    ("vehicle", "vehicle", "", None), ("condition", "condition", "", None),
    ("controller", "controller", "", None), ("status", "status", "", None),
    ("rms_position", "position RMS", "m", 1), ("max_position", "position max", "m", 1),
    ("rms_attitude", "attitude RMS", "rad", 1), ("max_attitude", "attitude max", "rad", 1),
    ("rms_joints", "joints RMS", "rad", 1), ("max_joints", "joints max", "rad", 1),
    ("effort", "effort ∫τ²dt", "N²s", 1), ("peak_force", "peak |τ| (forces)", "N", 1),
    ("chattering", "chattering", "N/s", 1), ("saturated", "time saturated", "%", 100),
    ("wall", "wall", "s", 1), ("rtf", "RTF", "×", 1),
]


def table_rows(grid: Grid, out: Path) -> list[dict]:
    rows = []
    for cell in grid.cells:
        folder = out / "cells" / cell.name
        row = {"vehicle": VEHICLE[cell.preset], "condition": cell.condition,
               "controller": cell.controller, "cell": cell.name}
        try:
            meta = json.loads((folder / "run.json").read_text())
            m = json.loads((folder / "metrics.json").read_text())
        except (OSError, ValueError):
            row["status"] = "missing"
            rows.append(row)
            continue
        row.update(headline(m), status=meta["status"], message=meta.get("message"),
                   wall=meta.get("loop_wall_time"), rtf=meta.get("real_time_factor"))
        rows.append(row)
    return rows


def _fmt(v, scale=None) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    if isinstance(v, float):
        return f"{v * (scale or 1):.3g}"
    return str(v)


def write_comparison(grid: Grid, rows: list[dict], out: Path) -> None:
    keys = [k for k, *_ in COLUMNS]

    def csv_text(tmp):
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(keys + ["cell", "message"])
            for r in rows:
                w.writerow([r.get(k, "") for k in keys] + [r["cell"], r.get("message") or ""])
    atomic_write(out / "comparison.csv", csv_text)
    md = markdown(grid, rows)
    atomic_write(out / "comparison.md", lambda tmp: Path(tmp).write_text(md))
    try:
        figures(grid, rows, out)
    except Exception as exc:  # noqa: BLE001 - the table matters more than the figure
        print(f"warning: comparison figures not written: {exc}", file=sys.stderr)


def markdown(grid: Grid, rows: list[dict]) -> str:
    buf = io.StringIO()
    buf.write(f"# {grid.name}: comparison\n\n")
    if grid.description:
        buf.write(grid.description + "\n\n")
    buf.write("Errors after the settling time (the reference's 10 s blend): RMS and max of "
              "the Euclidean norm of each group's error (orchestrator.metrics.headline); "
              "effort summed over the channels; peak |τ| over the force channels (N); "
              "chattering = the largest total variation of τ per second; time saturated = the channel saturated longest; "
              "wall = stepping time.\n\n")
    for cond, text in grid.conditions.items():
        if text:
            buf.write(f"- **{cond}**: {text}\n")
    buf.write("\n")
    have_joints = any(math.isfinite(r.get("rms_joints", math.nan)) for r in rows)
    cols = [c for c in COLUMNS if have_joints or not c[0].endswith("_joints")]
    buf.write("| " + " | ".join(f"{t} ({u})" if u else t for _, t, u, _ in cols) + " |\n")
    buf.write("|" + "---|" * len(cols) + "\n")
    for r in rows:
        buf.write("| " + " | ".join(_fmt(r.get(k), sc) for k, _, _, sc in cols) + " |\n")
    return buf.getvalue()


def figures(grid: Grid, rows: list[dict], out: Path) -> None:
    """Grouped bars: position RMS and effort per condition, one bar per controller, one
    panel per vehicle (log scale: the conditions span orders of magnitude)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    vehicles = list(dict.fromkeys(r["vehicle"] for r in rows))
    conds = list(grid.conditions)
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    for metric, label in (("rms_position", "position RMS error (m)"),
                          ("effort", "control effort (N² s)"),
                          ("chattering", "chattering (N/s)")):
        fig, axes = plt.subplots(1, len(vehicles), figsize=(5.5 * len(vehicles), 3.8),
                                 squeeze=False)
        for ax, v in zip(axes[0], vehicles):
            width = 0.8 / len(ctrls)
            for k, c in enumerate(ctrls):
                vals = []
                for cond in conds:
                    r = next((r for r in rows if r["vehicle"] == v and r["controller"] == c
                              and r["condition"] == cond), {})
                    vals.append(r.get(metric, np.nan))
                ax.bar(np.arange(len(conds)) + (k - (len(ctrls) - 1) / 2) * width, vals,
                       width, label=c.upper())
            ax.set_xticks(np.arange(len(conds)), conds, rotation=15, fontsize=8)
            ax.set_yscale("log")
            ax.set_title(v)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3, axis="y")
            ax.legend(fontsize=8)
        fig.tight_layout()
        atomic_write(out / f"comparison_{metric}.png",
                     lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
        plt.close(fig)
