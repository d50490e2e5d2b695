"""Robustness campaigns: one base scenario, sampled or gridded factors, every sample a task
on Dask (a local cluster of worker processes by default, an existing scheduler when given).

Campaign file (TOML)
    ``name`` (default: the file name), ``description``;
    ``base = "path/to/scenario.toml"`` (relative to the campaign file) and/or an inline
    ``[scenario]`` table: the scenario every sample starts from (``[scenario]`` is merged
    over the base, table by table);
    ``duration`` (s): replaces the scenario's duration;
    ``samples`` (int >= 1, default 1): random draws per grid point;
    ``seed`` (int >= 0, default 0): the campaign seed; the sample list is a function of the
    file alone (draw d of factor F uses the stream ``(seed, d, crc32(F))``: adding a
    factor or more samples leaves the other draws unchanged, and every grid point sees the
    same draws, common random numbers for paired comparisons);
    ``timeout`` (wall seconds per sample, > 0, optional): a sample still running after it
    (initialisation and stepping; a worker's one-off instantiation of the FMUs is not
    counted) is stopped at its next step and recorded as failed ("timeout ...").
``[factors]``
    One entry per scenario key, by dotted path (``uncertainty.delta_rho``,
    ``plant.drag_scale``, ``plant.current``, ``disturbance.seed``, ``controller.type``,
    ``controller.Kp``, top-level ``seed`` ...), written as a TOML dotted key or a quoted
    one. Each is a table with one of:
    ``uniform = [low, high]``, ``normal = [mean, std]`` (optionally ``clip = [low,
    high]``), ``integers = [low, high]`` (inclusive), ``choice = [v1, v2, ...]`` (sampled;
    the bounds may be lists for vector keys: ``plant.current = {uniform = [[0, 0, 0],
    [0.2, 0.2, 0]]}``) or ``grid = [v1, v2, ...]`` (every value: the campaign is the full
    product of the grids, times ``samples`` draws of the sampled factors).
Samples are ``<draw>-<grid point>`` (``0003-02``); every one is validated as a scenario
before anything runs. The *controller* of a sample is its controller type; its
*condition* the values of the gridded factors other than ``controller.type`` (``all``
when there are none): the summary groups by controller x condition.

Outputs (``out``)
    ``campaign.json`` (the campaign as resolved, the path and sha256 of every FMU the plan
    uses, versions, status, counts, one entry per session); ``samples.csv`` (the plan); ``runs.csv``, one row appended and flushed as
    each sample finishes (sample id, factors, key metrics, status, message, wall time,
    worker); ``metrics.jsonl`` (each sample's full metrics.json, one JSON line);
    ``summary.csv`` (per controller x condition and metric: count, failures, mean,
    median, p95, max over the completed samples); ``worst.csv`` (the worst samples per
    metric, every failed one); ``box_<metric>.png``. Running the same campaign into the
    same folder resumes: only the samples not in runs.csv run. Results recorded for a
    different sample definition or other FMU files are never mixed in (``CampaignError``;
    a worker also refuses FMU files changed since the campaign started) unless ``force``
    (the folder's campaign files are deleted and everything runs again).

Execution (spec/FMI.md "Dask with FMU workloads")
    Worker processes with one thread (the FMUs hold the GIL); a ``WorkerPlugin`` per
    campaign enables faulthandler, points the worker's temporary files (fmpy's extraction
    folders) into its local directory, lays out the FMU files (paths on a local cluster;
    the bytes, shipped inside the plugin, for a remote scheduler) and keeps one set of
    units per system structure (backend, preset, instance kinds, links), reset and reused
    across that worker's tasks (``runner.run(units=...)``). A worker killed mid-task is
    restarted by its nanny and its task rerun elsewhere; a task that kills
    ``ALLOWED_FAILURES + 1`` workers comes back as ``KilledWorker`` and is recorded as
    failed. Each result is written when it arrives, then its future is released. A
    timeout is checked after every base step (``runner.run(timeout=...)``): a sample that
    hangs inside one FMU call is not stopped. The units are never freed under a running
    task (a worker closed mid-sample after Ctrl-C segfaulted otherwise).
"""

from __future__ import annotations

import copy
import csv
import hashlib
import io
import itertools
import json
import math
import os
import sys
import time
import tomllib
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from distributed.diagnostics.plugin import WorkerPlugin

from . import folders
from . import scenario as scn
from .metrics import HEADLINE, headline
from .results import OutputError, atomic_write, signals_held
from .defaults import BACKENDS, DEFAULT_FMU_DIR
from .scenario import Scenario, ScenarioError

#: a task that kills this many workers + 1 is given up (KilledWorker; FMI.md: default 3)
ALLOWED_FAILURES = 1
DIST_KINDS = ("uniform", "normal", "integers", "choice", "grid")
TOP_KEYS = {"name", "description", "base", "scenario", "factors", "samples", "seed",
            "timeout", "duration"}
#: scenario keys that cannot be factors (the campaign sets duration; names are per sample)
NOT_FACTORS = {"name", "description", "duration", "connections", "order", "outputs"}
SECTIONS = {"controller", "nominal", "uncertainty", "plant", "reference", "disturbance"}

RUNS, METRICS_JSONL, CAMPAIGN_JSON = "runs.csv", "metrics.jsonl", "campaign.json"
#: rows of runs.csv that do not parse (a disk or an editor damaged them) are moved here,
#: byte for byte, with their line number; their samples run again
REJECTED = "runs.rejected.csv"
SAMPLES_CSV, SUMMARY_CSV, WORST_CSV = "samples.csv", "summary.csv", "worst.csv"

#: runs.csv metric columns: name -> description (unit): a run's headline numbers
#: (orchestrator.metrics.HEADLINE) and the task's speed
METRICS = {**HEADLINE,
           "rtf": "real-time factor of the stepping loop",
           "wall_time": "wall seconds of the task (set-up included)"}
#: the metrics summarised and plotted (the rest are bookkeeping)
SUMMARY_METRICS = ("rms_position", "max_position", "rms_attitude", "max_attitude",
                   "rms_joints", "max_joints", "effort", "peak_tau", "saturated",
                   "chattering", "x_tilde_inf", "rtf")
#: the ones where larger is worse, listed in worst.csv
WORST_METRICS = ("rms_position", "max_position", "rms_attitude", "max_attitude",
                 "rms_joints", "max_joints", "peak_tau", "saturated", "chattering")
WORST_COUNT = 3
#: most samples per campaign (samples x grid points): each is validated as a scenario
#: before anything runs (~4 ms each, so 40 s at most) and is a row of runs.csv
MAX_SAMPLES = 10_000


class CampaignError(ScenarioError):
    """A campaign file is invalid, or the output folder holds results of a different
    campaign: the message names the key path (or the sample), the value, what is allowed.
    A ValueError: the CLI exits with code 2."""


class CampaignRunError(RuntimeError):
    """The campaign could not run (scheduler unreachable, workers missing the package)."""


# ---- the campaign file ---------------------------------------------------------------------
@dataclass(frozen=True)
class Factor:
    path: str
    """Scenario key, dotted (``uncertainty.delta_rho``)."""
    kind: str
    """One of DIST_KINDS."""
    args: tuple
    """uniform/normal/integers: (a, b); choice/grid: the values."""
    clip: tuple | None = None
    """normal only: (low, high)."""

    @property
    def gridded(self) -> bool:
        return self.kind == "grid"

    def draw(self, rng: np.random.Generator):
        """One sampled value (plain Python: float, int, list or a choice's value)."""
        if self.kind == "choice":
            return copy.deepcopy(self.args[int(rng.integers(len(self.args)))])
        if self.kind == "integers":
            return int(rng.integers(self.args[0], self.args[1], endpoint=True))
        a, b = (np.asarray(x, dtype=float) for x in self.args)
        x = rng.uniform(a, b) if self.kind == "uniform" else rng.normal(a, b)
        if self.clip is not None:
            x = np.clip(x, self.clip[0], self.clip[1])
        return x.tolist() if np.ndim(x) else float(x)

    def spec(self) -> dict:
        d = {self.kind: list(self.args)}
        if self.clip is not None:
            d["clip"] = list(self.clip)
        return d


@dataclass(frozen=True)
class Sample:
    id: str
    """``<draw>-<grid point>``, e.g. ``0003-02``."""
    draw: int
    grid_point: int
    factors: dict
    """Factor path -> value of this sample."""
    scenario: Scenario
    controller: str
    condition: str
    hash: str
    """Of the resolved scenario (name excluded) and the timeout: identifies the sample in
    runs.csv across sessions."""


@dataclass(frozen=True)
class Campaign:
    name: str
    description: str
    source: str
    base: str | None
    scenario: dict
    """The scenario every sample starts from (base merged with [scenario])."""
    factors: tuple
    samples: int
    seed: int
    timeout: float | None
    duration: float | None
    plan: tuple
    """Every Sample, in running order (draw-major: early results cover every grid point)."""
    grid_points: int
    resolved: dict = field(default_factory=dict)

    @property
    def factor_paths(self) -> list[str]:
        return [f.path for f in self.factors]


def _where(path: str) -> str:
    return f"campaign key {path}"


def _num(path: str, v, *, integer: bool = False):
    return scn.check_number(_where(path), v, integer=integer, error=CampaignError)


def _bound(path: str, v):
    """A number or a list of numbers (vector keys)."""
    if isinstance(v, list):
        if not v:
            raise CampaignError(f"{_where(path)} = []: a number or a non-empty list of numbers")
        return [_num(f"{path}[{i + 1}]", x) for i, x in enumerate(v)]
    return _num(path, v)


def _pair(path: str, v, what: str) -> tuple:
    if not isinstance(v, list) or len(v) != 2:
        raise CampaignError(f"{_where(path)} = {v!r}: a list of two values [{what}] is "
                            "required")
    a, b = _bound(f"{path}[1]", v[0]), _bound(f"{path}[2]", v[1])
    la = len(a) if isinstance(a, list) else None
    lb = len(b) if isinstance(b, list) else None
    if la is not None and lb is not None and la != lb:
        raise CampaignError(f"{_where(path)} = {v!r}: both bounds must have the same length "
                            f"({la} and {lb} values)")
    return a, b


def _factor(path: str, spec: dict) -> Factor:
    where = f"factors.{path}"
    kinds = [k for k in spec if k in DIST_KINDS]
    extra = [k for k in spec if k not in DIST_KINDS and k != "clip"]
    if len(kinds) != 1 or extra:
        raise CampaignError(f"{_where(where)} = {spec!r}: a factor is a table with exactly one "
                            "of " + ", ".join(DIST_KINDS) + " (and clip = [low, high] with "
                            "normal), e.g. {uniform = [0.0, 0.25]}")
    kind = kinds[0]
    if "clip" in spec and kind != "normal":
        raise CampaignError(f"{_where(where + '.clip')}: clip is allowed with normal only")
    parts = path.split(".")
    top = parts[0]
    if top in NOT_FACTORS or top not in scn.TOP_KEYS:
        allowed = sorted((scn.TOP_KEYS - NOT_FACTORS))
        raise CampaignError(f"{_where(where)}: {top!r} is not a scenario key that a factor "
                            "can vary; allowed: " + ", ".join(allowed)
                            + (" (the campaign's own duration key sets the duration)"
                               if top == "duration" else ""))
    if (top in SECTIONS) != (len(parts) == 2) or len(parts) > 2 or not all(parts):
        raise CampaignError(f"{_where(where)}: a factor names one scenario key: "
                            "'<section>.<key>' (sections " + ", ".join(sorted(SECTIONS))
                            + ") or a top-level key (seed, settling_time, ...)")
    v = spec[kind]
    p = f"{where}.{kind}"
    if kind in ("choice", "grid"):
        if not isinstance(v, list) or not v:
            raise CampaignError(f"{_where(p)} = {v!r}: a non-empty list of values is required")
        return Factor(path, kind, tuple(v))
    if kind == "integers":
        if not isinstance(v, list) or len(v) != 2:
            raise CampaignError(f"{_where(p)} = {v!r}: [low, high] (integers, inclusive) is "
                                "required")
        a, b = _num(f"{p}[1]", v[0], integer=True), _num(f"{p}[2]", v[1], integer=True)
        if a > b:
            raise CampaignError(f"{_where(p)} = {v!r}: low must be <= high")
        if not -2**63 <= a <= b < 2**63:         # numpy draws 64-bit integers
            raise CampaignError(f"{_where(p)} = {v!r}: 64-bit integers are required")
        return Factor(path, kind, (a, b))
    a, b = _pair(p, v, "low, high" if kind == "uniform" else "mean, std")
    if kind == "uniform" and np.any(np.asarray(a) > np.asarray(b)):
        raise CampaignError(f"{_where(p)} = {v!r}: low must be <= high")
    if kind == "normal" and np.any(np.asarray(b) < 0):
        raise CampaignError(f"{_where(p)} = {v!r}: std must be >= 0")
    clip = None
    if "clip" in spec:
        clip = _pair(f"{where}.clip", spec["clip"], "low, high")
        if np.any(np.asarray(clip[0]) > np.asarray(clip[1])):
            raise CampaignError(f"{_where(where + '.clip')} = {spec['clip']!r}: low must be "
                                "<= high")
    return Factor(path, kind, (a, b), clip)


def _flatten_factors(table, prefix: str = "") -> list[Factor]:
    out = []
    for k, v in table.items():
        k = scn.show_key(k, dotted=True)   # a key with odd characters is no scenario key
        path = f"{prefix}.{k}" if prefix else k
        if not isinstance(v, dict):
            raise CampaignError(f"{_where('factors.' + path)} = {v!r}: a factor is a table, "
                                "e.g. {uniform = [0.0, 0.25]} or {grid = ['fbl', 'smc']}")
        if any(kind in v for kind in DIST_KINDS):
            out.append(_factor(path, v))
        elif not v:
            raise CampaignError(f"{_where('factors.' + path)} is an empty table")
        else:
            out += _flatten_factors(v, path)
    return out


def _set_path(d: dict, path: str, value) -> None:
    parts = path.split(".")
    for p in parts[:-1]:
        nxt = d.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise CampaignError(f"factor {path}: scenario key {p} is {nxt!r}, not a table")
        d = nxt
    d[parts[-1]] = copy.deepcopy(value)


def fmt(v) -> str:
    """A factor value as written in the CSV files and condition labels (exact: floats as
    their shortest round-trip repr, lists as JSON)."""
    if isinstance(v, str):
        return v
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return repr(v)


def _hash(resolved: dict, timeout: float | None) -> str:
    d = {k: v for k, v in resolved.items() if k not in ("name", "description")}
    text = json.dumps({"scenario": d, "timeout": timeout}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def load(path: str | Path) -> Campaign:
    """Read and validate a campaign file (and its base scenario); expand and validate every
    sample. Raises CampaignError (a ValueError) naming the key path or the sample."""
    path = Path(path)
    text = scn.read_text(path, "campaign file", CampaignError)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{path}: not valid TOML: {exc}") from None
    return from_dict(data, name=path.stem, source=str(path), root=path.parent)


def from_dict(data: dict, *, name: str = "campaign", source: str = "",
              root: str | Path = ".") -> Campaign:
    """Validate a campaign given as a (TOML-like) dict; ``root``: the folder ``base`` is
    relative to."""
    for k in data:
        if k not in TOP_KEYS:
            raise CampaignError(f"unknown {_where(scn.show_key(k))}; allowed keys: "
                                + ", ".join(sorted(TOP_KEYS)))
    name = data.get("name", name)
    description = data.get("description", "")
    for key, v in (("name", name), ("description", description)):
        if not isinstance(v, str):
            raise CampaignError(f"{_where(key)} = {v!r}: a string is required")
    # the default campaign folder results/<name>; samples are <name>-<draw>-<grid point>
    scn.check_name(_where("name"), name, max_length=scn.MAX_NAME - len("-00000-0000"),
                   error=CampaignError)
    base_path, scenario = data.get("base"), {}
    if base_path is not None:
        if not isinstance(base_path, str):
            raise CampaignError(f"{_where('base')} = {base_path!r}: a path (string) to a "
                                "scenario file, relative to the campaign file")
        full = Path(root) / base_path
        try:
            scenario = tomllib.loads(scn.read_text(full, "scenario file", CampaignError))
        except CampaignError as exc:
            raise CampaignError(f"{_where('base')} = {base_path!r}: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise CampaignError(f"{_where('base')} = {base_path!r}: {full} is not valid TOML: "
                                f"{exc}") from None
    inline = data.get("scenario", {})
    if not isinstance(inline, dict):
        raise CampaignError(f"{_where('scenario')} = {inline!r}: a table ([scenario]) is "
                            "required")
    if base_path is None and not inline:
        raise CampaignError("missing campaign key base (a scenario file) or [scenario] (an "
                            "inline scenario): the samples need a scenario to start from")
    scenario = scn.merge(scenario, inline)
    duration = raw = data.get("duration")
    if duration is not None:
        duration = _num("duration", duration)
        if not duration > 0:
            raise CampaignError(f"{_where('duration')} = {raw!r}: must be > 0 (s)")
        scenario["duration"] = duration
    samples = _num("samples", data.get("samples", 1), integer=True)
    if samples < 1:
        raise CampaignError(f"{_where('samples')} = {samples!r}: must be >= 1")
    seed = _num("seed", data.get("seed", 0), integer=True)
    if seed < 0:
        raise CampaignError(f"{_where('seed')} = {seed!r}: must be >= 0")
    timeout = raw = data.get("timeout")
    if timeout is not None:
        timeout = _num("timeout", timeout)
        if not timeout > 0:
            raise CampaignError(f"{_where('timeout')} = {raw!r}: must be > 0 (wall "
                                "seconds per sample)")
    ftable = data.get("factors", {})
    if not isinstance(ftable, dict):
        raise CampaignError(f"{_where('factors')} = {ftable!r}: a table ([factors]) is "
                            "required")
    factors = _flatten_factors(ftable)
    seen = set()
    for f in factors:
        if f.path in seen:
            raise CampaignError(f"{_where('factors.' + f.path)} is given twice")
        seen.add(f.path)

    grid = [f for f in factors if f.gridded]
    sampled = [f for f in factors if not f.gridded]
    planned = samples * math.prod(len(f.args) for f in grid)
    if planned > MAX_SAMPLES:
        raise CampaignError(f"{_where('samples')} = {samples!r} x "
                            f"{math.prod(len(f.args) for f in grid)} grid points = {planned} "
                            f"samples; at most {MAX_SAMPLES} are allowed per campaign")
    points = list(itertools.product(*[f.args for f in grid]))
    plan = []
    for d in range(samples):
        draws = {f.path: f.draw(np.random.default_rng([seed, d, zlib.crc32(f.path.encode())]))
                 for f in sampled}
        for g, point in enumerate(points):
            values = {f.path: copy.deepcopy(v) for f, v in zip(grid, point)}
            values.update(draws)
            values = {f.path: values[f.path] for f in factors}      # declaration order
            sid = f"{d:04d}-{g:02d}"
            data_s = copy.deepcopy(scenario)
            data_s.pop("name", None)                     # samples are <campaign>-<id>
            for p, v in values.items():
                _set_path(data_s, p, v)
            desc = ", ".join(f"{p} = {fmt(v)}" for p, v in values.items())
            try:
                sc = scn.from_dict(data_s, name=f"{name}-{sid}", source=source)
            except ScenarioError as exc:
                raise CampaignError(f"campaign {name}: sample {sid}"
                                    + (f" ({desc})" if desc else "")
                                    + f" is not a valid scenario: {exc}") from None
            if sc.settling_time >= sc.duration:
                raise CampaignError(
                    f"campaign {name}: sample {sid}: scenario key settling_time = "
                    f"{sc.settling_time:g} s >= duration = {sc.duration:g} s: the errors "
                    "after settling (the campaign's metrics) would be empty; set "
                    "settling_time (in [scenario]) below the duration")
            cond = ", ".join(f"{f.path}={fmt(values[f.path])}" for f in grid
                             if f.path != "controller.type") or "all"
            plan.append(Sample(sid, d, g, values, sc, sc.controller_law, cond,
                               _hash(sc.resolved, timeout)))
    resolved = {"name": name, "description": description, "source": source,
                "base": base_path, "samples": samples, "seed": seed, "timeout": timeout,
                "duration": duration,
                "factors": {f.path: f.spec() for f in factors},
                "scenario": scenario, "grid_points": len(points), "planned": len(plan),
                "fingerprint": hashlib.sha256("".join(s.id + s.hash for s in plan)
                                              .encode()).hexdigest()[:16]}
    return Campaign(name, description, source, base_path, scenario, tuple(factors),
                    samples, seed, timeout, duration, tuple(plan), len(points), resolved)


# ---- worker side ---------------------------------------------------------------------------
class _WorkerState:
    """What a worker keeps between the tasks of one campaign: the FMU folder and the units
    by system structure. ``lock`` is held by the task using the units."""

    def __init__(self, fmu_dir: str | None):
        import threading
        self.fmu_dir = fmu_dir
        self.units: dict = {}
        self.lock = threading.Lock()
        self.closed = False

    def close(self) -> None:
        """Free the units, unless a task is using them (the worker closes while a sample
        runs, e.g. after Ctrl-C: freeing them under it crashed the worker, measured); that
        task frees them when it ends, or the process exits first."""
        self.closed = True
        if self.lock.acquire(blocking=False):
            try:
                self.free()
            finally:
                self.lock.release()

    def free(self) -> None:
        for units in self.units.values():
            for u in units.values():
                try:
                    u.close()
                except Exception:  # noqa: BLE001 - free the others
                    pass
        self.units.clear()


class CampaignPlugin(WorkerPlugin):
    """Per-worker set-up of a campaign (registered once, run on every worker, also on
    workers that join or are restarted later).

    ``fmu_dir``: the FMU folder as the workers see it (a local cluster), or ``fmu_files``:
    {``<preset>/<kind>.fmu``: bytes}, written once per worker process into a folder named
    by their hash under the worker's local directory (a remote cluster). ``local``: the
    workers are this campaign's own (a local cluster): they ignore SIGINT, so a Ctrl-C in
    the terminal stops the client (which records, summarises and closes the cluster)
    instead of printing a traceback per worker."""

    idempotent = False

    def __init__(self, name: str, *, fmu_dir: str | None = None,
                 fmu_files: dict | None = None, local: bool = False):
        self.name = name
        self.fmu_dir = fmu_dir
        self.fmu_files = fmu_files
        self.local = local
        self.state = None

    def setup(self, worker):
        import faulthandler
        import signal
        import tempfile
        import threading
        faulthandler.enable(all_threads=True)       # a segfault leaves a trace on stderr
        if self.local and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        scratch = Path(worker.local_directory)
        # fmpy extracts every FMU into a new temporary folder and never deletes it after
        # a kill: inside the worker's directory, dask removes it with the worker
        tempfile.tempdir = str(scratch)
        fmu_dir = self.fmu_dir
        if self.fmu_files:
            digest = hashlib.sha256()
            for k in sorted(self.fmu_files):
                digest.update(k.encode())
                digest.update(self.fmu_files[k])
            # one folder per content, per process: the extraction of an FMU path is cached
            # for the process's life (orchestrator.fmi), so it must stay the same path
            folder = scratch / f"uvms-fmus-{digest.hexdigest()[:12]}"
            for k, data in self.fmu_files.items():
                p = folder / k
                if not p.is_file():     # workers on one host may lay it out at once
                    p.parent.mkdir(parents=True, exist_ok=True)
                    atomic_write(p, lambda tmp, data=data: Path(tmp).write_bytes(data))
            fmu_dir = str(folder)
        self.state = _WorkerState(fmu_dir)

    def teardown(self, worker):
        if self.state is not None:
            self.state.close()


def run_sample(task: dict) -> dict:
    """The Dask task: run one sample on this worker, reusing its units. Never raises for a
    failed run (the outcome is in the returned row)."""
    t0 = time.perf_counter()
    where = f"pid {os.getpid()}"
    try:
        from distributed import get_worker
        worker = get_worker()
    except (ImportError, ValueError):       # not in a Dask worker: serial use
        state = _LOCAL.setdefault(task["fmu_dir"], _WorkerState(task["fmu_dir"]))
    else:
        plugin = worker.plugins.get(task["plugin"])
        state = getattr(plugin, "state", None)
        where = f"{worker.address} (pid {os.getpid()})"
        if state is None:
            raise RuntimeError(f"the campaign's worker plugin {task['plugin']} is not set "
                               f"up on {where}")
    with state.lock:
        if state.closed:
            raise RuntimeError(f"the campaign's worker plugin was torn down on {where}")
        try:
            return _run_sample(task, state, where, t0)
        finally:
            if state.closed:             # torn down while this sample ran
                state.free()


def _run_sample(task: dict, state: _WorkerState, where: str, t0: float) -> dict:
    from . import runner, system
    sc: Scenario = task["scenario"]
    backend, timeout = task["backend"], task["timeout"]
    links = system.wire(sc)
    key = (backend, sc.preset, tuple((i.name, i.kind) for i in sc.instances), links)
    row = {"status": "failed", "message": None, "metrics": {}, "rtf": math.nan,
           "worker": where}
    try:
        units = state.units.get(key)
        if units is None:               # once per worker and structure: not the sample's
            if backend == "fmu":
                _same_fmus(sc, state.fmu_dir, task.get("fmus") or {})
            units = system.make_units(sc, links, backend, state.fmu_dir)
            state.units[key] = units
        res = runner.run(sc, backend=backend, fmu_dir=state.fmu_dir, progress=False,
                         figures=False, units=units, log=lambda msg: None, timeout=timeout)
        row.update(status="completed" if res.status == "completed" else "failed",
                   message=res.message, metrics=res.metrics, rtf=res.rtf)
        if res.status == "interrupted":
            row["message"] = f"interrupted: {res.message}"
    except Exception as exc:  # noqa: BLE001 - an instance that cannot start: a failed sample
        row["message"] = f"{type(exc).__name__}: {exc}"
        dead = state.units.pop(key, None)
        for u in (dead or {}).values():
            try:
                u.close()
            except Exception:  # noqa: BLE001
                pass
    row["wall_time"] = time.perf_counter() - t0
    return row


def _same_fmus(sc: Scenario, fmu_dir: str, expected: dict) -> None:
    """The sample's FMU files are the ones the campaign recorded when it started (not a
    rebuild made while it runs): ValueError otherwise (a failed sample)."""
    from .fmu_file import check_fmu
    from .system import fmu_path
    for i in sc.instances:
        key = f"{sc.preset}/{i.kind}.fmu"
        f = check_fmu(fmu_path(fmu_dir, sc.preset, i.kind), i.kind, sc.preset)
        if key in expected and f.sha256 != expected[key]:
            raise ValueError(f"FMU {f.path} changed since the campaign started (sha256 "
                             f"{f.sha256[:12]}, recorded {expected[key][:12]}); samples are "
                             "not run with another FMU set: restore it and rerun to resume")


_LOCAL: dict = {}


def _probe() -> dict:
    """Run on the scheduler and on each worker: can they import this package, which
    versions do they have."""
    from .runner import versions
    import distributed
    return {**versions(), "distributed": distributed.__version__,
            "python_executable": sys.executable}


# ---- the output folder ---------------------------------------------------------------------
def _columns(campaign: Campaign) -> list[str]:
    return (["sample_id", "draw", "grid_point", "controller", "condition"]
            + campaign.factor_paths + ["status"] + list(METRICS)
            + ["worker", "message", "sample_hash"])


def _cell(v) -> str:
    """A CSV field: one line of runs.csv is one record (a message's line breaks become
    " | ": parse_runs reads the file line by line, to name a bad line)."""
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if math.isnan(v) else f"{v:.12g}"
    return " | ".join(str(v).splitlines()) if isinstance(v, str) else str(v)


def _repair_tail(path: Path) -> bytes | None:
    """Cut an incomplete last line (a process killed mid-write); returns it (None if the
    file ends with a complete line)."""
    if not path.is_file():
        return None
    data = path.read_bytes()
    if not data or data.endswith(b"\n"):
        return None
    cut = data.rfind(b"\n") + 1
    with open(path, "r+b") as fh:
        fh.truncate(cut)
    return data[cut:]


def read_runs(path: str | Path) -> list[dict]:
    """The rows of a runs.csv that parse (strings; see ``parse_runs``)."""
    return parse_runs(path)[0]


#: the statuses a recorded sample can have
ROW_STATUSES = ("completed", "failed")


def parse_runs(path: str | Path, columns: list[str] | None = None
               ) -> tuple[list[dict], list[tuple[int, bytes, str]]]:
    """(rows, rejected) of a runs.csv. A line is rejected (line number, its bytes, why)
    when it is not valid UTF-8, has another number of fields than the header, an unknown
    status, or a metric that is not a number; an incomplete last line (a process killed
    while writing it) is left out. ``columns``: the expected header (checked by the
    caller); default the file's own."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return [], []
    except OSError as exc:
        raise CampaignError(f"cannot read {path}: {exc.strerror}") from None
    lines = data.split(b"\n")
    lines.pop()                           # after the last newline: empty or incomplete
    if not lines:
        return [], []
    try:
        header = next(csv.reader([lines[0].decode()]))
    except (UnicodeDecodeError, StopIteration, csv.Error):
        raise CampaignError(f"{path} line 1: the header is not a readable CSV line of "
                            "UTF-8 text; move the file away (or --force to discard it)")
    names = columns or header
    numeric = [c for c in METRICS if c in names]
    rows, rejected = [], []
    for no, raw in enumerate(lines[1:], start=2):
        try:
            text = raw.decode()
        except UnicodeDecodeError as exc:
            rejected.append((no, raw, f"not valid UTF-8 ({exc.reason} at byte {exc.start})"))
            continue
        try:
            fields = next(csv.reader([text]), [])
        except csv.Error as exc:
            rejected.append((no, raw, f"not a CSV line ({exc})"))
            continue
        if len(fields) != len(names):
            rejected.append((no, raw, f"{len(fields)} fields, the header has {len(names)}"))
            continue
        row = dict(zip(names, fields))
        why = None
        if row.get("status") not in ROW_STATUSES:
            why = (f"status {row.get('status')!r} is not one of "
                   + ", ".join(ROW_STATUSES))
        for c in numeric:
            v = row[c]
            if v != "" and why is None:
                try:
                    float(v)
                except ValueError:
                    why = f"{c} = {v!r} is not a number"
        if why:
            rejected.append((no, raw, why))
            continue
        rows.append(row)
    return rows, rejected


class _Appender:
    """runs.csv and metrics.jsonl, appended row by row, flushed and fsynced."""

    def __init__(self, out: Path, columns: list[str]):
        self.columns = columns
        self.out = out
        self.csv_fh = self.jsonl = None
        try:
            new = not (out / RUNS).is_file() or (out / RUNS).stat().st_size == 0
            # unbuffered: a failed write leaves nothing behind to be flushed at close
            self.csv_fh = open(out / RUNS, "ab", buffering=0)
            self.jsonl = open(out / METRICS_JSONL, "ab", buffering=0)
        except OSError as exc:
            self.close()
            raise OutputError(out / RUNS, exc) from None
        if new:
            self._append(self.csv_fh, RUNS, self._csv_line(columns))

    @staticmethod
    def _csv_line(values) -> bytes:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(values)
        return buf.getvalue().encode()

    def _append(self, fh, name: str, data: bytes) -> None:
        """One whole line, flushed and synced; on failure (full disk) the file is cut back
        to its last whole line and OutputError names it."""
        start = fh.tell()
        try:
            view = memoryview(data)
            while view:                 # a raw file may take part of it
                view = view[fh.write(view):]
            os.fsync(fh.fileno())
        except OSError as exc:
            try:
                fh.truncate(start)
            except OSError:
                pass
            raise OutputError(self.out / name, exc) from None

    def add(self, row: dict, metrics: dict) -> None:
        # metrics first: runs.csv is the record (a metrics line without its row is dropped
        # on resume; a row is never without its metrics line)
        self._append(self.jsonl, METRICS_JSONL,
                     (json.dumps({"sample_id": row["sample_id"], "metrics": metrics})
                      + "\n").encode())
        self._append(self.csv_fh, RUNS,
                     self._csv_line([_cell(row.get(c)) for c in self.columns]))

    def close(self):
        for fh in (self.csv_fh, self.jsonl):
            if fh is not None:
                try:
                    fh.close()
                except OSError:
                    pass


def _filter_jsonl(out: Path, keep: set) -> None:
    """Keep one metrics line per recorded sample (drop orphans of a killed session)."""
    path = out / METRICS_JSONL
    if not path.is_file():
        return
    lines, seen = [], set()
    for raw in path.read_bytes().splitlines():
        try:
            line = raw.decode()
            sid = json.loads(line)["sample_id"]
        except (ValueError, KeyError, TypeError):
            continue                          # an incomplete or damaged line (rerun)
        if sid in keep and sid not in seen:
            seen.add(sid)
            lines.append(line)

    def w(tmp):
        with open(tmp, "w") as fh:
            fh.write("".join(x + "\n" for x in lines))
    atomic_write(path, w)


def _rewrite_runs(out: Path, columns: list[str], rows: list[dict]) -> None:

    def w(tmp):
        with open(tmp, "w", newline="") as fh:
            wr = csv.writer(fh, lineterminator="\n")
            wr.writerow(columns)
            for r in rows:
                wr.writerow([r.get(c, "") for c in columns])
    atomic_write(out / RUNS, w)


def _set_aside(out: Path, rejected, log) -> None:
    """Append rejected runs.csv lines to runs.rejected.csv (nothing is lost) and say so."""
    with open(out / REJECTED, "ab") as fh:
        for no, raw, why in rejected:
            fh.write(f"# {RUNS} line {no}: {why}\n".encode() + raw + b"\n")
        fh.flush()
        os.fsync(fh.fileno())
    for no, _, why in rejected[:10]:
        log(f"{out / RUNS} line {no}: {why}; the line is kept in {out / REJECTED} and its "
            "sample runs again")
    if len(rejected) > 10:
        log(f"... {len(rejected) - 10} more such lines in {out / REJECTED}")


def _prepare(campaign: Campaign, out: Path, backend: str, force: bool, retry_failed: bool,
             log, claim: folders.Claim) -> list[dict]:
    """Check the claimed folder against the campaign; returns the rows already recorded.
    ``force``: the folder's campaign files are deleted here (every check has passed)."""
    columns = _columns(campaign)
    meta_path = out / CAMPAIGN_JSON
    if force:                   # every check passed: the recorded results go now
        claim.replace()
        return []
    previous = claim.previous
    if previous.status == "killed":
        log(f"campaign folder {out} was {previous.describe()}; resuming")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        meta = {}
    if not isinstance(meta, dict):
        meta = {}
    if meta.get("backend") not in (None, backend):
        raise CampaignError(f"{out} holds results of the {meta['backend']!r} backend; this "
                            f"run uses {backend!r}: choose another --out, the same "
                            "--backend, or --force to discard them")
    tail = _repair_tail(out / RUNS)
    if tail is not None:
        n_lines = (out / RUNS).read_bytes().count(b"\n") + 1
        _set_aside(out, [(n_lines, tail, "incomplete last line (a process was killed while "
                                        "writing it)")], log)
    _repair_tail(out / METRICS_JSONL)
    if (out / RUNS).is_file():
        first = (out / RUNS).read_bytes().partition(b"\n")[0]
        try:
            header = next(csv.reader([first.decode()]), None) if first else None
        except (UnicodeDecodeError, csv.Error):
            raise CampaignError(f"{out / RUNS} line 1: the header is not a readable CSV "
                                "line of UTF-8 text; move the file away or --force to "
                                "discard the folder's results") from None
        if header is not None and header != columns:
            raise CampaignError(
                f"{out / RUNS} has other columns than this campaign's (its factors "
                f"changed; now {', '.join(campaign.factor_paths) or 'none'}): results are "
                "not mixed: choose another --out or --force to discard them")
    rows, rejected = parse_runs(out / RUNS, columns)
    if rejected:
        _set_aside(out, rejected, log)
        _rewrite_runs(out, columns, rows)
    plan = {s.id: s for s in campaign.plan}
    seen = set()
    for r in rows:
        sid = r["sample_id"]
        if sid not in plan:
            raise CampaignError(
                f"{out} holds sample {sid}, which is not in campaign {campaign.name} any "
                f"more (it has {len(plan)} samples): the campaign file changed; results "
                "are not mixed: choose another --out or --force to discard them")
        if r["sample_hash"] != plan[sid].hash:
            raise CampaignError(
                f"{out} holds sample {sid} run with another definition (hash "
                f"{r['sample_hash']}, now {plan[sid].hash}): the campaign file, its base "
                "scenario or the timeout changed since; results are not mixed: choose "
                "another --out or --force to discard them")
        if sid in seen:
            raise CampaignError(f"{out / RUNS} records sample {sid} twice")
        seen.add(sid)
    if retry_failed:
        failed = [r for r in rows if r["status"] != "completed"]
        if failed:
            rows = [r for r in rows if r["status"] == "completed"]
            _rewrite_runs(out, columns, rows)
            log(f"retrying {len(failed)} failed samples")
    _filter_jsonl(out, {r["sample_id"] for r in rows})
    return rows


def _write_samples_csv(campaign: Campaign, out: Path) -> None:

    def w(tmp):
        with open(tmp, "w", newline="") as fh:
            wr = csv.writer(fh)
            wr.writerow(["sample_id", "draw", "grid_point", "controller", "condition"]
                        + campaign.factor_paths + ["sample_hash"])
            for s in campaign.plan:
                wr.writerow([s.id, s.draw, s.grid_point, s.controller, s.condition]
                            + [fmt(s.factors[p]) for p in campaign.factor_paths] + [s.hash])
    atomic_write(out / SAMPLES_CSV, w)


def _counts(campaign: Campaign, rows: list[dict]) -> dict:
    done = {r["sample_id"]: r["status"] for r in rows}
    completed = sum(1 for s in done.values() if s == "completed")
    return {"planned": len(campaign.plan), "recorded": len(done), "completed": completed,
            "failed": len(done) - completed, "missing": len(campaign.plan) - len(done)}


# ---- running --------------------------------------------------------------------------------
class _Bar:
    """The campaign's line on stderr: samples recorded / planned, failures, ETA."""

    def __init__(self, total: int, already: int, enabled: bool | None):
        from .runner import ProgressLine
        self.total, self.already = total, already
        self.line = ProgressLine(enabled)

    def update(self, done: int, failed: int) -> None:
        if not self.line.enabled:
            return
        elapsed = time.perf_counter() - self.line.t_start
        now = done - self.already
        left = self.total - done
        eta = f"{elapsed / now * left:5.0f} s" if now else "    ?"
        frac = done / self.total if self.total else 1.0
        self.line.show(frac, f"{done}/{self.total} samples, {failed} failed, "
                             f"{elapsed:5.0f} s, ETA {eta}")

    def close(self) -> None:
        self.line.close()


def _fmu_needed(campaign: Campaign) -> list[tuple[str, str]]:
    """(preset, kind) of every FMU the plan uses."""
    return sorted({(s.scenario.preset, i.kind) for s in campaign.plan
                   for i in s.scenario.instances})


def _fmu_files(campaign: Campaign, fmu_dir: Path) -> dict:
    from .fmu_file import check_fmu
    from .system import fmu_path
    out = {}
    for p, k in _fmu_needed(campaign):
        check_fmu(fmu_path(fmu_dir, p, k), k, p)          # FMUFileError before shipping
        out[f"{p}/{k}.fmu"] = fmu_path(fmu_dir, p, k).read_bytes()
    return out


def _fmu_set(campaign: Campaign, fmu_dir: Path, log) -> dict:
    """``<preset>/<kind>.fmu`` -> {"path", "sha256"} of every FMU the plan uses, built
    first if missing and checked (FMUFileError for a corrupt or foreign one): recorded in
    campaign.json, compared on resume, checked by the workers."""
    from .fmu_file import check_fmu
    from .system import fmu_path
    need = _fmu_needed(campaign)
    missing = sorted({p for p, k in need if not fmu_path(fmu_dir, p, k).is_file()})
    if missing:
        from .build import build
        log(f"FMUs missing in {fmu_dir} for preset {', '.join(missing)}: building them "
            "(about 10 s a preset)")
        build(presets=tuple(missing), out=fmu_dir)
    return {f"{p}/{k}.fmu": check_fmu(fmu_path(fmu_dir, p, k), k, p).record()
            for p, k in need}


def _check_fmu_set(out: Path, fmus: dict) -> None:
    """Refuse to add samples run with other FMUs than those campaign.json records (a
    folder without recorded samples, or from before FMU digests were recorded, passes)."""
    try:
        recorded = json.loads((out / CAMPAIGN_JSON).read_text()).get("fmus")
    except (OSError, ValueError, AttributeError):
        return
    if not isinstance(recorded, dict) or not recorded or not read_runs(out / RUNS):
        return
    changed = [k for k in sorted(set(recorded) | set(fmus))
               if (recorded.get(k) or {}).get("sha256") != (fmus.get(k) or {}).get("sha256")]
    if changed:
        k = changed[0]
        was, now = ((d.get(k) or {}).get("sha256") for d in (recorded, fmus))
        more = f" (and {len(changed) - 1} more)" if len(changed) > 1 else ""
        raise CampaignError(
            f"{out} holds samples run with other FMUs: {k}{more} changed (sha256 "
            f"{(was or 'none')[:12]} recorded in {CAMPAIGN_JSON}, now {(now or 'none')[:12]}"
            f" in {(fmus.get(k) or recorded[k])['path']}); results are not mixed: choose "
            "another --out, rebuild or restore the same FMUs, or --force to discard them")


def _versions() -> dict:
    from .runner import versions
    import dask
    import distributed
    return {**versions(), "dask": dask.__version__, "distributed": distributed.__version__}


def _row(sample: Sample, result: dict) -> dict:
    row = {"sample_id": sample.id, "draw": sample.draw, "grid_point": sample.grid_point,
           "controller": sample.controller, "condition": sample.condition,
           **{p: fmt(v) for p, v in sample.factors.items()},
           "status": result["status"], "worker": result.get("worker", ""),
           "message": result.get("message") or "", "sample_hash": sample.hash}
    row.update(headline(result.get("metrics") or {}))
    row["rtf"] = result.get("rtf", math.nan)
    row["wall_time"] = result.get("wall_time", math.nan)
    return row


def run_campaign(campaign: Campaign, *, out: str | Path, workers: int = 2,
                 scheduler: str | None = None, fmu_dir: str | Path = DEFAULT_FMU_DIR,
                 backend: str = "fmu", progress: bool | None = None, log=print,
                 force: bool = False, retry_failed: bool = False,
                 ship_fmus: bool | None = None) -> dict:
    """Run the campaign's missing samples on Dask, record each as it finishes, summarise.

    ``workers``: worker processes of the local cluster (ignored with ``scheduler``, the
    address of an existing Dask scheduler, e.g. ``tcp://10.0.0.5:8786``). ``fmu_dir``: the
    FMUs (built there if missing); ``ship_fmus``: send their bytes to the workers (default:
    when ``scheduler`` is given; a local cluster reads the paths). ``force``: discard the
    folder's recorded results first; ``retry_failed``: run the failed samples again.
    ``log``: one-line messages (start, failures, the summary).

    Returns the summary: {"status": "completed" | "incomplete" | "interrupted", "out",
    counts ("planned", "recorded", "completed", "failed", "missing"), "ran" (samples run in
    this session), "wall_time", "groups" (summary.csv rows), "worst" (worst.csv rows)}.
    Raises CampaignError (a ValueError: bad input, exit 2) when the folder holds results of
    another campaign definition, CampaignRunError (a RuntimeError) when the cluster cannot
    run the tasks; KeyboardInterrupt after the summary of what was recorded is written.
    """
    if backend not in BACKENDS:
        raise CampaignError(f"backend = {backend!r}: allowed values are "
                            f"{', '.join(map(repr, BACKENDS))}")
    if scheduler is None and (isinstance(workers, bool) or not isinstance(workers, int)
                              or workers < 1):
        raise CampaignError(f"--workers = {workers!r}: an integer >= 1 is required")
    claim = folders.claim(out, "campaign", force=force, resume=True,
                          what="campaign folder",
                          command=f"uvms-cosim campaign {campaign.source}")
    try:
        return _run_campaign(campaign, claim, workers=workers, scheduler=scheduler,
                             fmu_dir=fmu_dir, backend=backend, progress=progress, log=log,
                             force=force, retry_failed=retry_failed, ship_fmus=ship_fmus)
    except BaseException:
        claim.abandon()         # refused before anything was written: leave no folder
        raise
    finally:
        claim.release()


def _run_campaign(campaign: Campaign, claim: folders.Claim, *, workers, scheduler, fmu_dir,
                  backend, progress, log, force, retry_failed, ship_fmus) -> dict:
    """run_campaign in its claimed folder. A file that cannot be written (full disk) ends
    the campaign ``failed`` with ``write_error``; what was recorded stays, and the same
    command resumes once there is space."""
    out = claim.path
    fmu_dir = Path(fmu_dir).resolve()
    fmus = _fmu_set(campaign, fmu_dir, log) if backend == "fmu" else None
    if fmus is not None and not force:
        _check_fmu_set(out, fmus)       # before _prepare changes anything there
    t_start = time.time()
    rows = _prepare(campaign, out, backend, force, retry_failed, log, claim)
    _write_samples_csv(campaign, out)
    recorded = {r["sample_id"] for r in rows}
    todo = [s for s in campaign.plan if s.id not in recorded]
    meta_path = out / CAMPAIGN_JSON
    try:
        old = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    except (OSError, ValueError, UnicodeDecodeError):
        old = {}
    session = {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(t_start)),
               "to_run": len(todo), "scheduler": scheduler or "local",
               "workers": None if scheduler else workers, "versions": _versions()}
    from .results import write_json
    from .runner import git_revision
    meta = {"campaign": campaign.resolved, "backend": backend,
            "fmu_dir": str(fmu_dir) if backend == "fmu" else None,
            "fmus": fmus,       # <preset>/<kind>.fmu -> path and sha256 (fmu backend)
            "git_revision": git_revision(), "status": "running",
            "counts": _counts(campaign, rows), "metrics": METRICS,
            "sessions": old.get("sessions", []) + [session]}
    write_json(meta_path, meta)
    status, write_error = "incomplete", None
    try:
        if not todo:
            log(f"campaign {campaign.name}: all {len(campaign.plan)} samples are recorded "
                f"in {out / RUNS}; nothing to run")
            status = "completed"
        else:
            log(f"campaign {campaign.name}: {len(todo)} of {len(campaign.plan)} samples to "
                "run" + (f" ({len(recorded)} already recorded)" if recorded else "")
                + (f" on the Dask scheduler {scheduler}" if scheduler
                   else f" on {workers} local worker process{'es' if workers > 1 else ''}"))
            if backend == "fmu":
                from .runner import ensure_fmus
                for preset in sorted({s.scenario.preset for s in todo}):
                    first = next(s for s in todo if s.scenario.preset == preset)
                    ensure_fmus(first.scenario, fmu_dir, log)
            ship = (scheduler is not None) if ship_fmus is None else ship_fmus
            status = _execute(campaign, todo, out, rows, workers=workers,
                              scheduler=scheduler, fmu_dir=fmu_dir, backend=backend,
                              progress=progress, log=log, ship=ship, session=session,
                              fmus=fmus)
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    except OutputError as exc:
        status, write_error = "failed", str(exc)
    finally:
        with signals_held(f"the campaign's record in {out}"):
            result = _close_session(campaign, out, meta, session, recorded, status,
                                    write_error, t_start, log)
    return result


def _close_session(campaign, out, meta, session, recorded, status, write_error, t_start,
                   log) -> dict:
    """campaign.json, the summary files and the report at the end of a session."""
    from .results import write_json
    meta_path = out / CAMPAIGN_JSON
    rows = read_runs(out / RUNS)
    counts = _counts(campaign, rows)
    ran = counts["recorded"] - len(recorded)
    if status == "completed" and counts["missing"]:
        status = "incomplete"
    session.update(finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"), ran=ran,
                   wall_time=time.time() - t_start, status=status)
    meta.update(status=status, counts=counts)
    if write_error:
        meta["message"] = session["message"] = (f"{write_error}; the samples recorded "
                                                "stay, rerun to resume")
    summary = {"groups": [], "worst": [], "figures": []}
    try:                      # small first: campaign.json, then the summary files
        write_json(meta_path, meta)
        summary = summarise(campaign, out, rows)
    except OutputError as exc:
        write_error = write_error or str(exc)
        status = "failed"
    result = {"status": status, "out": str(out), **counts, "ran": ran,
              "wall_time": time.time() - t_start, "write_error": write_error,
              **summary}
    for line in report(campaign, result):
        log(line)
    if status == "interrupted":
        log(f"campaign {campaign.name}: interrupted; rerun the same command to resume")
    return result


def _execute(campaign, todo, out, rows, *, workers, scheduler, fmu_dir, backend, progress,
             log, ship, session, fmus=None) -> str:
    """Start or join the cluster, run the samples, append each result as it arrives.
    Returns "completed" or "incomplete" (the scheduler lost tasks)."""
    import contextlib
    import logging

    import dask
    from distributed import Client, LocalCluster, as_completed
    from distributed.scheduler import KilledWorker

    plan = {s.id: s for s in todo}
    failed_before = sum(1 for r in rows if r["status"] != "completed")
    done_before = len(rows)
    appender = _Appender(out, _columns(campaign))
    bar = _Bar(len(campaign.plan), done_before, progress)
    config = {"distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
              "distributed.scheduler.worker-saturation": 1.0}
    plugin_name = f"uvms-campaign-{campaign.resolved['fingerprint']}-{os.getpid()}"
    ran, failed, status = 0, failed_before, "completed"
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        stack.callback(appender.close)
        stack.callback(bar.close)
        stack.enter_context(dask.config.set(config))
        if scheduler is None:
            cluster = stack.enter_context(LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True,
                dashboard_address=":0", silence_logs=logging.ERROR))
            client = stack.enter_context(Client(cluster))
        else:
            try:
                client = stack.enter_context(Client(scheduler, timeout="15s"))
            except (OSError, TimeoutError) as exc:
                raise CampaignRunError(f"cannot connect to the Dask scheduler {scheduler}: "
                                       f"{exc}") from None
            _check_cluster(client, log)
        session["dashboard"] = client.dashboard_link if scheduler is None else None
        local = scheduler is None
        if ship and backend == "fmu":
            plugin = CampaignPlugin(plugin_name, fmu_files=_fmu_files(campaign, fmu_dir),
                                    local=local)
        else:
            plugin = CampaignPlugin(plugin_name, fmu_dir=str(fmu_dir), local=local)
        client.register_plugin(plugin, name=plugin_name)
        if scheduler is not None:
            stack.callback(_unregister, client, plugin_name)
        session["start_up_s"] = time.perf_counter() - t0      # cluster, plugin set-up
        t_tasks = time.perf_counter()
        # keys name the sample's definition: a scheduler never mixes two definitions
        keys = {f"uvms-sample-{backend}-{s.hash}-{s.id}": s.id for s in todo}
        tasks = [{"scenario": s.scenario, "backend": backend, "timeout": campaign.timeout,
                  "plugin": plugin_name, "fmu_dir": str(fmu_dir),
                  "fmus": {k: v["sha256"] for k, v in (fmus or {}).items()}} for s in todo]
        # one graph: the scheduler sees a group larger than the cluster ("root-ish"), so
        # it queues the tasks and hands each worker one at a time (worker-saturation 1.0):
        # a worker that dies takes only its running sample with it (submitted one by one,
        # the first 2 x threads tasks went straight to the workers, 2 per worker: measured)
        futures = client.map(run_sample, tasks, key=list(keys), retries=0)
        ac = as_completed(futures, with_results=True, raise_errors=False)
        del futures, tasks                  # each future is released once recorded
        bar.t0 = time.perf_counter()          # the ETA counts from the first submission
        bar.update(done_before, failed)
        recorded = set()
        for fut, result in ac:
            sid = keys[fut.key]
            st = fut.status
            if st == "cancelled":     # the scheduler lost it (e.g. it went away)
                status = "incomplete"
                log(f"sample {sid}: cancelled by the scheduler; not recorded (runs on "
                    "resume)")
                continue
            if st == "error":
                exc = result[1] if isinstance(result, tuple) else result
                if isinstance(exc, KilledWorker):
                    msg = (f"KilledWorker: the sample killed {ALLOWED_FAILURES + 1} worker "
                           "processes (a crash in native code? faulthandler's trace is on "
                           "the workers' stderr)")
                else:
                    msg = f"task raised {type(exc).__name__}: {exc}"
                result = {"status": "failed", "message": msg}
            del fut
            if sid in recorded:                   # never twice (as_completed: once a key)
                continue
            recorded.add(sid)
            row = _row(plan[sid], result)
            appender.add(row, result.get("metrics") or {})
            ran += 1
            if row["status"] != "completed":
                failed += 1
                if bar.line.enabled:
                    sys.stderr.write("\n")
                log(f"sample {sid} ({plan[sid].controller}, {plan[sid].condition}) failed: "
                    f"{row['message']}")
            bar.update(done_before + ran, failed)
            session["tasks_s"] = time.perf_counter() - t_tasks   # submit to last result
    return status


def _check_cluster(client, log) -> None:
    try:
        client.wait_for_workers(1, timeout=60)
    except TimeoutError:
        raise CampaignRunError("the Dask scheduler has no worker (waited 60 s); start some "
                               "with `dask worker ADDRESS --nthreads 1`") from None
    try:
        sched = client.run_on_scheduler(_probe)
        workers = client.run(_probe)
    except Exception as exc:  # noqa: BLE001 - e.g. ModuleNotFoundError on the other side
        raise CampaignRunError(
            "the Dask scheduler or a worker cannot import this package "
            f"({type(exc).__name__}: {exc}); install the same uvms-cosim, Python, dask, "
            "distributed, cloudpickle, numpy and fmpy there") from None
    mine = _probe()
    for where, v in [("scheduler", sched)] + list(workers.items()):
        for k in ("python", "uvms", "numpy", "fmpy", "distributed"):
            if v.get(k) != mine.get(k):
                log(f"warning: {where} has {k} {v.get(k)}, this process {mine.get(k)}")
    cfg = client.run_on_scheduler(_scheduler_config)
    if cfg["allowed-failures"] != ALLOWED_FAILURES or cfg["worker-saturation"] != 1.0:
        log(f"note: the scheduler has allowed-failures = {cfg['allowed-failures']}, "
            f"worker-saturation = {cfg['worker-saturation']}; recommended {ALLOWED_FAILURES} "
            "and 1.0 (start it with DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES="
            f"{ALLOWED_FAILURES} DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION=1.0)")


def _scheduler_config(dask_scheduler=None) -> dict:
    import dask
    return {k: dask.config.get(f"distributed.scheduler.{k}")
            for k in ("allowed-failures", "worker-saturation")}


def _unregister(client, name) -> None:
    try:
        client.unregister_worker_plugin(name)
    except Exception:  # noqa: BLE001 - the workers close their units at exit anyway
        pass


# ---- summary ---------------------------------------------------------------------------------
def _float(x: str) -> float:
    try:
        return float(x) if x != "" else math.nan
    except ValueError:
        return math.nan


def applicable_metrics(campaign: Campaign) -> list[str]:
    """SUMMARY_METRICS less the joint errors when no sample has an arm and x_tilde_inf
    when none uses L1."""
    arm = any(len(s.scenario.resolved["plant"]["eta0"]) > 6 for s in campaign.plan)
    l1 = any(s.controller == "l1" for s in campaign.plan)
    return [m for m in SUMMARY_METRICS
            if (arm or not m.endswith("_joints")) and (l1 or m != "x_tilde_inf")]


def summarise(campaign: Campaign, out: str | Path, rows: list[dict] | None = None) -> dict:
    """Write summary.csv, worst.csv and box_<metric>.png from runs.csv; returns
    {"groups": [...], "worst": [...], "figures": [...]}."""
    out = Path(out)
    rows = read_runs(out / RUNS) if rows is None else rows
    order = {s.id: k for k, s in enumerate(campaign.plan)}
    rows = sorted(rows, key=lambda r: order.get(r["sample_id"], len(order)))
    groups: dict = {}
    for s in campaign.plan:                       # plan order: controllers as planned
        groups.setdefault((s.controller, s.condition), [])
    for r in rows:
        groups.setdefault((r["controller"], r["condition"]), []).append(r)
    metrics = applicable_metrics(campaign)
    summary = []
    for (ctrl, cond), rs in groups.items():
        ok = [r for r in rs if r["status"] == "completed"]
        for m in metrics:
            vals = np.array([_float(r[m]) for r in ok])
            vals = vals[np.isfinite(vals)]
            stats = ({"mean": float(vals.mean()), "median": float(np.median(vals)),
                      "p95": float(np.percentile(vals, 95)), "max": float(vals.max())}
                     if len(vals) else dict.fromkeys(("mean", "median", "p95", "max"),
                                                     math.nan))
            summary.append({"controller": ctrl, "condition": cond, "metric": m,
                            "samples": len(rs), "failed": len(rs) - len(ok),
                            "n": len(vals), **stats})

    def w(tmp):
        with open(tmp, "w", newline="") as fh:
            wr = csv.writer(fh)
            cols = ["controller", "condition", "metric", "samples", "failed", "n", "mean",
                    "median", "p95", "max"]
            wr.writerow(cols)
            for s in summary:
                wr.writerow([_cell(s[c]) for c in cols])
    atomic_write(out / SUMMARY_CSV, w)

    worst = []
    ok = [r for r in rows if r["status"] == "completed"]
    for m in WORST_METRICS:
        ranked = sorted((r for r in ok if math.isfinite(_float(r[m]))),
                        key=lambda r: -_float(r[m]))[:WORST_COUNT]
        for k, r in enumerate(ranked):
            worst.append({"metric": m, "rank": k + 1, "sample_id": r["sample_id"],
                          "controller": r["controller"], "condition": r["condition"],
                          "value": _float(r[m]), "status": r["status"], "message": "",
                          "factors": "; ".join(f"{p} = {r[p]}" for p in
                                               campaign.factor_paths)})
    for r in rows:
        if r["status"] != "completed":
            worst.append({"metric": "failed", "rank": "", "sample_id": r["sample_id"],
                          "controller": r["controller"], "condition": r["condition"],
                          "value": _float(r["sim_time"]), "status": r["status"],
                          "message": r["message"],
                          "factors": "; ".join(f"{p} = {r[p]}" for p in
                                               campaign.factor_paths)})

    def ww(tmp):
        with open(tmp, "w", newline="") as fh:
            cols = ["metric", "rank", "sample_id", "controller", "condition", "value",
                    "status", "factors", "message"]
            wr = csv.writer(fh)
            wr.writerow(cols)
            for x in worst:
                wr.writerow([_cell(x[c]) for c in cols])
    atomic_write(out / WORST_CSV, ww)
    figures = _box_plots(campaign, out, groups)
    return {"groups": summary, "worst": worst, "figures": figures}


def _box_plots(campaign: Campaign, out: Path, groups: dict) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .plots import _save
    controllers = list(dict.fromkeys(c for c, _ in groups))
    written = []
    for m in applicable_metrics(campaign):
        data, labels, colours = [], [], []
        for (ctrl, cond), rs in groups.items():
            vals = np.array([_float(r[m]) for r in rs if r["status"] == "completed"])
            data.append(vals[np.isfinite(vals)])
            short = "\n".join(key.split(".")[-1] + "=" + value for key, _, value in
                              (part.partition("=") for part in cond.split(", ")))
            labels.append(f"{ctrl}\n{short}" if cond != "all" else ctrl)
            colours.append(f"C{controllers.index(ctrl) % 10}")
        if not any(len(d) for d in data):
            (out / f"box_{m}.png").unlink(missing_ok=True)
            continue
        fig, ax = plt.subplots(figsize=(max(5.0, 0.9 * len(data) + 2), 4.2))
        parts = ax.boxplot([d if len(d) else [np.nan] for d in data], showfliers=True,
                           patch_artist=True)
        for patch, c in zip(parts["boxes"], colours):
            patch.set_facecolor(c)
            patch.set_alpha(0.45)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7,
                      rotation=30 if len(labels) > 6 else 0)
        ax.set_ylabel(f"{m}\n({METRICS[m]})", fontsize=8)
        n = sum(len(d) for d in data)
        ax.set_title(f"campaign {campaign.name}: {m} ({n} completed samples)", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        _save(fig, out / f"box_{m}.png")
        plt.close(fig)
        written.append(f"box_{m}.png")
    return written


def _short(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    return fmt(v)


def report(campaign: Campaign, result: dict) -> list[str]:
    """The end-of-campaign lines: counts, a per-controller x condition table, the worst
    cases and the failures."""
    lines = [f"campaign {campaign.name}: {result['status']}: {result['recorded']} of "
             f"{result['planned']} samples recorded ({result['completed']} completed, "
             f"{result['failed']} failed); {result['ran']} run in this session, "
             f"{result['wall_time']:.1f} s; results in {result['out']}/"]
    by = {}
    for g in result["groups"]:
        by.setdefault((g["controller"], g["condition"]), {})[g["metric"]] = g
    cols = [m for m in ("rms_position", "rms_attitude", "rms_joints", "peak_tau",
                        "saturated") if any(g["metric"] == m and g["n"]
                                            for g in result["groups"])]
    width = max([len(f"{c} {d}") for c, d in by] + [20])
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
    sampled = [f.path for f in campaign.factors if not f.gridded]
    by_id = {s.id: s for s in campaign.plan}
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
