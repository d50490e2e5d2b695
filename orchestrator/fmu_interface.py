"""The interface of any FMI 2.0 co-simulation FMU, read from its ``modelDescription.xml``
(orchestrator.user_units makes a user's unit of it; orchestrator.wiring checks its
connections).

Variables are grouped into signals the way the orchestrator names its own: ``x[1]`` ..
``x[n]`` (consecutive from 1, same causality and type) form the vector signal ``x``; any
other name is a scalar signal of that name. A signal carries its causality, its type, the
value references of its elements and the unit each element declares (its own ``unit`` or
its declared type's; "" when it declares none).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from .fmu_file import check_fmu

_ELEMENT = re.compile(r"(?P<base>.+)\[(?P<index>[1-9][0-9]*)\]")


@dataclass(frozen=True)
class Signal:
    """One signal of an FMU (a scalar variable or a vector of them)."""

    name: str
    causality: str
    type: str
    refs: tuple
    units: tuple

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

    @classmethod
    def read(cls, path: str | Path) -> "Interface":
        """From the file (``fmu_file.check_fmu``: FMUFileError for anything that is not a
        readable FMI 2.0 co-simulation FMU for this platform)."""
        f = check_fmu(path)
        md = f.model_description
        de = md.defaultExperiment
        step = float(de.stepSize) if de is not None and de.stepSize is not None else None
        return cls(f.path, f.model_identifier, group(md.modelVariables), step)


def _unit(v) -> str:
    if v.unit:
        return v.unit
    t = v.declaredType
    return getattr(t, "unit", None) or "" if t is not None else ""


def group(variables) -> dict:
    """Signals from fmpy's ScalarVariables: ``x[1]..x[n]`` into ``x`` (consecutive from 1,
    one causality and type), every other variable a scalar signal."""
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
            out[key] = Signal(key, v.causality, v.type, (v.valueReference,), (_unit(v),))
            continue
        idx = sorted(i for i, _ in items)
        kinds = {(v.causality, v.type) for _, v in items}
        if idx != list(range(1, len(items) + 1)) or len(kinds) != 1:
            for i, v in items:                   # not one vector: every element its own
                out[v.name] = Signal(v.name, v.causality, v.type, (v.valueReference,),
                                     (_unit(v),))
            continue
        items.sort(key=lambda iv: iv[0])
        causality, type_ = kinds.pop()
        out[key] = Signal(key, causality, type_, tuple(v.valueReference for _, v in items),
                          tuple(_unit(v) for _, v in items))
    return out
