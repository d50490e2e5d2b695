"""The package as a user installs it: a wheel built from this checkout, installed into a
fresh venv outside it, run from a working folder of the user's (issue 26, D5).

The fresh venv gets the wheel itself with ``pip install --no-deps``; its third-party
dependencies (numpy, numba, pythonfmu, fmpy, distributed, ...) come from the project's own
venv through one ``.pth`` line, so the test needs no network and no 500 MB download. That
line adds a plain folder to ``sys.path``: the project's editable install there is not
activated (a ``.pth`` inside an added folder is not processed), and the test asserts that
every module of ours is imported from the fresh venv. What the dependency resolution of a
real ``pip install`` would see, the wheel's Requires-Dist, is checked against
pyproject.toml.
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

from uvms.kinds import KINDS

ROOT = Path(__file__).resolve().parents[2]

#: a user's scenario, written in their own folder: MARES, FBL, the helix, 2 s
SCENARIO = """preset = "mares"
duration = 2.0
step = 0.001
[controller]
type = "fbl"
[reference]
vehicle_path = "helix"
[uncertainty]
delta_M = 0.25
[outputs]
interval = 0.01
"""

#: campaigns/smoke.toml with its base the user's scenario: 3 controllers x 2 mass errors,
#: 2 samples of 0.5 s each
CAMPAIGN = """name = "smoke"
base = "helix.toml"
duration = 0.5
samples = 2
seed = 1
timeout = 120.0
[scenario]
settling_time = 0.2
[factors]
controller.type = {grid = ["fbl", "smc", "l1"]}
uncertainty.delta_M = {grid = [0.0, 0.25]}
uncertainty.delta_rho = {uniform = [0.0, 0.15]}
"""


def _run(cmd, user, **kw):
    r = subprocess.run(cmd, cwd=user["work"], env=user["env"], capture_output=True, text=True,
                       timeout=kw.pop("timeout", 600), **kw)
    return r


@pytest.fixture(scope="module")
def user(tmp_path_factory):
    """The wheel built, a fresh venv with it installed, a working folder outside the
    checkout and an environment that points nowhere into it."""
    tmp = tmp_path_factory.mktemp("wheel")
    wheels = tmp / "dist"
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                        "--no-build-isolation", "--quiet", "-w", str(wheels), str(ROOT)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    (wheel,) = wheels.glob("uvms_cosim-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    clean = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install",
                        "--no-deps", "--no-index", "--quiet", str(wheel)],
                       capture_output=True, text=True, timeout=300, env=clean)
    assert r.returncode == 0, r.stdout + r.stderr
    purelib = subprocess.run([str(python), "-c", "import sysconfig; "
                              "print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True, env=clean).stdout.strip()
    (Path(purelib) / "uvms_test_dependencies.pth").write_text(
        sysconfig.get_paths()["purelib"] + "\n")
    work = tmp / "work"
    work.mkdir()
    env = {"PATH": f"{venv / 'bin'}{os.pathsep}/usr/bin{os.pathsep}/bin",
           "HOME": str(tmp / "home"), "XDG_DATA_HOME": str(tmp / "data"),
           "TMPDIR": str(tmp_path_factory.getbasetemp()), "LANG": "C.UTF-8"}
    return {"wheel": wheel, "venv": venv, "python": python, "purelib": Path(purelib),
            "work": work, "env": env, "data": tmp / "data", "installed": _files(purelib)}


def _files(folder) -> set[Path]:
    return {p for p in Path(folder).rglob("*") if "__pycache__" not in p.parts}


def test_the_wheel_holds_every_package_and_the_shipped_files(user):
    names = set(zipfile.ZipFile(user["wheel"]).namelist())
    # every package folder of the tree (a folder with __init__.py) is in the wheel
    for init in [*ROOT.glob("uvms/**/__init__.py"), *ROOT.glob("orchestrator/**/__init__.py"),
                 *ROOT.glob("analysis/**/__init__.py")]:
        rel = init.relative_to(ROOT).as_posix()
        assert rel in names, f"{rel} is not in the wheel"
    assert "uvms_fmi/__init__.py" in names
    # the files build, demo, grid and campaign read, as package data
    shipped = ["fmus/runtime/uvms_fmi2.c", "fmus/runtime/fmi2_types.h",
               "fmus/uvms_fmi/table.py", "fmus/uvms_fmi/slave.py",
               "scenarios/demo_grid.toml", "scenarios/fair_grid.toml", "campaigns/smoke.toml"]
    for rel in shipped:
        assert f"orchestrator/shipped/{rel}" in names, rel
    for src in ROOT.glob("fmus/*/*.py"):
        rel = src.relative_to(ROOT).as_posix()
        assert f"orchestrator/shipped/{rel}" in names, f"{rel} is not in the wheel"
    assert "orchestrator/native/iso_server.c" in names
    # what a real pip install resolves: the wheel's Requires-Dist is pyproject's list
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(user["wheel"]).read(meta).decode()
    required = {ln.split(":", 1)[1].strip() for ln in text.splitlines()
                if ln.startswith("Requires-Dist:") and "extra ==" not in ln}
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]

    def name(req):
        return req.split(">")[0].split("<")[0].split("=")[0].strip().lower()
    assert {name(r) for r in required} == {name(d) for d in deps}


def test_our_modules_come_from_the_fresh_venv_not_the_checkout(user):
    r = _run([str(user["python"]), "-c",
              "import uvms, uvms_fmi, orchestrator, orchestrator.batch, analysis\n"
              "from orchestrator import defaults\n"
              "for m in (uvms, uvms_fmi, orchestrator, orchestrator.batch, analysis):\n"
              "    print(m.__file__)\n"
              "print(defaults.INSTALLED, defaults.DEFAULT_FMU_DIR)"], user)
    assert r.returncode == 0, r.stderr
    *files, last = r.stdout.split("\n")[:-1]
    for f in files:
        assert Path(f).is_relative_to(user["purelib"]), f
        assert not Path(f).is_relative_to(ROOT), f
    assert last == f"True {user['data'] / 'uvms-cosim' / 'fmus'}"


def test_build_run_demo_and_campaign_from_the_installed_package(user, fmu_dir):
    """`build`, `run`, `demo` and a smoke campaign with the installed console script, in
    the user's folder; the installed build's FMUs give the checkout's trajectory exactly
    (the same sources, bundled from the wheel's copy)."""
    exe = str(user["venv"] / "bin" / "uvms-cosim")
    r = _run([exe, "build", "--preset", "mares", "--out", "fmus"], user)
    assert r.returncode == 0, r.stdout + r.stderr
    built = sorted(p.name for p in (user["work"] / "fmus" / "mares").glob("*.fmu"))
    assert built == sorted(f"{kind}.fmu" for kind in KINDS), built
    (user["work"] / "helix.toml").write_text(SCENARIO)
    r = _run([exe, "run", "helix.toml", "--fmu-dir", "fmus", "--out", "run", "--quiet",
              "--no-figures"], user)
    assert r.returncode == 0, r.stdout + r.stderr
    # the same scenario through the checkout's session FMUs (this process's orchestrator)
    ours = user["work"].parent / "checkout-run"
    r2 = subprocess.run([sys.executable, "-m", "orchestrator.cli", "run",
                         str(user["work"] / "helix.toml"), "--fmu-dir", str(fmu_dir),
                         "--out", str(ours), "--quiet", "--no-figures"],
                        capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r2.returncode == 0, r2.stdout + r2.stderr
    with open(user["work"] / "run" / "results.csv") as a, open(ours / "results.csv") as b:
        rows_a, rows_b = list(csv.reader(a)), list(csv.reader(b))
    assert len(rows_a) == 201 + 1 and rows_a == rows_b   # bit for bit: 2 s at 0.01 s + header

    r = _run([exe, "demo", "--fmu-dir", "fmus", "--out", "demo", "--jobs", "2"], user)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "L1" in r.stdout and "FBL" in r.stdout and "SMC" in r.stdout, r.stdout
    assert (user["work"] / "demo" / "runs.csv").is_file()

    (user["work"] / "smoke.toml").write_text(CAMPAIGN)
    r = _run([exe, "campaign", "smoke.toml", "--workers", "2", "--fmu-dir", "fmus",
              "--out", "campaign", "--quiet"], user)
    assert r.returncode == 0, r.stdout + r.stderr
    with open(user["work"] / "campaign" / "runs.csv") as f:
        runs = list(csv.DictReader(f))
    assert len(runs) == 12 and {row["status"] for row in runs} == {"completed"}, runs
    # nothing was written into the installed package (what uvms-cosim keeps for itself,
    # the compiled runtime among it, went to $XDG_DATA_HOME/uvms-cosim)
    assert _files(user["purelib"]) == user["installed"]
    assert (user["data"] / "uvms-cosim" / "runtime").is_dir()
