"""A file written complete or absent: ``atomic_write`` (a temporary file in the folder's
staging sub-folder, then one rename) and ``write_json``, by the one writing rule of
orchestrator.folders (in a claimed folder the file is listed in its marker first, and a file
in the way that the marker does not list is refused). Every file uvms-cosim writes whole
goes through here: a run folder's files, a grid's or campaign's record and summaries, the
figures, an SSP package, the build's FMU files."""

from __future__ import annotations

import errno
import json
import os
import secrets
from pathlib import Path

from . import folders
from .folders import OutputError

_UMASK = os.umask(0)
os.umask(_UMASK)


def _drop_staging(folder: Path) -> None:
    try:
        os.rmdir(folder / folders.STAGING)  # only when empty (another write may be under way)
    except OSError:
        pass


def atomic_write(path: Path, write) -> None:
    """Call ``write(tmp_path)`` then rename tmp -> path. The temporary file lies in the
    folder's hidden staging sub-folder (``folders.staging``: listed once in the marker of a
    claimed folder, so a process killed while writing leaves its half-written file there,
    never under a name a reader takes for a result, and the next claim removes it), on the
    same file system: the rename is atomic on POSIX. The file is complete or absent; an
    OSError becomes ``OutputError`` (the temporary file is removed, so a full disk gets
    its space back). In a folder this process has claimed ``path`` is listed in its
    marker first, and a file in the way that it does not list is refused
    (``folders.before_write``: the one writing rule)."""
    path = Path(path)
    made = listed = False
    tmp = None
    try:
        claim = folders.before_write(path, staged=True)   # one marker rewrite
        for _ in range(5):
            staging = folders.staging(path.parent)
            tmp = (staging or path.parent) / f".{path.name}.{secrets.token_hex(4)}.tmp"
            if staging is None and claim is not None:
                folders.before_write(tmp)       # no staging folder: the name is listed
                listed = True
            try:
                fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW,
                             0o600)
                break
            except FileNotFoundError:       # another writer removed the empty staging
                continue
        else:
            raise FileNotFoundError(errno.ENOENT, "cannot make a temporary file", str(tmp))
        made = True
        os.close(fd)
        write(str(tmp))
        os.chmod(tmp, 0o666 & ~_UMASK)        # created private
        os.replace(tmp, path)
        made = False
    except BaseException as exc:
        if made:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        if isinstance(exc, OSError):
            raise OutputError(path, exc) from None
        raise
    finally:
        if listed:
            folders.forget(tmp)             # renamed or removed: unlisted
        _drop_staging(path.parent)


def write_json(path: Path, data: dict) -> None:
    def w(tmp):
        with open(tmp, "w") as fh:
            json.dump(data, fh, indent=2, allow_nan=True)
            fh.write("\n")
    atomic_write(path, w)
