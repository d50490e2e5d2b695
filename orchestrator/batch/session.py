"""A batch session: claim the folder, check it against the plan (the resume rule,
orchestrator.batch.store), run what is missing (orchestrator.batch.execute), then
campaign.json, the summary and the figures. Behaviour and outputs: docs/batch.md."""

from __future__ import annotations

import json
import time
from pathlib import Path

from .. import folders
from ..atomic import write_json
from ..defaults import BACKENDS, DEFAULT_BACKEND, DEFAULT_FMU_DIR
from ..folders import OutputError
from ..interrupts import signals_held
from ..plots import DEFAULT_FORMAT
from .execute import BatchOptions, execute
from .factors import BatchError
from .fmus import check_recorded, fmu_set
from .plan import Plan
from .store import (
    CAMPAIGN_JSON,
    CELLS,
    METRICS,
    RECORD,
    RUNS,
    counts,
    prepare,
    read_runs,
    write_samples_csv,
)
from .summary import report, summarise


def _versions() -> dict:
    import dask
    import distributed

    from ..provenance import versions
    return {**versions(), "dask": dask.__version__, "distributed": distributed.__version__}


#: local worker processes of a campaign unless told (``--workers``); a grid uses the cores
DEFAULT_WORKERS = 2


def run_batch(plan: Plan, *, out: str | Path, workers: int = DEFAULT_WORKERS,
              scheduler: str | None = None, fmu_dir: str | Path = DEFAULT_FMU_DIR,
              backend: str | None = None, progress: bool | None = None, log=print,
              force: bool = False, retry_failed: bool = False,
              ship_fmus: bool | None = None, fmt: str = DEFAULT_FORMAT) -> dict:
    """Run the plan's missing samples on Dask, record each as it finishes, summarise.

    ``workers``: worker processes of the local cluster (ignored with ``scheduler``, the
    address of an existing Dask scheduler, e.g. ``tcp://10.0.0.5:8786``). ``fmu_dir``: the
    FMUs (built there if missing); ``ship_fmus``: send their bytes to the workers (default:
    when ``scheduler`` is given; a local cluster reads the paths). ``force``: discard the
    folder's recorded results first; ``retry_failed``: run the failed samples again.
    ``log``: one-line messages (start, failures, the summary). ``fmt``: the figures'
    format (orchestrator.plots.FORMATS). A grid's cells also write their run folders
    ``<out>/cells/<cell>/``; ``backend`` defaults to the plan's (a grid spec's) or fmu.

    Returns the summary: {"status": "completed" | "incomplete" | "interrupted", "out",
    counts ("planned", "recorded", "completed", "failed", "missing"), "ran" (samples run in
    this session), "wall_time", "groups" (summary.csv rows), "worst" (worst.csv rows)}.
    Raises BatchError (a ValueError: bad input, exit 2) when the folder holds results of
    another definition, BatchRunError (a RuntimeError) when the cluster cannot
    run the tasks; KeyboardInterrupt after the summary of what was recorded is written.
    """
    backend = backend or plan.backend or DEFAULT_BACKEND
    if backend not in BACKENDS:
        raise BatchError(f"backend = {backend!r}: allowed values are "
                         f"{', '.join(map(repr, BACKENDS))}")
    if scheduler is None and (isinstance(workers, bool) or not isinstance(workers, int)
                              or workers < 1):
        raise BatchError(f"--workers = {workers!r}: an integer >= 1 is required")
    options = BatchOptions(workers=workers, scheduler=scheduler,
                           fmu_dir=Path(fmu_dir).resolve(), backend=backend,
                           progress=progress, log=log, ship_fmus=ship_fmus, fmt=fmt)
    client = None
    if scheduler is not None:
        # before the folder is claimed: an address that is no Dask scheduler, or one
        # that cannot run the tasks, leaves nothing behind (orchestrator.batch.scheduler)
        from .execute import check_cluster
        from .scheduler import connect
        client = connect(scheduler)
        try:
            check_cluster(client, log)
        except BaseException:
            client.close()
            raise
    try:
        # a file of the record in the way that the marker does not list: refused, untouched
        claim = folders.claim(out, plan.kind, force=force, resume=True, files=RECORD,
                              replace=True, what=f"{plan.kind} folder",
                              command=f"uvms-cosim {plan.kind} {plan.source}")
        try:
            return _run_batch(plan, claim, options, force=force,
                              retry_failed=retry_failed, client=client)
        except BaseException:
            claim.abandon()     # refused before anything was written: leave no folder
            raise
        finally:
            claim.release()
    finally:
        if client is not None:
            client.close()


def _run_batch(plan: Plan, claim: folders.Claim, options: BatchOptions, *, force: bool,
               retry_failed: bool, client=None) -> dict:
    """run_batch in its claimed folder (``force``, ``retry_failed``: what the record keeps,
    store.prepare). A file that cannot be written (full disk) ends the batch ``failed``
    with ``write_error``; what was recorded stays, and the same command resumes once there
    is space."""
    out = claim.path
    fmu_dir, backend, log = options.fmu_dir, options.backend, options.log
    scheduler, workers = options.scheduler, options.workers
    # every FMU of the plan built if missing and checked, once (the workers compare each
    # sample's FMUs with these digests)
    fmus = fmu_set(plan, fmu_dir, log) if backend == "fmu" else None
    if fmus is not None and not force:
        check_recorded(out, fmus)       # before prepare changes anything there
    t_start = time.time()
    rows = prepare(plan, out, backend, force, retry_failed, log, claim)
    write_samples_csv(plan, out)
    recorded = {r["sample_id"] for r in rows}
    todo = [s for s in plan.tasks if s.id not in recorded]
    meta_path = out / CAMPAIGN_JSON
    try:
        old = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    except (OSError, ValueError, UnicodeDecodeError):
        old = {}
    session = {"started": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(t_start)),
               "to_run": len(todo), "scheduler": scheduler or "local",
               "workers": None if scheduler else workers, "versions": _versions()}
    from ..provenance import git_revision
    meta = {"kind": plan.kind, "campaign": plan.resolved, "backend": backend,
            "fmu_dir": str(fmu_dir) if backend == "fmu" else None,
            "fmus": fmus,       # <preset>/<kind>.fmu -> path and sha256 (fmu backend)
            "git_revision": git_revision(), "status": "running",
            "counts": counts(plan, rows), "metrics": METRICS,
            "sessions": old.get("sessions", []) + [session]}
    write_json(meta_path, meta)
    status, write_error = "incomplete", None
    try:
        if not todo:
            log(f"{plan.kind} {plan.name}: all {len(plan.tasks)} {plan.unit} are recorded "
                f"in {out / RUNS}; nothing to run")
            status = "completed"
        else:
            log(f"{plan.kind} {plan.name}: {len(todo)} of {len(plan.tasks)} {plan.unit} to "
                "run" + (f" ({len(recorded)} already recorded)" if recorded else "")
                + (f" on the Dask scheduler {scheduler}" if scheduler
                   else f" on {min(workers, len(todo))} local worker process"
                   + ("es" if min(workers, len(todo)) > 1 else "")))
            if plan.kind == "grid":         # each cell's run folder has its own marker
                claim.make_dir(CELLS)
                claim.add_runs([f"{CELLS}/{s.id}" for s in todo])
            status = execute(plan, todo, out, rows, options, session=session, fmus=fmus,
                             client=client)
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    except OutputError as exc:
        status, write_error = "failed", str(exc)
    finally:
        with signals_held(f"the {plan.kind}'s record in {out}"):
            result = _close_session(plan, out, options, meta=meta, session=session,
                                    recorded=recorded, status=status,
                                    write_error=write_error, t_start=t_start)
    return result


def _close_session(plan, out, options: BatchOptions, *, meta: dict, session: dict,
                   recorded: set, status: str, write_error: str | None,
                   t_start: float) -> dict:
    """campaign.json, the summary files and the report at the end of a session (``meta``:
    campaign.json's record, ``session``: this session's entry, ``recorded``: the samples
    recorded before it, ``t_start``: its start, wall seconds since the epoch)."""
    log = options.log
    meta_path = out / CAMPAIGN_JSON
    rows = read_runs(out / RUNS)
    done = counts(plan, rows)
    ran = done["recorded"] - len(recorded)
    if status == "completed" and done["missing"]:
        status = "incomplete"
    # a sample that failed for a cause outside the scenario (a disk that did not take its
    # files, a killed worker) fails the batch: the same command runs it again
    env = [r for r in rows if r["status"] != "completed" and r.get("cause") == "environment"]
    if env and status in ("completed", "incomplete"):
        status = "failed"
        write_error = write_error or (
            f"{len(env)} {plan.unit} failed for a cause outside the scenario (first, "
            f"{env[0]['sample_id']}: {env[0]['message']})")
    session.update(finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"), ran=ran,
                   wall_time=time.time() - t_start, status=status)
    meta.update(status=status, counts=done)
    if write_error:
        meta["message"] = session["message"] = (f"{write_error}; the samples recorded "
                                                "stay, rerun to resume")
    summary = {"groups": [], "worst": [], "figures": []}
    try:                      # small first: campaign.json, then the summary files
        write_json(meta_path, meta)
        summary = summarise(plan, out, rows, options.fmt)
    except OutputError as exc:
        write_error = write_error or str(exc)
        status = "failed"
    result = {"status": status, "out": str(out), **done, "ran": ran,
              "wall_time": time.time() - t_start, "write_error": write_error,
              **summary}
    for line in report(plan, result):
        log(line)
    if status == "interrupted":
        log(f"{plan.kind} {plan.name}: interrupted; rerun the same command to resume")
    return result


