"""Output folders the orchestrator owns: a marker, a lock, and the one writing rule.

Every folder uvms-cosim writes holds a marker file ``.uvms-cosim`` (JSON, format 2):

* ``kind``: ``run``, ``grid``, ``campaign`` (a command's output folder), ``files`` (loose
  files: figures of ``plot --out`` and ``l1-check --figure``, ``export-ssp`` packages) or
  ``fmus`` (``build --out``);
* ``folder``, ``device``, ``inode``: the folder it was written for (its absolute path, as
  resolved, and the identity of that folder on its file system): a marker copied with its
  folder (``cp -a``, rsync) is a marker of *another* folder (another inode), and
  uvms-cosim writes nothing into a folder that carries one; a folder moved on its file
  system keeps its inode and stays ours (the next claim records its new ``folder``);
* ``files``: every file uvms-cosim wrote there (relative paths, ``/``-separated), listed
  *before* the file is created (a process killed in between leaves a listed name, never an
  unlisted file of ours), including the temporary names of atomic writes while they exist;
  ``folders``: the sub-folders it created; ``runs``: sub-folders that are run folders with
  their own marker (a grid's ``cells/<cell>``);
* ``created``: uvms-cosim made the folder itself; and its last writer's pid, host, start
  time and command.

The writer holds an exclusive ``flock`` on the marker for as long as it writes, so a second
writer is refused at once (``FolderError``, exit 2), and a folder whose ``run.json`` /
``campaign.json`` says ``running`` while nobody holds the lock was left by a process that
died: *killed*, not live (``inspect``). The marker is opened with ``O_NOFOLLOW`` and never
written through a symbolic link.

**The one writing rule** (docs/results.md): a file that the folder's marker does not list is
never replaced or deleted, with or without ``--force``; a file it lists is replaced only by
the command continuing that folder's work (a run writing its files, a grid or campaign
resuming its record) or with ``--force``, which deletes exactly the listed files (and the
folders it created, once empty) — nothing is matched by name or pattern. Writing through
``atomic.atomic_write`` (and the streams) into a folder this process has claimed lists the
file in its marker (``before_write``), and refuses a file in the way that is not listed.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import socket
import stat
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

MARKER = ".uvms-cosim"
#: the hidden sub-folder of a folder written into that holds the temporary files of atomic
#: writes (``atomic.atomic_write``): a process killed while writing leaves its half-written
#: file there, never under a name a reader takes for a result
STAGING = ".uvms-cosim-staging"
#: the marker's format: 2 lists the files and names its folder; a marker without it was
#: written by an earlier uvms-cosim (its files cannot be told from the user's)
FORMAT = 2
KINDS = ("run", "grid", "campaign", "files", "fmus")
#: kinds that only add files to a folder (never replacing one they did not write): they may
#: mark a folder that holds other files; ``files`` may also add to a folder of any kind
ADDING = ("files", "fmus")
#: the status file of each kind (its "status" says running while a writer works)
STATUS_FILE = {"run": "run.json", "grid": "campaign.json", "campaign": "campaign.json"}
_WRITER = ("pid", "host", "started", "command")
_LISTS = ("files", "folders", "runs")


class FolderError(ValueError):
    """An output folder or file cannot be used (not ours, in use, copied, a symlinked
    marker ...): the message names the path, why, and what to do. A ValueError: the CLI
    exits with code 2."""


class OutputError(RuntimeError):
    """A file of an output folder could not be written (full disk, read-only folder, a file
    in the way that uvms-cosim did not write ...): the message names the path and the
    cause. The run or campaign is then ``failed``."""

    def __init__(self, path, exc: OSError):
        self.path, self.cause = Path(path), exc.strerror or str(exc)
        super().__init__(f"cannot write {self.path}: {self.cause}")


def host() -> str:
    return socket.gethostname()


def _identity(path: Path) -> dict:
    st = os.stat(path)
    return {"folder": os.path.realpath(path), "device": st.st_dev, "inode": st.st_ino}


def _safe_rel(rel) -> str | None:
    """A listed name as a relative POSIX path inside the folder, or None (absolute, '..',
    empty: a hand-edited marker's entry, never followed)."""
    if not isinstance(rel, str) or not rel or "\x00" in rel:
        return None
    p = PurePosixPath(rel)
    if p.is_absolute() or any(part in ("..", ".", "") for part in p.parts):
        return None
    return p.as_posix()


#: the most a marker or a status file (run.json, campaign.json) is read of: ours are a
#: few kB (a grid of 10 000 cells lists ~1 MB); a bigger one is not a record of ours
MAX_RECORD_BYTES = 1 << 24


def _read_fd(fd: int) -> dict | None:
    """The JSON object at the start of the regular file ``fd`` (at most MAX_RECORD_BYTES
    read; bytes after the object are ignored: a marker rewritten in place may be longer
    for a moment), or None."""
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_RECORD_BYTES:
            return None
        data = os.pread(fd, MAX_RECORD_BYTES, 0).decode()
        rec, _ = json.JSONDecoder().raw_decode(data)
    except (OSError, ValueError, UnicodeDecodeError, RecursionError):
        return None
    return rec if isinstance(rec, dict) else None


def read_record(path: str | Path) -> dict:
    """A status file (``run.json``, ``campaign.json``) as a dict; ``{}`` when it is absent,
    not a regular file (a FIFO or a device is never waited on or streamed: opened
    non-blocking, checked before a byte is read), a symbolic link, larger than
    MAX_RECORD_BYTES or not a JSON object. Every reader of these files uses it."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return {}
    try:
        return _read_fd(fd) or {}
    finally:
        os.close(fd)


def _write_marker(fd: int, rec: dict, path: Path) -> None:
    """Rewrite the marker ``fd`` with ``rec`` in place (the lock is on its inode: a rename
    would lose it). The room is allocated first, so a full disk refuses the rewrite
    before a byte changes; every byte is written (short writes looped), then the file is
    cut to the new length (bytes after the JSON object are ignored by the reader until
    then). OutputError if it cannot be written; where a write failed half-way the old
    text is put back."""
    data = (json.dumps(rec, indent=1) + "\n").encode()
    try:
        old = os.pread(fd, MAX_RECORD_BYTES, 0)
        os.posix_fallocate(fd, 0, max(len(data), 1))
    except OSError as exc:
        raise OutputError(path, exc) from None
    try:
        _pwrite_all(fd, data)
        os.ftruncate(fd, len(data))
    except OSError as exc:
        try:                        # the room is allocated: the old text fits again
            _pwrite_all(fd, old)
            os.ftruncate(fd, len(old))
        except OSError:
            pass
        raise OutputError(path, exc) from None


def _pwrite_all(fd: int, data: bytes) -> None:
    view, done = memoryview(data), 0
    while done < len(data):
        n = os.pwrite(fd, view[done:], done)
        if n <= 0:
            raise OSError(errno.EIO, "the marker could not be written (0 bytes written)")
        done += n


def _open_marker(folder: Path, flags: int) -> int:
    """The marker's fd, never through a symbolic link (ELOOP), never blocking (a FIFO)."""
    return os.open(folder / MARKER, flags | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)


def _marker(folder: Path) -> tuple[dict | None, str | None]:
    """(record, problem) of a folder's marker: (None, None) when there is none; ``problem``
    says why it is not to be trusted (a symlink, not a file, unreadable, written by an
    earlier uvms-cosim, made for another folder)."""
    path = folder / MARKER
    if not os.path.lexists(path):
        return None, None
    if os.path.islink(path):
        return None, (f"its marker {MARKER} is a symbolic link (to {os.readlink(path)!r}); "
                      "uvms-cosim never writes through it")
    try:
        fd = _open_marker(folder, os.O_RDONLY)
    except OSError as exc:
        return None, f"its marker {MARKER} cannot be read ({exc.strerror})"
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None, f"its marker {MARKER} is not a regular file"
        rec = _read_fd(fd)
    finally:
        os.close(fd)
    if rec is None:
        return None, f"its marker {MARKER} is damaged (not a JSON object)"
    return rec, _problem(folder, rec)


def _problem(folder: Path, rec: dict) -> str | None:
    if rec.get("format") != FORMAT:
        return ("it was written by an earlier uvms-cosim, whose marker does not list the "
                "files it wrote, so they cannot be told from yours")
    here = _identity(folder)
    # the identity is (device, inode): a folder moved (mv, a rename) keeps its inode and
    # stays ours (the next claim records its new path); a copy (cp -a, rsync) is a new
    # folder with a new inode, whatever its path
    if (rec.get("device"), rec.get("inode")) != (here["device"], here["inode"]):
        return (f"its marker {MARKER} was made for another folder ({rec.get('folder')}, "
                f"inode {rec.get('inode')}; this is {here['folder']}, inode "
                f"{here['inode']}): the folder was copied here (cp -a, rsync)")
    return None


def _locked_by_other(folder: Path) -> bool:
    """True if another process holds the marker's lock (the folder is being written)."""
    try:
        fd = _open_marker(folder, os.O_RDONLY)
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
    """The marker's kind; None when there is no marker, "unknown" when it cannot be read."""
    live: bool
    """A process is writing it now (it holds the lock)."""
    status: str | None
    """The status file's status, with ``running`` turned into ``killed`` when nobody holds
    the lock (the writer died)."""
    writer: dict
    """The marker's record of its last writer (pid, host, started, command)."""
    problem: str | None = None
    """Why the marker does not make the folder uvms-cosim's (``_marker``), else None."""
    record: dict = field(default_factory=dict, repr=False)
    """The marker as read (its lists of files, folders and runs)."""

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
    rec, problem = _marker(path)
    return _state(path, rec, problem, locked=lambda: _locked_by_other(path))


def _state(path: Path, rec: dict | None, problem: str | None, locked) -> State:
    """A State from a marker's record as read (``locked``: another process holds its lock,
    or a callable asked only when it matters)."""
    if rec is None:
        kind = "unknown" if problem else None
        rec = {}
    else:
        kind = rec.get("kind") or "unknown"
    live = kind is not None and (locked() if callable(locked) else bool(locked))
    status = None
    sfile = STATUS_FILE.get(kind)
    if sfile:
        status = read_record(path / sfile).get("status")
        if status == "running" and not live:
            if rec.get("host") in (None, host()):
                status = "killed"         # the kernel dropped the dead writer's lock
            else:
                # a writer on another host of a shared file system may hold a lock this
                # host cannot see, and its pid can only be checked there: assume live
                live = True
    return State(kind, live, status, {k: rec[k] for k in _WRITER if k in rec}, problem,
                 rec)


#: the folders this process holds (real path -> Claim): writes into them are listed
_HELD: dict[str, "Claim"] = {}


class Claim:
    """An output folder held by this process: its marker is locked until ``release``
    (or until the process ends, when the kernel drops the lock), and every file written
    into it through ``before_write`` is listed in the marker first."""

    def __init__(self, path: Path, kind: str, fd: int, previous: State, created: bool,
                 record: dict, new_marker: bool = False, *, save: bool = True):
        self.path, self.kind, self._fd, self.previous = path, kind, fd, previous
        self._new_marker = new_marker
        self._wrote = False             # will_write was called: something may be there
        self.created = created
        """The folder did not exist, or was empty, before this claim."""
        self.record = record
        self._mutex = threading.Lock()
        self.real = os.path.abspath(path)
        """The folder's absolute path, lexical (symbolic links not resolved): the key
        writes into it are found by (``before_write``)."""
        if save:
            try:
                self._save()
            except BaseException:
                self._fd = None         # the caller closes it
                raise
        _HELD[self.real] = self

    # ---- the marker ----------------------------------------------------------------------
    def _save(self) -> None:
        _write_marker(self._fd, self.record, self.path / MARKER)

    def listed(self, rel: str) -> bool:
        return rel in self.record["files"]

    def _path(self, rel: str) -> Path:
        safe = _safe_rel(rel)
        if safe is None:
            raise ValueError(f"{rel!r} is not a relative path inside {self.path}")
        return self.path / safe

    def check_writable(self, rels, *, replace: bool,
                       hint: str = "pass --force to replace it") -> None:
        """Refuse (FolderError) before anything is written when one of ``rels`` is in the
        way: a file not listed (the user's: never replaced), or a listed one without
        ``replace`` (``--force``)."""
        _check_files(self.path, self.record, rels, replace=replace, hint=hint)

    def will_write(self, *rels: str, staging: str | None = None) -> None:
        """List ``rels`` before they are written; OutputError if one is a file in the way
        that is not listed (never replaced) or lies behind a symbolic link. ``staging``:
        the staging folder the write will use, listed in the same rewrite of the marker
        (``stage`` then finds it listed): one rewrite per new name, not two."""
        with self._mutex:
            new = []
            for rel in rels:
                p = self._path(rel)
                parent = p.parent
                while parent != self.path:
                    if parent.is_symlink() or not parent.is_dir():
                        raise OutputError(p, OSError(errno.ENOTDIR, f"{parent} is not a "
                                                     "folder uvms-cosim made"))
                    parent = parent.parent
                if os.path.lexists(p) and not self.listed(rel):
                    raise OutputError(p, OSError(errno.EEXIST, (
                        f"it exists and was not written by uvms-cosim (the folder's "
                        f"{MARKER} does not list it): it is never replaced")))
                if not self.listed(rel):
                    new.append(rel)
            self._wrote = True
            stage = staging is not None and staging not in self.record["folders"]
            if stage:
                self._path(staging)             # a relative path inside the folder
                self.record["folders"].append(staging)
            if new:
                self.record["files"] += new
            if new or stage:
                self._save()

    def adopt(self, *rels: str) -> None:
        """List existing regular files as uvms-cosim's without writing them: only for a
        folder that is ours by construction (the project's own build folder)."""
        with self._mutex:
            new = [r for r in rels if not self.listed(r) and self._path(r).is_file()
                   and not self._path(r).is_symlink()]
            if new:
                self.record["files"] += new
                self._save()

    def forget(self, *rels: str) -> None:
        """Unlist names that no longer exist (a stream renamed or deleted)."""
        with self._mutex:
            files = [f for f in self.record["files"] if f not in rels]
            if len(files) != len(self.record["files"]):
                self.record["files"] = files
                self._save()

    def remove(self, rel: str) -> bool:
        """Delete the file ``rel`` if the marker lists it and it is a regular file, and
        unlist it; a file the marker does not list (the user's) is left as it is. True if
        no listed file of that name is left."""
        with self._mutex:
            if not self.listed(rel):
                return not os.path.lexists(self._path(rel))
            if not _unlink_file(self.path, rel):
                return False
            self.record["files"].remove(rel)
            self._save()
            return True

    def stage(self, rel: str) -> Path | None:
        """The staging folder ``rel`` (``<sub-folder>/STAGING``) of atomic writes, listed
        in ``folders`` once (before it is made; its temporary files are not listed one by
        one: the next claim removes them) and made where missing; None where it cannot be
        a folder (something else by that name)."""
        p = self._path(rel)
        with self._mutex:
            if rel not in self.record["folders"]:
                self.record["folders"].append(rel)
                self._save()
        try:
            os.mkdir(p)
        except FileExistsError:
            pass
        except OSError:
            return None
        return p if (p.is_dir() and not p.is_symlink()) else None

    def make_dir(self, rel: str) -> Path:
        """The sub-folder ``rel``, made (and listed) where missing; OutputError if a part
        of it is a file or a symbolic link."""
        with self._mutex:
            p, made = self.path, []
            for part in PurePosixPath(_safe_rel(rel) or "..").parts:
                p = p / part
                if part == ".." or p.is_symlink() or (p.exists() and not p.is_dir()):
                    raise OutputError(p, OSError(errno.ENOTDIR, "not a folder (or a "
                                                 "symbolic link): nothing is written there"))
                if not p.exists():
                    try:
                        p.mkdir()
                    except OSError as exc:
                        raise OutputError(p, exc) from None
                    made.append(p.relative_to(self.path).as_posix())
            if made:
                self.record["folders"] += made
                self._save()
        return p

    def add_runs(self, rels) -> None:
        """List sub-folders that are run folders with their own marker (a grid's cells):
        ``replace`` clears them by their own marker's list."""
        with self._mutex:
            new = [r for r in rels if r not in self.record["runs"]]
            if new:
                self.record["runs"] += new
                self._save()

    # ---- --force ---------------------------------------------------------------------------
    def replace(self) -> None:
        """Delete exactly the files the marker lists, its run sub-folders' listed files
        (and those folders and the ones it made, once empty): ``--force``, only after every
        check of the new run or batch passed, so a refused command loses nothing."""
        if self.previous.kind != self.kind:
            return
        _check_runs(self.path, self.record)
        with self._mutex:
            _clear(self.path, self.record)
            self._save()

    # ---- the end -----------------------------------------------------------------------------
    def abandon(self) -> None:
        """Release, and remove what the claim made if nothing was written (the command was
        refused after the claim: bad FMUs, no disk space, a file in the way): a marker it
        added, and the folder if it made it."""
        try:
            entries = [e.name for e in os.scandir(self.path)]
            if entries == [MARKER] and self.created or (self._new_marker
                                                        and not self._wrote):
                os.unlink(self.path / MARKER)
                entries.remove(MARKER)
            if self.created and not entries:
                os.rmdir(self.path)
        except (OSError, ValueError):
            pass
        finally:
            self.release()

    def release(self) -> None:
        if getattr(self, "_fd", None) is not None:
            if _HELD.get(self.real) is self:
                del _HELD[self.real]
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


def _held(path: str | Path) -> tuple[Claim, str] | tuple[None, None]:
    """(the claim of the folder this process holds that ``path`` lies in, ``path``
    relative to it), found on the absolute path as written (lexical: a symbolic link on
    the way is not resolved, so ``will_write`` sees it and refuses to write through it);
    (None, None) outside every claimed folder."""
    path = os.path.abspath(path)
    folder = os.path.dirname(path)
    while folder not in _HELD:
        up = os.path.dirname(folder)
        if up == folder:
            return None, None
        folder = up
    return _HELD[folder], PurePosixPath(os.path.relpath(path, folder)).as_posix()


def before_write(path: str | Path, *more: str | Path, staged: bool = False) -> Claim | None:
    """Called before ``path`` (and ``more``) are created or replaced: when they lie in a
    folder this process has claimed, they are listed in its marker (OutputError if one is
    a file in the way that it does not list, or lies behind a symbolic link); ``staged``:
    the staging folder beside ``path`` is listed in the same rewrite (an atomic write).
    Returns that claim (None: not in a claimed folder; the caller's own business)."""
    claim, _ = _held(path)
    if claim is None:
        return None
    claim.will_write(*(_held(p)[1] for p in (path, *more)),
                     staging=_held(Path(path).parent / STAGING)[1] if staged else None)
    return claim


def staging(folder: str | Path) -> Path | None:
    """The staging folder of atomic writes into ``folder`` (``folder/STAGING``), made
    where missing: listed once in the marker of the claimed folder it lies in (its
    temporary files are removed by the next claim). None where it cannot be made (no
    room, something else by that name: the caller writes its temporary file into the
    folder itself, listed)."""
    target = Path(folder) / STAGING
    claim, rel = _held(target)
    if claim is not None:
        return claim.stage(rel)
    try:
        os.mkdir(target)
    except FileExistsError:
        pass
    except OSError:
        return None
    return target if (target.is_dir() and not target.is_symlink()) else None


def forget(*paths: str | Path) -> None:
    """Unlist files of a claimed folder that no longer exist (renamed or deleted)."""
    for p in paths:
        claim, rel = _held(p)
        if claim is not None:
            claim.forget(rel)


def remove(path: str | Path) -> bool:
    """Delete ``path`` if it is a file the marker of its claimed folder lists, and unlist
    it (``Claim.remove``); a file of the user's, or one outside every claimed folder, is
    never deleted. True if no listed file of that name is left."""
    claim, rel = _held(path)
    if claim is None:
        return not os.path.lexists(path)
    return claim.remove(rel)


def _check_path(path: Path, what: str) -> None:
    if path.is_symlink() and not path.exists():
        raise FolderError(f"{what} {path} is a symbolic link to {os.readlink(path)!r}, "
                          "which does not exist; remove the link or choose another folder")
    if path.exists() and not path.is_dir():
        raise FolderError(f"{what} {path} exists and is not a folder; choose another")


def claim(path: str | Path, kind: str, *, force: bool = False, resume: bool = False,
          files=(), replace: bool = False, hint: str = "pass --force to replace it",
          what: str = "output folder", command: str = "") -> Claim:
    """Take ``path`` as this process's output folder of ``kind``.

    * absent or empty: created, marked and locked;
    * marked for this folder with the same kind and not live: with ``resume`` (grids and
      campaigns: the caller decides what to keep) or ``force`` taken as it is (with
      ``force`` the caller calls ``Claim.replace`` once its checks passed: exactly the
      files the marker lists are deleted, anything else stays); otherwise refused;
    * a kind of ``ADDING`` (``files``, ``fmus``) also takes a folder that holds other files
      (it adds files, and refuses one in the way), and ``files`` a folder of any kind;
    * live (another process holds the lock), marked with another kind, marked for another
      folder (copied), with a symlinked, damaged or earlier-format marker, or not empty and
      unmarked (not ours): refused, with or without ``force``.

    ``files``: the files the command will write (relative to ``path``), checked before the
    claim returns (``Claim.check_writable``: one of the user's in the way is refused; one
    of ours without ``replace``, with ``hint``). The marker is locked first and the
    decision is made on the record read from the locked marker, so a writer that finished
    a moment ago is seen as it left the folder. A refused claim leaves the folder as it
    was (a marker or folder it made is removed again, a marker it found is not rewritten).
    A moved folder (same inode) is taken, and its marker records the new path.

    Raises FolderError (exit 2) when refused; OutputError when the folder cannot be created
    or written (read-only, full disk: the caller reports it, exit 1).
    """
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r}: one of {', '.join(KINDS)}")
    path = Path(path)
    _check_path(path, what)
    made_folder = not path.is_dir()
    if made_folder:
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(path, exc) from None
    elif (kind not in ADDING and not os.path.lexists(path / MARKER)
          and any(True for _ in os.scandir(path))):
        _refuse_unmarked(path, what)    # nothing is created in a folder of the user's
    fd, made = _lock_marker(path, what)
    try:
        rec = None if os.fstat(fd).st_size == 0 else _read_fd(fd)
        problem = None
        if rec is None and os.fstat(fd).st_size:
            problem = f"its marker {MARKER} is damaged (not a JSON object)"
        elif rec is not None:
            problem = _problem(path, rec)
        state = _state(path, rec, problem, locked=False)
        entries = [e.name for e in os.scandir(path) if e.name != MARKER]
        _decide(path, kind, state, entries, force=force, resume=resume, what=what)
        record = rec
        if record is not None:
            record = dict(record)
            if force and state.kind == kind:
                _check_runs(path, record)       # refused before anything is touched
        else:                       # a new marker: this folder's, nothing listed yet
            record = {"format": FORMAT, "kind": kind, **_identity(path),
                      "created": made_folder, "files": [], "folders": [], "runs": []}
        for key in _LISTS:
            record[key] = [r for r in record.get(key, []) if _safe_rel(r)]
        _check_files(path, record, files, replace=replace, hint=hint)
    except BaseException:
        if made:                    # the marker this claim made, still empty: removed
            _unlink_quietly(path / MARKER)
        if made_folder:
            try:
                os.rmdir(path)
            except OSError:
                pass
        os.close(fd)
        raise
    # only a folder this code made (its marker alone) may be removed again by abandon();
    # an empty folder the user made stays
    created = made_folder or (not entries and bool(record.get("created"))
                              and rec is not None and state.status is None)
    before = dict(record)
    record.update(_identity(path))      # a moved folder: its new path
    if state.kind in (None, kind):      # a command joining a folder of another kind (plot
        # into a run folder) leaves its writer's record as it is
        record.update(pid=os.getpid(), host=host(),
                      started=time.strftime("%Y-%m-%dT%H:%M:%S%z"), command=command,
                      note="written by uvms-cosim: its writer holds a lock on this file; "
                           "'files' lists what uvms-cosim wrote here, the only files "
                           "--force deletes")
    _drop_staged(path, record)
    try:
        return Claim(path, kind, fd, state, created, record, made,
                     save=made or record != before or rec is None)
    except BaseException:
        os.close(fd)
        raise


def check(path: str | Path, kind: str, *, files=(), replace: bool = False,
          hint: str = "pass --force to replace it", what: str = "output folder") -> None:
    """``claim``'s refusals (FolderError) for the folder as it is now, without taking or
    changing anything: a command with long work before it writes (l1-check's sampling,
    export-ssp's FMU build) is refused before that work. ``claim`` decides again, on the
    locked marker, when it writes."""
    path = Path(path)
    _check_path(path, what)
    if not path.is_dir():
        return
    rec, problem = _marker(path)
    state = _state(path, rec, problem, locked=lambda: _locked_by_other(path))
    entries = [e.name for e in os.scandir(path) if e.name != MARKER]
    _decide(path, kind, state, entries, force=False, resume=False, what=what)
    record = {"files": [r for r in (rec or {}).get("files", []) if _safe_rel(r)]}
    _check_files(path, record, files, replace=replace, hint=hint)


def _refuse_unmarked(path: Path, what: str):
    raise FolderError(
        f"{what} {path} is not empty and was not written by uvms-cosim (it has no "
        f"{MARKER} marker); nothing there is touched, with or without --force: "
        "choose another folder")


def _decide(path: Path, kind: str, state: State, entries: list, *, force: bool,
            resume: bool, what: str) -> None:
    """FolderError when ``kind`` may not take a folder in ``state`` (holding ``entries``
    besides its marker)."""
    if state.problem:
        raise FolderError(f"{what} {path}: {state.problem}; nothing there is replaced "
                          "or deleted, with or without --force: choose another folder")
    if entries and state.kind is None and kind not in ADDING:
        _refuse_unmarked(path, what)
    joins = kind == "files" or (kind in ADDING and state.kind == "files")
    if state.kind not in (None, kind) and not joins:
        raise FolderError(f"{what} {path} is a uvms-cosim {state.kind} folder, not a "
                          f"{kind} folder; choose another")
    if state.live:
        raise FolderError(f"{what} {path} is {state.describe()}; wait for it to "
                          "finish or choose another folder")
    if entries and state.kind == kind and kind not in ADDING and not (force or resume):
        raise FolderError(f"{what} {path} holds a uvms-cosim {kind} ({state.describe()}); "
                          "choose another folder, or pass --force to replace it")


def _lock_marker(path: Path, what: str) -> tuple[int, bool]:
    """(fd, made) of ``path``'s marker, opened without following a symbolic link (made
    where missing: ``made``) and locked exclusively: FolderError if another process holds
    the lock or the marker is not a regular file. The lock is taken on the file that is
    the marker once locked (one removed or replaced in between is opened again)."""
    for _ in range(10):
        made = False
        try:
            fd = _open_marker(path, os.O_RDWR)
        except FileNotFoundError:
            try:
                fd = _open_marker(path, os.O_RDWR | os.O_CREAT | os.O_EXCL)
                made = True
            except FileExistsError:
                continue
            except OSError as exc:
                raise OutputError(path / MARKER, exc) from None
        except OSError as exc:
            _, problem = _marker(path)
            if problem or exc.errno in (errno.ELOOP, errno.EISDIR, errno.ENXIO):
                problem = problem or f"its marker {MARKER} is not a regular file"
                raise FolderError(f"{what} {path}: {problem}; "
                                  "nothing there is replaced or deleted, with or without "
                                  "--force: choose another folder") from None
            raise OutputError(path / MARKER, exc) from None
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                raise FolderError(f"{what} {path}: its marker {MARKER} is not a regular "
                                  "file; nothing there is replaced or deleted, with or "
                                  "without --force: choose another folder")
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            try:
                now = os.lstat(path / MARKER)
            except FileNotFoundError:
                now = None
            if now is None or (now.st_dev, now.st_ino) != (st.st_dev, st.st_ino):
                os.close(fd)        # removed (a refused claim, abandon) or replaced
                continue
            return fd, made
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise FolderError(f"{what} {path} is {inspect(path).describe()}; wait "
                                  "for it to finish or choose another folder") from None
            raise OutputError(path / MARKER, exc) from None
        except BaseException:
            os.close(fd)
            raise
    raise OutputError(path / MARKER, OSError(errno.EAGAIN, "the marker kept changing "
                                             "while it was locked"))


def _unlink_quietly(p: Path) -> None:
    try:
        os.unlink(p)
    except OSError:
        pass


def _check_files(folder: Path, record: dict, rels, *, replace: bool, hint: str) -> None:
    """Refuse (FolderError) when one of ``rels`` is in the way: a file ``record`` does not
    list (the user's: never replaced), or a listed one without ``replace``."""
    listed = set(record["files"])
    for rel in rels:
        safe = _safe_rel(rel)
        if safe is None:
            raise ValueError(f"{rel!r} is not a relative path inside {folder}")
        p = folder / safe
        if not os.path.lexists(p):
            continue
        if safe not in listed or not p.is_file() or p.is_symlink():
            raise FolderError(
                f"{p} exists and was not written by uvms-cosim (the folder's {MARKER} "
                "does not list it): it is not replaced, with or without --force; move "
                "it away or choose another folder")
        if not replace:
            raise FolderError(f"{p} exists (written by uvms-cosim); {hint}, or choose "
                              "another folder")


#: the name ``atomic.atomic_write`` gives a temporary file in a staging folder
TEMPORARY = re.compile(r"\..+\.[0-9a-f]{8}\.tmp")


def _drop_staged(folder: Path, record: dict) -> None:
    """The temporary files of atomic writes that a killed writer left in the staging
    folders the marker lists (only files named as ``atomic.atomic_write`` names them;
    this process holds the lock now, so no write of ours is under way), then each staging
    folder once it is empty (and unlisted when gone); also temporary files listed one by
    one (markers of the previous release)."""
    staged = [r for r in record["files"] if PurePosixPath(r).parent.name == STAGING]
    record["files"] = [r for r in record["files"]
                       if r not in staged or not _unlink_file(folder, r)]
    kept = []
    for rel in record["folders"]:
        if PurePosixPath(rel).name != STAGING:
            kept.append(rel)
            continue
        p = folder / rel
        if p.is_symlink() or not p.is_dir():
            if os.path.lexists(p):
                kept.append(rel)
            continue
        for e in os.scandir(p):
            if TEMPORARY.fullmatch(e.name) and e.is_file(follow_symlinks=False):
                _unlink_quietly(Path(e.path))
        try:
            os.rmdir(p)
        except OSError:
            kept.append(rel)        # something else is there: it stays, and the folder
    record["folders"] = kept
    for rel in {PurePosixPath(r).parent.as_posix() for r in staged}:
        try:
            os.rmdir(folder / rel)
        except OSError:
            pass


def _check_runs(folder: Path, record: dict) -> None:
    """Every run sub-folder a marker lists may be cleared: its own marker (if still there)
    is bound to it and not locked; FolderError otherwise (nothing touched yet)."""
    for rel in record.get("runs", []):
        child = folder / rel
        if not os.path.lexists(child / MARKER) or child.is_symlink():
            continue
        state = inspect(child)
        if state.problem:
            raise FolderError(f"run folder {child}: {state.problem}; nothing of {folder} is "
                              "replaced or deleted: move it away first")
        if state.live:
            raise FolderError(f"run folder {child} is {state.describe()}; wait for it to "
                              "finish")


def _unlink_file(folder: Path, rel: str) -> bool:
    """Remove the regular file ``rel`` of ``folder`` (not a folder or a symbolic link of the
    same name, not behind a symbolic link); True if it is gone."""
    safe = _safe_rel(rel)
    if safe is None:
        return False
    p = folder
    for part in PurePosixPath(safe).parts[:-1]:
        p = p / part
        if p.is_symlink() or not p.is_dir():
            return not os.path.lexists(folder / safe)
    p = folder / safe
    try:
        st = os.lstat(p)
    except FileNotFoundError:
        return True
    if not stat.S_ISREG(st.st_mode):
        return False
    try:
        os.unlink(p)
    except FileNotFoundError:
        pass
    return True


def _clear(folder: Path, record: dict) -> None:
    """Delete what ``record`` lists in ``folder`` (``replace``); the lists keep what stays
    (a run folder that still holds files of the user's, a folder that is not empty)."""
    runs = []
    for rel in record.get("runs", []):
        if not _clear_run(folder / rel):
            runs.append(rel)
        elif rel in record.get("folders", []):
            record["folders"].remove(rel)
    record["runs"] = runs
    record["files"] = [r for r in record.get("files", []) if not _unlink_file(folder, r)]
    kept = []
    for rel in sorted(record.get("folders", []), key=lambda r: -r.count("/")):
        p = folder / rel
        try:
            if p.is_dir() and not p.is_symlink():
                os.rmdir(p)
        except OSError:
            kept.append(rel)              # not empty: something of the user's is there
    record["folders"] = [r for r in record.get("folders", []) if r in kept]


def _clear_run(child: Path) -> bool:
    """Clear a run sub-folder by its own marker (locked first, then read from the locked
    file: a run that ended a moment ago is seen as it left it); True if the folder is
    gone."""
    if child.is_symlink() or not child.is_dir():
        return not os.path.lexists(child)
    try:
        fd = _open_marker(child, os.O_RDWR)
    except OSError:
        return False                 # no marker (any more), a symlink: untouched
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            return False
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        now = os.lstat(child / MARKER)
        if (now.st_dev, now.st_ino) != (st.st_dev, st.st_ino):
            return False
        rec = _read_fd(fd)
        if rec is None or _problem(child, rec):
            return False             # not ours any more: untouched
        _clear(child, rec)
        if not [e.name for e in os.scandir(child) if e.name != MARKER] \
                and rec.get("created"):
            os.unlink(child / MARKER)
            os.rmdir(child)
            return True
        _write_marker(fd, rec, child / MARKER)
        return False
    except (OSError, OutputError):
        return False
    finally:
        os.close(fd)
