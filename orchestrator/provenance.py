"""What a result folder records about the software that wrote it: package versions and the
git revision of the checkout (``-dirty`` when tracked files were changed)."""

from __future__ import annotations

import platform
import subprocess

import uvms

from .defaults import CHECKOUT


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
    """The checkout's commit (``-dirty`` with uncommitted changes); None in an installed
    wheel (whose site-packages may lie inside some other git work tree) or without git."""
    if CHECKOUT is None:
        return None
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=CHECKOUT, capture_output=True,
                             text=True, timeout=5)
        if rev.returncode:
            return None
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=CHECKOUT, capture_output=True, text=True, timeout=5)
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None
