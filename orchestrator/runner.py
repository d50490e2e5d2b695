"""One run of a scenario: system -> master -> results folder.

The folder gets ``run.json`` first (status ``running``), so even a killed process leaves a
marked folder; at the end, whatever happened, every file is written from what was
computed: ``completed``, ``failed`` (the instance, the time and its message) or
``interrupted`` (SIGINT / SIGTERM: the run stops at the end of the current base step).
A run given a wall-clock ``timeout`` stops the same way once it has passed and is
``failed`` with a "timeout: ..." message.
"""

from __future__ import annotations

import math
import platform
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import uvms

from . import system
from .master import Master
from .metrics import Metrics
from .results import Recorder, write_json
from .scenario import Scenario
from .system import StepError

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_FMU_DIR = Path("build/fmus")


class RunError(ValueError):
    """The run cannot start (output folder exists, FMUs missing ...): a clear message."""


@dataclass
class RunResult:
    status: str
    message: str | None
    out: Path | None
    steps: int
    sim_time: float
    wall_time: float
    """Wall-clock seconds of the stepping loop (start-up excluded)."""
    rtf: float
    metrics: dict = field(default_factory=dict)
    data: np.ndarray | None = None
    columns: list = field(default_factory=list)
    signals: dict = field(default_factory=dict)


def versions() -> dict:
    import importlib.metadata as md
    out = {"python": platform.python_version(), "uvms": uvms.__version__}
    for pkg in ("numpy", "scipy", "numba", "fmpy", "pythonfmu"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out


def git_revision() -> str | None:
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                             text=True, timeout=5)
        if rev.returncode:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=ROOT, capture_output=True, text=True, timeout=5)
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def prepare_output(out: Path, force: bool) -> Path:
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunError(f"output {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise RunError(f"output folder {out} exists and is not empty; choose another "
                           "--out or pass --force to overwrite it")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def ensure_fmus(scenario: Scenario, fmu_dir: Path, log=print) -> None:
    """Build the scenario's preset's FMUs into fmu_dir if any is missing."""
    missing = [i.kind for i in scenario.instances
               if not system.fmu_path(fmu_dir, scenario.preset, i.kind).is_file()]
    if missing:
        from .build import build
        log(f"FMUs missing in {fmu_dir}/{scenario.preset} ({', '.join(missing)}): building "
            "them (about 10 s)")
        build(presets=(scenario.preset,), out=fmu_dir)


class _Stop:
    """SIGINT/SIGTERM handler: ask the master to stop after the current step."""

    def __init__(self):
        self.reason = None
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:      # not the main thread: no handlers
                pass
        return self

    def _handle(self, signum, frame):
        self.reason = signal.Signals(signum).name

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


class ProgressLine:
    """One line on stderr, rewritten in place: ``[#####     ] text``; silent when stderr is
    not a terminal (or ``enabled=False``)."""

    def __init__(self, enabled: bool | None = None):
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self.t_start = time.perf_counter()

    def show(self, fraction: float, text: str) -> None:
        if self.enabled:
            sys.stderr.write(f"\r[{'#' * int(30 * fraction):<30}] {text} ")
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


class Progress(ProgressLine):
    """A run's progress: simulated time, real-time factor, ETA (at most twice a second)."""

    def __init__(self, total_steps: int, h: float, enabled: bool | None = None):
        super().__init__(enabled)
        self.total, self.h = total_steps, h
        self.next = self.t_start + 0.5

    def update(self, m: int) -> None:
        now = time.perf_counter()
        if not self.enabled or now < self.next:
            return
        self.next = now + 0.5
        elapsed = now - self.t_start
        rtf = m * self.h / elapsed if elapsed > 0 else 0.0
        eta = (self.total - m) * self.h / rtf if rtf > 0 else math.inf
        self.show(m / self.total, f"t = {m * self.h:8.2f} / {self.total * self.h:.2f} s  "
                                  f"RTF {rtf:6.2f}x  ETA {eta:6.0f} s")


def tau_max_of(scenario: Scenario) -> np.ndarray:
    from uvms.presets import get_preset
    ctrl = scenario.instance("controller")
    if "tau_max" in ctrl.parameters:
        return np.asarray(ctrl.parameters["tau_max"], dtype=float)
    return np.asarray(get_preset(scenario.preset).tau_max, dtype=float)


def run(scenario: Scenario, *, out: Path | None = None, backend: str = "fmu",
        fmu_dir: Path = DEFAULT_FMU_DIR, force: bool = False, progress: bool | None = None,
        figures: bool | None = None, log=None, keep_data: bool = False,
        units: dict | None = None, timeout: float | None = None) -> RunResult:
    """Run a scenario; write its folder when ``out`` is given. Returns the outcome (the
    status is never raised: a failed or interrupted run still returns and writes).

    ``units``: instances made earlier by ``system.make_units`` for a scenario of the same
    structure (preset, controller type, connections), to be reset and reused instead of
    instantiated (campaign workers); the caller keeps them (they are not closed here, and a
    unit that cannot be reset is replaced in the dict by a new one).

    ``timeout``: wall seconds from this call (set-up included) after which the run stops at
    the end of the current base step, checked where the interruption is (campaign
    samples); it is then ``failed`` with a "timeout: ..." message."""
    deadline = None if timeout is None else time.monotonic() + timeout
    log = log or (lambda msg: print(msg, file=sys.stderr))
    if out is not None:
        out = prepare_output(Path(out), force)
    if backend == "fmu":
        ensure_fmus(scenario, Path(fmu_dir), log)
    started = time.time()
    meta = {"scenario": scenario.resolved, "source": scenario.source, "backend": backend,
            "fmu_dir": str(fmu_dir) if backend == "fmu" else None,
            # only for run.json (about 18 ms: campaign samples without a folder skip them)
            "versions": versions() if out is not None else None,
            "git_revision": git_revision() if out is not None else None,
            "seeds": {"disturbance": int(scenario.instance("disturbance")
                                         .parameters.get("seed", scenario.seed))},
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
            "status": "running", "message": None}
    if out is not None:
        write_json(out / "run.json", meta)

    links = system.wire(scenario)
    t_setup = time.perf_counter()
    master = None
    status, message, error = "completed", None, None
    timed_out = False
    steps, loop_wall, setup_wall = 0, 0.0, None
    recorder = None
    ctrl = scenario.instance("controller")
    metrics = Metrics(len(tau_max_of(scenario)), scenario.step, scenario.settling_time,
                      tau_max_of(scenario), l1=ctrl.kind == "controller_l1")
    bar = Progress(scenario.steps(), scenario.step, progress)
    try:
        with _Stop() as stop:
            try:
                if units is None:
                    own = system.make_units(scenario, links, backend, fmu_dir)
                else:
                    own = None
                    _reuse(units, scenario, links, backend, fmu_dir)
                master = Master(scenario, own or units, links)
                master.initialize()
                recorder = Recorder(master, metrics)
                recorder(0)
                setup_wall = time.perf_counter() - t_setup

                def should_stop():
                    nonlocal timed_out
                    if stop.reason:
                        return True
                    timed_out = deadline is not None and time.monotonic() > deadline
                    return timed_out

                def observe(m, rec=recorder, bar=bar):
                    rec(m)
                    if not m & 255:
                        bar.update(m)

                t0 = time.perf_counter()
                try:
                    steps = master.run(observe, should_stop=should_stop)
                finally:
                    loop_wall = time.perf_counter() - t0
                if stop.reason:
                    status = "interrupted"
                    message = (f"interrupted by {stop.reason} at t = "
                               f"{master.time(steps):.6g} s (after {steps} of "
                               f"{scenario.steps()} steps)")
                elif timed_out and steps < scenario.steps():
                    status = "failed"
                    message = (f"timeout: stopped after {timeout:g} s of wall time at "
                               f"t = {master.time(steps):.6g} s of {scenario.duration:g} s")
            except StepError as exc:
                status, message, error = "failed", str(exc), exc
                steps = master.step_done if master else 0
            except KeyboardInterrupt:
                status = "interrupted"
                steps = master.step_done if master else 0
                message = f"interrupted at t = {steps * scenario.step:.6g} s"
            except (ValueError, RuntimeError, ArithmeticError, OSError) as exc:
                # not an FMU's refusal but a failure of this host (a bug, a full disk):
                # still write what was computed, with the reason and where it happened
                import traceback
                status = "failed"
                steps = master.step_done if master else 0
                message = (f"internal error at t = {steps * scenario.step:.6g} s: "
                           f"{type(exc).__name__}: {exc}")
                meta["traceback"] = traceback.format_exc()
    finally:
        bar.close()
        if master is not None and units is None:
            master.close()

    if recorder is not None:
        recorder.flush()            # the last partial chunk into the metrics
    sim_time = steps * scenario.step
    rtf = sim_time / loop_wall if loop_wall > 0 else 0.0
    extra = _l1_extra(scenario, out is not None) if metrics.l1 else None
    result_metrics = metrics.result(wall_time=loop_wall if steps else None, extra=extra)
    data = recorder.data() if recorder is not None else np.zeros((0, 1))
    meta.update(status=status, message=message,
                error=None if error is None else {"instance": error.instance,
                                                  "time": error.time,
                                                  "status": error.status,
                                                  "message": error.message},
                steps_completed=steps, steps_planned=scenario.steps(),
                simulated_time=sim_time, setup_wall_time=setup_wall,
                loop_wall_time=loop_wall, real_time_factor=rtf,
                wall_time=time.time() - started)
    res = RunResult(status, message, out, steps, sim_time, loop_wall, rtf, result_metrics,
                    data if keep_data else None,
                    recorder.columns if recorder else [],
                    dict(recorder.signals) if recorder else {})
    if out is not None:
        _write_folder(out, scenario, recorder, data, result_metrics, meta, figures, log)
    return res


def _reuse(units: dict, scenario: Scenario, links, backend, fmu_dir) -> None:
    """Reset every unit for a new run; replace the ones that cannot be reset."""
    for name in list(units):
        if not units[name].reset():
            units[name].close()
            units[name] = system.make_units(scenario, links, backend, fmu_dir,
                                            names=(name,))[name]


def _l1_extra(scenario: Scenario, with_lambda: bool) -> dict:
    """The L1 design's lambda = L ||G||_L1 for the metrics (CONTROL.md §5), when a run
    folder is written: L from 50 sampled Jacobians over the scenario's state box
    (orchestrator.l1; `uvms-cosim l1-check` gives the full report with 200)."""
    if not with_lambda:
        return {"lambda": None, "lambda_note": "not computed without a run folder"}
    try:
        from .l1 import scenario_lambda
        return scenario_lambda(scenario)
    except Exception as exc:  # noqa: BLE001 - a metric must not lose the run
        return {"lambda": None, "lambda_error": str(exc)}


def _write_folder(out, scenario, recorder, data, metrics, meta, figures, log) -> None:
    files = []
    if recorder is not None:
        recorder.write_csv(out / "results.csv", data)
        recorder.write_mat(out / "results.mat", data,
                           {"scenario": scenario.name, "status": meta["status"],
                            "preset": scenario.preset})
        files += ["results.csv", "results.mat"]
    write_json(out / "metrics.json", metrics)
    files.append("metrics.json")
    if (scenario.figures if figures is None else figures) and recorder is not None:
        from .plots import figures as draw
        try:
            files += draw(out, data, recorder.signals, tau_max_of(scenario),
                          f"{scenario.name} ({meta['status']})")
        except Exception as exc:  # noqa: BLE001 - a figure must not lose the results
            log(f"warning: figures not written: {exc}")
            meta["figures_error"] = str(exc)
    meta["files"] = files + ["run.json"]
    write_json(out / "run.json", meta)
