"""Build the foreign test FMUs of this folder (``iso_*.c``, plain C, no Python) with ``cc``
into a folder (a test's ``tmp_path``): the shared library, a modelDescription.xml written
here, zipped as an FMI 2.0 co-simulation FMU."""

from __future__ import annotations

import subprocess
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
N = 6


def _controller_xml(ident: str) -> str:
    rows, vr = [], 0

    def var(name, causality, variability, extra, start=None):
        nonlocal vr
        init = f' start="{start}"' if start is not None else ""
        rows.append(f'    <ScalarVariable name="{name}" valueReference="{vr}" '
                    f'causality="{causality}" variability="{variability}"{extra}>'
                    f'<Real{init}/></ScalarVariable>')
        vr += 1

    for sig in ("eta", "eta_dot", "eta_d"):
        for i in range(N):
            var(f"{sig}[{i + 1}]", "input", "continuous", "", 0.0)
    for i in range(N):
        var(f"tau[{i + 1}]", "output", "continuous", ' initial="calculated"')
    for name, start in (("kp", 60.0), ("kd", 80.0), ("t_bad", 1.0), ("busy", 0.0)):
        var(name, "parameter", "fixed", "", start)
    rows.append(f'    <ScalarVariable name="misbehave" valueReference="{vr}" '
                'causality="parameter" variability="fixed"><Integer start="0"/>'
                '</ScalarVariable>')
    outs = "\n".join(f'      <Unknown index="{3 * N + i + 1}"/>' for i in range(N))
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="{ident}" guid="{{7d3c1a52-iso-{ident}}}"
  generationTool="tests/foreign/build_iso.py" variableNamingConvention="structured"
  numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="{ident}" canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUstate="false" canSerializeFMUstate="false"/>
  <DefaultExperiment startTime="0" stopTime="2" stepSize="0.001"/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{outs}
    </Outputs>
    <InitialUnknowns>
{outs}
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


def build(out: Path, source: str = "iso_controller.c") -> Path:
    """``out/<stem>.fmu`` from ``HERE/<source>``; the compiler's output on failure."""
    ident = Path(source).stem
    out = Path(out)
    lib = out / f"{ident}.so"
    r = subprocess.run(["cc", "-shared", "-fPIC", "-O1", "-Wall", "-o", str(lib),
                        str(HERE / source)], capture_output=True, text=True)
    if r.returncode:
        raise RuntimeError(f"cc {source} failed:\n{r.stderr}")
    fmu = out / f"{ident}.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", _controller_xml(ident))
        z.write(lib, f"binaries/linux64/{ident}.so")
    return fmu
