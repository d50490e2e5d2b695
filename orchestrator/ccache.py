"""C code compiled once per source digest and cached: the FMU runtime (``build``) and the
isolation proxy and server (``isolation``).

An output is named by the digest of what made it (compiler, flags, sources), kept in
``STATE_ROOT/<folder>`` (``build/<folder>`` of a checkout, the user's data folder for an
installed wheel: orchestrator/defaults.py), or, where that cannot be written (a read-only
checkout), in one private temporary folder per process and folder name (removed at exit).
It is compiled into a temporary name and moved into place (``os.replace``), so a concurrent
process never loads a half-written file; the temporary is removed when the
compiler fails.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from .defaults import STATE_ROOT

#: folder name -> this process's private folder for it (a read-only checkout)
_PRIVATE: dict[str, Path] = {}


def digest(*parts: str | bytes) -> str:
    """The first 16 hex digits of the SHA-256 of ``parts`` (str encoded as UTF-8)."""
    h = hashlib.sha256()
    for p in parts:
        h.update(p.encode() if isinstance(p, str) else p)
    return h.hexdigest()[:16]


def folder(name: str, cache: Path | None = None) -> Path:
    """Where outputs of ``name`` are cached: ``cache`` or ``STATE_ROOT/<name>`` when it can be
    written, else this process's private folder for ``name`` (made once)."""
    root = Path(cache) if cache else STATE_ROOT / name
    try:
        root.mkdir(parents=True, exist_ok=True)
        if os.access(root, os.W_OK):
            return root
    except OSError:
        pass
    if name not in _PRIVATE:
        _PRIVATE[name] = Path(tempfile.mkdtemp(prefix=f"uvms-{name}-"))
    return _PRIVATE[name]


def _remove_private() -> None:
    for d in _PRIVATE.values():
        shutil.rmtree(d, ignore_errors=True)
    _PRIVATE.clear()


atexit.register(_remove_private)


def compile_once(out: Path, cmd: list[str], *, error: type[Exception], what: str,
                 no_compiler: str, cwd: Path | None = None) -> Path:
    """``out``, compiled by ``cmd`` (without its ``-o``) unless it is already there.

    Raises ``error``: ``no_compiler`` (with ``{exc}`` replaced by the OSError) when the
    compiler cannot be run, "compiling <what> failed (<command>): <its stderr>" when it
    fails."""
    if out.is_file():
        return out
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    cmd = [*cmd, "-o", str(tmp)]
    try:
        try:
            r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
        except OSError as exc:
            raise error(no_compiler.format(exc=exc)) from None
        if r.returncode:
            raise error(f"compiling {what} failed ({' '.join(cmd)}):\n{r.stderr}")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return out
