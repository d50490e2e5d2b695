"""Every bad-input case of issue 13 through the command line, one row each: the scenario
mutation, exit code 2, and the message naming the key (or the file), the value and what is
allowed. Runs in-process on the direct backend; each case is refused before anything runs
(h_max = 1e-9 took 2.3 s per step before: it must be refused at validation)."""

from __future__ import annotations

import contextlib
import copy
import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from orchestrator import cli

BASE = {"preset": "mares", "duration": 1.0, "controller": {"type": "fbl"}}
NAME_RULE = "a plain file name (it is the default run folder results/<name>) is required"


def _set(path: str, value) -> dict:
    d = copy.deepcopy(BASE)
    *parents, last = path.split(".")
    cur = d
    for k in parents:
        cur = cur.setdefault(k, {})
    cur[last] = value
    return d


def _conn(src: str, dst: str, **extra) -> dict:
    return {**copy.deepcopy(BASE), "connections": [{"from": src, "to": dst, **extra}]}


# id, scenario (dict, or raw bytes of the file), message substrings
CASES = [
    ("duration 1e300", _set("duration", 1e300),
     ["scenario key duration = 1e+300: at most 100000000 base steps of step = 0.001 s are "
      "allowed per run (duration <= 100000 s)"]),
    ("name 300 characters", _set("name", "x" * 300),
     ["scenario key name = 'xxxx", "has 300 characters", NAME_RULE, "1 to 100 characters"]),
    ("name empty", _set("name", ""), ["scenario key name = ''", NAME_RULE]),
    ("name .", _set("name", "."), ["scenario key name = '.'", "not '.' or '..'"]),
    ("name ..", _set("name", ".."), ["scenario key name = '..'", NAME_RULE]),
    ("name with /", _set("name", "a/b"), ["scenario key name = 'a/b' contains '/'",
                                          NAME_RULE]),
    ("name with \\", _set("name", "a\\b"), ["scenario key name = 'a\\\\b' contains '\\\\'",
                                            NAME_RULE]),
    ("name with NUL", _set("name", "a\x00b"), ["scenario key name = 'a\\x00b' contains "
                                               "'\\x00'", "NUL or control characters"]),
    ("name with a control character", _set("name", "a\x1bb"),
     ["scenario key name = 'a\\x1bb' contains '\\x1b'", NAME_RULE]),
    ("order with a number", _set("order", ["controller", 1, "plant", "reference"]),
     ["scenario key order = ['controller', 1, 'plant', 'reference']: a list of each of "
      "controller, plant, reference, disturbance once"]),
    ("connections = 5", _set("connections", 5),
     ["scenario key connections = 5: a list of tables ([[connections]] entries"]),
    ("binary file", b"\x00\x01\x02\xff\xfe\x00binary",
     ["file '", "case.toml' is not a text file (a NUL byte at offset 0)"]),
    ("invalid UTF-8", b'preset = "m\xffares"\nduration = 1.0\n',
     ["file '", "case.toml' is not valid UTF-8 (byte 0xff at offset 11)"]),
    ("h_max 1e-9", _set("plant.h_max", 1e-9),
     ["in [plant]: parameter h_max = 1e-09 s would split the communication step h = 0.001 s "
      "into 1e+06 RK4 substeps; at most 1000 are allowed: h_max >= 1e-06 s is required"]),
    ("sample_rate 1e9", _set("disturbance.sample_rate", 1e9),
     ["in [disturbance]: parameters sample_rate = 1000000000.0 Hz and cutoff = 0.1 Hz are "
      "not allowed: sample_rate / cutoff <= 10000 is required (sample_rate <= 1000 Hz"]),
    ("sample_rate over 1000 per step", _set("disturbance",
                                            {"mode": "filtered", "sample_rate": 2e6,
                                             "cutoff": 1000.0}),
     ["in [disturbance]: parameter sample_rate = 2000000.0 Hz is not allowed with the "
      "communication step h = 0.001 s: at most 1000 noise samples per step (sample_rate <= "
      "1e+06 Hz)"]),
    ("zeta0 1e308", _set("plant.zeta0", 1e308),
     ["in [plant]: parameter zeta0[1] = 1e+308 m/s is out of range: |zeta0[1]| <= 100 m/s "
      "is allowed"]),
    ("eta0 angle 1e6", _set("plant.eta0", [0, 0, 0, 0, 0, 1e6]),
     ["in [plant]: parameter eta0[6] = 1000000.0 rad is out of range: |eta0[6]| <= 100 rad"]),
    ("step 1e300", _set("step", 1e300), ["scenario key step = 1e+300: at most 1 s"]),
    ("seed 2^31", _set("seed", 2**31),
     ["scenario key seed = 2147483648: an integer from 0 to 2147483647 is required"]),
    ("outputs.interval rows", _set("outputs.interval", 1e-3) | {"duration": 2000.0},
     ["scenario key duration = 2000.0 s with outputs.interval = 0.001 s gives 2e+06 result "
      "rows; at most 1000000 are allowed"]),
    # found by the fuzz test (they raised ZeroDivisionError / OverflowError before)
    ("controller.Ts 1e308", _set("controller.Ts", 1e308),
     ["in [controller]: parameter Ts = 1e+308 is not allowed: a sample time from 1e-06 to 1000 s"]),
    ("reference.radius 5e-324", _set("reference.radius", 5e-324),
     ["in [reference]: parameter radius = 5e-324 m is out of range: 0.001 to 100000 m"]),
    ("L1 a_s 1e-308", _set("controller", {"type": "l1", "a_s": 1e-308}),
     ["in [controller]: parameter a_s = 1e-308 is not allowed: a value from 0.001 to 1e+06"]),
    ("plant.h_max 5e-324", _set("plant.h_max", 5e-324),
     ["in [plant]: parameter h_max = 5e-324 s would split the communication step h = 0.001 s "
      "into inf RK4 substeps; at most 1000 are allowed"]),
    ("uncertainty.delta_M 1e300", _set("uncertainty.delta_M", 1e300),
     ["scenario key uncertainty.delta_M = 1e+300 gives the plant's inertia scale (1 + "
      "delta_M) x nominal.mass_scale = 1e+300; from 0.001 to 1000 is allowed"]),
    ("nominal.rho 1e308", _set("nominal.rho", 1e308),
     ["scenario key nominal.rho = 1e+308: at most 20000 kg/m3 is allowed"]),
    ("controller.Kp 5e-324", _set("controller.Kp", 5e-324),
     ["in [controller]: parameter Kp = [5e-324, ", "6 values from 1e-09 to 1e+12 are required"]),
    # issue 13 §8: connections are checked for meaning
    ("plant.eta -> plant.tau", _conn("plant.eta", "plant.tau"),
     ["scenario key connections[1]: from = 'plant.eta', to = 'plant.tau' connects plant to "
      "itself", "set self = true in this [[connections]] entry"]),
    ("plant.eta -> plant.tau, self = true", _conn("plant.eta", "plant.tau", self=True),
     ["scenario key connections[1]: from = 'plant.eta' to 'plant.tau': eta[1] is in m, "
      "tau[1] in N; only signals of the same units connect (eta: pose, tau: force)"]),
    ("metres into m/s", _conn("plant.eta", "controller.eta_dot"),
     ["scenario key connections[1]: from = 'plant.eta' to 'controller.eta_dot': eta[1] is in "
      "m, eta_dot[1] in m/s"]),
    ("self not a boolean", _conn("plant.eta", "plant.tau", self="yes"),
     ["scenario key connections[1].self = 'yes': true or false"]),
]

# ---- issue 23: checking is not running ----
# A Python unit is read from its source, never imported or called by check (shutil:rmtree
# deleted ./mares, os:system and subprocess:Popen ran a program `mares`); what it must be:
UNIT_RULE = ("a Python unit is a class defined at the top level of your own file "
             "('file.py:Class') or package module ('package.module:Class') whose body "
             "declares interface = {...} in literals")
#: case id -> files written beside the scenario (name -> text)
FILES = {}


def _unit(source: str, files: dict | None = None, case_id: str = "") -> dict:
    if files:
        FILES[case_id] = files
    return {**copy.deepcopy(BASE), "controller": {"type": "mine"},
            "controllers": {"mine": {"python": source}}}


def _class(interface: str) -> str:
    return ("import numpy as np\n\nN = 6\n\n\nclass Law:\n"
            f"    interface = {interface}\n\n"
            "    def __init__(self, preset):\n"
            "        self.inputs = {'eta': np.zeros(6)}\n"
            "        self.outputs = {'tau': np.zeros(6)}\n\n"
            "    def initialize(self, t0):\n        pass\n\n"
            "    def do_step(self, t, h):\n        pass\n")


for _source in ("shutil:rmtree", "os:system", "subprocess:Popen"):
    CASES.append((f"python {_source}", _unit(_source),
                  [f"scenario key controllers.mine.python = '{_source}': "
                   f"{_source.split(':')[0]} is a module of Python's standard library, not "
                   "a file or package of yours", UNIT_RULE]))
CASES += [
    ("python a function in the user's file",
     _unit("law.py:law", {"law.py": "def law(preset):\n    return preset\n"},
           "python a function in the user's file"),
     ["scenario key controllers.mine.python = 'law.py:law': law.py defines law as a "
      "function (line 1), not a class", UNIT_RULE]),
    ("python an imported name in the user's file",
     _unit("law.py:Popen", {"law.py": "from subprocess import Popen\n"},
           "python an imported name in the user's file"),
     ["scenario key controllers.mine.python = 'law.py:Popen': law.py imports Popen from "
      "subprocess (line 1): a name imported from elsewhere is not a class defined in the "
      "file", UNIT_RULE]),
    ("python a class bound again by an import",
     _unit("law.py:Law", {"law.py": _class("{'outputs': {'tau': 6}}")
                          + "\nfrom os import system as Law\n"},
           "python a class bound again by an import"),
     ["scenario key controllers.mine.python = 'law.py:Law': law.py binds Law 2 times "
      "(lines 6, 19): law.py imports Law from os (line 19)", UNIT_RULE]),
    ("python a non-literal declaration",
     _unit("law.py:Law", {"law.py": _class("{'inputs': {'eta': N}, 'outputs': {'tau': 6}}")},
           "python a non-literal declaration"),
     ["scenario key controllers.mine.python = 'law.py:Law': Law.interface (line 7) is not "
      "a literal: `N` (line 7) is a name, a call or an expression; only numbers, strings, "
      "lists, tuples and dicts written out are read", "check does not run the file"]),
    ("python a declaration calling a function",
     _unit("law.py:Law", {"law.py": _class("dict(outputs={'tau': 6})")},
           "python a declaration calling a function"),
     ["Law.interface (line 7) is not a literal: `dict(outputs={'tau': 6})` (line 7)"]),
    ("python no declaration",
     _unit("law.py:Law", {"law.py": "class Law:\n    pass\n"}, "python no declaration"),
     ["scenario key controllers.mine.python = 'law.py:Law': class Law (line 1) has no "
      "interface declaration", UNIT_RULE]),
    ("python a size that is not a size",
     _unit("law.py:Law", {"law.py": _class("{'outputs': {'tau': 'six'}}")},
           "python a size that is not a size"),
     ["scenario key controllers.mine.python = 'law.py:Law': Law.interface['outputs']['tau'] "
      "= 'six': a size is required: an integer from 1 to 10000 or 'N' (the preset's "
      "generalised DOF count)"]),
    ("python a file of the standard library", _unit(f"{shutil.__file__}:rmtree"),
     ["shutil.py is a file of Python's standard library", UNIT_RULE]),
    ("python a module that is not found",
     _unit("no_such_package_xyz.law:Law"),
     ["scenario key controllers.mine.python = 'no_such_package_xyz.law:Law': no module "
      "no_such_package_xyz.law is found", UNIT_RULE]),
]


def _write(tmp_path: Path, case_id: str, scenario) -> Path:
    for name, text in FILES.get(case_id, {}).items():
        (tmp_path / name).write_text(text)
    path = tmp_path / ("case.toml" if isinstance(scenario, bytes) else "case.json")
    if isinstance(scenario, bytes):
        path.write_bytes(scenario)
    else:
        path.write_text(json.dumps(scenario))
    return path


def _cli(argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.mark.parametrize("case_id, scenario, messages", CASES, ids=[c[0] for c in CASES])
def test_bad_input_exit_2_with_one_line_naming_the_key(tmp_path, monkeypatch, case_id,
                                                       scenario, messages):
    monkeypatch.chdir(tmp_path)         # whatever a case might touch, it is not the checkout
    path = _write(tmp_path, case_id, scenario)
    for argv in (["check", str(path)],
                 ["run", str(path), "--backend", "direct", "--no-figures", "--quiet",
                  "--out", str(tmp_path / "out")]):
        code, out, err = _cli(argv)
        assert code == 2, (argv, code, out, err)
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("uvms-cosim"), err
        for m in messages:
            assert m in err, (m, err)
        assert "Traceback" not in err + out and "internal error" not in err
    # refused at validation, before anything ran (no run folder: no wall-clock bound, which
    # a loaded machine broke: 34 s for the two commands at load 6)
    assert not (tmp_path / "out").exists()


def test_a_self_connection_with_matching_units_is_allowed_when_asked_for(tmp_path):
    """The L1 controller's sigma_hat (m/s2, rad/s2) fed back to its own eta_d_ddot input:
    refused as a self-connection unless the entry says self = true."""
    l1 = {**copy.deepcopy(BASE), "controller": {"type": "l1"}}
    conn = {"from": "controller.sigma_hat", "to": "controller.eta_d_ddot"}
    path = _write(tmp_path, "", {**l1, "connections": [conn]})
    code, _, err = _cli(["check", str(path)])
    assert code == 2 and "connects controller to itself" in err
    path.write_text(json.dumps({**l1, "connections": [{**conn, "self": True}]}))
    code, out, err = _cli(["check", str(path)])
    assert code == 0 and "valid scenario" in out, err


def test_a_dangling_symlink_as_out_is_named(tmp_path):
    path = _write(tmp_path, "", {**BASE, "duration": 0.01})
    link = tmp_path / "dangling"
    os.symlink(tmp_path / "missing" / "folder", link)
    code, out, err = _cli(["run", str(path), "--backend", "direct", "--no-figures",
                           "--quiet", "--out", str(link)])
    assert code == 2, (out, err)
    # orchestrator.folders refuses it before anything is created
    assert err.startswith(f"uvms-cosim: error: run folder {link} is a symbolic link to "
                          f"'{tmp_path / 'missing' / 'folder'}', which does not exist"), err
    assert not (tmp_path / "missing").exists()
    assert len(err.splitlines()) == 1 and "Traceback" not in err


def test_check_tells_the_kinds_apart_and_names_the_file(tmp_path):
    root = Path(__file__).resolve().parents[2]
    code, out, err = _cli(["check", str(root / "scenarios" / "examples" /
                                        "mares_fbl_helix.toml"),
                           str(root / "campaigns" / "smoke.toml"),
                           str(root / "scenarios" / "demo_grid.toml")])
    assert code == 0, err
    assert "valid scenario mares_fbl_helix (mares, fbl, 60 s = 60000 steps" in out
    assert "valid campaign smoke (12 samples, 6 grid points)" in out
    assert "valid grid spec demo (4 cells)" in out
    bad = tmp_path / "bad_campaign.toml"
    bad.write_bytes(b"samples = 2\n\xff")
    code, out, err = _cli(["check", str(bad)])
    assert code == 2 and err.startswith(f"uvms-cosim check: error: file '{bad}' is not valid "
                                        "UTF-8 (byte 0xff at offset 12)"), err
    code, out, err = _cli(["check", "--kind", "campaign", str(bad)])
    assert code == 2 and f"campaign file '{bad}' is not valid UTF-8" in err, err


def test_an_unexpected_exception_is_one_line_and_a_traceback_file(monkeypatch, capsys):
    """The last resort: a bug prints one line naming the exception and the file holding
    the traceback, exit code 1 (not a traceback on the terminal)."""
    def broken(args):
        raise TypeError("simulated bug")

    from orchestrator import commands
    monkeypatch.setattr(commands, "cmd_check", broken)
    code = cli.main(["check", "anything.toml"])
    err = capsys.readouterr().err
    assert code == 1
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "uvms-cosim: internal error: TypeError: simulated bug (a bug: please report it; "
        "traceback in "), err
    where = Path(lines[0].rsplit("traceback in ", 1)[1].rstrip(")"))
    try:
        text = where.read_text()
        assert "Traceback (most recent call last)" in text and "simulated bug" in text
    finally:
        where.unlink()


# ---- issue 23: checking is not running (the CLI in a folder of its own) ----
def _cli_in(cwd: Path, argv, env=None) -> subprocess.CompletedProcess:
    """``uvms-cosim ARGV`` in a fresh process whose working directory is ``cwd``."""
    return subprocess.run([sys.executable, "-m", "orchestrator.cli", *argv], cwd=cwd,
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, **(env or {})})


@pytest.mark.parametrize("source", ["shutil:rmtree", "os:system", "subprocess:Popen"])
def test_check_of_a_callable_named_like_a_unit_touches_nothing(tmp_path, source):
    """What check did before with these (the callable got the preset name): shutil:rmtree
    deleted ./mares, os:system and subprocess:Popen ran the program `mares` from PATH.
    Here ./mares is a folder of the user's and `mares` on PATH is a program that leaves
    a mark: after check, the folder is whole and the program did not run."""
    (tmp_path / "mares").mkdir()
    (tmp_path / "mares" / "notes.txt").write_text("the user's")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "mares").write_text(f"#!/bin/sh\ntouch '{tmp_path / 'program_ran'}'\n")
    (bin_dir / "mares").chmod(0o755)
    (tmp_path / "s.json").write_text(json.dumps(_unit(source)))
    r = _cli_in(tmp_path, ["check", "s.json"],
                {"PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"})
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.startswith(f"uvms-cosim check: error: scenario key "
                               f"controllers.mine.python = '{source}': ")
    assert len(r.stderr.splitlines()) == 1 and "Traceback" not in r.stderr
    assert (tmp_path / "mares" / "notes.txt").read_text() == "the user's"
    assert not (tmp_path / "program_ran").exists()


EFFECT = '''import numpy as np

open("imported.txt", "w").write("the module ran")


class Law:
    interface = {"inputs": {"eta": "N"}, "outputs": {"tau": "N"}}

    def __init__(self, preset):
        self.inputs = {"eta": np.zeros(6)}
        self.outputs = {"tau": np.zeros(6)}

    def initialize(self, t0):
        pass

    def do_step(self, t, h):
        pass
'''


def test_check_leaves_no_trace_of_a_class_file_with_side_effects(tmp_path):
    """A class file whose top level writes a file, or exits: check reads its declaration
    and says the scenario is valid, the file is not written, the process is not ended by
    it; run imports it (the module's code runs then, and only then)."""
    (tmp_path / "law.py").write_text(EFFECT)
    (tmp_path / "quits.py").write_text('raise SystemExit("the user\'s module exited")\n\n'
                                       + EFFECT.split("\n\n\n", 1)[1])
    for name in ("law", "quits"):
        (tmp_path / f"{name}.json").write_text(json.dumps(
            {**_unit(f"{name}.py:Law"), "duration": 0.01}))
    for name in ("law", "quits"):
        r = _cli_in(tmp_path, ["check", f"{name}.json"])
        assert r.returncode == 0 and f"{name}.json: valid scenario" in r.stdout, r.stderr
        assert not (tmp_path / "imported.txt").exists()
    run = ["--backend", "direct", "--no-figures", "--quiet"]
    r = _cli_in(tmp_path, ["run", "law.json", "--out", "out_law", *run])
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "imported.txt").read_text() == "the module ran"
    r = _cli_in(tmp_path, ["run", "quits.json", "--out", "out_quits", *run])
    assert r.returncode == 1, r.stdout + r.stderr
    said = r.stdout + r.stderr
    assert "controller: python = '" in said and "quits.py:Law': importing quits.py " \
        "failed: SystemExit: the user's module exited" in said, said
    assert json.loads((tmp_path / "out_quits" / "run.json").read_text())["status"] == \
        "failed"


def test_a_package_module_is_found_without_running_the_package(tmp_path):
    """``package.module:Class``: the package's files are found (find_spec of the top-level
    name, then its folder) and read; neither __init__.py nor the module runs at check."""
    pkg = tmp_path / "site" / "userpkg_i23"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(f"open({str(tmp_path / 'init_ran')!r}, 'w')\n")
    (pkg / "law.py").write_text(EFFECT)
    (tmp_path / "s.json").write_text(json.dumps(
        {**_unit("userpkg_i23.law:Law"), "duration": 0.01}))
    env = {"PYTHONPATH": str(tmp_path / "site")}
    r = _cli_in(tmp_path, ["check", "s.json"], env)
    assert r.returncode == 0 and "valid scenario" in r.stdout, r.stderr
    assert not (tmp_path / "init_ran").exists() and not (tmp_path / "imported.txt").exists()
    (pkg / "other.py").write_text("from .law import Law\n")
    (tmp_path / "t.json").write_text(json.dumps(_unit("userpkg_i23.other:Law")))
    r = _cli_in(tmp_path, ["check", "t.json"], env)
    assert r.returncode == 2 and \
        "userpkg_i23.other (other.py) imports Law from .law (line 1)" in r.stderr, r.stderr
    r = _cli_in(tmp_path, ["run", "s.json", "--backend", "direct", "--no-figures",
                           "--quiet", "--out", "out"], env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (tmp_path / "init_ran").exists() and (tmp_path / "imported.txt").exists()


def test_an_instance_unlike_its_declaration_fails_the_run_with_a_message(tmp_path,
                                                                         monkeypatch):
    """The declaration is what the system is wired from; an instance whose arrays differ
    from it fails the run, naming the signal and both sizes (not an internal error)."""
    monkeypatch.chdir(tmp_path)                 # the module writes imported.txt here
    (tmp_path / "law.py").write_text(EFFECT.replace('"eta": np.zeros(6)',
                                                    '"eta": np.zeros(3)'))
    (tmp_path / "s.json").write_text(json.dumps({**_unit("law.py:Law"), "duration": 0.01}))
    code, out, err = _cli(["run", str(tmp_path / "s.json"), "--backend", "direct",
                           "--no-figures", "--quiet", "--out", str(tmp_path / "out")])
    assert code == 1, (out, err)
    said = out + err
    assert "controller: python = '" in said and "Law('mares').inputs['eta'] has 3 " \
        "elements; its interface declares 6" in said, said
    assert "internal error" not in err and "Traceback" not in err


# ---- issue 23: ill-typed numeric options --------------------------------------------------
# every int / float option of every subcommand: one line naming the option, the value and
# what is allowed (argparse's usage block is not printed), exit code 2
OPTION_CASES = [
    (["campaign", "c.toml", "--workers", "two"],
     "uvms-cosim campaign: error: --workers 'two': a whole number >= 1 is required"),
    (["campaign", "c.toml", "--workers", "0"],
     "uvms-cosim campaign: error: --workers '0': a whole number >= 1 is required"),
    (["campaign", "c.toml", "--workers", "1.5"],
     "uvms-cosim campaign: error: --workers '1.5': a whole number >= 1 is required"),
    (["grid", "g.toml", "--jobs", "many"],
     "uvms-cosim grid: error: --jobs 'many': a whole number >= 1 is required"),
    (["grid", "g.toml", "--jobs", "-2"],
     "uvms-cosim grid: error: --jobs '-2': a whole number >= 1 is required"),
    (["demo", "--jobs", "x"],
     "uvms-cosim demo: error: --jobs 'x': a whole number >= 1 is required"),
    (["run", "s.toml", "--timeout", "soon"],
     "uvms-cosim run: error: --timeout 'soon': a number of seconds > 0 is required"),
    (["run", "s.toml", "--timeout", "-1"],
     "uvms-cosim run: error: --timeout '-1': a number of seconds > 0 is required"),
    (["run", "s.toml", "--duration", "ten"],
     "uvms-cosim run: error: --duration 'ten': a number of seconds > 0 is required"),
    (["run", "s.toml", "--duration", "nan"],
     "uvms-cosim run: error: --duration 'nan': a number of seconds > 0 is required"),
    (["run", "s.toml", "--duration", "inf"],
     "uvms-cosim run: error: --duration 'inf': a number of seconds > 0 is required"),
    (["run", "s.toml", "--duration", "0"],
     "uvms-cosim run: error: --duration '0': a number of seconds > 0 is required"),
    (["l1-check", "s.toml", "--samples", "lots"],
     "uvms-cosim l1-check: error: --samples 'lots': a whole number >= 1 is required"),
    (["l1-check", "s.toml", "--seed", "-1"],
     "uvms-cosim l1-check: error: --seed '-1': a whole number >= 0 is required"),
    (["l1-check", "s.toml", "--seed", "0x10"],
     "uvms-cosim l1-check: error: --seed '0x10': a whole number >= 0 is required"),
]


@pytest.mark.parametrize("argv, line", OPTION_CASES, ids=[" ".join(c[0]) for c in OPTION_CASES])
def test_an_ill_typed_numeric_option_is_one_line(argv, line):
    code, out, err = _cli(argv)
    assert code == 2 and err == line + "\n", err
    assert "usage:" not in err + out and "Traceback" not in err


def test_every_numeric_option_of_every_command_is_typed_with_a_message():
    """No option is left with argparse's bare int or float (whose error is a usage block):
    each numeric option is one of cli's checked types, and OPTION_CASES covers it."""
    from orchestrator.cli import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    covered = {(argv[0], argv[argv.index(next(a for a in argv if a.startswith("--")))])
               for argv, _ in OPTION_CASES}
    for name, p in sub.choices.items():
        for action in p._actions:
            assert action.type not in (int, float), (name, action.option_strings)
            flag = next(iter(action.option_strings), None)
            if getattr(action.type, "__name__", "") in ("whole", "_seconds"):
                assert (name, flag) in covered, (name, flag)


def test_other_argument_errors_are_one_line_too():
    for argv, start in ((["build", "--preset", "remus"],
                         "uvms-cosim build: error: --preset: invalid choice: 'remus'"),
                        (["campaign"], "uvms-cosim campaign: error: the following arguments "
                                       "are required: SPEC")):
        code, out, err = _cli(argv)
        assert code == 2 and err.startswith(start) and len(err.splitlines()) == 1, err
        assert "usage:" not in err


# ---- issue 23: hostile files ----
# Special files, files over their bounds, forged FMU entries and deep nesting, each as the
# scenario itself or as a file it names: exit 2, one line naming the file (or the key) and
# what is allowed, within a bound of time (a FIFO must not block: SIGALRM fails the test).
import base64  # noqa: E402
import signal  # noqa: E402
import socket  # noqa: E402
import zipfile  # noqa: E402

import hostile_files as H  # noqa: E402

from orchestrator import input_files  # noqa: E402

NOT_REGULAR = "not a regular file; a regular file of at most 1 MB is required"
FMU_RULE = "entries must be relative paths inside the FMU, with '/' between parts and no '..'"


def _unix_socket(path: Path) -> Path:
    s = socket.socket(socket.AF_UNIX)
    s.bind(str(path))
    return path


def _json_deep(n: int) -> bytes:
    return json.dumps(BASE).encode()[:-1] + b', "plant": {"x": ' + b"[" * n + b"]" * n + b"}}"


def _with_unit(maker, name="unit.fmu"):
    """A scenario whose [units.extra] names the file ``maker(folder / name)`` makes."""
    def make(tmp_path: Path) -> Path:
        maker(tmp_path / name)
        s = tmp_path / "case.toml"
        s.write_text('preset = "mares"\nduration = 1.0\n[controller]\ntype = "fbl"\n'
                     f'[units.extra]\nfmu = "{name}"\n')
        return s
    return make


def _patched(name: str, size: int, compressed: int | None = None, data: bytes = b"x" * 100):
    def make(p: Path) -> Path:
        H.small_fmu(p, [(name, data)])
        return H.declare_size(p, name, size, compressed)
    return make


def _big_model_description(p: Path) -> Path:
    """11 MB declared (the bound is 10 MB), from 60 kB of data that does not compress:
    the ratio (183:1) passes, the size bound refuses it."""
    noise = base64.b64encode(os.urandom(60_000)).decode()
    H.small_fmu(p, model_description=H.MODEL_DESCRIPTION.replace(
        "<CoSimulation", f"<!-- {noise} -->\n<CoSimulation"))
    with zipfile.ZipFile(p) as z:
        assert z.getinfo("modelDescription.xml").compress_size > 55_000
    return H.declare_size(p, "modelDescription.xml", 11 << 20)


def _doctype(p: Path) -> Path:
    return H.small_fmu(p, model_description=H.MODEL_DESCRIPTION.replace(
        "<fmiModelDescription", '<!DOCTYPE m [<!ENTITY a "aaaaaaaaaa">]>\n'
        "<fmiModelDescription"))


def _raw(tmp_path: Path, data: bytes, name: str = "case.toml") -> Path:
    (tmp_path / name).write_bytes(data)
    return tmp_path / name


def _python_unit(tmp_path: Path, maker) -> Path:
    maker(tmp_path / "unit.py")
    s = tmp_path / "case.toml"
    s.write_text('preset = "mares"\nduration = 1.0\n[controller]\ntype = "fbl"\n'
                 '[units.extra]\npython = "unit.py:Unit"\n')
    return s


def _three_big(p: Path) -> Path:
    """Three entries of 800 MB declared (100:1 each): 2.34 GB in all."""
    H.small_fmu(p, [(n, b"x" * 100) for n in ("resources/a", "resources/b", "resources/c")])
    for n in ("resources/a", "resources/b", "resources/c"):
        H.declare_size(p, n, 800 << 20, 8 << 20)
    return p


# id, the scenario file made in tmp_path, message substrings
HOSTILE = [
    ("/dev/zero as scenario", lambda t: Path("/dev/zero"),
     ["'/dev/zero': it is a character device, " + NOT_REGULAR]),
    ("/dev/urandom as scenario", lambda t: Path("/dev/urandom"),
     ["'/dev/urandom': it is a character device, " + NOT_REGULAR]),
    ("FIFO as scenario", lambda t: H.fifo(t / "fifo.toml"),
     ["fifo.toml': it is a FIFO (named pipe), " + NOT_REGULAR]),
    ("socket as scenario", lambda t: _unix_socket(t / "s.toml"),
     ["s.toml': it is a socket, " + NOT_REGULAR]),
    ("folder as scenario", lambda t: t,
     ["'{tmp}': it is a folder, " + NOT_REGULAR]),
    ("dangling symlink as scenario", lambda t: H.dangling(t / "link.toml"),
     ["link.toml': it is a symbolic link to '{tmp}/no-such-target', which does not exist"]),
    ("2 MB sparse scenario", lambda t: H.sparse(t / "big.toml", 2 << 20),
     ["big.toml': it has 2097152 bytes (2 MB); at most 1 MB is allowed"]),
    ("20000-deep arrays", lambda t: _raw(t, H.deep_toml(20000, "array")),
     ["case.toml' nests tables and arrays 20002 levels deep; at most 64 levels are "
      "allowed"]),
    ("20000-deep inline tables", lambda t: _raw(t, H.deep_toml(20000, "inline")),
     ["case.toml' nests tables and arrays 20001 levels deep; at most 64 levels"]),
    ("20000-deep dotted key", lambda t: _raw(t, H.deep_toml(20000, "dotted")),
     ["case.toml' nests tables and arrays 20001 levels deep; at most 64 levels"]),
    ("65-deep arrays", lambda t: _raw(t, H.deep_toml(63, "array")),
     ["case.toml' nests tables and arrays 65 levels deep; at most 64 levels"]),
    ("100-deep JSON", lambda t: _raw(t, _json_deep(100), "case.json"),
     ["case.json' nests tables and arrays 102 levels deep; at most 64 levels"]),
    ("20000-deep JSON", lambda t: _raw(t, _json_deep(20000), "case.json"),
     ["case.json' nests tables and arrays", "; at most 64 levels"]),
    # files a scenario names: refused at the key that names them
    ("/dev/zero as a unit's FMU", _with_unit(lambda p: p.symlink_to("/dev/zero")),
     ["scenario key units.extra.fmu = 'unit.fmu': cannot read FMU '",
      "unit.fmu': it is a character device, not a regular file; a regular file of at "
      "most 1 GB is required"]),
    ("FIFO as a unit's FMU", _with_unit(H.fifo),
     ["scenario key units.extra.fmu = 'unit.fmu': cannot read FMU '",
      "it is a FIFO (named pipe), not a regular file"]),
    ("dangling symlink as a unit's FMU", _with_unit(H.dangling),
     ["scenario key units.extra.fmu = 'unit.fmu': cannot read FMU '{tmp}/unit.fmu': it is "
      "a symbolic link to '{tmp}/no-such-target', which does not exist"]),
    ("FIFO as a unit's Python file", lambda t: _python_unit(t, H.fifo),
     ["scenario key units.extra.python = 'unit.py:Unit': cannot read Python file '",
      "it is a FIFO (named pipe), not a regular file"]),
    ("2 GB sparse FMU", _with_unit(lambda p: H.sparse(p, 2 << 30)),
     ["unit.fmu': it has 2147483648 bytes (2 GB); at most 1 GB is allowed"]),
    ("model description bomb", _with_unit(lambda p: H.bomb(p, 64 << 20)),
     ["entry 'modelDescription.xml' inflates 10", ":1 (", " bytes to 67108864: a zip "
      "bomb?); at most 200:1 is allowed for entries over 1 MB"]),
    ("model description over 10 MB", _with_unit(_big_model_description),
     ["modelDescription.xml declares 11534336 bytes (11 MB); at most 10 MB are allowed"]),
    ("entry declaring 2 GB", _with_unit(_patched("resources/huge.bin", 2 << 30)),
     ["entry 'resources/huge.bin' declares 2147483648 bytes uncompressed (2 GB); at most "
      "1 GB an entry is allowed"]),
    ("entries declaring 2.3 GB in all", _with_unit(_three_big),
     ["its entries declare 2.34 GB uncompressed; at most 2 GB are allowed"]),
    ("entry /etc/x", _with_unit(lambda p: H.small_fmu(p, [("/etc/x", b"x")])),
     ["entry '/etc/x' is an absolute path; " + FMU_RULE]),
    ("entry C:/x", _with_unit(lambda p: H.small_fmu(p, [("C:/x", b"x")])),
     ["entry 'C:/x' is an absolute path; " + FMU_RULE]),
    ("entry ..\\x", _with_unit(lambda p: H.small_fmu(p, [("..\\x", b"x")])),
     ["entry '..\\\\x' has a backslash in its name; " + FMU_RULE]),
    ("entry ../x", _with_unit(lambda p: H.small_fmu(p, [("resources/../../x", b"x")])),
     ["entry 'resources/../../x' points outside the FMU ('..'); " + FMU_RULE]),
    ("symlink entry", _with_unit(lambda p: H.small_fmu(
        p, [H.symlink_entry("resources/passwd", "/etc/passwd")])),
     ["entry 'resources/passwd' is a symbolic link; an FMU holds files and folders only"]),
    ("20000-deep model description", _with_unit(
        lambda p: H.small_fmu(p, model_description=H.deep_xml(20000))),
     ["modelDescription.xml nests elements more than 64 deep (line 4); at most 64 levels "
      "are allowed"]),
    ("model description with entities", _with_unit(_doctype),
     ["modelDescription.xml has a document type declaration (<!DOCTYPE>, entities); a "
      "model description has none"]),
]


class _Hang(Exception):
    pass


@contextlib.contextmanager
def _deadline(seconds: int):
    """SIGALRM after ``seconds``: a blocking open or read fails the test, never hangs it."""
    def fire(*_):
        raise _Hang(f"still running after {seconds} s")
    old = signal.signal(signal.SIGALRM, fire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


@pytest.mark.parametrize("case_id, make, messages", HOSTILE, ids=[c[0] for c in HOSTILE])
def test_hostile_files_exit_2_with_one_line_naming_the_file(tmp_path, case_id, make,
                                                              messages):
    path = make(tmp_path)
    for argv in (["check", str(path)],
                 ["run", str(path), "--backend", "direct", "--no-figures", "--quiet",
                  "--out", str(tmp_path / "out")]):
        with _deadline(60):
            code, out, err = _cli(argv)
        assert code == 2, (argv, code, out, err)
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("uvms-cosim"), err
        for m in messages:
            assert m.format(tmp=tmp_path) in err, (m, err)
        assert "Traceback" not in err + out and "internal error" not in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("what", ["/dev/zero", "FIFO", "dangling symlink", "folder"])
def test_an_unusable_fmu_is_named_and_nothing_is_built_over_it(tmp_path, what):
    """Only an FMU with no directory entry at all is built: a device, a FIFO, a dangling
    symbolic link or a folder in its place is exit 2 naming it, and --fmu-dir is left as
    it was (before: "FMUs missing ... building them")."""
    fmus = tmp_path / "fmus"
    (fmus / "mares").mkdir(parents=True)
    plant = fmus / "mares" / "plant.fmu"
    {"/dev/zero": lambda: plant.symlink_to("/dev/zero"), "FIFO": lambda: H.fifo(plant),
     "dangling symlink": lambda: H.dangling(plant), "folder": plant.mkdir}[what]()
    before = sorted(p.name for p in (fmus / "mares").iterdir())
    scenario = _write(tmp_path, "", {**BASE, "duration": 0.01})
    with _deadline(60):
        code, out, err = _cli(["run", str(scenario), "--fmu-dir", str(fmus), "--quiet",
                               "--no-figures", "--out", str(tmp_path / "out")])
    assert code == 2, (out, err)
    assert err.startswith(f"uvms-cosim: error: FMU {plant} cannot be read: it is "), err
    assert "not a regular file" in err or "which does not exist" in err, err
    assert len(err.splitlines()) == 1 and "building" not in err + out
    assert sorted(p.name for p in (fmus / "mares").iterdir()) == before   # nothing built
    assert sorted(p.name for p in fmus.iterdir()) == ["mares"]
    assert not (tmp_path / "out").exists()


def test_campaign_factor_ranges_whose_width_overflows_are_bad_input(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text('preset = "mares"\nduration = 1.0\n[controller]\ntype = "fbl"\n')
    for spec, shown in (("uniform = [-1e308, 1e308]", "[-1e+308, 1e+308]"),
                        ("uniform = [-1.7e308, 1.7e308]", "[-1.7e+308, 1.7e+308]"),
                        ("uniform = [[0.0, -1e308], [1.0, 1e308]]",
                         "[[0.0, -1e+308], [1.0, 1e+308]]")):
        camp = tmp_path / "camp.toml"
        camp.write_text(f'base = "{base.name}"\nduration = 0.5\n[factors]\n'
                        f"plant.current = {{{spec}}}\n")
        for argv in (["check", str(camp)],
                     ["campaign", str(camp), "--backend", "direct", "--quiet",
                      "--out", str(tmp_path / "c")]):
            code, out, err = _cli(argv)
            assert code == 2, (argv, out, err)
            assert (f"campaign key factors.plant.current.uniform = {shown}: high - low "
                    "overflows a float; a range of at most 1.79769e+308 (high - low) is "
                    "allowed") in err, err
            assert len(err.splitlines()) == 1 and "internal error" not in err
        assert not (tmp_path / "c").exists()


def test_the_bounds_are_the_stated_ones():
    assert input_files.MAX_SPEC_BYTES == 1 << 20
    assert input_files.MAX_MODEL_DESCRIPTION_BYTES == 10 << 20
    assert input_files.MAX_FMU_BYTES == 1 << 30
    assert input_files.MAX_TOML_DEPTH == 64 and input_files.MAX_XML_DEPTH == 64
    assert input_files.MAX_RATIO == 200


@pytest.mark.parametrize("how", ["array", "inline", "dotted"])
def test_64_levels_parse_and_65_are_refused(how):
    from orchestrator.keys import ScenarioError, parse_toml
    for n in range(40, 70):
        text = H.deep_toml(n, how).decode()
        found = input_files.toml_depth(text)
        if found <= 64:
            assert input_files.depth(parse_toml(text, "scenario file", "x.toml")) == found
        else:
            with pytest.raises(ScenarioError, match=f"nests tables and arrays {found} "
                                                    "levels deep; at most 64"):
                parse_toml(text, "scenario file", "x.toml")


def test_the_depth_scan_agrees_with_the_parsed_depth_on_every_project_file():
    import tomllib
    root = Path(__file__).resolve().parents[2]
    files = [p for d in ("scenarios", "campaigns", "examples") for p in
             (root / d).rglob("*.toml")]
    assert len(files) > 20
    for p in files:
        text = p.read_text()
        assert input_files.toml_depth(text) == input_files.depth(tomllib.loads(text)), p
    for text in ('a = [[1], {b.c = [2]}]', "x = {}", "x = {a = {}, b = [[], [[]]]}",
                 'a."b.c".d = 1', '[[a.b]]\nc = [1.5, 2]\n[x]\ny.z = """a]]]"""\n',
                 "s = '''x\n[[[[\n'''\n", "a = [\n # [[[\n 1,\n]\n", 'k = "[{" # [[\n'):
        assert input_files.toml_depth(text) == input_files.depth(tomllib.loads(text)), text


# ---- issue 25: foreign FMUs ----
# The foreign FMUs of tests/foreign/build_fc.py (plain C, built with cc); each row: the
# scenario made from them (variant -> FMU path), the messages. Refused at validation, so
# the direct backend runs nothing either.
def _fc_scenario(fmu, **table) -> dict:
    return {**copy.deepcopy(BASE), "controller": {"type": "fc"},
            "controllers": {"fc": {"fmu": str(fmu), **table}}}


def _fc_lists(**change) -> dict:
    ours = {"meas": "eta", "vel": "eta_dot", "ref": "eta_d", "u": "tau"}
    out = {ours[b]: [f"{b}_{k}" for k in range(1, 7)] for b in ours}
    return {**out, **change}


def _fc_elements(drop: str = "", **extra) -> list:
    out = []
    for k in range(1, 7):
        for theirs, src in (("meas", "plant.eta"), ("vel", "plant.eta_dot"),
                            ("ref", "reference.eta_d")):
            out.append({"from": f"{src}[{k}]", "to": f"controller.{theirs}_{k}", **extra})
        out.append({"from": f"controller.u_{k}", "to": f"plant.tau[{k}]", **extra})
    return [c for c in out if c["to"] != drop]


FOREIGN_CASES = [
    ("element past the end", lambda fc: {**_fc_scenario(fc["scalar"]), "connections": [
        {"from": "plant.eta[7]", "to": "controller.meas_1"}]},
     ["scenario key connections[1]: plant.eta[7]: eta has 6 elements, eta[1] .. eta[6]"]),
    ("an element left out", lambda fc: {**_fc_scenario(fc["scalar"]),
                                        "connections": _fc_elements(drop="plant.tau[6]")},
     ["input plant.tau is connected element by element but tau[6] is not; connect every "
      "element with [[connections]]"]),
    ("element of an unknown signal", lambda fc: {**_fc_scenario(fc["scalar"]),
                                                 "connections": [{"from": "plant.eta_x[1]",
                                                                  "to": "controller.meas_1"}]},
     ["scenario key connections[1].from = 'plant.eta_x[1]': plant has no output 'eta_x[1]'",
      "(or one element, x[i])"]),
    ("signals list too short", lambda fc: _fc_scenario(fc["scalar"], signals=_fc_lists(
        eta=[f"meas_{k}" for k in range(1, 6)])),
     ["scenario key controllers.fc.signals.eta = ['meas_1', ", "a list of the 6 variable "
      "names of eta's elements, in order, is required for this preset"]),
    ("signals list names no variable", lambda fc: _fc_scenario(fc["scalar"], signals=_fc_lists(
        eta=["meas_1", "meas_2", "meas_3", "meas_4", "meas_5", "meas_9"])),
     ["scenario key controllers.fc.signals.eta: scalar.fmu has no scalar input or output "
      "'meas_9'; each entry names one scalar input or output of the unit"]),
    ("signals list mixes inputs and outputs", lambda fc: _fc_scenario(
        fc["scalar"], signals={"eta": ["meas_1", "meas_2", "meas_3", "meas_4", "meas_5",
                                       "u_1"]}),
     ["scenario key controllers.fc.signals.eta: meas_1, meas_2, meas_3, meas_4, meas_5, u_1 "
      "mix inputs and outputs or FMI types"]),
    ("signals list for a name not ours", lambda fc: _fc_scenario(
        fc["scalar"], signals={"pose": [f"meas_{k}" for k in range(1, 7)]}),
     ["scenario key controllers.fc.signals.pose = ['meas_1', ", "a list of scalar variables "
      "is the value of one of our signal names"]),
    ("a variable grouped twice", lambda fc: _fc_scenario(fc["scalar"], signals=_fc_lists(
        eta_d=["meas_1", "ref_2", "ref_3", "ref_4", "ref_5", "ref_6"])),
     ["scenario key controllers.fc.signals.eta_d: meas_1 is already an element of eta; a "
      "variable may be grouped once"]),
    ("units_checked not a boolean", lambda fc: {**_fc_scenario(fc["scalar"]), "connections": [
        {"from": "plant.eta[1]", "to": "controller.meas_1", "units_checked": "no"}]},
     ["scenario key connections[1].units_checked = 'no': true or false"]),
    ("a BaseUnit with another factor", lambda fc: _fc_scenario(fc["mm_per_s"],
                                                               signals=_fc_lists()),
     ["the automatic connection plant.eta_dot -> controller.eta_dot", "eta_dot[1] is in m/s "
      "(BaseUnit m=1, s=-1), vel_1 in mm.s-1 (BaseUnit m=1, s=-1, factor=0.001)",
      "units_checked = false in a [[connections]] entry connects them anyway"]),
    ("a fixed-step FMU stepped at another step", lambda fc: {
        **_fc_scenario(fc["fixed_step"], signals=_fc_lists()), "step": 0.002},
     ["controller: fixed_step.fmu declares canHandleVariableCommunicationStepSize=\"false\" "
      "and a step of 0.001 s; this scenario steps it every 0.002 s (step 0.002 s x rate 1): "
      "set step (and controllers.<name>.rate) so that they give 0.001 s"]),
    ("a Boolean parameter given a number", lambda fc: _fc_scenario(
        fc["boolean"], signals=_fc_lists(), parameters={"enabled": 1}),
     ["scenario key controllers.fc.parameters.enabled = 1: true or false is required (an "
      "FMI Boolean)"]),
    ("a Real parameter given true", lambda fc: _fc_scenario(
        fc["scalar"], signals=_fc_lists(), parameters={"kp": True}),
     ["scenario key controllers.fc.parameters.kp = True"]),
    ("a symlink loop as the FMU", lambda fc: _fc_scenario(_symlink_loop(fc), signals={}),
     ["scenario key controllers.fc.fmu = '", "loop_a.fmu': cannot read FMU ",
      "Too many levels of symbolic links"]),
]


def _symlink_loop(fc) -> Path:
    """loop_a.fmu -> loop_b.fmu -> loop_a.fmu beside the built FMUs."""
    d = Path(fc["scalar"]).parent
    a, b = d / "loop_a.fmu", d / "loop_b.fmu"
    if not a.is_symlink():
        a.symlink_to(b.name)
        b.symlink_to(a.name)
    return a


@pytest.fixture(scope="module")
def fc(tmp_path_factory):
    import importlib.util
    spec = importlib.util.spec_from_file_location(
        "build_fc", Path(__file__).resolve().parents[1] / "foreign" / "build_fc.py")
    build_fc = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(build_fc)
    return build_fc.build_all(tmp_path_factory.mktemp("fc"))


@pytest.mark.parametrize("case_id, make, messages", FOREIGN_CASES,
                         ids=[c[0] for c in FOREIGN_CASES])
def test_a_foreign_fmus_bad_input_is_exit_2_naming_the_key(tmp_path, monkeypatch, fc, case_id,
                                                            make, messages):
    test_bad_input_exit_2_with_one_line_naming_the_key(tmp_path, monkeypatch, case_id,
                                                       make(fc), messages)


def test_every_size_a_message_names_is_written_one_way(monkeypatch, tmp_path):
    """One size formatter (input_files.size_text): the disk-space refusal writes sizes as
    the input bounds do (binary multiples, whole bytes below 1 kB)."""
    from types import SimpleNamespace

    from orchestrator import preflight
    from orchestrator.input_files import size_text
    assert [size_text(n) for n in (1000, 3 << 10, 5 << 30, 2 << 40)] == \
        ["1000 bytes", "3 kB", "5 GB", "2 TB"]
    monkeypatch.setattr(preflight, "output_size", lambda sc: (10, 3, 5 << 30))
    monkeypatch.setattr(shutil, "disk_usage", lambda p: SimpleNamespace(free=1000))
    sc = SimpleNamespace(name="s", output_interval=0.1, duration=1.0)
    with pytest.raises(preflight.NoSpaceError, match=r"about 5 GB .* has 1000 bytes free"):
        preflight.check_space(sc, tmp_path)
