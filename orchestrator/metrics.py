"""Tracking and control metrics (CONTROL.md §5), accumulated over every base step.

Fed in chunks of consecutive base steps (``update``), so a long run needs no full-rate
record. Definitions (h the base step, samples m = 1..n after each step; the command
recorded at t_m is the one held over the step that ended at t_m):

* e = eta - eta_d with the angular entries (index >= 3: Euler angles, joints) wrapped to
  (-pi, pi]; per DOF: ``rms`` = sqrt(mean e^2), ``iae`` = sum |e| h, ``max_abs`` = max |e|,
  over the whole run and ``after_settling`` (t > settling_time);
* grouped (position m, attitude rad, joints rad): the same of the Euclidean norm of the
  group's error vector;
* per input channel: ``effort`` = sum tau^2 h (N^2 s or (N m)^2 s), ``peak`` = max |tau|,
  ``tv_per_s`` = sum |tau_m - tau_{m-1}| / duration (chattering), ``saturated`` = fraction
  of steps with |tau_unsat| > tau_max (a controller without a ``tau_unsat`` output: of
  steps with |tau| at tau_max, the limits it clips to);
* for L1: ``x_tilde_inf`` = max ||x_hat - x||_inf; the design's lambda = L ||G||_L1 is added
  by the caller (``runner.run(l1_design=...)``, from analysis.l1_check.design_metrics);
* ``wall_per_sim_s``: wall-clock seconds per simulated second (start-up excluded).

What has no samples is not measured, never 0: a window without samples (nothing after the
settling time) gives null values; a run that completed no step has no ``error``,
``command`` or ``x_tilde_inf`` at all, and ``not_measured`` says so.
"""

from __future__ import annotations

import math

import numpy as np

from uvms.conventions import wrap_angle

GROUPS = {"position": slice(0, 3), "attitude": slice(3, 6), "joints": slice(6, None)}


class _Window:
    def __init__(self, n: int, ngroups: int):
        self.count = 0
        self.sq = np.zeros(n)
        self.abs = np.zeros(n)
        self.max = np.zeros(n)
        self.gsq = np.zeros(ngroups)
        self.gabs = np.zeros(ngroups)
        self.gmax = np.zeros(ngroups)

    def add(self, e: np.ndarray, g: np.ndarray, h: float) -> None:
        if not len(e):
            return
        self.count += len(e)
        self.sq += np.sum(e * e, axis=0)
        a = np.abs(e)
        self.abs += np.sum(a, axis=0) * h
        self.max = np.maximum(self.max, a.max(axis=0))
        self.gsq += np.sum(g * g, axis=0)
        self.gabs += np.sum(g, axis=0) * h
        self.gmax = np.maximum(self.gmax, g.max(axis=0))

    def result(self, groups: list[str]) -> dict:
        if not self.count:          # nothing measured: null, not 0
            return {"samples": 0,
                    "per_dof": {k: [None] * len(self.sq) for k in ("rms", "iae", "max_abs")},
                    "grouped": {g: {"rms": None, "iae": None, "max_abs": None}
                                for g in groups}}
        n = self.count
        rms = np.sqrt(self.sq / n)
        grms = np.sqrt(self.gsq / n)
        return {"samples": self.count,
                "per_dof": {"rms": rms.tolist(), "iae": self.abs.tolist(),
                            "max_abs": self.max.tolist()},
                "grouped": {g: {"rms": float(grms[k]), "iae": float(self.gabs[k]),
                                "max_abs": float(self.gmax[k])}
                            for k, g in enumerate(groups)}}


class Metrics:
    """Streaming accumulator. ``tau_max``: the actuator limits (N values)."""

    def __init__(self, ndof: int, h: float, settling_time: float, tau_max, l1: bool, *,
                 tracking: bool = True, command: bool = True):
        self.ndof, self.h, self.settling = ndof, h, settling_time
        #: what the system has to measure (a user's plant or controller may lack the
        #: signals): the tracking error needs eta and eta_d, the command metrics tau
        self.tracking, self.command = tracking, command
        self.tau_max = np.asarray(tau_max, dtype=float)
        self.groups = [g for g, s in GROUPS.items() if len(range(ndof)[s])]
        self.whole = _Window(ndof, len(self.groups))
        self.settled = _Window(ndof, len(self.groups))
        self.effort = np.zeros(ndof)
        self.peak = np.zeros(ndof)
        self.tv = np.zeros(ndof)
        self.sat = np.zeros(ndof)
        self.steps = 0
        self.sat_at_limit = False
        self.prev_tau = None
        self.l1 = l1
        self.x_tilde = 0.0

    def update(self, t, eta, eta_d, tau, tau_unsat, x_tilde_norm=None) -> None:
        """Add base-step samples: arrays of shape (k,) for t and (k, N) for the rest (None
        for what the system does not have: see ``tracking``, ``command``)."""
        if not len(t):
            return
        self.steps += len(t)
        if self.l1 and x_tilde_norm is not None:
            self.x_tilde = max(self.x_tilde, float(np.max(x_tilde_norm)))
        if self.tracking:
            e = eta - eta_d
            e[:, 3:] = wrap_angle(e[:, 3:])
            g = np.stack([np.linalg.norm(e[:, GROUPS[name]], axis=1)
                          for name in self.groups], axis=1)
            self.whole.add(e, g, self.h)
            after = t > self.settling + 1e-12
            self.settled.add(e[after], g[after], self.h)
        if not self.command:
            return
        self.effort += np.sum(tau * tau, axis=0) * self.h
        self.peak = np.maximum(self.peak, np.abs(tau).max(axis=0))
        prev = tau[:1] if self.prev_tau is None else self.prev_tau[None, :]
        self.tv += np.abs(np.diff(np.vstack([prev, tau]), axis=0)).sum(axis=0)
        self.prev_tau = tau[-1].copy()
        if tau_unsat is not None:
            self.sat += np.sum(np.abs(tau_unsat) > self.tau_max * (1 + 1e-12), axis=0)
        else:       # a controller that clips its own command and reports nothing else
            self.sat += np.sum(np.abs(tau) >= self.tau_max * (1 - 1e-12), axis=0)
            self.sat_at_limit = True

    def result(self, *, wall_time: float | None = None, extra: dict | None = None) -> dict:
        duration = self.steps * self.h
        out = {
            "definitions": "see orchestrator/metrics.py; e = eta - eta_d, angles wrapped",
            "simulated_time": duration,
            "settling_time": self.settling,
        }
        if not self.steps:
            out["not_measured"] = ("error and command: the run completed no step, so there "
                                   "are no samples to measure")
            if self.l1:
                out["l1"] = dict(extra or {})
            return out
        if self.tracking:
            out["error"] = {"whole_run": self.whole.result(self.groups),
                            "after_settling": self.settled.result(self.groups)}
        if self.command:
            out["command"] = {
                "effort": self.effort.tolist(), "peak": self.peak.tolist(),
                "tv_per_s": (self.tv / duration if duration else self.tv).tolist(),
                "saturated_fraction": (self.sat / max(self.steps, 1)).tolist(),
                "saturated_counts": ("steps with the command at its limits (the controller "
                                     "reports no tau_unsat)" if self.sat_at_limit else
                                     "steps with |tau_unsat| beyond the limits"),
                "tau_max": self.tau_max.tolist()}
        missing = [k for k, have in (("error", self.tracking), ("command", self.command))
                   if not have]
        if missing:
            out["not_measured"] = (f"{' and '.join(missing)}: the system has no "
                                   + ("plant output eta or reference output eta_d"
                                      if not self.tracking else "")
                                   + (" and no " if len(missing) == 2 else "")
                                   + ("command (a controller output tau, or a source of "
                                      "the plant's input tau)" if not self.command else "")
                                   + " under those names (a user unit's signals map "
                                   "names them)")
        if self.l1:
            out["l1"] = {"x_tilde_inf": self.x_tilde, **(extra or {})}
        if wall_time is not None and duration:
            out["wall_per_sim_s"] = wall_time / duration
        return out


#: the headline numbers of a run (a comparison table's row, a campaign's runs.csv columns):
#: name -> description (unit). Errors after settling_time.
HEADLINE = {
    "rms_position": "RMS of the position error norm after settling (m)",
    "max_position": "max position error norm after settling (m)",
    "rms_attitude": "RMS of the attitude error norm after settling (rad)",
    "max_attitude": "max attitude error norm after settling (rad)",
    "rms_joints": "RMS of the joint error norm after settling (rad)",
    "max_joints": "max joint error norm after settling (rad)",
    "effort": "sum over channels of sum tau^2 h (N^2 s, (N m)^2 s)",
    "peak_tau": "max |tau| over channels (N or N m)",
    "peak_force": "max |tau| over the force channels 1-3 (N)",
    "saturated": "fraction of steps saturated, worst channel",
    "chattering": "total variation of tau per second, worst channel (N/s or N m/s)",
    "x_tilde_inf": "L1 only: max ||x_hat - x||_inf",
    "sim_time": "simulated time reached (s)",
}


def headline(metrics: dict) -> dict:
    """The HEADLINE numbers of a run from its metrics (``Metrics.result``, metrics.json);
    NaN where absent (no joints, not L1, nothing after the settling time)."""
    out = dict.fromkeys(HEADLINE, math.nan)
    if not metrics.get("simulated_time"):
        return out
    out["sim_time"] = metrics["simulated_time"]
    err = metrics.get("error", {}).get("after_settling", {"samples": 0})
    if err["samples"]:
        for g, v in err["grouped"].items():
            out[f"rms_{g}"], out[f"max_{g}"] = v["rms"], v["max_abs"]
    c = metrics.get("command")
    if c is not None:
        out.update(effort=float(sum(c["effort"])), peak_tau=float(max(c["peak"])),
                   peak_force=float(max(c["peak"][:3])),
                   saturated=float(max(c["saturated_fraction"])),
                   chattering=float(max(c["tv_per_s"])))
    if "l1" in metrics and "x_tilde_inf" in metrics["l1"]:
        out["x_tilde_inf"] = metrics["l1"]["x_tilde_inf"]
    return out
