"""A scenario as an SSP 1.0 package (``.ssp``), for libcosim and other SSP importers.

What is written (one zip):

* ``resources/<kind>.fmu``: the scenario's FMUs, copied from ``<fmu_dir>/<preset>/``;
* ``resources/<instance>.ssv``: the instance's parameters (expanded to scalars,
  ``ssv:Integer`` / ``ssv:Boolean`` where the FMU declares one, else ``ssv:Real``) and its constant
  inputs (e.g. ``plant.current``), one parameter set per instance;
* ``SystemStructure.ssd``: one ``ssd:Component`` per instance (named like the instance:
  plant, controller, reference, disturbance; the plant first), bound to its ``.ssv`` by
  ``ssd:ParameterBinding source=``; a connector for every scalar of every connected signal
  and an ``ssd:Connection`` per scalar of every link of ``wiring.wire(scenario)``
  (``eta[1]`` .. ``eta[N]``: a component's connectors are its FMU's variable names); the
  system's own output connectors (SYSTEM_OUTPUTS: the plant's outputs and the
  controller's ``tau``, named like them as identifiers, ``eta_1`` .. ``eta_N``:
  ``ident``; OMSimulator refuses ``eta[1]`` there, "not a valid ident"); a rate r != 1 as the
  component's OSP ``StepSizeHint`` (r x step); the ``DefaultExperiment`` (start 0, stop =
  duration) with the OSP ``FixedStepAlgorithm`` annotation (base step = step: SSP 1.0 has
  no standard place for a step, only annotations);
* ``WithOutputs.ssd`` (VARIANT, an SSP variant): the same plus the connections of the
  system's connectors to the instances' outputs, which libcosim cannot read (it requires
  ``startElement`` and ``endElement`` on every connection); ``container_description``
  reads it. Its SSD and system are named ``<scenario>_with_outputs`` (VARIANT_SUFFIX):
  OMSimulator refuses two variants of one name.

Every name the package gives (the SSDs', the systems', the system's connectors) is an
identifier (letters, digits, ``_``; not starting with a digit): ``ident``.

libcosim facts this relies on (measured with libcosimpy 0.0.6; what a user sees of them:
docs/orchestration.md, "SSP export"):

* it matches the literal prefixes ``ssd:``, ``ssc:``, ``ssv:``, ``osp:`` (so the tags are
  written with those prefixes, not by a namespace-aware serialiser), requires
  ``version="1.0"``, a type child on every connector and declared connectors at both ends
  of every connection; a failure is a bare AssertionError in libcosimpy
  (``libcosimpy._internal.get_last_error_message()`` has the reason);
* without the ``FixedStepAlgorithm`` annotation (or a ``step_size=`` argument) it
  segfaults; ``.ssv`` paths are relative to the ``.ssd``; parameter names are relative to
  the component; parameter sets may give values to inputs as well as parameters; unknown
  names only log a warning, so every name is checked against the FMU's modelDescription
  here; it reads only the components' connectors (the system's are ignored) and every
  connection needs both ``startElement`` and ``endElement``;
* times are integer nanoseconds: it converts ``baseStepSize`` and ``StepSizeHint`` (s)
  by truncation, so the values written are the smallest doubles that truncate to the
  intended nanoseconds;
* multi-rate: a component's ``StepSizeHint`` becomes its decimation factor (hint / base
  step); a simulator's outputs are transferred when its step has finished, and between
  simulators of factors a and b only every lcm(a, b) base steps. The orchestrator
  transfers at every step of the destination, so a connection between rates that do not
  divide each other is refused.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np

from .atomic import atomic_write
from .fmu_file import check_fmu
from .fmu_interface import group
from .scenario import NS, Scenario
from .units import fmu_path, unit_outputs, user_fmu_path
from .wiring import element_names, public, signature_of, wire

URIS = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
        "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
        "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
        "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations"}
OSP_TYPE = "com.opensimulationplatform"
#: OpenModelica's vendor annotation (OMSimulator reads the root system's kind and master
#: from it and refuses a package without it: "[NewSystem] internal error", measured with
#: OMSimulator built from its public source; libcosim and the SSP 1.0 schemas ignore it)
OMS_TYPE = "org.openmodelica"
OMS_URI = "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd"
VARIANT = "WithOutputs.ssd"
"""The package's second system structure (an SSP variant): the default one plus the
connections of the system's output connectors."""
VARIANT_SUFFIX = "_with_outputs"
_NOT_IDENT = re.compile(r"[^A-Za-z0-9_]")


def ident(name: str) -> str:
    """``name`` as an identifier: ``x[k]`` -> ``x_k``, any other character but letters,
    digits and ``_`` -> ``_``, a leading digit prefixed with ``_``."""
    out = _NOT_IDENT.sub("_", re.sub(r"\[([0-9]+)\]", r"_\1", name)) or "_"
    return "_" + out if out[0].isdigit() else out


def _seconds(ns: int) -> str:
    """A time in seconds that libcosim's truncating conversion turns back into ``ns``."""
    x = ns / NS
    while int(x * NS) < ns:
        x = math.nextafter(x, math.inf)
    return repr(x)


def _scalars(variables: dict, signals: dict, fmu: Path, signal: str, n: int) -> list[str]:
    """The FMU's scalar names of a signal or parameter of n values (checked): the variable
    itself, or the elements the FMU's own names group into ``signal`` (``signals``,
    ``fmu_interface.group``: ``x[1]`` .. or ``x[0]`` ..)."""
    if n == 1 and signal in variables:
        return [signal]
    names = list(signals.get(signal, ()))
    if len(names) == n:
        return names
    names = [f"{signal}[{k}]" for k in range(1, n + 1)]      # what ours would be named
    missing = [s for s in names if s not in variables]
    if missing:
        raise ValueError(f"{fmu}: no variable {missing[0]!r}; the FMU does not match "
                         "this version of the scenario's components (rebuild the FMUs)")
    return names


def _sub(parent: ET.Element, tag: str, **attrs) -> ET.Element:
    return ET.SubElement(parent, tag, {k: str(v) for k, v in attrs.items()})


def _annotation(parent: ET.Element) -> ET.Element:
    return _sub(_sub(parent, "ssd:Annotations"), "ssc:Annotation", type=OSP_TYPE)


SYSTEM_OUTPUTS = {"plant": None, "controller": ("tau",)}
"""Outputs the system exposes as its own connectors, by instance (None: all of them): the
plant's state and the controller's command, so that an importer that builds one FMU from
the package (FMU Manipulation Toolbox's container) has outputs."""


def _ordered(scenario: Scenario) -> list:
    """The instances in the order the SSD lists them: the plant first. An importer that
    initialises along the links (the container) cuts the plant-controller loop before the
    first listed of the two; cut before the plant, the controller's first command comes
    from the plant's initial state (cut before the controller, it would see eta = 0)."""
    return sorted(scenario.instances, key=lambda i: i.name != "plant")


def _package_path(inst) -> str:
    """Where an instance's FMU goes in the package: ours by kind (one copy serves every
    instance of a kind), a user's by instance."""
    return f"resources/{inst.kind}.fmu" if inst.ours else f"resources/{inst.name}.fmu"


def _parameter_set(name: str, values: dict, variables: dict, scalars) -> ET.Element:
    """A standalone ``ssv:ParameterSet`` (an ``.ssv`` file's root) of ``values``, expanded
    to the FMU's scalars: ``ssv:Integer`` where the FMU declares an Integer, else
    ``ssv:Real``."""
    pset = ET.Element("ssv:ParameterSet", {"version": "1.0", "name": name,
                                           "xmlns:ssv": URIS["ssv"], "xmlns:ssc": URIS["ssc"]})
    params = _sub(pset, "ssv:Parameters")
    for key, value in values.items():
        flat = np.atleast_1d(np.asarray(value)).ravel()
        for s, v in zip(scalars(key, flat.size), flat):
            p = _sub(params, "ssv:Parameter", name=s)
            if variables[s] == "Integer":
                _sub(p, "ssv:Integer", value=int(v))
            elif variables[s] == "Boolean":
                _sub(p, "ssv:Boolean", value="true" if bool(v) else "false")
            else:
                _sub(p, "ssv:Real", value=repr(float(v)))
    ET.indent(pset)
    return pset


def system_structure(scenario: Scenario, fmus: dict[str, Path], *, boundary: bool = False
                     ) -> tuple[ET.Element, dict[str, ET.Element]]:
    """The ``ssd:SystemStructureDescription`` of a scenario and its parameter sets (path in
    the package -> ``ssv:ParameterSet``); ``fmus``: instance -> FMU. The system's
    connectors are always declared; ``boundary``: also connect them to the instances'
    outputs (connections without ``endElement``, which libcosim cannot read)."""
    links = wire(scenario)
    rates = {i.name: i.rate for i in scenario.instances}
    for l in links:
        a, b = sorted((rates[l.src], rates[l.dst]))
        if b % a:
            raise ValueError(f"{l.src}.{l.output} -> {l.dst}.{l.input} connects rates {a} and "
                             f"{b}: libcosim would transfer it only every {math.lcm(a, b)} "
                             "base steps, unlike the orchestrator; use rates that divide "
                             "each other")
    described = {name: check_fmu(p).model_description.modelVariables
                 for name, p in fmus.items()}
    variables = {name: {v.name: v.type for v in vs} for name, vs in described.items()}
    signals = {name: {s.name: s.names for s in group(vs).values()}
               for name, vs in described.items()}
    h_ns = round(scenario.step * NS)

    def scalars(inst: str, signal: str, n: int) -> list[str]:
        spec = scenario.instance(inst)
        if not spec.ours and (signal in signature_of(spec, scenario.preset)[0]
                            or signal in signature_of(spec, scenario.preset)[1]):
            names = list(element_names(spec, signal, scenario.preset))  # the FMU's own
            missing = [v for v in names if v not in variables[inst]]
            if missing:
                raise ValueError(f"{fmus[inst]}: no variable {missing[0]!r}")
            return names
        return _scalars(variables[inst], signals[inst], fmus[inst], signal, n)

    name = ident(scenario.name) + (VARIANT_SUFFIX if boundary else "")
    element = {i.name: ident(i.name) for i in scenario.instances}    # component names
    if len(set(element.values())) != len(element):
        raise ValueError(f"the instance names {sorted(element)} give the same SSP "
                         "component name; rename one of the units")
    root = ET.Element("ssd:SystemStructureDescription",
                      {"name": name, "version": "1.0",
                       **{f"xmlns:{p}": u for p, u in URIS.items()}, "xmlns:oms": OMS_URI})
    system = _sub(root, "ssd:System", name=name,
                  description=scenario.description or f"uvms-cosim scenario {scenario.name}")
    system_connectors = _sub(system, "ssd:Connectors")      # filled below (schema order)
    elements = _sub(system, "ssd:Elements")
    exposed, psets = [], {}          # (instance, scalar) of the system's outputs; .ssv files
    for inst in _ordered(scenario):
        ins, outs = signature_of(inst, scenario.preset)
        comp = _sub(elements, "ssd:Component", name=element[inst.name],
                    type="application/x-fmu-sharedlibrary", source=_package_path(inst))
        ports = [(l.output, outs[l.output], "output") for l in links if l.src == inst.name]
        ports += [(l.input, ins[l.input], "input") for l in links if l.dst == inst.name]
        if inst.name in SYSTEM_OUTPUTS:
            shown = SYSTEM_OUTPUTS[inst.name] or tuple(outs)
            if not inst.ours:   # a user's unit: its outputs mapped to ours, else linked ones
                shown = tuple(o for o in outs if public(inst, o) in shown) if \
                    SYSTEM_OUTPUTS[inst.name] else tuple(unit_outputs(inst, scenario.preset))
                shown = shown or tuple(dict.fromkeys(l.output for l in links
                                                     if l.src == inst.name))
            ports += [(o, outs[o], "output") for o in shown]
            exposed += [(inst.name, s) for o in shown for s in scalars(inst.name, o, outs[o])]
        connectors = _sub(comp, "ssd:Connectors")
        for signal, n, kind in dict.fromkeys(ports):    # each signal once, in link order
            for s in scalars(inst.name, signal, n):
                _sub(_sub(connectors, "ssd:Connector", name=s, kind=kind), "ssc:Real")
        values = {**inst.parameters, **inst.inputs}
        if values:
            path = f"resources/{inst.name}.ssv"
            psets[path] = _parameter_set(f"{inst.name}_scenario", values, variables[inst.name],
                                         lambda key, n, i=inst.name: scalars(i, key, n))
            _sub(_sub(comp, "ssd:ParameterBindings"), "ssd:ParameterBinding", source=path)
        if inst.rate != 1:
            _sub(_annotation(comp), "osp:StepSizeHint", value=_seconds(inst.rate * h_ns))
    names = [ident(s) for _, s in exposed]
    if len(set(names)) != len(names):
        raise ValueError(f"the system's outputs {names} repeat a name")
    for s in names:
        _sub(_sub(system_connectors, "ssd:Connector", name=s, kind="output"), "ssc:Real")
    connections = _sub(system, "ssd:Connections")
    for l in links:
        n_out = signature_of(scenario.instance(l.src), scenario.preset)[1][l.output]
        n_in = signature_of(scenario.instance(l.dst), scenario.preset)[0][l.input]
        a_names = scalars(l.src, l.output, n_out)
        b_names = scalars(l.dst, l.input, n_in)
        a_names = a_names if l.out_index is None else [a_names[l.out_index]]
        b_names = b_names if l.in_index is None else [b_names[l.in_index]]
        for a, b in zip(a_names, b_names):
            _sub(connections, "ssd:Connection", startElement=element[l.src],
                 startConnector=a, endElement=element[l.dst], endConnector=b)
    if boundary:
        for inst, s in exposed:
            _sub(connections, "ssd:Connection", startElement=element[inst], startConnector=s,
                 endConnector=ident(s))
    # the system is a weakly coupled one stepped by a fixed-step master at the base step
    oms = _sub(_sub(_sub(system, "ssd:Annotations"), "ssc:Annotation", type=OMS_TYPE),
               "oms:Annotations")
    _sub(_sub(oms, "oms:SimulationInformation"), "oms:FixedStepMaster", description="oms-ma",
         stepSize=_seconds(h_ns), relativeTolerance="0.0001")
    experiment = _sub(root, "ssd:DefaultExperiment", startTime="0.0",
                      stopTime=repr(float(scenario.duration)))
    _sub(_sub(_annotation(experiment), "osp:Algorithm"), "osp:FixedStepAlgorithm",
         baseStepSize=_seconds(h_ns))
    ET.indent(root)
    return root, psets


def export_ssp(scenario: Scenario, fmu_dir: str | Path, out_file: str | Path, *,
               force: bool = False, command: str = "orchestrator.ssp.export_ssp") -> Path:
    """Write the scenario as an SSP 1.0 package (atomically); returns its path.

    The one writing rule (orchestrator.folders): the folder of ``out_file`` is claimed
    (kind ``files``) first, and an existing ``out_file`` is replaced only with ``force``
    and only if the folder's marker lists it (FolderError, a ValueError, otherwise: a file
    of the user's never is; nothing is written then).

    Raises FileNotFoundError naming a missing FMU, FMUFileError (a ValueError) for a
    corrupt FMU or one of another kind or preset, ValueError if an FMU lacks a variable
    the scenario sets or connects or if connected rates do not divide each other."""
    from . import folders
    out = Path(out_file)
    if out.is_dir():
        raise folders.FolderError(f"{out} is a folder; give a file name")
    claim = folders.claim(out.parent, "files", files=[out.name], replace=force,
                          what="the folder of the package", command=command)
    try:
        return _export_ssp(scenario, fmu_dir, claim.path / out.name)
    except BaseException:
        claim.abandon()
        raise
    finally:
        claim.release()


def _export_ssp(scenario: Scenario, fmu_dir: str | Path, out: Path) -> Path:
    for i in scenario.instances:
        if i.source == "python":
            raise ValueError(f"instance {i.name} is a Python class ({i.location}): an SSP "
                             "package holds FMUs only; build it as an FMU (pythonfmu) and "
                             "give fmu = \"...\" to export the scenario")
    fmus = {i.name: (fmu_path(fmu_dir, scenario.preset, i.kind) if i.ours
                     else user_fmu_path(i, fmu_dir))
            for i in scenario.instances}
    for name, p in fmus.items():
        inst = scenario.instance(name)
        if not p.is_file():
            raise FileNotFoundError(f"FMU {p} (instance {name}) not found; build the FMUs "
                                    f"with `uvms-cosim build --out {fmu_dir}`")
        if inst.ours:
            check_fmu(p, inst.kind, scenario.preset)                    # FMUFileError
        else:
            check_fmu(p)                                                # FMUFileError
    root, psets = system_structure(scenario, fmus)
    variant, _ = system_structure(scenario, fmus, boundary=True)
    files = {"SystemStructure.ssd": root, VARIANT: variant, **psets}

    def write(tmp):
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
            for name, tree in files.items():
                z.writestr(name, ET.tostring(tree, encoding="UTF-8", xml_declaration=True))
            for where, p in {_package_path(i): fmus[i.name]
                             for i in scenario.instances}.items():
                z.write(p, where, compress_type=zipfile.ZIP_STORED)
    atomic_write(out, write)
    return out


def container_description(ssp_file: str | Path, *, name: str = "container.fmu") -> dict:
    """FMU Manipulation Toolbox's description of a container FMU (``fmucontainer -container
    FILE.json``) made from an exported package: its FMUs (by file name: extract the
    package's ``resources/*.fmu`` into ``-fmu-directory``) in the SSD's order, the links,
    the system's outputs, every parameter value as a start value, the base step, Jacobi
    (not ``sequential``) and nothing wired or exposed by name.

    fmucontainer (2.0) reads an ``.ssp`` itself, but drops every parameter binding (inline
    or ``.ssv``), ignores the DefaultExperiment and its annotations (the step comes from
    its command line, ``FILE.ssp:STEP``, or the FMUs' own DefaultExperiment) and reads only
    ``SystemStructure.ssd``, whose system outputs are not connected (libcosim could not
    read the package otherwise): this reads the ``WithOutputs.ssd`` variant instead."""
    ns = URIS
    with zipfile.ZipFile(ssp_file) as z:
        ssd = ET.fromstring(z.read(VARIANT))
        system = ssd.find("ssd:System", ns)
        components = list(system.iterfind("ssd:Elements/ssd:Component", ns))
        fmu = {c.get("name"): Path(c.get("source")).name for c in components}
        if len(set(fmu.values())) != len(fmu):
            raise ValueError(f"{ssp_file}: components share an FMU file ({fmu}); "
                             "a container description by file name cannot tell them apart")
        start = []
        for c in components:
            for b in c.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", ns):
                pset = ET.fromstring(z.read(b.get("source")))
                for p in pset.iterfind("ssv:Parameters/ssv:Parameter", ns):
                    (v,) = list(p)
                    start.append([fmu[c.get("name")], p.get("name"), v.get("value")])
    links, outputs = [], []
    for c in system.iterfind("ssd:Connections/ssd:Connection", ns):
        a, b = c.get("startElement"), c.get("endElement")
        if b is None:
            outputs.append([fmu[a], c.get("startConnector"), c.get("endConnector")])
        else:
            links.append([fmu[a], c.get("startConnector"), fmu[b], c.get("endConnector")])
    fixed = ssd.find("ssd:DefaultExperiment/ssd:Annotations/ssc:Annotation/osp:Algorithm/"
                     "osp:FixedStepAlgorithm", ns)
    return {"name": name, "step_size": round(float(fixed.get("baseStepSize")) * NS) / NS,
            "mt": False, "sequential": False, "auto_link": False, "auto_input": False,
            "auto_output": False, "auto_parameter": False, "auto_local": False,
            "fmu": list(fmu.values()), "link": links, "output": outputs, "start": start}
