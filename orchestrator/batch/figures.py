"""The batch's figures, every one through orchestrator.plots.save (``--format``): a
campaign's box plots per metric, a grid's grouped bars (linear axes from zero). Axes carry
the metric's unit, from its description (orchestrator.metrics.HEADLINE); legends sit
outside the data."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..plots import save
from .store import METRICS, number


def unit(metric: str) -> str:
    """The unit of a runs.csv metric: the last parenthesised group of its description
    ("dimensionless" when it has none)."""
    text = METRICS[metric].rstrip()
    if not text.endswith(")"):
        return "dimensionless"
    depth = 0
    for k in range(len(text) - 1, -1, -1):
        depth += {")": 1, "(": -1}.get(text[k], 0)
        if depth == 0:
            return text[k + 1:-1]
    return "dimensionless"


def label(metric: str) -> str:
    """An axis label: the metric's name and its unit."""
    return f"{metric} ({unit(metric)})"


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _legend(ax, handles, names) -> None:
    ax.legend(handles, names, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8,
              borderaxespad=0.0, title="controller", title_fontsize=8)


def _remove(out: Path, stem: str, fmt: str) -> None:
    (out / f"{stem}.{fmt}").unlink(missing_ok=True)


def box_plots(plan, out: Path, groups: dict, metrics: list[str], fmt: str) -> list[str]:
    """box_<metric>.<fmt>: one box per controller x condition of the completed samples."""
    plt = _pyplot()
    controllers = list(dict.fromkeys(c for c, _ in groups))
    written = []
    for m in metrics:
        data, labels, colours = [], [], []
        for (ctrl, cond), rs in groups.items():
            vals = np.array([number(r[m]) for r in rs if r["status"] == "completed"])
            data.append(vals[np.isfinite(vals)])
            short = "\n".join(key.split(".")[-1] + "=" + value for key, _, value in
                              (part.partition("=") for part in cond.split(", ")))
            labels.append(f"{ctrl}\n{short}" if cond != "all" else ctrl)
            colours.append(f"C{controllers.index(ctrl) % 10}")
        if not any(len(d) for d in data):
            _remove(out, f"box_{m}", fmt)
            continue
        fig, ax = plt.subplots(figsize=(max(5.0, 0.9 * len(data) + 2), 4.2))
        parts = ax.boxplot([d if len(d) else [np.nan] for d in data], showfliers=True,
                           patch_artist=True)
        for patch, c in zip(parts["boxes"], colours):
            patch.set_facecolor(c)
            patch.set_alpha(0.45)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7,
                      rotation=30 if len(labels) > 6 else 0)
        ax.set_xlabel("controller, condition", fontsize=8)
        ax.set_ylabel(label(m), fontsize=8)
        n = sum(len(d) for d in data)
        ax.set_title(f"{plan.kind} {plan.name}: {m} ({n} completed samples)\n"
                     f"{METRICS[m]}", fontsize=8)
        ax.grid(axis="y", alpha=0.3)
        handles = [parts["boxes"][colours.index(f"C{k % 10}")]
                   for k in range(len(controllers))]
        _legend(ax, handles, controllers)
        written.append(save(fig, out / f"box_{m}", fmt))
    return written


#: the grid's bar charts: the metric of each (a runs.csv column)
BAR_METRICS = ("rms_position", "effort_forces", "chattering")


def bars(plan, rows: list[dict], out: Path, fmt: str) -> list[str]:
    """comparison_<metric>.<fmt>: per vehicle a panel, per condition a group, per
    controller a bar, labelled with its value; linear axes from zero (a cell without the
    metric, not recorded or failed before it had one, has no bar)."""
    plt = _pyplot()
    vehicles = list(dict.fromkeys(r["vehicle"] for r in rows))
    conds = list(plan.conditions)
    ctrls = list(dict.fromkeys(r["controller"] for r in rows))
    written = []
    for metric in BAR_METRICS:
        fig, axes = plt.subplots(1, len(vehicles), figsize=(5.5 * len(vehicles) + 1.5, 3.8),
                                 squeeze=False)
        width = 0.8 / len(ctrls)
        for ax, v in zip(axes[0], vehicles):
            handles = []
            for k, c in enumerate(ctrls):
                vals = [next((number(r.get(metric, "")) for r in rows if r["vehicle"] == v
                              and r["controller"] == c and r["condition"] == cond), np.nan)
                        for cond in conds]
                bar = ax.bar(np.arange(len(conds)) + (k - (len(ctrls) - 1) / 2) * width,
                             vals, width, color=f"C{k % 10}")
                # each bar's value on it: a bar too small to see on the linear axis is
                # still read (e.g. 2.7e-06 m next to 0.43 m)
                ax.bar_label(bar, labels=["" if not np.isfinite(x) else f"{x:.2g}"
                                          for x in vals], fontsize=6.5, padding=2,
                             rotation=90)
                handles.append(bar)
            ax.set_xticks(np.arange(len(conds)), conds, rotation=15, fontsize=8)
            ax.set_xlabel("condition")
            top = max((b.get_height() for h in handles for b in h
                       if np.isfinite(b.get_height())), default=0.0)
            ax.set_ylim(0.0, 1.2 * top if top > 0 else 1.0)   # room for the labels
            ax.set_title(v)
            ax.set_ylabel(label(metric))
            ax.grid(alpha=0.3, axis="y")
        _legend(axes[0][-1], handles, [c.upper() for c in ctrls])
        fig.suptitle(f"grid {plan.name}: {METRICS[metric]}", fontsize=9)
        written.append(save(fig, out / f"comparison_{metric}", fmt))
    return written
