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
optionally ``parameters`` (variable name -> value), ``inputs`` (constant values of
unconnected inputs), ``signals`` (the unit's variable name -> the name of ours it is, for
wiring by name, the recorder, the metrics and the figures: ``{pose = "eta", force =
"tau"}``), ``rate`` (the unit steps every ``rate`` base steps), ``description`` and, for an
FMU, ``isolate`` (run it in its own process: orchestrator.isolation; default
``ISOLATE_DEFAULT``, false).

An FMU's interface is read from its ``modelDescription.xml`` (``fmu_interface``): ``x[1]``
.. ``x[n]`` form the vector signal ``x``. A Python class is constructed as ``Class(preset)``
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
import importlib
import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uvms.presets import get_preset
from uvms.signals import SIGNALS

from .inputs import Keys, ScenarioError

KEY = Keys("scenario key", ScenarioError)
#: InstanceSpec.kind of a user's unit: the table key that gives its source
KINDS = ("fmu", "python")
TABLE_KEYS = {"fmu", "python", "parameters", "inputs", "signals", "rate", "description",
              "isolate"}
#: ``isolate`` when a table does not say: in-process (no per-step cost; a crash or a hang
#: of the FMU is then the host's: docs/own-controller.md, "Isolation")
ISOLATE_DEFAULT = False
#: FMI types a scenario value can be given to (Real and Integer parameters and inputs)
SETTABLE = ("Real", "Integer")


@dataclass(frozen=True)
class Port:
    """One signal of a user's unit: its own name, size and the unit of each element ("" where
    it declares none)."""

    name: str
    size: int
    units: tuple
    type: str = "Real"


@dataclass(frozen=True)
class Ports:
    """A user unit's interface: inputs, outputs and parameters (name -> Port)."""

    inputs: dict
    outputs: dict
    parameters: dict
    label: str
    """How messages name it: the FMU's file name or the class."""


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
            by[s.causality][s.name] = Port(s.name, s.size, s.units, s.type)
    return Ports(by["input"], by["output"], by["parameter"], Path(path).name)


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
    isolate: bool = ISOLATE_DEFAULT
    """An FMU run in its own process (orchestrator.isolation)."""

    def resolved(self) -> dict:
        """The table as run.json records it."""
        return {"kind": self.kind, self.kind: self.source,
                **({"sha256": self.sha256} if self.sha256 else {}),
                "rate": self.rate, "parameters": _plain(self.parameters),
                "inputs": _plain(self.inputs), "signals": dict(self.alias),
                **({"isolate": True} if self.isolate else {}),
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
        file = (base_dir / raw).resolve()
        if not file.is_file():
            KEY.fail(f"{path}.fmu", raw, f"no such file ({file}); the path is relative to "
                     "the scenario file")
        source = str(file)
    else:
        mod, sep, cls = raw.rpartition(":")
        if mod.endswith(".py"):
            file = (base_dir / mod).resolve()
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
    inputs = _values(f"{path}.inputs", table.get("inputs", {}), p.inputs, "input", p)
    alias = _alias(f"{path}.signals", table.get("signals", {}), p, preset)
    isolate = table.get("isolate", ISOLATE_DEFAULT)
    if not isinstance(isolate, bool):
        KEY.fail(f"{path}.isolate", isolate, "true or false is required")
    if isolate and kind != "fmu":
        KEY.fail(f"{path}.isolate", isolate, "only an FMU can run in its own process (a "
                 "Python class runs in the host's interpreter); remove the key or give "
                 "fmu = \"file.fmu\"")
    return UserUnit(kind, source, parameters, inputs, alias, rate, sha,
                    KEY.string(f"{path}.description", table.get("description", "")), p,
                    isolate)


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
                                f"{port.type}; a scenario sets Real and Integer variables "
                                "only")
        vals = v if isinstance(v, list) else [v] * port.size
        if len(vals) != port.size:
            raise ScenarioError(f"{KEY.where(path + '.' + k)} has {len(vals)} values; "
                                f"{port.size} are required (or one number for all)")
        if port.type == "Integer":
            nums = [KEY.integer(f"{path}.{k}", x, -2**31, 2**31 - 1, " (an FMI Integer)")
                    for x in vals]
        else:
            nums = [KEY.number(f"{path}.{k}", x) for x in vals]
        out[k] = nums[0] if port.size == 1 else np.asarray(nums, dtype=float)
    return out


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
            if isinstance(table.get("fmu"), str):
                table["fmu"] = str((base / table["fmu"]).resolve())
            src = table.get("python")
            if isinstance(src, str):
                mod, sep, cls = src.rpartition(":")
                if sep and mod.endswith(".py"):
                    table["python"] = f"{(base / mod).resolve()}:{cls}"
    return out
