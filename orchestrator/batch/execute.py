"""The batch executor: a Dask cluster (local worker processes, or an existing scheduler)
running each sample as one task (orchestrator.batch.worker.run_sample), each result
appended to the record as it arrives. Behaviour in docs/batch.md ("Execution")."""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from ..metrics import headline
from .factors import fmt as show
from .fmus import files
from .plan import Sample
from .store import CELLS, Appender, columns
from .worker import BatchPlugin, probe, run_sample, structure

#: a task that kills this many workers + 1 is given up (KilledWorker: docs/batch.md,
#: "Execution"; Dask's default is 3)
ALLOWED_FAILURES = 1


class BatchRunError(RuntimeError):
    """The batch could not run (scheduler unreachable, workers missing the package)."""


@dataclass(frozen=True)
class BatchOptions:
    """How a batch's samples run: ``run_batch``'s choices of cluster, backend, FMUs and
    output (orchestrator.batch.session builds it; docs/batch.md, "Execution")."""

    workers: int
    """Worker processes of the local cluster (at most one per sample to run)."""
    scheduler: str | None
    """The address of an existing Dask scheduler; None: a local cluster."""
    fmu_dir: Path
    """The FMU folder (absolute)."""
    backend: str
    """``fmu`` or ``direct``."""
    progress: bool | None
    """The progress line on stderr (None: when stderr is a terminal)."""
    log: Callable[[str], None]
    """Where one-line messages go (start, failures, the summary)."""
    ship_fmus: bool | None
    """Send the FMUs' bytes to the workers; None: when ``scheduler`` is given."""
    fmt: str
    """The figures' format (orchestrator.plots.FORMATS)."""

    @property
    def ship(self) -> bool:
        """The FMUs travel to the workers as bytes (a remote cluster may not see the
        paths); a local cluster reads them from the folder."""
        return (self.scheduler is not None) if self.ship_fmus is None else self.ship_fmus


class _Bar:
    """The batch's line on stderr: samples recorded / planned, failures, ETA."""

    def __init__(self, total: int, already: int, enabled: bool | None, unit: str):
        from ..progress import ProgressLine
        self.total, self.already, self.unit = total, already, unit
        self.line = ProgressLine(enabled)
        self.t0 = self.line.t_start       # reset at the first submission (the ETA's origin)

    def update(self, done: int, failed: int) -> None:
        if not self.line.enabled:
            return
        elapsed = time.perf_counter() - self.t0
        now = done - self.already
        left = self.total - done
        eta = f"{elapsed / now * left:5.0f} s" if now else "    ?"
        frac = done / self.total if self.total else 1.0
        self.line.show(frac, f"{done}/{self.total} {self.unit}, {failed} failed, "
                             f"{elapsed:5.0f} s, ETA {eta}")

    def close(self) -> None:
        self.line.close()


def row_of(sample: Sample, result: dict) -> dict:
    row = {"sample_id": sample.id, "draw": sample.draw, "grid_point": sample.grid_point,
           "controller": sample.controller, "condition": sample.condition,
           **{p: show(v) for p, v in sample.factors.items()},
           "status": result["status"],
           "cause": "" if result["status"] == "completed" else
                    result.get("cause") or "scenario",
           "worker": result.get("worker", ""),
           "message": result.get("message") or "", "sample_hash": sample.hash}
    row.update(headline(result.get("metrics") or {}))
    row["rtf"] = result.get("rtf", math.nan)
    row["wall_time"] = result.get("wall_time", math.nan)
    return row


def execute(plan, todo, out, rows, options: BatchOptions, *, session: dict,
            fmus: dict | None = None, client=None) -> str:
    """Start or join the cluster, run the samples ``todo`` of ``plan``, append each result
    as it arrives to the record in ``out`` (``rows``: the rows recorded before). ``session``:
    this session's entry of campaign.json (its timings are set here); ``fmus``: the FMUs'
    digests (fmu backend). ``client``: with ``options.scheduler``, the scheduler's, already
    connected and checked (``scheduler.connect``, ``check_cluster``: run_batch does it
    before the folder is claimed, and closes it); without it a local cluster of
    ``options.workers`` processes is started here. Returns "completed" or "incomplete"
    (the scheduler lost tasks)."""
    import contextlib
    import logging

    import dask
    from distributed import Client, LocalCluster, as_completed
    from distributed.scheduler import KilledWorker

    by_id = {s.id: s for s in todo}
    failed_before = sum(1 for r in rows if r["status"] != "completed")
    done_before = len(rows)
    appender = Appender(out, columns(plan))
    bar = _Bar(len(plan.tasks), done_before, options.progress, plan.unit)
    config = {"distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
              "distributed.scheduler.worker-saturation": 1.0}
    plugin_name = f"uvms-{plan.kind}-{plan.resolved['fingerprint']}-{os.getpid()}"
    ran, failed, status = 0, failed_before, "completed"
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        stack.callback(appender.close)
        stack.callback(bar.close)
        stack.enter_context(dask.config.set(config))
        if options.scheduler is None:
            cluster = stack.enter_context(LocalCluster(
                n_workers=min(options.workers, len(todo)), threads_per_worker=1,
                processes=True,
                dashboard_address=":0", silence_logs=logging.ERROR))
            client = stack.enter_context(Client(cluster))
        session["dashboard"] = client.dashboard_link if options.scheduler is None else None
        local = options.scheduler is None
        # the units of every structure are made at each worker's set-up (start-up), not
        # by its first samples
        warm = {"warm": _structures(todo, options.backend), "backend": options.backend,
                "fmus": {k: v["sha256"] for k, v in (fmus or {}).items()}}
        if options.ship and options.backend == "fmu":
            plugin = BatchPlugin(plugin_name, fmu_files=files(plan, options.fmu_dir),
                                 local=local, **warm)
        else:
            plugin = BatchPlugin(plugin_name, fmu_dir=str(options.fmu_dir), local=local,
                                 **warm)
        client.register_plugin(plugin, name=plugin_name)
        if options.scheduler is not None:
            stack.callback(_unregister, client, plugin_name)
        session["start_up_s"] = time.perf_counter() - t0      # cluster, plugin set-up
        t_tasks = time.perf_counter()
        # keys name the sample's definition: a scheduler never mixes two definitions
        keys = {f"uvms-sample-{options.backend}-{s.hash}-{s.id}": s.id for s in todo}
        tasks = [{"scenario": s.scenario, "backend": options.backend,
                  "timeout": plan.timeout,
                  "plugin": plugin_name, "fmu_dir": str(options.fmu_dir),
                  "fmus": {k: v["sha256"] for k, v in (fmus or {}).items()},
                  "out": str(out / CELLS / s.id) if plan.kind == "grid" else None,
                  "figure_format": options.fmt}
                 for s in todo]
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
                options.log(f"sample {sid}: cancelled by the scheduler; not recorded "
                            "(runs on resume)")
                continue
            if st == "error":
                exc = result[1] if isinstance(result, tuple) else result
                if isinstance(exc, KilledWorker):
                    msg = (f"KilledWorker: the sample killed {ALLOWED_FAILURES + 1} worker "
                           "processes (a crash in native code? faulthandler's trace is on "
                           "the workers' stderr)")
                else:
                    msg = f"task raised {type(exc).__name__}: {exc}"
                # not the sample's doing: the worker died or lost its set-up (run_sample
                # returns, never raises, for a sample that fails)
                result = {"status": "failed", "message": msg, "cause": "environment"}
            del fut
            if sid in recorded:                   # never twice (as_completed: once a key)
                continue
            recorded.add(sid)
            row = row_of(by_id[sid], result)
            appender.add(row, result.get("metrics") or {})
            ran += 1
            if row["status"] != "completed":
                failed += 1
                if bar.line.enabled:
                    sys.stderr.write("\n")
                options.log(f"sample {sid} ({by_id[sid].controller}, "
                            f"{by_id[sid].condition}) failed: {row['message']}")
            bar.update(done_before + ran, failed)
            session["tasks_s"] = time.perf_counter() - t_tasks   # submit to last result
    return status


def _structures(todo, backend) -> tuple:
    """The first scenario of each system structure (``worker.structure``) among the
    samples to run."""
    from ..wiring import wire
    first = {}
    for s in todo:
        first.setdefault(structure(s.scenario, backend, wire(s.scenario)), s.scenario)
    return tuple(first.values())


def check_cluster(client, log) -> None:
    """The scheduler has a worker, and they import this package (versions compared)."""
    try:
        client.wait_for_workers(1, timeout=60)
    except TimeoutError:
        raise BatchRunError("the Dask scheduler has no worker (waited 60 s); start some "
                               "with `dask worker ADDRESS --nthreads 1`") from None
    try:
        sched = client.run_on_scheduler(probe)
        workers = client.run(probe)
    except Exception as exc:  # noqa: BLE001 - e.g. ModuleNotFoundError on the other side
        raise BatchRunError(
            "the Dask scheduler or a worker cannot import this package "
            f"({type(exc).__name__}: {exc}); install the same uvms-cosim, Python, dask, "
            "distributed, cloudpickle, numpy and fmpy there") from None
    mine = probe()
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
