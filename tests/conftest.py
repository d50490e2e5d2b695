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
    out = tmp_path_factory.mktemp("fmus")
    build(out=out, log=lambda *a: None)
    return out


#: the folder a test lives in gives its marker: ``-m "not system and not fmu"`` is the fast
#: subset (the core's math and the scenario, CLI and analysis checks: no FMU is built)
FOLDER_MARKERS = {"system": "system", "fmu": "fmu"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        folder = pathlib.Path(str(item.path)).parent.name
        if folder in FOLDER_MARKERS:
            item.add_marker(FOLDER_MARKERS[folder])
