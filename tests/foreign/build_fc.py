"""Foreign FMUs for the tests: FMI 2.0 co-simulation FMUs written in plain C
(``fc_controller.c``), built with ``cc`` at test time, as other tools export them.

``build(variant, out_dir)`` writes ``<out_dir>/<variant>.fmu``: the C source compiled with
the variant's defines into ``binaries/linux64/fc_<variant>.so`` and a modelDescription.xml
naming its variables the variant's way. Every variant is the same PD controller (value
references in fc_controller.c); they differ in what other tools do differently:

* ``scalar``: one scalar per channel (``meas_1..6``, ``vel_1..6``, ``ref_1..6`` ->
  ``u_1..6``), units spelled ``m.s-1`` and ``N*m`` with their ``BaseUnit`` definitions;
* ``zero_based``: the same as vectors named from 0 (``meas[0]..meas[5]`` ...);
  ``zero_gains``: that with kp, kd and limit one vector parameter ``gain[0]..gain[2]``;
* ``plain_units``: ``m.s-1`` and ``N*m`` declared without a ``BaseUnit`` (spelling only);
* ``mm_per_s``: the rate in ``mm.s-1`` (``BaseUnit m=1 s=-1 factor=0.001``);
* ``no_state``: ``canGetAndSetFMUstate="false"`` and no state functions in the library;
* ``fixed_step``: ``canHandleVariableCommunicationStepSize="false"``, DefaultExperiment
  step 0.001 s, and ``fmi2DoStep`` refuses any other step (compared exactly);
* ``nan``: ``u_1`` is NaN from t = 1 s; ``error``: ``fmi2DoStep`` returns fmi2Error from
  t = 0.5 s; ``no_instance``: ``fmi2Instantiate`` returns NULL;
* ``boolean``: a Boolean parameter ``enabled`` (false: the command is zero);
* ``no_dostep``: a broken export whose library lacks ``fmi2DoStep``;
* ``no_optional``: a library without ``fmi2Reset``, ``fmi2Get/SetInteger`` and
  ``fmi2SetBoolean`` (no run needs them).
"""

from __future__ import annotations

import shutil
import subprocess
import uuid
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE = HERE / "fc_controller.c"

#: BaseUnit definitions (exponents, factor) of the spellings the variants use
UNIT_DEFS = {
    "m": {"m": 1}, "rad": {"rad": 1}, "N": {"kg": 1, "m": 1, "s": -2},
    "m.s-1": {"m": 1, "s": -1}, "rad.s-1": {"rad": 1, "s": -1},
    "N*m": {"kg": 1, "m": 2, "s": -2},
    "mm.s-1": {"m": 1, "s": -1, "factor": 0.001},
}

VARIANTS = {
    "scalar": {},
    "zero_based": {"naming": "zero"},
    "zero_gains": {"naming": "zero", "gain_vector": True},
    "plain_units": {"unit_defs": False},
    "mm_per_s": {"vel_unit": "mm.s-1"},
    "no_state": {"defines": ["FC_NO_STATE"], "state": False},
    "fixed_step": {"defines": ["FC_FIXED_STEP=0.001"], "variable_step": False,
                   "step": 0.001},
    "nan": {"defines": ["FC_NAN_AT=1.0"]},
    "error": {"defines": ["FC_ERROR_AT=0.5"]},
    "no_instance": {"defines": ["FC_NO_INSTANCE"]},
    "boolean": {"boolean": True},
    "no_dostep": {"defines": ["FC_NO_DOSTEP"]},
    "no_optional": {"defines": ["FC_NO_OPTIONAL"]},
}


def _name(base: str, k: int, naming: str) -> str:
    if naming == "scalar":
        return f"{base}_{k + 1}"
    return f"{base}[{k}]" if naming == "zero" else f"{base}[{k + 1}]"


def model_description(variant: str, naming: str | None = None) -> str:
    """``naming``: ``scalar`` (``meas_1``), ``zero`` (``meas[0]``) or ``one`` (``meas[1]``);
    default the variant's."""
    v = VARIANTS[variant]
    naming = naming or v.get("naming", "scalar")
    vel = v.get("vel_unit", "m.s-1")
    groups = [("meas", 0, "input", ("m", "rad")), ("vel", 6, "input", (vel, "rad.s-1")),
              ("ref", 12, "input", ("m", "rad")), ("u", 18, "output", ("N", "N*m"))]
    rows, outputs, used = [], [], set()
    for base, vr0, causality, (lin, ang) in groups:
        for k in range(6):
            unit = lin if k < 3 else ang
            used.add(unit)
            start = ' start="0.0"' if causality == "input" else ""
            rows.append(f'    <ScalarVariable name="{_name(base, k, naming)}" '
                        f'valueReference="{vr0 + k}" causality="{causality}" '
                        f'variability="continuous"><Real unit="{unit}"{start}/>'
                        "</ScalarVariable>")
            if causality == "output":
                outputs.append(len(rows))
    for i, (name, vr, start) in enumerate((("kp", 24, 20.0), ("kd", 25, 10.0),
                                           ("limit", 26, 10.0))):
        name = f"gain[{i}]" if v.get("gain_vector") else name
        rows.append(f'    <ScalarVariable name="{name}" valueReference="{vr}" '
                    'causality="parameter" variability="tunable">'
                    f'<Real start="{start}"/></ScalarVariable>')
    if v.get("boolean"):
        rows.append('    <ScalarVariable name="enabled" valueReference="0" '
                    'causality="parameter" variability="tunable">'
                    '<Boolean start="true"/></ScalarVariable>')
    defs = []
    for u in sorted(used):       # a unit must be declared; its BaseUnit is optional
        if v.get("unit_defs", True):
            attrs = " ".join(f'{k}="{x}"' for k, x in UNIT_DEFS[u].items())
            defs.append(f'    <Unit name="{u}"><BaseUnit {attrs}/></Unit>')
        else:
            defs.append(f'    <Unit name="{u}"/>')
    units = "  <UnitDefinitions>\n" + "\n".join(defs) + "\n  </UnitDefinitions>\n"
    state = "true" if v.get("state", True) else "false"
    step = f' stepSize="{v["step"]}"' if "step" in v else ""
    unknowns = "\n".join(f'      <Unknown index="{i}"/>' for i in outputs)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="fc_{variant}"
  guid="{{{uuid.uuid5(uuid.NAMESPACE_URL, 'fc-' + variant)}}}"
  generationTool="uvms-cosim tests (plain C)"
  variableNamingConvention="{'flat' if naming == 'scalar' else 'structured'}"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="fc_{variant}"
    canHandleVariableCommunicationStepSize="{'true' if v.get('variable_step', True) else 'false'}"
    canGetAndSetFMUstate="{state}" canSerializeFMUstate="{state}"/>
{units}  <DefaultExperiment startTime="0.0"{step}/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{unknowns}
    </Outputs>
    <InitialUnknowns>
{unknowns}
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


def build(variant: str, out_dir: str | Path, naming: str | None = None) -> Path:
    """``<out_dir>/<variant>.fmu`` (``<variant>_<naming>.fmu`` with another naming; built
    once: an existing file is returned)."""
    out_dir = Path(out_dir)
    fmu = out_dir / (f"{variant}_{naming}.fmu" if naming else f"{variant}.fmu")
    if fmu.is_file():
        return fmu
    cc = shutil.which("cc")
    if cc is None:
        raise RuntimeError("no C compiler (cc) on PATH: the foreign FMU tests need one")
    work = out_dir / f"{fmu.stem}.build"
    lib = work / "binaries" / "linux64" / f"fc_{variant}.so"
    lib.parent.mkdir(parents=True, exist_ok=True)
    defines = [f"-D{d}" for d in VARIANTS[variant].get("defines", [])]
    r = subprocess.run([cc, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", *defines,
                        "-o", str(lib), str(SOURCE), "-lm"], capture_output=True, text=True)
    if r.returncode:
        raise RuntimeError(f"cc failed for {variant}:\n{r.stderr}")
    (work / "modelDescription.xml").write_text(model_description(variant, naming))
    tmp = fmu.with_suffix(".tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        z.write(work / "modelDescription.xml", "modelDescription.xml")
        z.write(lib, f"binaries/linux64/{lib.name}")
    tmp.replace(fmu)
    shutil.rmtree(work)
    return fmu


def build_all(out_dir: str | Path) -> dict[str, Path]:
    return {v: build(v, out_dir) for v in VARIANTS}


if __name__ == "__main__":
    import sys
    for v, p in build_all(sys.argv[1] if len(sys.argv) > 1 else ".").items():
        print(v, p)
