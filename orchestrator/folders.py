"""Output folders the orchestrator owns: a marker, a lock, and what ``--force`` may delete.

Every folder uvms-cosim writes (a run, a grid, a campaign) holds a marker file
``.uvms-cosim`` (JSON: the folder's kind, and the pid, host and start time of its last
writer). The writer holds an exclusive ``flock`` on the marker for as long as it writes,
so

* a second writer of the same folder is refused at once (``FolderError``, exit 2), before
  it has touched anything;
* a folder whose ``run.json`` / ``campaign.json`` says ``running`` while nobody holds the
  lock was left by a process that died (SIGKILL, power loss): it is *killed*, not live
  (``inspect``), and every reader (``run --force``, a grid's skip rule, a campaign's
  resume) treats it so. The lock is released by the kernel when its process dies, so no
  stale lock outlives a crash.

``--force`` replaces only a folder that carries the marker of the same kind, and deletes
only the entries uvms-cosim writes there (``OWN``; nothing else in the folder is touched).
A non-empty folder without the marker is never written into, with or without ``--force``.
"""

from __future__ import annotations

import errno
import fcntl
import fnmatch
import json
import os
import shutil
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from .plots import FIGURES, FORMATS
from .results import COLUMNS_CSV, STAGING, OutputError

MARKER = ".uvms-cosim"
KINDS = ("run", "grid", "campaign")
#: what a folder of each kind may hold that uvms-cosim wrote (names or fnmatch patterns;
#: ``.<name>.*.tmp`` are the temporary files of atomic writes)
OWN = {
    "run": ("run.json", "metrics.json", "results.csv", "results.mat", COLUMNS_CSV,
            "results.partial.csv", "results.partial.f64", "traceback.txt",
            *(f"{name}.{fmt}" for name in FIGURES for fmt in FORMATS)),
    "grid": ("comparison.csv", "comparison.md", "comparison_*", "comparison.columns.csv",
             "specs", "cells",
             "runs.csv", "runs.rejected.csv", "metrics.jsonl", "campaign.json",
             "samples.csv"),
    "campaign": ("runs.csv", "runs.rejected.csv", "metrics.jsonl", "campaign.json",
                 "samples.csv", "summary.csv", "worst.csv", "box_*"),
}
#: the status file of each kind (its "status" says running while a writer works)
STATUS_FILE = {"run": "run.json", "grid": "campaign.json", "campaign": "campaign.json"}


class FolderError(ValueError):
    """An output folder cannot be used (not ours, in use, not a folder ...): the message
    names the path, why, and what to do. A ValueError: the CLI exits with code 2."""


def host() -> str:
    return socket.gethostname()


def _own(kind: str, name: str) -> bool:
    if name == MARKER:
        return True
    for pat in OWN[kind]:
        if fnmatch.fnmatchcase(name, pat) or fnmatch.fnmatchcase(name, f".{pat}.*.tmp"):
            return True
    return False


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return {}
    return data if isinstance(data, dict) else {}


def _locked_by_other(marker: Path) -> bool:
    """True if another process holds the marker's lock (the folder is being written)."""
    try:
        fd = os.open(marker, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError as exc:
        return exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES)
    finally:
        os.close(fd)          # closing drops the probe's own shared lock
    return False


@dataclass(frozen=True)
class State:
    """What a folder holds, as a reader sees it."""

    kind: str | None
    """The marker's kind; None when there is no marker."""
    live: bool
    """A process is writing it now (it holds the lock)."""
    status: str | None
    """The status file's status, with ``running`` turned into ``killed`` when nobody holds
    the lock (the writer died)."""
    writer: dict
    """The marker's record of its last writer (pid, host, started, command)."""

    def describe(self) -> str:
        w = self.writer
        who = (f"process {w.get('pid')} on {w.get('host')} (started {w.get('started')})"
               if w else "an unknown process")
        if self.live:
            return f"being written by {who}" + ("" if w.get("host") in (None, host()) else
                                                 " (another host: if that process is gone, "
                                                 "remove the folder yourself)")
        if self.status == "killed":
            return f"left unfinished by {who}, which is no longer running"
        return f"status {self.status}" if self.status else "no status"


def inspect(path: str | Path) -> State:
    """The state of a folder uvms-cosim may have written (cheap: reads two small files)."""
    path = Path(path)
    marker = path / MARKER
    writer = _read_json(marker)
    kind = writer.get("kind") if marker.is_file() else None
    if kind is None and marker.is_file():
        kind = "unknown"
    live = marker.is_file() and _locked_by_other(marker)
    status = None
    sfile = STATUS_FILE.get(kind) if kind in KINDS else None
    if sfile:
        status = _read_json(path / sfile).get("status")
        if status == "running" and not live:
            if writer.get("host") in (None, host()):
                status = "killed"         # the kernel dropped the dead writer's lock
            else:
                # a writer on another host of a shared file system may hold a lock this
                # host cannot see, and its pid can only be checked there: assume live
                live = True
    return State(kind, live, status, {k: writer.get(k) for k in
                                      ("pid", "host", "started", "command") if k in writer})


class Claim:
    """An output folder held by this process: its marker is locked until ``release``
    (or until the process ends, when the kernel drops the lock)."""

    def __init__(self, path: Path, kind: str, fd: int, previous: State, created: bool):
        self.path, self.kind, self._fd, self.previous = path, kind, fd, previous
        self.created = created
        """The folder did not exist, or was empty, before this claim."""

    def replace(self) -> None:
        """Delete uvms-cosim's own entries of the folder (``--force``: only after every
        check of the new run or campaign passed, so a refused command loses nothing)."""
        if self.previous.kind == self.kind:
            _remove_own(self.path, self.kind)

    def abandon(self) -> None:
        """Release, and remove what the claim made if nothing else was written there (the
        command was refused after the claim: bad FMUs, no disk space)."""
        self.release()
        if not self.created:
            return
        try:
            if [e.name for e in os.scandir(self.path)] == [MARKER]:
                os.unlink(self.path / MARKER)
                os.rmdir(self.path)
        except OSError:
            pass

    def release(self) -> None:
        if self._fd is not None:
            try:
                os.close(self._fd)
            finally:
                self._fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()

    def __del__(self):
        self.release()


def _check_path(path: Path, what: str) -> None:
    if path.is_symlink() and not path.exists():
        raise FolderError(f"{what} {path} is a symbolic link to {os.readlink(path)!r}, "
                          "which does not exist; remove the link or choose another folder")
    if path.exists() and not path.is_dir():
        raise FolderError(f"{what} {path} exists and is not a folder; choose another")


def claim(path: str | Path, kind: str, *, force: bool = False, resume: bool = False,
          what: str = "output folder", command: str = "") -> Claim:
    """Take ``path`` as this process's output folder of ``kind``.

    * absent or empty: created, marked and locked;
    * marked with the same kind and not live: with ``resume`` (grids and campaigns: the
      caller decides what to keep) or ``force`` taken as it is (with ``force`` the caller
      calls ``Claim.replace`` once its checks passed: uvms-cosim's own entries, ``OWN``,
      are deleted, anything else stays); otherwise refused;
    * live (another process holds the lock), marked with another kind, or not empty and
      unmarked (not ours): refused, with or without ``force``.

    Raises FolderError (exit 2) when refused; OSError when the folder cannot be created or
    written (read-only, full disk: the caller reports it, exit 1).
    """
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r}: one of {', '.join(KINDS)}")
    path = Path(path)
    _check_path(path, what)
    created = not path.is_dir()
    if path.is_dir():
        entries = [e.name for e in os.scandir(path)]
        # only a folder this code made (its marker alone) may be removed again by
        # abandon(); an empty folder the user made stays
        created = entries == [MARKER] and inspect(path).status is None
        state = inspect(path)
        if entries and state.kind is None:
            raise FolderError(
                f"{what} {path} is not empty and was not written by uvms-cosim (it has no "
                f"{MARKER} marker); nothing there is touched, with or without --force: "
                "choose another folder")
        if state.kind not in (None, kind):
            raise FolderError(f"{what} {path} is a uvms-cosim {state.kind} folder, not a "
                              f"{kind} folder; choose another")
        if state.live:
            raise FolderError(f"{what} {path} is {state.describe()}; wait for it to "
                              "finish or choose another folder")
        busy = [e for e in entries if e != MARKER]
        if busy and not (force or resume):
            raise FolderError(f"{what} {path} holds a uvms-cosim {kind} ({state.describe()}); "
                              "choose another folder, or pass --force to replace it")
    else:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(path, exc) from None
        state = State(None, False, None, {})
    try:
        fd = os.open(path / MARKER, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise OutputError(path / MARKER, exc) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise FolderError(f"{what} {path} is {inspect(path).describe()} (it took the "
                              "folder a moment ago); choose another folder") from None
        raise
    try:
        record = {"kind": kind, "pid": os.getpid(), "host": host(),
                  "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "command": command,
                  "note": "written by uvms-cosim: this folder's writer holds a lock on "
                          "this file; --force replaces only folders that carry it"}
        data = (json.dumps(record, indent=2) + "\n").encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, data, 0)
    except BaseException as exc:
        os.close(fd)
        if isinstance(exc, OSError):
            raise OutputError(path, exc) from None
        raise
    _remove_staging(path)
    return Claim(path, kind, fd, state, created)


def _remove_staging(path: Path) -> None:
    """The half-written files a killed writer left in the folder's staging folder
    (results.STAGING; this process holds the lock now, so no write of ours is under way)."""
    staging = path / STAGING
    if staging.is_dir() and not staging.is_symlink():
        shutil.rmtree(staging, ignore_errors=True)


def _remove_own(path: Path, kind: str) -> None:
    for e in os.scandir(path):
        if e.name == MARKER or not _own(kind, e.name):
            continue
        if e.is_dir(follow_symlinks=False):
            shutil.rmtree(e.path)
        else:
            os.unlink(e.path)

