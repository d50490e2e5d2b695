"""Units a user brings into a scenario: any FMI 2.0 co-simulation FMU (exported by any tool)
or a Python class, as the controller, as the plant or added between them.

A scenario names them in two kinds of tables (the schema is in orchestrator.scenario):

* ``[controllers.<name>]``: a controller of its own; ``controller.type = "<name>"``
  selects it (beside ``"fbl"``, ``"smc"``, ``"l1"``), so a grid or a campaign can put it
  beside ours under the same conditions. The instance is ``controller``.
* ``[units.<name>]``: ``units.plant`` replaces our plant; any other name adds a unit (a
  thruster model, a sensor, a filter ...).

A table holds ``fmu = "file.fmu"`` (a path relative to the scenario file) or ``python =
"file.py:Class"`` (relative to the scenario file) / ``"package.module:Class"``, and
optionally ``parameters`` (variable name -> value; Real, Integer or Boolean), ``inputs``
(constant values of unconnected inputs), ``signals`` (for wiring by name, the recorder, the
metrics and the figures: the unit's variable name -> the name of ours it is, ``{pose =
"eta", force = "tau"}``, or one of our signal names -> the list of the unit's scalar
variables that are its elements, in order, ``{eta = ["meas_1", ..., "meas_6"]}``), ``rate``
(the unit steps every ``rate`` base steps) and ``description``.

An FMU's interface is read from its ``modelDescription.xml`` (``fmu_interface``): ``x[1]``
.. ``x[n]`` (or ``x[0]`` .. ``x[n-1]``) form the vector signal ``x``. A Python class is constructed as ``Class(preset)``
and must have ``inputs`` and ``outputs`` (dicts name -> 1-D float64 arrays, written and
read in place), ``initialize(t0)`` and ``do_step(t, h)`` (raising ``ValueError`` to refuse),
and may have ``parameters`` (dict name -> default value: the names a scenario may set,
written into it before ``initialize``, or passed to ``set_parameters(dict)`` when the class
has one) and ``units`` (dict signal name -> its unit, one string or one per element). A
component of ``uvms.component`` is such a class.

Everything is checked when the scenario is read: the file, the class, every parameter and
input named (it exists, has that causality, a settable type and the right size), the
signals map (an existing variable to one of our signal names, of that signal's size).
"""

from __future__ import annotations

import functools
import hashlib
import math
import importlib
import importlib.util
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from uvms.presets import get_preset
from uvms.signals import SIGNALS

from .inputs import Keys, ScenarioError

KEY = Keys("scenario key", ScenarioError)
#: InstanceSpec.kind of a user's unit: the table key that gives its source
KINDS = ("fmu", "python")
TABLE_KEYS = {"fmu", "python", "parameters", "inputs", "signals", "rate", "description"}
#: FMI types a scenario value can be given to (parameters and inputs)
SETTABLE = ("Real", "Integer", "Boolean")


@dataclass(frozen=True)
class Port:
    """One signal of a user's unit: its own name, size and the unit of each element ("" where
    it declares none)."""

    name: str
    size: int
    units: tuple
    type: str = "Real"
    names: tuple = ()
    """An FMU's variable name of each element (``x[1]`` .., ``x[0]`` .., or the scalars a
    ``signals`` list groups); () for a class (``x[1]`` .. by position)."""

    def element(self, k: int) -> str:
        """The name of element k (0-based) as the unit itself calls it."""
        if self.names:
            return self.names[k]
        return self.name if self.size == 1 else f"{self.name}[{k + 1}]"


@dataclass(frozen=True)
class Ports:
    """A user unit's interface: inputs, outputs and parameters (name -> Port)."""

    inputs: dict
    outputs: dict
    parameters: dict
    label: str
    """How messages name it: the FMU's file name or the class."""
    unit_defs: dict = field(default_factory=dict)
    """An FMU's UnitDefinitions with a BaseUnit (fmu_interface.unit_definitions)."""
    flags: dict = field(default_factory=dict)
    """An FMU's capability flags (fmu_interface.FLAGS -> bool); {} for a class."""
    step: float | None = None
    """An FMU's DefaultExperiment step size, if it declares one (s)."""


def of(inst, preset: str) -> Ports:
    """The interface of a user's instance: as read with its scenario, else read now."""
    return inst.ports if inst.ports is not None else ports(inst.kind, inst.source, preset,
                                                           inst.sha256)


# ---- the interface -------------------------------------------------------------------------
@functools.lru_cache(maxsize=64)
def _fmu_ports(path: str, sha256: str) -> Ports:
    from .fmu_interface import Interface
    iface = Interface.read(path)                # FMUFileError (a ValueError) if unusable
    by = {"input": {}, "output": {}, "parameter": {}}
    for s in iface.signals.values():
        if s.causality in by:
            by[s.causality][s.name] = Port(s.name, s.size, s.units, s.type, s.names)
    return Ports(by["input"], by["output"], by["parameter"], Path(path).name,
                 iface.unit_defs or {}, iface.flags or {}, iface.step)


def load_class(source: str):
    """The class named by ``file.py:Class`` (an absolute file path) or ``module:Class``;
    ValueError naming what is missing."""
    mod_name, sep, cls_name = source.rpartition(":")
    if not sep or not mod_name or not cls_name:
        raise ValueError(f"python = {source!r}: 'file.py:Class' or 'package.module:Class' "
                         "is required")
    try:
        if mod_name.endswith(".py"):
            path = Path(mod_name)
            if not path.is_file():
                raise ValueError(f"python = {source!r}: {path} is not a file")
            # the module is loaded again when the file changed (a notebook, a session)
            st = path.stat()
            key = "uvms_user_" + hashlib.sha256(
                f"{path}:{st.st_mtime_ns}:{st.st_size}".encode()).hexdigest()[:12]
            module = sys.modules.get(key)
            if module is None:
                spec = importlib.util.spec_from_file_location(key, path)
                module = importlib.util.module_from_spec(spec)
                sys.modules[key] = module
                try:
                    spec.loader.exec_module(module)
                except BaseException:
                    del sys.modules[key]
                    raise
        else:
            module = importlib.import_module(mod_name)
    except ValueError:
        raise
    except Exception as exc:  # noqa: BLE001 - any error of the user's module is reported
        raise ValueError(f"python = {source!r}: importing {mod_name} failed: "
                         f"{type(exc).__name__}: {exc}") from None
    cls = getattr(module, cls_name, None)
    if cls is None:
        raise ValueError(f"python = {source!r}: {mod_name} has no {cls_name!r}")
    return cls


def make_python(source: str, preset: str):
    """An instance of the user's class, checked against the contract (module docstring)."""
    cls = load_class(source)
    try:
        obj = cls(preset)
    except Exception as exc:  # noqa: BLE001
        raise ValueError(f"python = {source!r}: {cls.__name__}({preset!r}) failed: "
                         f"{type(exc).__name__}: {exc}") from None
    for attr in ("initialize", "do_step"):
        if not callable(getattr(obj, attr, None)):
            raise ValueError(f"python = {source!r}: {cls.__name__} has no method {attr}(...)")
    for attr in ("inputs", "outputs"):
        d = getattr(obj, attr, None)
        if not isinstance(d, dict) or any(
                not isinstance(v, np.ndarray) or v.dtype != np.float64 or v.ndim != 1
                for v in d.values()):
            raise ValueError(f"python = {source!r}: {cls.__name__}.{attr} must be a dict of "
                             "signal name -> 1-D float64 array")
    if not obj.outputs:
        raise ValueError(f"python = {source!r}: {cls.__name__} has no outputs")
    return obj


def _units_of(obj, name: str, size: int) -> tuple:
    u = (getattr(obj, "units", None) or {}).get(name, "")
    if isinstance(u, str):
        return (u,) * size
    u = tuple(str(x) for x in u)
    return u if len(u) == size else ("",) * size


def _stamp(source: str) -> tuple:
    """What identifies the version of a class's file (``file.py:Class``): its mtime and
    size; () for a module import path (an installed package)."""
    mod = source.rpartition(":")[0]
    if mod.endswith(".py"):
        try:
            st = Path(mod).stat()
        except OSError:
            return ()
        return (st.st_mtime_ns, st.st_size)
    return ()


@functools.lru_cache(maxsize=64)
def _python_ports(source: str, preset: str, stamp: tuple) -> Ports:
    obj = make_python(source, preset)
    params = {}
    for k, v in (getattr(obj, "parameters", None) or {}).items():
        a = np.atleast_1d(np.asarray(v))
        params[k] = Port(k, a.size, ("",) * a.size,
                         "Integer" if np.issubdtype(a.dtype, np.integer) else "Real")
    return Ports({n: Port(n, a.size, _units_of(obj, n, a.size)) for n, a in obj.inputs.items()},
                 {n: Port(n, a.size, _units_of(obj, n, a.size)) for n, a in obj.outputs.items()},
                 params, type(obj).__name__)


def ports(kind: str, source: str, preset: str, sha256: str = "") -> Ports:
    """The interface of a user unit (kind ``fmu``: the file's, cached by its digest;
    ``python``: the class's, cached by its file's version)."""
    if kind == "fmu":
        if not sha256:
            from .fmu_file import check_fmu
            sha256 = check_fmu(source).sha256
        return _fmu_ports(source, sha256)
    return _python_ports(source, preset, _stamp(source))


# ---- a scenario's table --------------------------------------------------------------------
@dataclass(frozen=True)
class UserUnit:
    """A [controllers.<name>] or [units.<name>] table, checked."""

    kind: str
    source: str
    """The FMU's absolute path, or the class (``/abs/file.py:Class``, ``module:Class``)."""
    parameters: dict
    inputs: dict
    alias: tuple
    """((own variable name, our signal name), ...)."""
    rate: int
    sha256: str = ""
    description: str = ""
    ports: Ports | None = None
    """Its interface, as read."""

    def signals(self) -> dict:
        """The ``signals`` table as given: own name -> ours, and ours -> [its scalars]."""
        p = self.ports
        grouped = {}
        for own, ours in self.alias:
            port = None if p is None else (p.inputs.get(own) or p.outputs.get(own))
            if own == ours and port is not None and port.names and port.names[0] != own \
                    and not port.names[0].startswith(own + "["):
                grouped[ours] = list(port.names)
        return {**{a: b for a, b in self.alias if b not in grouped}, **grouped}

    def resolved(self) -> dict:
        """The table as run.json records it."""
        return {"kind": self.kind, self.kind: self.source,
                **({"sha256": self.sha256} if self.sha256 else {}),
                "rate": self.rate, "parameters": _plain(self.parameters),
                "inputs": _plain(self.inputs), "signals": self.signals(),
                **({"description": self.description} if self.description else {})}


def _plain(d: dict) -> dict:
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in d.items()}


def read(path: str, table, base_dir: Path, preset: str, max_rate: int) -> UserUnit:
    """One unit table at key ``path`` (``units.thruster``), files relative to
    ``base_dir``; ScenarioError naming the key for anything wrong."""
    table = KEY.table(path, table)
    KEY.unknown(path, table, TABLE_KEYS)
    given = [k for k in KINDS if k in table]
    if len(given) != 1:
        raise ScenarioError(f"{KEY.where(path)}: exactly one of fmu = \"file.fmu\" (any FMI "
                            "2.0 co-simulation FMU) or python = \"file.py:Class\" is required"
                            + ("; both are given" if len(given) > 1 else ""))
    kind = key = given[0]
    raw = KEY.string(f"{path}.{key}", table[key])
    sha = ""
    if kind == "fmu":
        file = _resolve(f"{path}.fmu", raw, base_dir)
        if not file.is_file():
            KEY.fail(f"{path}.fmu", raw, f"no such file ({file}); the path is relative to "
                     "the scenario file")
        source = str(file)
    else:
        mod, sep, cls = raw.rpartition(":")
        if mod.endswith(".py"):
            file = _resolve(f"{path}.python", raw, base_dir, mod)
            if not file.is_file():
                KEY.fail(f"{path}.python", raw, f"no such file ({file}); the path is "
                         "relative to the scenario file")
            source = f"{file}:{cls}"
        else:
            source = raw
    try:
        if kind == "fmu":
            from .fmu_file import check_fmu
            sha = check_fmu(source).sha256      # FMUFileError (a ValueError) if unusable
        p = ports(kind, source, preset, sha)
    except ValueError as exc:
        why = (f"{source} is not a usable FMU: {exc.reason}" if hasattr(exc, "reason")
               else str(exc))
        raise ScenarioError(f"{KEY.where(path + '.' + key)} = {raw!r}: {why}") from None
    rate = KEY.number(f"{path}.rate", table.get("rate", 1), integer=True)
    if not 1 <= rate <= max_rate:
        KEY.fail(f"{path}.rate", rate, f"an integer from 1 to {max_rate} is required")
    parameters = _values(f"{path}.parameters", table.get("parameters", {}), p.parameters,
                         "parameter", p)
    p, alias = _signals(f"{path}.signals", table.get("signals", {}), p, preset)
    inputs = _values(f"{path}.inputs", table.get("inputs", {}), p.inputs, "input", p)
    return UserUnit(kind, source, parameters, inputs, alias, rate, sha,
                    KEY.string(f"{path}.description", table.get("description", "")), p)


def _resolve(key: str, raw: str, base_dir: Path, part: str | None = None) -> Path:
    """The absolute path of a file a key names (relative to the scenario file); a symlink
    loop is the key's error, not the host's."""
    try:
        return (base_dir / (raw if part is None else part)).resolve()
    except (RuntimeError, OSError) as exc:       # RuntimeError: Python 3.11's symlink loop
        KEY.fail(key, raw, f"the path cannot be resolved ({exc}); the path of a file "
                 "(relative to the scenario file) is required, not a symlink loop")


def _values(path: str, table, allowed: dict, what: str, p: Ports) -> dict:
    table = KEY.table(path, table)
    out = {}
    for k, v in table.items():
        if k not in allowed:
            raise ScenarioError(f"{KEY.where(path + '.' + k)}: {p.label} has no {what} "
                                f"{k!r}; its {what}s: " + (", ".join(allowed) or "none"))
        port = allowed[k]
        if port.type not in SETTABLE:
            raise ScenarioError(f"{KEY.where(path + '.' + k)}: {k} is of FMI type "
                                f"{port.type}; a scenario sets Real, Integer and Boolean "
                                "variables only")
        vals = v if isinstance(v, list) else [v] * port.size
        if len(vals) != port.size:
            raise ScenarioError(f"{KEY.where(path + '.' + k)} has {len(vals)} values; "
                                f"{port.size} are required (or one number for all)")
        if port.type == "Integer":
            nums = [KEY.integer(f"{path}.{k}", x, -2**31, 2**31 - 1, " (an FMI Integer)")
                    for x in vals]
        elif port.type == "Boolean":
            for x in vals:
                if not isinstance(x, bool):
                    KEY.fail(f"{path}.{k}", x, "true or false is required (an FMI Boolean)")
            nums = list(vals)
        else:
            nums = [KEY.number(f"{path}.{k}", x) for x in vals]
        out[k] = nums[0] if port.size == 1 else np.asarray(
            nums, dtype=bool if port.type == "Boolean" else float)
    return out


def _signals(path: str, table, p: Ports, preset: str) -> tuple[Ports, tuple]:
    """The ``signals`` map: (the interface with each list entry's scalars grouped into one
    signal named like ours, the alias pairs (own name, our name))."""
    table = KEY.table(path, table)
    ndof = get_preset(preset).ndof
    groups = {k: v for k, v in table.items() if isinstance(v, list)}
    if not groups:
        return p, _alias(path, table, p, preset)
    ins, outs = dict(p.inputs), dict(p.outputs)
    taken: dict = {}
    for ours, members in groups.items():
        where = KEY.where(f"{path}.{ours}")
        if ours not in SIGNALS:
            KEY.fail(f"{path}.{ours}", members, "a list of scalar variables is the value of "
                     "one of our signal names (" + ", ".join(SIGNALS) + "); to map one "
                     "variable of the unit, give {variable = 'our name'}")
        n = SIGNALS[ours].length(ndof)
        if len(members) != n or not all(isinstance(m, str) for m in members):
            KEY.fail(f"{path}.{ours}", members, f"a list of the {n} variable names of "
                     f"{ours}'s elements, in order, is required for this preset")
        ports = []
        for m in members:
            if m in taken:
                raise ScenarioError(f"{where}: {m} is already an element of "
                                    f"{taken[m]}; a variable may be grouped once")
            port = ins.get(m) or outs.get(m)
            if port is None or port.size != 1:
                what = (f"{m} has {port.size} elements" if port is not None else
                        f"{p.label} has no scalar input or output {m!r}")
                raise ScenarioError(f"{where}: {what}; each entry names one scalar input "
                                    "or output of the unit")
            taken[m] = ours
            ports.append((m in ins, port))
        kinds = {(is_in, q.type) for is_in, q in ports}
        if len(kinds) != 1:
            raise ScenarioError(f"{where}: {', '.join(members)} mix inputs and outputs or "
                                "FMI types; the elements of one signal share both")
        is_in = ports[0][0]
        side = ins if is_in else outs
        if ours in ins or ours in outs:
            raise ScenarioError(f"{where}: the unit has a variable {ours!r} itself; map "
                                "that one, or rename the group's signal")
        for m in members:
            del side[m]
        side[ours] = Port(ours, n, tuple(q.units[0] for _, q in ports), ports[0][1].type,
                          tuple(q.element(0) for _, q in ports))
    grouped = replace(p, inputs=ins, outputs=outs)
    rest = {k: v for k, v in table.items() if k not in groups}
    alias = _alias(path, rest, grouped, preset) + tuple((g, g) for g in groups)
    return grouped, alias


def check_step(inst, step: float, preset: str) -> None:
    """A unit whose FMU says it cannot handle a variable communication step size
    (``canHandleVariableCommunicationStepSize = false``) and declares a step of its own
    (DefaultExperiment ``stepSize``) must be stepped at that step: ValueError otherwise."""
    if inst.kind != "fmu":
        return
    p = of(inst, preset)
    if p.flags.get("canHandleVariableCommunicationStepSize", True) or p.step is None:
        return
    h = inst.rate * step
    if not math.isclose(h, p.step, rel_tol=1e-9, abs_tol=0.0):
        table = "controllers.<name>" if inst.name == "controller" else f"units.{inst.name}"
        raise ValueError(f"{inst.name}: {p.label} declares canHandleVariableCommunication"
                         f"StepSize=\"false\" and a step of {p.step:g} s; this scenario steps "
                         f"it every {h:g} s (step {step:g} s x rate {inst.rate}): set step "
                         f"(and {table}.rate) so that they give {p.step:g} s")


def _alias(path: str, table, p: Ports, preset: str) -> tuple:
    table = KEY.table(path, table)
    ndof = get_preset(preset).ndof
    out = []
    for own, ours in table.items():
        ours = KEY.string(f"{path}.{own}", ours)
        port = p.inputs.get(own) or p.outputs.get(own)
        if port is None:
            raise ScenarioError(f"{KEY.where(path + '.' + own)}: {p.label} has no input or "
                                f"output {own!r}; its inputs: {', '.join(p.inputs) or 'none'}"
                                f"; its outputs: {', '.join(p.outputs)}")
        if ours not in SIGNALS:
            KEY.fail(f"{path}.{own}", ours, "one of our signal names is required: "
                     + ", ".join(SIGNALS))
        n = SIGNALS[ours].length(ndof)
        if port.size != n:
            raise ScenarioError(f"{KEY.where(path + '.' + own)} = {ours!r}: {own} has "
                                f"{port.size} elements, {ours} {n} for this preset")
        out.append((own, ours))
    mapped = [b for _, b in out]
    for name in set(mapped):
        if mapped.count(name) > 1 and sum(1 for a, b in out if b == name
                                          and a in p.outputs) > 1:
            KEY.fail(path, table, f"two outputs mapped to {name!r}")
    return tuple(out)


def absolute(data: dict, base_dir: str | Path) -> dict:
    """A scenario dict whose user units' paths (``fmu``, ``python = "file.py:Class"``) are
    made absolute from ``base_dir`` (the folder of the file they were written in): a grid
    or campaign reads a base scenario from another folder than its own."""
    import copy
    out = copy.deepcopy(data)
    base = Path(base_dir)
    for section in ("controllers", "units"):
        tables = out.get(section)
        if not isinstance(tables, dict):
            continue
        for table in tables.values():
            if not isinstance(table, dict):
                continue
            try:        # a path that cannot be resolved is left for read() to name
                if isinstance(table.get("fmu"), str):
                    table["fmu"] = str((base / table["fmu"]).resolve())
                src = table.get("python")
                if isinstance(src, str):
                    mod, sep, cls = src.rpartition(":")
                    if sep and mod.endswith(".py"):
                        table["python"] = f"{(base / mod).resolve()}:{cls}"
            except (RuntimeError, OSError):
                pass
    return out
