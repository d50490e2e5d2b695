"""The interface of any FMI 2.0 co-simulation FMU, read from its ``modelDescription.xml``
(orchestrator.user_units makes a user's unit of it; orchestrator.wiring checks its
connections).

Variables are grouped into signals the way the orchestrator names its own: ``x[1]`` ..
``x[n]`` (consecutive from 1, same causality and type) form the vector signal ``x``, and so
do ``x[0]`` .. ``x[n-1]`` (the 0-based naming of C and Simulink exports); any other name is
a scalar signal of that name. A signal carries its causality, its type, the names and value
references of its elements and the unit each element declares (its own ``unit`` or its
declared type's; "" when it declares none).

The interface also holds the FMU's ``UnitDefinitions`` (unit name -> its ``BaseUnit``:
SI exponents, factor, offset; FMI 2.0 §2.2.2) and the capability flags a host must honour
(``canGetAndSetFMUstate``, ``canSerializeFMUstate``,
``canHandleVariableCommunicationStepSize``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from .fmu_file import check_fmu

_ELEMENT = re.compile(r"(?P<base>.+)\[(?P<index>0|[1-9][0-9]*)\]")

#: the exponents of a BaseUnit, in the order of the FMI 2.0 schema
BASE_EXPONENTS = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


@dataclass(frozen=True)
class Signal:
    """One signal of an FMU (a scalar variable or a vector of them)."""

    name: str
    causality: str
    type: str
    refs: tuple
    units: tuple
    names: tuple = ()
    """The FMU's variable name of each element (``x[1]`` .. or ``x[0]`` ..)."""

    @property
    def size(self) -> int:
        return len(self.refs)


@dataclass(frozen=True)
class Interface:
    """An FMU's signals (name -> Signal, in the order of the model description)."""

    path: str
    model_identifier: str
    signals: dict
    step: float | None
    """The FMU's DefaultExperiment step size, if it declares one (s)."""
    unit_defs: dict = None
    """Unit name -> its BaseUnit as (kg, m, s, A, K, mol, cd, rad, factor, offset), for
    the units whose definition has a BaseUnit."""
    flags: dict = None
    """The capability flags: ``canGetAndSetFMUstate``, ``canSerializeFMUstate``,
    ``canHandleVariableCommunicationStepSize`` -> bool (false when not declared)."""

    @classmethod
    def read(cls, path: str | Path) -> "Interface":
        """From the file (``fmu_file.check_fmu``: FMUFileError for anything that is not a
        readable FMI 2.0 co-simulation FMU for this platform)."""
        f = check_fmu(path)
        md = f.model_description
        de = md.defaultExperiment
        step = float(de.stepSize) if de is not None and de.stepSize is not None else None
        return cls(f.path, f.model_identifier, group(md.modelVariables), step,
                   unit_definitions(md), capabilities(md))


#: capability flags of the CoSimulation element a host has to honour
FLAGS = ("canGetAndSetFMUstate", "canSerializeFMUstate",
         "canHandleVariableCommunicationStepSize")


def capabilities(md) -> dict:
    """The FLAGS of an fmpy ModelDescription (false where not declared, FMI's default)."""
    cs = md.coSimulation
    return {k: bool(getattr(cs, k, False)) if cs is not None else False for k in FLAGS}


def unit_definitions(md) -> dict:
    """Unit name -> (kg, m, s, A, K, mol, cd, rad, factor, offset) of each declared unit
    that has a BaseUnit (FMI 2.0: BaseUnit_value = factor * Unit_value + offset)."""
    out = {}
    for u in md.unitDefinitions or ():
        b = u.baseUnit
        if u.name and b is not None:
            out[u.name] = tuple(int(getattr(b, e) or 0) for e in BASE_EXPONENTS) + (
                float(b.factor if b.factor is not None else 1.0),
                float(b.offset if b.offset is not None else 0.0))
    return out


def _unit(v) -> str:
    if v.unit:
        return v.unit
    t = v.declaredType
    return getattr(t, "unit", None) or "" if t is not None else ""


def group(variables) -> dict:
    """Signals from fmpy's ScalarVariables: ``x[1]..x[n]`` or ``x[0]..x[n-1]`` into ``x``
    (consecutive, one causality and type), every other variable a scalar signal."""
    parts: dict = {}
    order: list = []
    for v in variables:
        m = _ELEMENT.fullmatch(v.name)
        key = m["base"] if m else v.name
        if key not in parts:
            parts[key] = []
            order.append(key)
        parts[key].append((int(m["index"]) if m else 0, v))
    out = {}
    for key in order:
        items = parts[key]
        if len(items) == 1 and items[0][0] == 0:
            v = items[0][1]
            out[key] = Signal(key, v.causality, v.type, (v.valueReference,), (_unit(v),),
                              (v.name,))
            continue
        idx = sorted(i for i, _ in items)
        kinds = {(v.causality, v.type) for _, v in items}
        first = idx[0] if idx else 1
        if first not in (0, 1) or idx != list(range(first, first + len(items))) \
                or len(kinds) != 1 or key in out:
            for _i, v in items:                  # not one vector: every element its own
                out[v.name] = Signal(v.name, v.causality, v.type, (v.valueReference,),
                                     (_unit(v),), (v.name,))
            continue
        items.sort(key=lambda iv: iv[0])
        causality, type_ = kinds.pop()
        out[key] = Signal(key, causality, type_, tuple(v.valueReference for _, v in items),
                          tuple(_unit(v) for _, v in items), tuple(v.name for _, v in items))
    return out
