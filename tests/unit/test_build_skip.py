"""Issue 27: `build` keeps the FMUs that are current (the digest of their sources and
parameters, stored in each FMU) and says so; a stale or missing one, or --force, builds.
The build itself is not run here (tests/fmu builds and runs every FMU): the first step of
a real build, the pythonfmu worker's subprocess, is replaced by a sentinel."""

import shutil
import subprocess
import zipfile

import pytest

from orchestrator import build as B


class Built(Exception):
    """The build went past the skip: it started the pythonfmu worker."""


@pytest.fixture
def no_worker(monkeypatch):
    real_run = subprocess.run          # B.subprocess is the module: patched in place

    def run(cmd, *a, **k):
        if any("_build_worker.py" in str(c) for c in cmd):
            raise Built
        return real_run(cmd, *a, **k)
    monkeypatch.setattr(B.subprocess, "run", run)


def _fake_fmus(out, digest_of, kinds=("plant", "reference")):
    """FMUs as an earlier build left them: listed in the folder's marker (kind fmus), so a
    stale one may be rebuilt (issue 23's writing rule: an unlisted file never is)."""
    from orchestrator import folders
    for k in kinds:
        p = out / "mares" / f"{k}.fmu"
        p.parent.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(p, "w") as z:
            z.writestr(B.DIGEST_ENTRY, digest_of(k) + "\n")
    with folders.claim(out, "fmus") as c:
        c.adopt(*(f"mares/{k}.fmu" for k in kinds))


def _digest(core=None):
    lib = B.compile_runtime()
    common = B.build_digest(core or B.ROOT / "uvms", "uvms", lib)
    return lambda kind: B._fmu_digest(common, "mares", kind)


def test_current_fmus_are_kept_and_named(tmp_path, no_worker):
    _fake_fmus(tmp_path, _digest())
    log = []
    assert B.build(presets=("mares",), kinds=("plant", "reference"), out=tmp_path,
                   log=log.append) == []
    assert log[0] == (f"current {tmp_path}/mares/plant.fmu (built from these sources: kept; "
                      "--force rebuilds)")
    assert log[-1].startswith("2 FMUs current, none built (")


def test_a_stale_a_missing_fmu_and_force_build(tmp_path, no_worker):
    _fake_fmus(tmp_path, lambda k: "0" * 20, kinds=("plant",))      # another build's
    with pytest.raises(Built):
        B.build(presets=("mares",), kinds=("plant",), out=tmp_path, log=lambda m: None)
    with pytest.raises(Built):                                       # none there
        B.build(presets=("mares",), kinds=("reference",), out=tmp_path, log=lambda m: None)
    _fake_fmus(tmp_path, _digest(), kinds=("plant",))
    with pytest.raises(Built):
        B.build(presets=("mares",), kinds=("plant",), out=tmp_path, log=lambda m: None,
                force=True)


def test_a_stale_fmu_of_the_users_is_never_rebuilt_over(tmp_path, no_worker):
    """A stale FMU at a target that the folder's marker does not list is the user's: the
    build refuses before it starts (issue 23), with or without force."""
    from orchestrator import folders
    p = tmp_path / "mares" / "plant.fmu"
    p.parent.mkdir(parents=True)
    p.write_bytes(b"my FMU")
    for force in (False, True):
        with pytest.raises(folders.FolderError, match="exists and was not written by "
                                                      "uvms-cosim"):
            B.build(presets=("mares",), kinds=("plant",), out=tmp_path,
                    log=lambda m: None, force=force)
    assert p.read_bytes() == b"my FMU"


def test_the_digest_follows_the_parameters_and_the_preset(tmp_path):
    """An edited preset value (a parameter's source) makes every FMU stale; the digest
    differs per preset and kind."""
    core = tmp_path / "uvms"
    shutil.copytree(B.ROOT / "uvms", core, ignore=shutil.ignore_patterns("__pycache__"))
    d0 = _digest(core)
    presets = core / "presets.py"
    presets.write_text(presets.read_text() + "\n# an edit\n")
    assert _digest(core)("plant") != d0("plant")
    assert d0("plant") != d0("reference")
