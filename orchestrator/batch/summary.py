"""A batch's summary: a campaign's summary.csv (per controller x condition and metric:
count, failures, not-a-result runs, and the mean, median, p95, max of the completed runs
that are a result), worst.csv and box plots; a grid's comparison
(orchestrator.batch.compare); the end-of-batch report lines. Definitions: docs/batch.md."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from ..atomic import atomic_write
from ..plots import DEFAULT_FORMAT
from .factors import fmt
from .figures import box_plots, unit
from .store import RUNS, csv_field, number, read_runs

SUMMARY_CSV, WORST_CSV = "summary.csv", "worst.csv"
#: the metrics summarised and plotted (the rest are bookkeeping)
SUMMARY_METRICS = ("rms_position", "max_position", "rms_attitude", "max_attitude",
                   "rms_joints", "max_joints", "effort_forces", "effort_moments",
                   "effort_joints", "peak_tau", "peak_force", "peak_moment", "saturated",
                   "chattering", "x_tilde_inf", "rtf")
#: the ones where larger is worse, listed in worst.csv
WORST_METRICS = ("rms_position", "max_position", "rms_attitude", "max_attitude",
                 "rms_joints", "max_joints", "peak_tau", "peak_force", "peak_moment", "saturated",
                 "chattering")
WORST_COUNT = 3


def applicable_metrics(plan) -> list[str]:
    """SUMMARY_METRICS less the joint errors when no sample has an arm and x_tilde_inf
    when none uses L1."""
    arm = any(len(s.scenario.resolved["plant"]["eta0"]) > 6 for s in plan.tasks)
    l1 = any(s.controller == "l1" for s in plan.tasks)
    return [m for m in SUMMARY_METRICS
            if (arm or not m.endswith("_joints")) and (l1 or m != "x_tilde_inf")]


def is_flagged(row: dict) -> bool:
    """A completed row that breaks a rule of orchestrator.metrics.FLAGS: its numbers are
    not a result."""
    return row["status"] == "completed" and number(row.get("flags", "")) > 0


def flagged(rows: list[dict]) -> int:
    """How many completed rows break a rule of orchestrator.metrics.FLAGS."""
    return sum(1 for r in rows if is_flagged(r))


def summarise(plan, out: str | Path, rows: list[dict] | None = None,
              fmt: str = DEFAULT_FORMAT) -> dict:
    """The summary files and figures from runs.csv: a grid's comparison (orchestrator.
    batch.compare), a campaign's summary.csv, worst.csv and box_<metric> figures; returns
    {"groups": [...], "worst": [...], "figures": [...]} (and a grid's "rows", "markdown")."""
    out = Path(out)
    rows = read_runs(out / RUNS) if rows is None else rows
    if plan.kind == "grid":
        from .compare import write_comparison
        return write_comparison(plan, rows, out, fmt)
    return _campaign_summary(plan, out, rows, fmt)


def _campaign_summary(plan, out: Path, rows: list[dict], fmt: str) -> dict:
    order = {s.id: k for k, s in enumerate(plan.tasks)}
    rows = sorted(rows, key=lambda r: order.get(r["sample_id"], len(order)))
    groups: dict = {}
    for s in plan.tasks:                          # plan order: controllers as planned
        groups.setdefault((s.controller, s.condition), [])
    for r in rows:
        groups.setdefault((r["controller"], r["condition"]), []).append(r)
    metrics = applicable_metrics(plan)
    summary = []
    for (ctrl, cond), rs in groups.items():
        ok = [r for r in rs if r["status"] == "completed"]
        results = [r for r in ok if not is_flagged(r)]     # the statistics: results only
        for m in metrics:
            vals = np.array([number(r[m]) for r in results])
            vals = vals[np.isfinite(vals)]
            stats = ({"mean": float(vals.mean()), "median": float(np.median(vals)),
                      "p95": float(np.percentile(vals, 95)), "max": float(vals.max())}
                     if len(vals) else dict.fromkeys(("mean", "median", "p95", "max"),
                                                     math.nan))
            summary.append({"controller": ctrl, "condition": cond, "metric": m,
                            "unit": unit(m), "samples": len(rs),
                            "failed": len(rs) - len(ok), "not_a_result": flagged(ok),
                            "n": len(vals), **stats})

    def w(tmp):
        with open(tmp, "w", newline="") as fh:
            wr = csv.writer(fh)
            cols = ["controller", "condition", "metric", "unit", "samples", "failed",
                    "not_a_result", "n", "mean", "median", "p95", "max"]
            wr.writerow(cols)
            for s in summary:
                wr.writerow([csv_field(s[c]) for c in cols])
    atomic_write(out / SUMMARY_CSV, w)

    worst = []
    ok = [r for r in rows if r["status"] == "completed"]
    for m in WORST_METRICS:
        ranked = sorted((r for r in ok if math.isfinite(number(r[m]))),
                        key=lambda r: -number(r[m]))[:WORST_COUNT]
        for k, r in enumerate(ranked):
            worst.append({"metric": m, "rank": k + 1, "sample_id": r["sample_id"],
                          "controller": r["controller"], "condition": r["condition"],
                          "value": number(r[m]), "status": r["status"], "message": "",
                          "factors": "; ".join(f"{p} = {r[p]}" for p in
                                               plan.factor_paths)})
    for r in rows:
        if r["status"] != "completed":
            worst.append({"metric": "failed", "rank": "", "sample_id": r["sample_id"],
                          "controller": r["controller"], "condition": r["condition"],
                          "value": number(r["sim_time"]), "status": r["status"],
                          "message": r["message"],
                          "factors": "; ".join(f"{p} = {r[p]}" for p in
                                               plan.factor_paths)})

    def ww(tmp):
        with open(tmp, "w", newline="") as fh:
            cols = ["metric", "rank", "sample_id", "controller", "condition", "value",
                    "status", "factors", "message"]
            wr = csv.writer(fh)
            wr.writerow(cols)
            for x in worst:
                wr.writerow([csv_field(x[c]) for c in cols])
    atomic_write(out / WORST_CSV, ww)
    figures = box_plots(plan, out, groups, metrics, fmt)
    return {"groups": summary, "worst": worst, "figures": figures}


def _short(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    return fmt(v)


def report(plan, result: dict) -> list[str]:
    """The end-of-campaign lines: counts, a per-controller x condition table, the worst
    cases and the failures."""
    lines = [f"{plan.kind} {plan.name}: {result['status']}: {result['recorded']} of "
             f"{result['planned']} {plan.unit} recorded ({result['completed']} completed, "
             f"{result['failed']} failed); {result['ran']} run in this session, "
             f"{result['wall_time']:.1f} s; results in {result['out']}/"]
    by = {}
    for g in result["groups"]:
        by.setdefault((g["controller"], g["condition"]), {})[g["metric"]] = g
    cols = [m for m in ("rms_position", "rms_attitude", "rms_joints", "peak_tau",
                        "saturated") if any(g["metric"] == m and g["n"]
                                            for g in result["groups"])]
    width = max([len(f"{c} {d}") for c, d in by] + [20])
    if by:                          # a grid's table is its comparison, printed apart
        lines.append(f"  {'controller, condition':<{width + 1}} {'n':>3} {'fail':>4}  "
                     + "  ".join(f"{m + ' med/max':>22}" for m in cols))
    for (c, d), ms in by.items():
        any_m = next(iter(ms.values()))
        cells = []
        for m in cols:
            g = ms.get(m)
            cells.append(f"{g['median']:10.4g} /{g['max']:10.4g}" if g and g["n"]
                         else f"{'-':>22}")
        lines.append(f"  {c + ', ' + d:<{width + 1}} {any_m['samples']:>3} "
                     f"{any_m['failed']:>4}  " + "  ".join(f"{x:>22}" for x in cells))
    sampled = [f.path for f in plan.factors if not f.gridded]
    by_id = {s.id: s for s in plan.tasks}
    for w in result["worst"]:
        if w["rank"] != 1 or not w["value"] > 0:
            continue
        s = by_id.get(w["sample_id"])
        draws = ", ".join(f"{p} = {_short(s.factors[p])}" for p in sampled) if s else ""
        lines.append(f"  worst {w['metric']}: {w['value']:.4g} in sample {w['sample_id']} "
                     f"({w['controller']}, {w['condition']}" + (f"; {draws}" if draws else "")
                     + ")")
    fails = [w for w in result["worst"] if w["metric"] == "failed"]
    for w in fails[:10]:
        lines.append(f"  failed {w['sample_id']} ({w['controller']}, {w['condition']}): "
                     f"{w['message']}")
    if len(fails) > 10:
        lines.append(f"  ... {len(fails) - 10} more failures in {WORST_CSV}")
    return lines
