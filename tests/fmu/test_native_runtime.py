"""The native FMI runtime (fmus/runtime/uvms_fmi2.c) as other tools meet it: a C host that
dlopens the binary under `env -i`, wrong calls that must never crash the host, clean exits
in every importer, and the FMU running its own bundled code.

The C host (tests/fmu/c_host/host.c) is compiled with `cc` once per session."""

import json
import os
import pickle
import re
import shutil
import struct
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from uvms.kinds import KINDS

ROOT = Path(__file__).resolve().parents[2]
HOST_C = Path(__file__).with_name("c_host") / "host.c"


@pytest.fixture(scope="session")
def c_host(tmp_path_factory):
    exe = tmp_path_factory.mktemp("c_host") / "host"
    r = subprocess.run(["cc", "-O1", "-Wall", "-o", str(exe), str(HOST_C), "-ldl", "-lm"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return exe


@pytest.fixture(scope="session")
def unzipped(fmu_dir, tmp_path_factory):
    """The jason_puma plant and L1 controller FMUs extracted (what a C tool does)."""
    root = tmp_path_factory.mktemp("unzipped")
    out = {}
    for kind in ("plant", "controller_l1", "disturbance", "mares_plant"):
        d = root / kind
        preset, name = ("mares", "plant") if kind == "mares_plant" else ("jason_puma", kind)
        with zipfile.ZipFile(fmu_dir / preset / f"{name}.fmu") as z:
            z.extractall(d)
        md = ET.parse(d / "modelDescription.xml").getroot()
        out[kind] = (d, md.find("CoSimulation").get("modelIdentifier"), md)
    return out


def vrs(md, signal):
    return [int(sv.get("valueReference")) for sv in md.iter("ScalarVariable")
            if re.fullmatch(rf"{re.escape(signal)}(\[\d+\])?", sv.get("name"))]


def vr_list(md, signal):
    return ",".join(map(str, vrs(md, signal)))


def loop_args(unzipped, steps=1000):
    (pd, pid, pmd), (cd, cid, cmd) = unzipped["plant"], unzipped["controller_l1"]
    return ["loop", str(pd), pid, str(cd), cid, str(steps),
            vr_list(pmd, "eta"), vr_list(pmd, "eta_dot"), vr_list(pmd, "tau"),
            vr_list(cmd, "eta"), vr_list(cmd, "eta_dot"), vr_list(cmd, "tau"),
            vr_list(cmd, "eta_d")]


def test_the_binary_needs_no_python_symbol_at_load(fmu_dir):
    """No undefined Python symbol (the runtime looks every one up at run time), and the
    whole FMI 2.0 co-simulation API exported."""
    with zipfile.ZipFile(fmu_dir / "mares" / "plant.fmu") as z:
        name = next(n for n in z.namelist() if n.startswith("binaries/linux64/"))
        data = z.read(name)
    lib = Path(os.environ.get("TMPDIR", "/tmp")) / f"uvms-runtime-check-{os.getpid()}.so"
    lib.write_bytes(data)
    try:
        und = subprocess.run(["nm", "-D", "--undefined-only", str(lib)], capture_output=True,
                             text=True, check=True).stdout
        dfn = subprocess.run(["nm", "-D", "--defined-only", str(lib)], capture_output=True,
                             text=True, check=True).stdout
    finally:
        lib.unlink()
    assert not re.findall(r"\b_?Py\w+", und), und
    exported = set(re.findall(r"\bT (fmi2\w+)", dfn))
    assert len(exported) == 34 and {"fmi2Instantiate", "fmi2DoStep", "fmi2GetReal",
                                    "fmi2DeSerializeFMUstate"} <= exported


LOOP_IN_PYTHON = r"""
import json, sys
import numpy as np
from orchestrator.fmi import Instance
plant_fmu, ctrl_fmu, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
p, c = Instance(plant_fmu, "plant"), Instance(ctrl_fmu, "ctrl")
n = 9
def init_ctrl():
    c.set("eta_d", np.full(n, 0.1))
    c.set("eta", p.get("eta")); c.set("eta_dot", p.get("eta_dot"))
p.initialize(0.0)
c.initialize(0.0, before_exit=init_ctrl)
h = 1e-3
for m in range(steps):
    c.set("eta", p.get("eta")); c.set("eta_dot", p.get("eta_dot"))
    c.do_step(m * h, h)
    p.set("tau", c.get("tau"))
    p.do_step(m * h, h)
print(json.dumps({"eta": p.get("eta").tolist(), "tau": c.get("tau").tolist()}))
p.close(); c.close()
"""


def test_a_c_host_under_env_i_runs_the_plant_and_l1_fmus(c_host, unzipped, fmu_dir,
                                                         tmp_path):
    """No PATH, no PYTHONPATH, no venv: the runtime starts the Python named in the FMU's
    manifest; the closed loop steps, a NaN input is refused with fmi2Discard and a
    message, and the host exits 0. Oracle: the same loop through fmpy in a Python process
    gives the same numbers (same binary, same bundled code: bound 1e-12)."""
    r = subprocess.run(["env", "-i", str(c_host), *loop_args(unzipped)], capture_output=True,
                       text=True, timeout=120)
    print("\n[C host under env -i]\n" + r.stdout)
    assert r.returncode == 0, r.stdout + r.stderr
    eta = np.array(re.search(r"^steps 1000 t 1.000 eta (.*)$", r.stdout, re.M).group(1)
                   .split(), dtype=float)
    tau = np.array(re.search(r"^tau (.*)$", r.stdout, re.M).group(1).split(), dtype=float)
    assert np.all(eta[:3] > 0.005)                 # moving towards eta_d = 0.1
    assert "nan input: doStep status 2" in r.stdout
    # a discarded step is logged as a Discard
    assert re.search(r"log plant 2 logStatusDiscard: .*input tau\[1\] = nan is not finite",
                     r.stdout), r.stdout
    script = tmp_path / "loop.py"
    script.write_text(LOOP_IN_PYTHON)
    py = subprocess.run([sys.executable, "-P", str(script), str(fmu_dir / "jason_puma" /
                                                                "plant.fmu"),
                         str(fmu_dir / "jason_puma" / "controller_l1.fmu"), "1000"],
                        capture_output=True, text=True, timeout=120)
    assert py.returncode == 0, py.stderr
    ref = json.loads(py.stdout.strip().splitlines()[-1])
    diff = max(np.abs(eta - ref["eta"]).max(), np.abs(tau - ref["tau"]).max())
    print(f"[C host vs fmpy host, 1000 steps] max |diff| = {diff:.2e}")
    np.testing.assert_allclose(eta, ref["eta"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(tau, ref["tau"], rtol=0, atol=1e-12)


def test_no_python_for_the_fmu_is_a_logged_refusal(c_host, unzipped, tmp_path):
    """UVMS_FMU_PYTHON pointing nowhere: instantiation returns NULL, the reason is logged
    (loggingOn is off), the host goes on and exits 0."""
    env = ["env", "-i", "UVMS_FMU_PYTHON=/nonexistent/bin/python3"]
    r = subprocess.run([*env, str(c_host), *loop_args(unzipped, 1)], capture_output=True,
                       text=True, timeout=60)
    assert "instantiate plant: NULL" in r.stdout
    assert re.search(r"log plant 3 \S+: fmi2Instantiate: UVMS_FMU_PYTHON = "
                     r"/nonexistent/bin/python3: not an executable", r.stdout), r.stdout
    assert "Traceback" not in r.stdout + r.stderr and r.returncode == 1


def test_a_python_without_the_requirements_is_named(c_host, unzipped, tmp_path):
    """A Python without numpy (a bare venv): the refusal names the missing package and the
    FMU's requirements file."""
    venv = tmp_path / "bare"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    r = subprocess.run(["env", "-i", f"UVMS_FMU_PYTHON={venv}/bin/python", str(c_host),
                        *loop_args(unzipped, 1)], capture_output=True, text=True, timeout=60)
    assert "instantiate plant: NULL" in r.stdout
    assert re.search(r"needs the Python package 'numpy'.*requirements\.txt", r.stdout), \
        r.stdout
    # a distribution's Python (libpython in Debian's multiarch folder), where there is one
    system = Path("/usr/bin/python3.11")
    if sys.version_info[:2] == (3, 11) and system.is_file():
        probe = subprocess.run([str(system), "-c", "import numpy"], capture_output=True)
        r = subprocess.run(["env", "-i", f"UVMS_FMU_PYTHON={system}", str(c_host),
                            *loop_args(unzipped, 1)], capture_output=True, text=True,
                           timeout=60)
        assert "no libpython" not in r.stdout, r.stdout
        if probe.returncode:        # no numpy there: the package is named
            assert re.search(r"needs the Python package 'numpy'", r.stdout), r.stdout
    req = (unzipped["plant"][0] / "resources" / "requirements.txt").read_text()
    assert re.search(r"^numpy>=2\.0", req, re.M) and re.search(r"^numba>=", req, re.M)


# ---- wrong calls never crash the host --------------------------------------------------
#: case -> (expected status, a phrase of the logged message); each runs in its own process
MISUSE = {
    "get_before_init": (3, "fmi2GetReal is not allowed before initialisation"),
    "step_before_init": (3, "fmi2DoStep is not allowed before initialisation"),
    "exit_without_enter": (3, "fmi2ExitInitializationMode is not allowed"),
    "enter_twice": (3, "fmi2EnterInitializationMode is not allowed"),
    "step_in_init": (3, "fmi2DoStep is not allowed in initialisation mode"),
    "terminate_before_init": (3, "fmi2Terminate is not allowed before initialisation"),
    "get_unknown_vr": (3, "value reference 999999 (element 0) is unknown"),
    "set_unknown_vr": (3, "value reference 999999 (element 0) is unknown"),
    "get_integer_of_real": (3, "is a Real output, not an Integer"),
    "get_real_of_integer": (3, "is an Integer parameter, not a Real"),
    "set_integer_of_real": (3, "is a Real input, not an Integer parameter"),
    "set_output": (3, "is a Real output, not a Real input"),
    "set_parameter_after_init": (3, "parameters are fixed after initialisation"),
    "set_integer_after_init": (3, "fmi2SetInteger is not allowed in step mode"),
    "setup_after_init": (3, "fmi2SetupExperiment is not allowed in step mode"),
    "get_null_vr_array": (3, "the value reference array is NULL with nvr = 2"),
    "get_null_value_array": (3, "the value array is NULL with nvr = 2"),
    "get_boolean": (3, "this FMU has no Boolean variables"),
    "step_nan_time": (3, "both must be finite and the step > 0"),
    "step_nan_size": (3, "both must be finite and the step > 0"),
    "step_negative": (3, "both must be finite and the step > 0"),
    "step_zero": (3, "both must be finite and the step > 0"),
    "step_inf": (3, "both must be finite and the step > 0"),
    "step_backward": (3, "is before the end of the last step"),
    "set_null_state": (3, "is not an FMU state of this instance"),
    "set_garbage_state": (3, "is not an FMU state of this instance"),
    "free_garbage_state": (3, "is not an FMU state of this instance"),
    "deserialize_garbage": (3, "not a state of this FMU: 24 bytes: a state has at least 40"),
    "deserialize_short": (3, "not a state of this FMU: 3 bytes"),
    "serialize_small_buffer": (3, "the buffer has 4 bytes"),
    "state_from_other_instance": (3, "is not an FMU state of this instance"),
    "step_after_terminate": (3, "fmi2DoStep is not allowed after fmi2Terminate"),
    "set_after_terminate": (3, "fmi2SetReal is not allowed after fmi2Terminate"),
    "step_after_discard": (3, "fmi2DoStep is not allowed after a discarded step (allowed "
                              "again only after fmi2SetFMUstate or fmi2Reset)"),
    "cancel_step": (3, "there is no step to cancel"),
    "directional_derivative": (3, "providesDirectionalDerivative is false"),
    "status_unsupported_kind": (2, "only fmi2DoStepStatus is provided"),
    "null_instance_step": (3, "fmi2DoStep: the instance is NULL"),
    "null_instance_get": (3, "fmi2GetReal: the instance is NULL"),
    "use_after_free": (3, "is not a live instance of this FMU"),
    "free_twice": (-1, "is not a live instance of this FMU (freed already?)"),
    "model_exchange": (3, "fmuType = 0 (fmi2ModelExchange) is not supported: this FMU "
                          "supports only co-simulation"),
    "unknown_fmu_type": (3, "fmuType = 7 (not an fmi2Type) is not supported"),
    "wrong_guid": (3, 'fmuGUID = "not-this-guid" is not the GUID of this FMU '
                      '(uvms_disturbance_jason_puma_0_1_0, GUID "'),
    "step_past_stop_time": (3, "ends at 0.0030000000000000001 s, after stopTime = 0.002 s "
                               "defined by fmi2SetupExperiment"),
    "bad_resource_uri": (3, "is not a file: URI"),
}


@pytest.fixture(scope="session")
def misuse_results(c_host, unzipped):
    d, mid, md = unzipped["disturbance"]
    par = vrs(md, "gain")[0]                           # a Real parameter
    ivr = vrs(md, "seed")[0]                           # an Integer parameter
    out = vrs(md, "d")[0]
    pd, pmid, pmd = unzipped["plant"]

    def one(case):
        # the plant for the cases that need an input; the disturbance (no inputs) else
        use_plant = case in ("set_integer_of_real", "step_after_discard",
                             "set_after_terminate", "directional_derivative",
                             "get_null_value_array", "get_boolean")
        fd, fid, fmd = (pd, pmid, pmd) if use_plant else (d, mid, md)
        i_vr = vrs(fmd, "tau")[0] if use_plant else out
        o_vr = vrs(fmd, "eta")[0] if use_plant else out
        p_vr = vrs(fmd, "rho_true")[0] if use_plant else par
        n_vr = vrs(pmd, "substeps")[0] if use_plant and vrs(pmd, "substeps") else ivr
        r = subprocess.run(["env", "-i", str(c_host), "misuse", case, str(fd), fid,
                            str(p_vr), str(n_vr), str(o_vr), str(i_vr)],
                           capture_output=True, text=True, timeout=60)
        return case, r
    with ThreadPoolExecutor(2) as pool:
        return dict(pool.map(one, MISUSE))


@pytest.mark.parametrize("case", list(MISUSE))
def test_a_wrong_call_is_refused_with_a_message_and_the_host_lives(case, misuse_results):
    status, phrase = MISUSE[case]
    r = misuse_results[case]
    assert r.returncode == 0, f"the host died: {r.returncode}\n{r.stdout}\n{r.stderr}"
    m = re.search(rf"^case {case}: status (-?\d+), (\d+) messages$", r.stdout, re.M)
    assert m, r.stdout
    assert int(m.group(1)) == status, r.stdout
    logs = [line for line in r.stdout.splitlines() if line.startswith("log ")]
    assert any(re.match(r"log \S+ [23] ", x) and phrase in x for x in logs), r.stdout


# ---- FMU states: numbers only, checked before they are read -------------------------------
#: the documented header (docs/fmus.md, "FMU states"), parsed here independently of the FMU
HEAD = struct.Struct("<8sIIQII4H")
ENTRY = struct.Struct("<B7xQ")
DTYPE = {ord("f"): "<f8", ord("i"): "<i8", ord("u"): "u1"}


def parse_state(data: bytes):
    """(kind, preset, code), [arrays] of a serialised state, every documented field
    checked (the oracle of the format's description)."""
    magic, version, crc, total, count, zero, lk, lp, lc, z2 = HEAD.unpack_from(data)
    assert (magic, version, total, zero, z2) == (b"uvmsFMUS", 1, len(data), 0, 0)
    assert crc == zlib.crc32(data[16:])
    pos = HEAD.size
    ident = tuple(data[a:b].decode() for a, b in ((pos, pos + lk), (pos + lk, pos + lk + lp),
                                                  (pos + lk + lp, pos + lk + lp + lc)))
    pos += -(-(lk + lp + lc) // 8) * 8
    table = [ENTRY.unpack_from(data, pos + 16 * i) for i in range(count)]
    pos += 16 * count
    arrays = []
    for code, n in table:
        a = np.frombuffer(data, dtype=DTYPE[code], count=n, offset=pos)
        arrays.append(a)
        pos += -(-a.nbytes // 8) * 8
    assert pos == len(data)
    return ident, arrays


def make_state(ident, arrays) -> bytes:
    """A state in the documented format (a valid checksum over whatever it holds)."""
    names = [s.encode() for s in ident]
    strings = b"".join(names)
    body = strings + bytes(-len(strings) % 8)
    code = {np.dtype("<f8"): ord("f"), np.dtype("<i8"): ord("i"), np.dtype("u1"): ord("u")}
    body += b"".join(ENTRY.pack(code[a.dtype], a.size) for a in arrays)
    body += b"".join(a.tobytes() + bytes(-a.nbytes % 8) for a in arrays)
    total = HEAD.size + len(body)
    head = HEAD.pack(b"uvmsFMUS", 1, 0, total, len(arrays), 0, *map(len, names), 0)
    return HEAD.pack(b"uvmsFMUS", 1, zlib.crc32(head[16:] + body), total, len(arrays), 0,
                     *map(len, names), 0) + body


class _Run:
    """A pickled call: unpickling it calls ``fn(*args)`` (what a crafted state did)."""

    def __init__(self, fn, *args):
        self.fn, self.args = fn, args

    def __reduce__(self):
        return self.fn, self.args


def crafted_states(saved: dict, marker: Path, new_format: bool = True) -> dict:
    """case -> bytes. ``saved``: serialised states of the jason_puma plant, the jason_puma
    disturbance and the mares plant (as the FMUs wrote them). Each pickle comes bare and
    behind the 8-byte length header that FMUs before state format 1 read. ``new_format``:
    ``saved`` is in state format 1 (adds a crafted state with a valid checksum)."""
    cases = {}
    for what, obj in (("a pickle running a shell command", _Run(os.system, f"touch {marker}")),
                      ("a pickle calling os._exit(42)", _Run(os._exit, 42)),
                      ("a pickle calling abort()", _Run(os.abort))):
        b = pickle.dumps(("uvms-fmu-state", 1, obj))
        cases[f"{what}, bare"] = b
        cases[f"{what}, old header"] = len(b).to_bytes(8, "little") + b
    plant = saved["plant"]
    flipped = bytearray(plant)
    flipped[len(plant) // 2] ^= 0x01
    cases.update({
        "a truncated state": plant[:len(plant) - 100],
        "one bit flipped": bytes(flipped),
        "a disturbance state": saved["disturbance"],
        "a state of the mares plant": saved["mares_plant"],
    })
    if new_format:                  # a valid checksum over a signal block of the wrong size
        ident, arrays = parse_state(plant)
        arrays = [a.copy() for a in arrays]
        arrays[2] = arrays[2][:-3]
        cases["a valid checksum, block 3 values short"] = make_state(ident, arrays)
    return cases


#: case -> a phrase of the logged refusal
PICKLE = "(it looks like a pickle, as FMUs before state format 1 wrote: pickles are never loaded)"
CRAFTED = {
    **{f"a pickle {what}, {framing}": PICKLE for what in
       ("running a shell command", "calling os._exit(42)", "calling abort()")
       for framing in ("bare", "old header")},
    "a truncated state": "were given (truncated or padded)",
    "one bit flipped": "the checksum does not match",
    "a disturbance state": "it is a state of the disturbance FMU of preset jason_puma (code "
                           "uvms_0_1_0_",
    "a state of the mares plant": "it is a state of the plant FMU of preset mares",
    "a valid checksum, block 3 values short": "array 3 (signal block) holds 46 float64 "
                                              "values; this FMU's holds 49 float64 values",
}


def run_crafted(c_host, dirs: dict, marker: Path, tmp_path: Path, new_format=True):
    """Each crafted state given to a fresh, initialised jason_puma plant, each in its own C
    host process: case -> (exit code, output)."""
    saved = {}
    for key in ("plant", "disturbance", "mares_plant"):
        d, mid, _ = dirs[key]
        f = tmp_path / f"{key}.state"
        r = subprocess.run(["env", "-i", str(c_host), "save", str(d), mid, "20", str(f)],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stdout + r.stderr
        saved[key] = f.read_bytes()
    out = {}
    d, mid, _ = dirs["plant"]
    for case, data in crafted_states(saved, marker, new_format).items():
        f = tmp_path / "crafted.state"
        f.write_bytes(data)
        r = subprocess.run(["env", "-i", str(c_host), "restore", str(d), mid, str(f)],
                           capture_output=True, text=True, timeout=120)
        out[case] = (r.returncode, r.stdout + r.stderr)
    return out


def test_crafted_states_are_refused_with_a_message_and_nothing_runs(c_host, unzipped,
                                                                      tmp_path):
    """Pickles that would run a command, end the host or abort it; a truncated state, a
    flipped bit, another kind's and another preset's state, and a valid checksum over a
    block of the wrong size: each fmi2DeSerializeFMUstate returns fmi2Error with its
    reason logged, the marker file is never created, and the host steps on and exits 0."""
    marker = tmp_path / "marker"
    res = run_crafted(c_host, unzipped, marker, tmp_path)
    print("\n[crafted states, this build]")
    for case, (code, out) in res.items():
        line = next((x for x in out.splitlines() if x.startswith("log restore 3")), "")
        print(f"  {case}: exit {code}; {line[:160]}")
    assert not marker.exists()
    assert set(res) == set(CRAFTED)
    for case, (code, out) in res.items():
        assert code == 0, (case, out)
        assert "deserialize" in out and "bytes: status 3" in out, (case, out)
        assert "then doStep: status 0" in out and "host alive" in out, (case, out)
        logs = [x for x in out.splitlines() if x.startswith("log restore 3 logStatusError: "
                                                            "fmi2DeSerializeFMUstate: not "
                                                            "a state of this FMU: ")]
        assert any(CRAFTED[case] in x for x in logs), (case, out)
    both = next(x for x in res["a state of the mares plant"][1].splitlines()
                if "preset mares" in x)
    assert "this FMU is the plant FMU of preset jason_puma" in both


def test_a_serialised_state_is_the_documented_format(c_host, unzipped, tmp_path):
    """The header, identity and arrays of a saved plant state as docs/fmus.md describes
    them (parsed by this test's own reader), and a state re-made from those numbers by
    this test's own writer restores (status 0, then steps)."""
    d, mid, md = unzipped["plant"]
    f = tmp_path / "plant.state"
    r = subprocess.run(["env", "-i", str(c_host), "save", str(d), mid, "20", str(f)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout
    ident, arrays = parse_state(f.read_bytes())
    assert ident[:2] == ("plant", "jason_puma") and ident[2].startswith("uvms_0_1_0_")
    status, failure, block, reals, ints, *comp = arrays
    n_par = sum(1 for sv in md.iter("ScalarVariable") if sv.get("causality") == "parameter")
    assert status.tolist() == [2, 1, 0, len(comp)] and failure.size == 0
    assert block.size == 49 and reals.size + ints.size == n_par   # tau, tau_ext, current,
    # then the outputs eta, zeta, eta_dot, energy
    time, eta, zeta = comp                              # Plant's (time, eta, zeta)
    assert time.tolist() == [0.02] and eta.size == zeta.size == 9
    np.testing.assert_array_equal(eta, block[21:30])   # the output eta, as saved
    f2 = tmp_path / "remade.state"
    f2.write_bytes(make_state(ident, [a.copy() for a in arrays]))
    r = subprocess.run(["env", "-i", str(c_host), "restore", str(d), mid, str(f2)],
                       capture_output=True, text=True, timeout=120)
    assert "status 0\nset state: status 0\nthen doStep: status 0" in r.stdout, r.stdout


STATES_EVERY_KIND = r"""
import json, sys
import numpy as np
from orchestrator.fmi import Instance
out = {}
for path in sys.argv[1:]:
    rows = {}
    with Instance(path, "a") as a, Instance(path, "b") as b:
        for inst in (a, b):       # the disturbance live (its default mode is off)
            inst.initialize(0.0, {"mode": 1} if "disturbance" in path else {})
        rng = np.random.default_rng(3)
        ins = [v.name for v in a.md.modelVariables if v.causality == "input"]
        outs = [v.name for v in a.md.modelVariables if v.causality == "output"]
        u = rng.normal(0.0, 0.1, (400, len(ins)))
        def drive(inst, k0, k1):
            pin, pout = (inst.port(*ins) if ins else None), inst.port(*outs)
            got = []
            for k in range(k0, k1):
                if ins:
                    pin.values[:] = u[k]
                    inst.set_port(pin)
                inst.do_step(k * 1e-3, 1e-3)
                got.append(inst.get_port(pout).tolist())
            return got
        drive(a, 0, 100)
        s = a.get_state()
        blob = a.serialize_state(s)
        rows["r1"] = drive(a, 100, 400)
        a.set_state(s)
        rows["r2"] = drive(a, 100, 400)
        b.set_state(b.deserialize_state(blob))
        rows["r3"] = drive(b, 100, 400)
        a.free_state(s)
    out[path] = rows
print(json.dumps(out))
"""


def test_every_kind_rewinds_bit_for_bit_in_memory_and_serialised(fmu_dir, tmp_path):
    """get -> 300 steps -> set -> the same 300 steps (and the serialised state in a second
    instance): identical outputs, bit for bit, for each kind of the table (uvms.kinds)."""
    paths = [str(fmu_dir / "jason_puma" / f"{k}.fmu") for k in KINDS]
    script = tmp_path / "kinds.py"
    script.write_text(STATES_EVERY_KIND)
    r = subprocess.run([sys.executable, "-P", str(script), *paths], capture_output=True,
                       text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    for path, rows in res.items():
        r1 = np.array(rows["r1"])
        np.testing.assert_array_equal(r1, rows["r2"], err_msg=path)
        np.testing.assert_array_equal(r1, rows["r3"], err_msg=path)
        assert np.ptp(r1, axis=0).max() > 0, path       # the outputs moved: a real state


def test_steps_may_end_at_a_defined_stop_time_not_after(misuse_results):
    r = misuse_results["step_past_stop_time"]
    assert "steps to the stop time: 0 0" in r.stdout, r.stdout


def test_another_fmus_resources_are_refused_naming_both_guids(c_host, unzipped):
    """The mares plant's binary and GUID with the jason_puma plant's resources (two FMUs'
    files mixed up): NULL, both GUIDs and the resources' FMU named, the host goes on."""
    (md_dir, mid, mmd), (jd, jmid, jmd) = unzipped["mares_plant"], unzipped["plant"]
    r = subprocess.run(["env", "-i", str(c_host), "mixed", str(md_dir), mid, str(jd)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "mixed: NULL" in r.stdout, r.stdout + r.stderr
    assert f'fmuGUID = "{mmd.get("guid")}" is not the GUID of this FMU ' \
           f'(uvms_plant_jason_puma_0_1_0, GUID "{jmd.get("guid")}"' in r.stdout, r.stdout
    assert mmd.get("guid") != jmd.get("guid")
    r = subprocess.run(["env", "-i", str(c_host), "mixed", str(jd), jmid, str(jd)],
                       capture_output=True, text=True, timeout=60)
    assert "mixed: instantiated" in r.stdout, r.stdout     # its own: accepted


# ---- clean exit ---------------------------------------------------------------------------
RUNS = 20


def _count(cmds, env=None):
    def one(cmd):
        return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env,
                              cwd=ROOT).returncode
    with ThreadPoolExecutor(2) as pool:
        return list(pool.map(one, cmds))


@pytest.mark.slow
def test_twenty_runs_of_each_host_exit_cleanly(c_host, unzipped, fmu_dir, tmp_path):
    """Zero aborts: 20 runs each of the C host, of fmpy.simulate_fmu for every FMU but the
    delays' (in this venv, where uvms is importable) and of the libcosim closed loop."""
    counts = {}
    codes = _count([["env", "-i", str(c_host), *loop_args(unzipped, 200)]] * RUNS)
    counts["C host (env -i)"] = codes
    cmds = []
    for p in ("mares", "jason_puma"):
        for k in KINDS:
            if k.startswith("delay"):
                continue
            f = fmu_dir / p / f"{k}.fmu"
            cmds += [[sys.executable, "-c", "import fmpy; r = fmpy.simulate_fmu("
                      f"{str(f)!r}, stop_time=0.2); assert len(r) == 201"]] * RUNS
    codes = _count(cmds)
    counts["fmpy.simulate_fmu x 12 FMUs"] = codes
    script = tmp_path / "lc.py"
    script.write_text(LIBCOSIM_LOOP)
    codes = _count([[sys.executable, "-P", str(script), str(fmu_dir / "jason_puma")]] * RUNS)
    counts["libcosim closed loop"] = codes
    print("\n[clean exits]")
    for name, c in counts.items():
        aborts = sum(1 for x in c if x != 0)
        print(f"  {name}: {len(c)} runs, {aborts} non-zero exits {sorted(set(c))}")
    assert all(x == 0 for c in counts.values() for x in c), counts


LIBCOSIM_LOOP = r"""
import sys
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimSlave import CosimLocalSlave
log_output_level(CosimLogLevel.ERROR)
d = sys.argv[1]
ex = CosimExecution.from_step_size(step_size=int(1e6))
ids = {k: ex.add_local_slave(CosimLocalSlave(fmu_path=f"{d}/{k}.fmu", instance_name=k))
       for k in ("plant", "reference", "controller_fbl")}
info = {k: {v.name.decode(): v.reference for v in ex.slave_variables(i)} for k, i in ids.items()}
def link(a, b, sig, n=9):
    for j in range(1, n + 1):
        ex.connect_real_variables(ids[a], info[a][f"{sig[0]}[{j}]"], ids[b],
                                  info[b][f"{sig[1]}[{j}]"])
for sig in (("eta", "eta"), ("eta_dot", "eta_dot")):
    link("plant", "controller_fbl", sig)
for sig in (("eta_d", "eta_d"), ("eta_d_dot", "eta_d_dot"), ("eta_d_ddot", "eta_d_ddot")):
    link("reference", "controller_fbl", sig)
link("controller_fbl", "plant", ("tau", "tau"))
assert ex.simulate_until(target_time=int(0.2e9))
"""


# ---- the FMU runs its own code ------------------------------------------------------------
def test_an_fmu_runs_the_code_bundled_in_it(tmp_path, fmu_dir):
    """A plant FMU built from an edited core (MARES 20 % heavier in the preset) gives its
    own trajectory under the orchestrator's fmu backend, where the host's uvms is imported
    (direct backend) and the unedited FMU too; both FMUs in one process each run their own
    bundle."""
    from orchestrator.build import build
    src = tmp_path / "src"
    shutil.copytree(ROOT / "uvms", src / "uvms",
                    ignore=shutil.ignore_patterns("__pycache__"))
    presets = src / "uvms" / "presets.py"
    text = presets.read_text()
    m = re.search(r"(mass=)([0-9.]+)", text)           # the first preset: MARES, 32 kg
    assert m, "the MARES preset's mass line"
    presets.write_text(text[:m.start(2)] + repr(float(m.group(2)) * 1.2) + text[m.end(2):])
    edited = tmp_path / "edited"
    build(presets=("mares",), kinds=("plant",), out=edited, log=lambda *a: None,
          core_source=src / "uvms")
    script = tmp_path / "two.py"
    script.write_text(r"""
import json, sys
import numpy as np
from orchestrator.fmi import Instance
from uvms.components import Plant
out = {}
for name, path in (("own", sys.argv[1]), ("edited", sys.argv[2])):
    inst = Instance(path, name)
    inst.initialize(0.0)
    for k in range(500):
        inst.set("tau", np.array([20.0, 0, 5.0, 0, 0, 0]))
        inst.do_step(k * 1e-3, 1e-3)
    out[name] = inst.get("eta").tolist()
    out[name + "_messages"] = inst.messages()
p = Plant("mares"); p.initialize(0.0)
for k in range(500):
    p.inputs["tau"][:] = [20.0, 0, 5.0, 0, 0, 0]
    p.do_step(k * 1e-3, 1e-3)
out["host"] = p.outputs["eta"].tolist()
out["modules"] = sorted(n for n in sys.modules if n.startswith("uvms_0") and "." not in n)
print(json.dumps(out))
""")
    r = subprocess.run([sys.executable, "-P", str(script), str(fmu_dir / "mares" / "plant.fmu"),
                        str(edited / "mares" / "plant.fmu")], capture_output=True, text=True,
                       timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    own, ed, host = (np.array(res[k]) for k in ("own", "edited", "host"))
    # the unedited FMU and the host's core: the same code (bound 1e-12: generic-CPU cache)
    np.testing.assert_allclose(own, host, rtol=0, atol=1e-12)
    # the edited FMU: its own, heavier vehicle (20 N over 0.5 s moves it visibly less)
    assert abs(ed[0] - own[0]) > 1e-4 and ed[0] < own[0]
    assert len(res["modules"]) == 2                   # two bundles, side by side
    assert res["modules"][0] != res["modules"][1]


def test_integers_outside_int32_are_refused_not_wrapped(fmu_dir):
    """A disturbance seed of 2**32 ran as seed 0 (ctypes wraps a C int): the host layer
    refuses it, naming the variable and the range."""
    from orchestrator.fmi import Instance
    with Instance(str(fmu_dir / "mares" / "disturbance.fmu"), "d") as inst:
        with pytest.raises(ValueError, match=r"d\.seed = 4294967296: outside the range of "
                                             r"an FMI Integer \(-2147483648 to 2147483647\)"):
            inst.initialize(0.0, {"seed": 2**32})


RUNTIME_SCRIPT = r"""
import json, sys
import numpy as np
from orchestrator.fmi import Instance
inst = Instance(sys.argv[1], "p")
inst.initialize(0.0, {"eta0": [0.1, 0.2, 0.3, 0.01, 0.02, 0.03]})
for k in range(300):
    inst.set("tau", np.array([20.0, -3.0, 5.0, 0.1, 0.2, -0.1]))
    inst.do_step(k * 1e-3, 1e-3)
open(sys.argv[2], "w").write(json.dumps(inst.get("eta").tolist()))
inst.close()
"""


def test_the_pythonfmu_runtime_still_builds_and_runs_the_same(fmu_dir, tmp_path):
    """`--runtime pythonfmu`: pythonfmu's prebuilt binary (Python symbols left to the host),
    no runtime manifest, and the same trajectory as the default runtime's FMU (the same
    bundled code: bound 1e-12). Its host may abort at exit (the known pythonfmu issue), so
    only the result written before the exit is checked."""
    from orchestrator.build import build
    out = tmp_path / "pf"
    build(presets=("mares",), kinds=("plant",), out=out, log=lambda *a: None,
          runtime="pythonfmu")
    # built again: current (its stored digest), kept; with the other runtime it is not
    # (issue 27: `build` skips current FMUs; tests/unit/test_build_skip.py the rules)
    log = []
    assert build(presets=("mares",), kinds=("plant",), out=out, log=log.append,
                 runtime="pythonfmu") == [] and log[0].startswith("current ")
    with zipfile.ZipFile(out / "mares" / "plant.fmu") as z:
        names = z.namelist()
        binary = z.read(next(n for n in names if n.startswith("binaries/linux64/")))
    assert "resources/uvms_runtime.txt" not in names
    assert any(n.startswith("binaries/win64/") for n in names)
    lib = tmp_path / "pf.so"
    lib.write_bytes(binary)
    und = subprocess.run(["nm", "-D", "--undefined-only", str(lib)], capture_output=True,
                         text=True, check=True).stdout
    assert "_Py_NoneStruct" in und            # pythonfmu's layer needs the host's Python
    script = tmp_path / "run.py"
    script.write_text(RUNTIME_SCRIPT)
    res = {}
    for name, fmu in (("pythonfmu", out / "mares" / "plant.fmu"),
                      ("uvms", fmu_dir / "mares" / "plant.fmu")):
        r = subprocess.run([sys.executable, "-P", str(script), str(fmu),
                            str(tmp_path / f"{name}.json")], capture_output=True, text=True,
                           timeout=300, cwd=ROOT)
        assert (tmp_path / f"{name}.json").is_file(), r.stderr[-2000:]
        if name == "uvms":
            assert r.returncode == 0, r.stderr[-2000:]
        res[name] = np.array(json.loads((tmp_path / f"{name}.json").read_text()))
    np.testing.assert_allclose(res["pythonfmu"], res["uvms"], rtol=0, atol=1e-12)
    assert abs(res["uvms"][0] - 0.1) > 1e-4           # it moved


DEFAULTS_SCRIPT = r"""
import json, sys
import fmpy
out = {}
for path in sys.argv[1:]:
    r = fmpy.simulate_fmu(path)            # every default: the DefaultExperiment's step
    out[path] = [len(r), float(r["time"][-1]), float(r["time"][1] - r["time"][0])]
print(json.dumps(out))
"""


def test_fmpy_simulate_fmu_with_its_defaults_runs_every_fmu(fmu_dir, tmp_path):
    """DefaultExperiment (start 0, step 1 ms) and controllers that sample at every
    communication step: `fmpy.simulate_fmu(fmu)` with no argument runs the full default
    horizon (fmpy's 1 s) for each FMU but the delays'."""
    paths = [str(fmu_dir / p / f"{k}.fmu") for p in ("mares", "jason_puma")
             for k in KINDS if not k.startswith("delay")]
    script = tmp_path / "defaults.py"
    script.write_text(DEFAULTS_SCRIPT)
    r = subprocess.run([sys.executable, "-P", str(script), *paths], capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    for path, (rows, t_end, h) in res.items():
        assert rows == 1001 and t_end == 1.0 and abs(h - 1e-3) < 1e-12, (path, rows, t_end)
