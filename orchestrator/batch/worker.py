"""The worker side of the batch executor (a Dask task, or the calling process when not in
a worker): per-worker set-up, units kept per system structure and reused, one sample run
in-process with ``runner.run``. How it behaves is in docs/batch.md ("Execution")."""

from __future__ import annotations

import hashlib
import math
import os
import sys
import time
from pathlib import Path

from distributed.diagnostics.plugin import WorkerPlugin

from ..atomic import atomic_write
from ..plots import DEFAULT_FORMAT
from ..scenario import Scenario
from .fmus import same_fmus
from .store import cause_of, cause_of_run


class _WorkerState:
    """What a worker keeps between the tasks of one batch: the FMU folder and the units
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

    def prepare(self, scenarios, backend: str, expected: dict) -> None:
        """Make the units of each scenario's structure before the first task, and take
        them through initialisation and one base step: the imports, the FMU extraction and
        instantiation and the FMUs' first calls (their compiled code loaded from its cache)
        cost 0.05-0.3 s per structure on a fresh worker (0.45 s for three, measured), paid
        at the worker's set-up instead of by its first samples. Every sample resets them
        first (``runner.run(units=...)``), so what ran here leaves no trace in its results.
        A structure that cannot be prepared is left to its first sample, which reports
        why."""
        from .. import runner, wiring  # noqa: F401 - imported for the tasks
        from ..master import Master
        for sc in scenarios:
            links = wiring.wire(sc)
            key = structure(sc, backend, links)
            if key in self.units:
                continue
            try:
                units = self.make(sc, links, backend, expected)
            except Exception:  # noqa: BLE001 - the first sample of it reports the error
                continue
            try:
                master = Master(sc, units, links)
                master.initialize()
                master.run(until=1)
            except Exception:  # noqa: BLE001 - a failed unit is replaced when reused
                pass
            self.units[key] = units

    def make(self, sc: Scenario, links, backend: str, expected: dict) -> dict:
        """New units of the scenario's structure (its FMU files checked against the
        digests the batch recorded)."""
        from ..units import make_units
        if backend == "fmu":
            same_fmus(sc, self.fmu_dir, expected or {})
        return make_units(sc, links, backend, self.fmu_dir)

    def free(self) -> None:
        for units in self.units.values():
            for u in units.values():
                try:
                    u.close()
                except Exception:  # noqa: BLE001 - free the others
                    pass
        self.units.clear()


class BatchPlugin(WorkerPlugin):
    """Per-worker set-up of a batch (registered once, run on every worker, also on
    workers that join or are restarted later).

    ``fmu_dir``: the FMU folder as the workers see it (a local cluster), or ``fmu_files``:
    {``<preset>/<kind>.fmu``: bytes}, written once per worker process into a folder named
    by their hash under the worker's local directory (a remote cluster). ``local``: the
    workers are this batch's own (a local cluster): they ignore SIGINT, so a Ctrl-C in
    the terminal stops the client (which records, summarises and closes the cluster)
    instead of printing a traceback per worker. ``warm``: one scenario per system
    structure of the batch, whose units every worker makes at set-up
    (``_WorkerState.prepare``) with ``backend``, checking the FMU digests ``fmus``
    ({``<preset>/<kind>.fmu``: sha256})."""

    idempotent = False

    def __init__(self, name: str, *, fmu_dir: str | None = None,
                 fmu_files: dict | None = None, local: bool = False,
                 warm: tuple = (), backend: str = "fmu", fmus: dict | None = None):
        self.name = name
        self.fmu_dir = fmu_dir
        self.fmu_files = fmu_files
        self.local = local
        self.warm, self.backend, self.fmus = tuple(warm), backend, fmus or {}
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
        with self.state.lock:
            self.state.prepare(self.warm, self.backend, self.fmus)

    def teardown(self, worker):
        if self.state is not None:
            self.state.close()


def structure(sc: Scenario, backend: str, links) -> tuple:
    """What a set of units serves: samples of the same backend, preset, instances (name,
    kind, source: the same component or the same user's file) and links reuse one set."""
    return (backend, sc.preset, tuple((i.name, i.kind, i.source, i.location, i.sha256,
                                       i.isolate) for i in sc.instances), links)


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
            raise RuntimeError(f"the batch's worker plugin {task['plugin']} is not set "
                               f"up on {where}")
    with state.lock:
        if state.closed:
            raise RuntimeError(f"the batch's worker plugin was torn down on {where}")
        try:
            return _run_sample(task, state, where, t0)
        finally:
            if state.closed:             # torn down while this sample ran
                state.free()


def _run_sample(task: dict, state: _WorkerState, where: str, t0: float) -> dict:
    from .. import runner, wiring
    sc: Scenario = task["scenario"]
    backend, timeout = task["backend"], task["timeout"]
    links = wiring.wire(sc)
    key = structure(sc, backend, links)
    row = {"status": "failed", "message": None, "metrics": {}, "rtf": math.nan,
           "worker": where}
    try:
        units = state.units.get(key)
        if units is None:     # once per worker and structure (unless made at set-up)
            units = state.make(sc, links, backend, task.get("fmus"))
            state.units[key] = units
        # a grid cell writes its own run folder (results, metrics, figures); a campaign
        # sample only its row
        out = task.get("out")
        design = None
        if out is not None:       # a cell's metrics.json carries the L1 design, as a run's
            from analysis.l1_check import design_metrics
            design = design_metrics(sc)
        res = runner.run(sc, out=None if out is None else Path(out), force=True,
                         backend=backend, fmu_dir=state.fmu_dir, progress=False,
                         figures=None if out else False, units=units,
                         log=lambda msg: None, timeout=timeout, l1_design=design,
                         figure_format=task.get("figure_format") or DEFAULT_FORMAT)
        row.update(status="completed" if res.status == "completed" else "failed",
                   message=res.message, metrics=res.metrics, rtf=res.rtf)
        # why it failed (store.CAUSES): a file the cell could not write, a stop from
        # outside, the timeout, or the scenario itself
        row["cause"] = cause_of_run(res.status, res.message,
                                    environment=bool(res.write_error))
        if res.status == "interrupted":
            row["message"] = f"interrupted: {res.message}"
    except Exception as exc:  # noqa: BLE001 - an instance that cannot start: a failed sample
        row["message"] = f"{type(exc).__name__}: {exc}"
        row["cause"] = cause_of(exc)
        dead = state.units.pop(key, None)
        for u in (dead or {}).values():
            try:
                u.close()
            except Exception:  # noqa: BLE001
                pass
    row["wall_time"] = time.perf_counter() - t0
    return row


_LOCAL: dict = {}


def probe() -> dict:
    """Run on the scheduler and on each worker: can they import this package, which
    versions do they have."""
    import distributed

    from ..provenance import versions
    return {**versions(), "distributed": distributed.__version__,
            "python_executable": sys.executable}


