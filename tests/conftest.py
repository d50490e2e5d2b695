"""Shared fixtures: the FMUs are built once per test session (all presets, all kinds)."""

import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """Build every FMU once into a session folder; returns the folder (``<preset>/<kind>.fmu``).
    Set UVMS_TEST_FMU_DIR to reuse FMUs built earlier (local iteration only)."""
    reuse = os.environ.get("UVMS_TEST_FMU_DIR")
    if reuse:
        return pathlib.Path(reuse).resolve()
    from orchestrator.build import build
    if "PYTEST_XDIST_WORKER" not in os.environ:
        out = tmp_path_factory.mktemp("fmus")
        build(out=out, log=lambda *a: None)
        return out
    # `make test` runs the tests in parallel workers (pytest-xdist), which share one build:
    # the first to take the lock builds, the others then find every FMU current (build
    # keeps those) in seconds
    import fcntl
    out = tmp_path_factory.getbasetemp().parent / "fmus"
    with open(tmp_path_factory.getbasetemp().parent / "fmus.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        build(out=out, log=lambda *a: None)
    return out


#: the folder a test lives in gives its marker: ``-m "not system and not fmu"`` is the fast
#: subset (the core's math and the scenario, CLI and analysis checks: no FMU is built)
FOLDER_MARKERS = {"system": "system", "fmu": "fmu", "foreign": "fmu"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        folder = pathlib.Path(str(item.path)).parent.name
        if folder in FOLDER_MARKERS:
            item.add_marker(FOLDER_MARKERS[folder])


@pytest.fixture(scope="session")
def own_example(tmp_path_factory):
    """examples/own_controller copied as a user would have it (beside the project's
    scenarios/, which its grid reads), with the user's PD controller built by pythonfmu
    (``pythonfmu build --no-external-tool -f pd_controller.py pd_law.py``, as its
    docstring says): the copy's
    folder, holding PDController.fmu."""
    import shutil
    import subprocess
    import sys
    root = tmp_path_factory.mktemp("user")
    (root / "scenarios").symlink_to(ROOT / "scenarios")
    d = root / "examples" / "own_controller"
    shutil.copytree(ROOT / "examples" / "own_controller", d,
                    ignore=shutil.ignore_patterns("*.fmu", "__pycache__"))
    r = subprocess.run([sys.executable, "-m", "pythonfmu", "build", "--no-external-tool",
                        "-f", "pd_controller.py", "pd_law.py"], cwd=d, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0 and (d / "PDController.fmu").is_file(), r.stdout + r.stderr
    return d
