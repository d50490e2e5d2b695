"""The core works where numba cannot cache next to the package (read-only install, FMU
extracted to a read-only folder): it falls back to a temporary cache folder, and results
are the same (docs/model.md, "Speed")."""

import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]

SCRIPT = r"""
import numpy as np
import uvms, uvms._jit
m = uvms.Model.from_preset("jason_puma", current=(0.1, 0.0, 0.0))
x = m.forward_dynamics(np.full(9, 0.1), np.full(9, 0.2), np.full(9, 3.0))
print(uvms.__file__)
print(uvms._jit.cache_mode)
print(" ".join(repr(float(v)) for v in x))
"""


def test_unwritable_cache_locations_fall_back(tmp_path):
    pkg = tmp_path / "site" / "uvms"
    shutil.copytree(ROOT / "uvms", pkg, ignore=shutil.ignore_patterns("__pycache__"))
    # numba cannot use the in-tree cache: __pycache__ is a file, not a folder (root ignores
    # permission bits, so a read-only folder cannot be simulated with chmod) ...
    (pkg / "__pycache__").write_text("not a folder")
    # ... nor the user-wide one: the cache home is a file as well
    blocker = tmp_path / "cache_home_is_a_file"
    blocker.write_text("")
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(PYTHONPATH=str(pkg.parent), XDG_CACHE_HOME=str(blocker), HOME=str(blocker),
               PYTHONDONTWRITEBYTECODE="1")
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                       env=env, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    where, mode, values = r.stdout.strip().splitlines()
    assert where.startswith(str(pkg.parent))        # the copy was imported, not the repo
    assert mode == "temporary"
    from uvms import Model
    ref = Model.from_preset("jason_puma", current=(0.1, 0.0, 0.0)).forward_dynamics(
        np.full(9, 0.1), np.full(9, 0.2), np.full(9, 3.0))
    # same compiled arithmetic, same inputs: bit-identical
    np.testing.assert_array_equal(np.array([float(v) for v in values.split()]), ref)


def test_a_change_to_any_source_drops_the_whole_compile_cache(tmp_path):
    """numba keys a cached kernel by its own bytecode, not by the kernels it calls: a
    compiled step cached before uvms/dynamics.py changed would keep running the old
    dynamics. uvms._jit records the digest of the package's sources next to the cache and
    drops every cache file (all __pycache__ folders of the package) when it differs; an
    unchanged package keeps its cache (what an FMU's shipped cache relies on)."""
    site = tmp_path / "site"
    shutil.copytree(ROOT / "uvms", site / "uvms", ignore=shutil.ignore_patterns("__pycache__"))
    env = {**os.environ, "PYTHONPATH": str(site)}

    def import_uvms():
        r = subprocess.run([sys.executable, "-c", "import uvms._jit, uvms; print(uvms.__file__)"],
                           env=env, capture_output=True, text=True, cwd=tmp_path)
        assert r.returncode == 0 and str(site) in r.stdout, r.stderr

    import_uvms()
    marker = site / "uvms" / "__pycache__" / "uvms-sources.sha256"
    assert marker.is_file()
    fakes = [site / "uvms" / "__pycache__" / "steps.plant_step-1.py311.nbi",
             site / "uvms" / "control" / "__pycache__" / "l1._proj1-2.py311.1.nbc"]
    for f in fakes:
        f.parent.mkdir(exist_ok=True)
        f.write_bytes(b"cached")
    import_uvms()                                    # same sources: kept
    assert all(f.exists() for f in fakes)
    with open(site / "uvms" / "dynamics.py", "a") as fh:
        fh.write("\n# an edit\n")
    import_uvms()                                    # a callee changed: all dropped
    assert not any(f.exists() for f in fakes)
    assert marker.read_text().strip() != ""


def test_a_kernel_outside_the_core_keeps_its_cache_only_while_the_core_is_unchanged(tmp_path):
    """The orchestrator's master loop is compiled with uvms._jit's njit and inlines the
    core's pointer intrinsic: numba would keep its cached loop after uvms/_jit.py changed.
    njit records the core's digest in that module's __pycache__ too and drops the
    module's cache files when the core's sources differ (its own file numba checks)."""
    site = tmp_path / "site"
    shutil.copytree(ROOT / "uvms", site / "uvms", ignore=shutil.ignore_patterns("__pycache__"))
    (site / "host").mkdir()
    (site / "host" / "__init__.py").write_text("")
    (site / "host" / "loop.py").write_text(
        "import numba\nimport numpy as np\nfrom uvms._jit import njit, pointer\n\n\n"
        "@njit\ndef first(a):\n"
        "    return numba.carray(pointer(a.ctypes.data, numba.float64), a.size)[0]\n")
    env = {**os.environ, "PYTHONPATH": str(site)}
    script = ("import numpy as np\nfrom host.loop import first\n"
              "print(first(np.array([2.5, 1.0])))\n")

    def run():
        r = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                           text=True, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert r.stdout.strip() == "2.5"          # the pointer reads the array's memory

    run()
    cache = site / "host" / "__pycache__"
    marker = cache / "uvms-sources.sha256"
    cached = sorted(cache.glob("loop.first-*.nb[ic]"))
    assert marker.is_file() and len(cached) == 2           # the index and its data
    stamp = [f.stat().st_mtime_ns for f in cached]
    run()                                                  # nothing changed: kept
    assert [f.stat().st_mtime_ns for f in cached] == stamp
    with open(site / "uvms" / "_jit.py", "a") as fh:
        fh.write("\n# an edit\n")
    fake = cache / "loop.stale-9.py311.nbi"
    fake.write_bytes(b"cached")
    run()                                                  # the core changed: dropped
    assert not fake.exists()
    assert sorted(cache.glob("loop.first-*.nb[ic]"))       # and compiled afresh
