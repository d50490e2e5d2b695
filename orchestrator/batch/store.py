"""The batch folder's record (one for grids and campaigns): runs.csv, one row per finished
sample, appended unbuffered and fsynced with its metrics line in metrics.jsonl;
campaign.json; samples.csv. The resume rule: a sample recorded for the same definition is
not rerun, one recorded for another definition is refused (BatchError) unless --force,
one never recorded (not started, or left running by a process that died) runs. Lines of
runs.csv that do not parse are set aside in runs.rejected.csv and run again."""

from __future__ import annotations

import csv
import errno
import io
import json
import math
import os
import re
from pathlib import Path

from .. import folders
from ..atomic import atomic_write
from ..folders import OutputError
from ..metrics import HEADLINE
from ..preflight import NoSpaceError
from .factors import BatchError, fmt

RUNS, METRICS_JSONL, CAMPAIGN_JSON = "runs.csv", "metrics.jsonl", "campaign.json"
#: rows of runs.csv that do not parse (a disk or an editor damaged them) are moved here,
#: byte for byte, with their line number; their samples run again
REJECTED = "runs.rejected.csv"
SAMPLES_CSV = "samples.csv"
#: a grid's sub-folder of cell run folders (``cells/<cell>/``)
CELLS = "cells"
#: the record's files (every batch folder): checked before a session writes anything
RECORD = (RUNS, METRICS_JSONL, CAMPAIGN_JSON, REJECTED, SAMPLES_CSV)


def _append_only(path, flags):
    """open()'s opener for the record's appended files: never through a symbolic link."""
    return os.open(path, flags | os.O_NOFOLLOW, 0o666)
#: runs.csv metric columns: name -> description (unit): a run's headline numbers
#: (orchestrator.metrics.HEADLINE) and the task's speed
METRICS = {**HEADLINE,
           "rtf": "real-time factor of the stepping loop (×)",
           "wall_time": "wall seconds of the task, set-up included (s)"}


def number(x: str) -> float:
    """A runs.csv field as a number (NaN when empty)."""
    try:
        return float(x) if x != "" else math.nan
    except ValueError:
        return math.nan


def columns(plan, *, cause: bool = True) -> list[str]:
    """The header of runs.csv (``cause=False``: as written before the ``cause`` column)."""
    return (["sample_id", "draw", "grid_point", "controller", "condition"]
            + plan.factor_paths + ["status"] + ["cause"] * cause + list(METRICS)
            + ["worker", "message", "sample_hash"])


#: why a recorded sample failed (runs.csv's ``cause``; empty for a completed one):
#: ``scenario`` the sample itself (an FMU refused a step, a diverging state, a unit that
#: cannot start); ``timeout`` the campaign's ``timeout`` passed; ``environment`` a cause
#: outside the scenario (a full, read-only or over-quota disk, a file that could not be
#: written, a killed worker, an interrupted sample). ``environment`` failures run again
#: when the same command runs again; the others only with --retry-failed
CAUSES = ("scenario", "timeout", "environment")
#: the errors of a disk that does not take the results (full, read-only, over quota, I/O)
DISK_ERRNOS = frozenset({errno.ENOSPC, errno.EROFS, errno.EDQUOT, errno.EIO})


def cause_of(exc: BaseException) -> str:
    """The cause (``CAUSES``) of a sample that raised ``exc`` instead of running."""
    if isinstance(exc, (OutputError, NoSpaceError)):
        return "environment"
    if isinstance(exc, OSError) and exc.errno in DISK_ERRNOS:
        return "environment"
    return "scenario"


_ENVIRONMENT_SAID = re.compile(
    r"^(?:OutputError: |cannot write |KilledWorker|task raised |interrupted: )"
    r"|No space left on device|Read-only file system|Disk quota exceeded"
    r"|^RunError: the results of .* free: ")


def cause_of_run(status: str, message: str | None, *, environment: bool = False) -> str:
    """The cause (``CAUSES``; empty when completed) of a sample that ran and ended with
    ``status`` and ``message``: ``environment`` if it was stopped from outside
    (``interrupted``) or ``environment`` says a file could not be written, ``timeout``
    if the message says so, else ``scenario``. The one classification of a run's end."""
    if status == "completed":
        return ""
    if environment or status == "interrupted":
        return "environment"
    if (message or "").startswith("timeout:"):
        return "timeout"
    return "scenario"


def cause_of_message(status: str, message: str) -> str:
    """The cause of a row recorded before runs.csv had the column, from its message."""
    return cause_of_run(status, message,
                        environment=bool(_ENVIRONMENT_SAID.search(message or "")))


def csv_field(v) -> str:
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
        raise BatchError(f"cannot read {path}: {exc.strerror}") from None
    lines = data.split(b"\n")
    lines.pop()                           # after the last newline: empty or incomplete
    if not lines:
        return [], []
    try:
        header = next(csv.reader([lines[0].decode()]))
    except (UnicodeDecodeError, StopIteration, csv.Error):
        raise BatchError(f"{path} line 1: the header is not a readable CSV line of "
                         "UTF-8 text; move the file away (or --force to discard it)") from None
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
        elif row.get("cause", "") not in ("", *CAUSES):
            why = f"cause {row['cause']!r} is not one of {', '.join(CAUSES)} (or empty)"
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


class Appender:
    """runs.csv and metrics.jsonl, appended row by row, flushed and fsynced."""

    def __init__(self, out: Path, columns: list[str]):
        self.columns = columns
        self.out = out
        self.csv_fh = self.jsonl = None
        try:
            new = not (out / RUNS).is_file() or (out / RUNS).stat().st_size == 0
            folders.before_write(out / RUNS)            # listed in the marker first
            folders.before_write(out / METRICS_JSONL)
            # unbuffered: a failed write leaves nothing behind to be flushed at close
            self.csv_fh = open(out / RUNS, "ab", buffering=0, opener=_append_only)
            self.jsonl = open(out / METRICS_JSONL, "ab", buffering=0, opener=_append_only)
        except (OSError, OutputError) as exc:
            self.close()
            if isinstance(exc, OutputError):
                raise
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
                     self._csv_line([csv_field(row.get(c)) for c in self.columns]))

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
    folders.before_write(out / REJECTED)
    with open(out / REJECTED, "ab", opener=_append_only) as fh:
        for no, raw, why in rejected:
            fh.write(f"# {RUNS} line {no}: {why}\n".encode() + raw + b"\n")
        fh.flush()
        os.fsync(fh.fileno())
    for no, _, why in rejected[:10]:
        log(f"{out / RUNS} line {no}: {why}; the line is kept in {out / REJECTED} and its "
            "sample runs again")
    if len(rejected) > 10:
        log(f"... {len(rejected) - 10} more such lines in {out / REJECTED}")


def prepare(plan, out: Path, backend: str, force: bool, retry_failed: bool,
             log, claim: folders.Claim) -> list[dict]:
    """Check the claimed folder against the plan (the resume rule); returns the rows already
    recorded. ``force``: the folder's recorded files are deleted here (every check has passed)."""
    columns_ = columns(plan)
    meta_path = out / CAMPAIGN_JSON
    if force:                   # every check passed: the recorded results go now
        claim.replace()
        return []
    previous = claim.previous
    if previous.status == "killed":
        log(f"{plan.kind} folder {out} was {previous.describe()}; resuming")
    if plan.kind == "grid" and (out / CELLS).is_dir() and not (out / RUNS).exists():
        # the migration of a grid folder written before the batch engine: its cells were
        # recorded only in cells/*/run.json, which the resume rule does not read
        log(f"grid folder {out} was written by an earlier uvms-cosim (cells/ without "
            f"{RUNS}): every cell runs again into its folder under cells/, and the "
            "comparison is made from those runs; specs/ is no longer used")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        meta = {}
    if not isinstance(meta, dict):
        meta = {}
    if meta.get("backend") not in (None, backend):
        raise BatchError(f"{out} holds results of the {meta['backend']!r} backend; this "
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
            raise BatchError(f"{out / RUNS} line 1: the header is not a readable CSV "
                                "line of UTF-8 text; move the file away or --force to "
                                "discard the folder's results") from None
        if header is not None and header == columns(plan, cause=False):
            _add_cause_column(out, plan, columns_, log)
        elif header is not None and header != columns_:
            raise BatchError(
                f"{out / RUNS} has other columns than this plan's (its factors "
                f"changed; now {', '.join(plan.factor_paths) or 'none'}): results are "
                "not mixed: choose another --out or --force to discard them")
    rows, rejected = parse_runs(out / RUNS, columns_)
    if rejected:
        _set_aside(out, rejected, log)
        _rewrite_runs(out, columns_, rows)
    by_id = {s.id: s for s in plan.tasks}
    seen = set()
    for r in rows:
        sid = r["sample_id"]
        if sid not in by_id:
            raise BatchError(
                f"{out} holds sample {sid}, which is not in {plan.kind} {plan.name} any "
                f"more (it has {len(by_id)} {plan.unit}): the {plan.kind} file changed; results "
                "are not mixed: choose another --out or --force to discard them")
        if r["sample_hash"] != by_id[sid].hash:
            raise BatchError(
                f"{out} holds sample {sid} run with another definition (hash "
                f"{r['sample_hash']}, now {by_id[sid].hash}): the {plan.kind} file, its base "
                "scenario or the timeout changed since; results are not mixed: choose "
                "another --out or --force to discard them")
        if sid in seen:
            raise BatchError(f"{out / RUNS} records sample {sid} twice")
        seen.add(sid)
    # the rerun rule: a sample that failed for a cause outside the scenario runs again;
    # with --retry-failed every failed sample does
    again = [r for r in rows if r["status"] != "completed"
             and (retry_failed or r.get("cause") == "environment")]
    if again:
        gone = {r["sample_id"] for r in again}
        rows = [r for r in rows if r["sample_id"] not in gone]
        _rewrite_runs(out, columns_, rows)
        env = sum(1 for r in again if r.get("cause") == "environment")
        log(f"{plan.kind} {plan.name}: running again {len(again)} {plan.unit} recorded as "
            "failed" + (f" ({env} for a cause outside the scenario: disk, killed worker)"
                        if env else "") + (" (--retry-failed)" if retry_failed else ""))
    _filter_jsonl(out, {r["sample_id"] for r in rows})
    return rows


def _add_cause_column(out: Path, plan, columns_: list[str], log) -> None:
    """runs.csv written before the ``cause`` column: the column is added, each failed
    row's cause read from its message (``cause_of_message``)."""
    rows, rejected = parse_runs(out / RUNS, columns(plan, cause=False))
    if rejected:
        _set_aside(out, rejected, log)
    for r in rows:
        r["cause"] = cause_of_message(r["status"], r.get("message", ""))
    _rewrite_runs(out, columns_, rows)


def write_samples_csv(plan, out: Path) -> None:

    def w(tmp):
        with open(tmp, "w", newline="") as fh:
            wr = csv.writer(fh)
            wr.writerow(["sample_id", "draw", "grid_point", "controller", "condition"]
                        + plan.factor_paths + ["sample_hash"])
            for s in plan.tasks:
                wr.writerow([s.id, s.draw, s.grid_point, s.controller, s.condition]
                            + [fmt(s.factors[p]) for p in plan.factor_paths] + [s.hash])
    atomic_write(out / SAMPLES_CSV, w)


def counts(plan, rows: list[dict]) -> dict:
    done = {r["sample_id"]: r["status"] for r in rows}
    completed = sum(1 for s in done.values() if s == "completed")
    return {"planned": len(plan.tasks), "recorded": len(done), "completed": completed,
            "failed": len(done) - completed, "missing": len(plan.tasks) - len(done)}


