"""The foreign FMUs (build_fc.py: plain C, built with cc), once per test session."""

import build_fc
import pytest


@pytest.fixture(scope="session")
def fc(tmp_path_factory):
    """Variant name -> its built FMU (build_fc.VARIANTS)."""
    return build_fc.build_all(tmp_path_factory.mktemp("foreign_fc"))
