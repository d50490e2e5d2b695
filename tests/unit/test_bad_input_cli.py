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
import time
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
     ["in [controller]: Ts = 1e+308 is not allowed: a sample time from 1e-06 to 1000 s"]),
    ("reference.radius 5e-324", _set("reference.radius", 5e-324),
     ["in [reference]: parameter radius = 5e-324 m is out of range: 0.001 to 100000 m"]),
    ("L1 a_s 1e-308", _set("controller", {"type": "l1", "a_s": 1e-308}),
     ["in [controller]: a_s = 1e-308 is not allowed: a value from 0.001 to 1e+06"]),
    ("plant.h_max 5e-324", _set("plant.h_max", 5e-324),
     ["in [plant]: parameter h_max = 5e-324 s would split the communication step h = 0.001 s "
      "into inf RK4 substeps; at most 1000 are allowed"]),
    ("uncertainty.delta_M 1e300", _set("uncertainty.delta_M", 1e300),
     ["scenario key uncertainty.delta_M = 1e+300 gives the plant's inertia scale (1 + "
      "delta_M) x nominal.mass_scale = 1e+300; from 0.001 to 1000 is allowed"]),
    ("nominal.rho 1e308", _set("nominal.rho", 1e308),
     ["scenario key nominal.rho = 1e+308: at most 20000 kg/m3 is allowed"]),
    ("controller.Kp 5e-324", _set("controller.Kp", 5e-324),
     ["in [controller]: Kp = [5e-324, ", "6 values from 1e-09 to 1e+12 are required"]),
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


def _write(tmp_path: Path, case_id: str, scenario) -> Path:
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
def test_bad_input_exit_2_with_one_line_naming_the_key(tmp_path, case_id, scenario,
                                                       messages):
    path = _write(tmp_path, case_id, scenario)
    t0 = time.perf_counter()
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
    assert not (tmp_path / "out").exists()              # refused before anything ran
    assert time.perf_counter() - t0 < 30                  # at validation, not by running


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
    assert "valid grid spec demo (3 cells)" in out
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
