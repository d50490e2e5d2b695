"""The checks of a parameter value every parameter dataclass of the core shares (the
physical ones of uvms.physical, the components' of uvms.parameter_table): a refused value
raises ``ParameterError`` (a ``ValueError``) naming the field, the value and what is
allowed; a component re-raises it under the name of the variable that was set
(uvms.component)."""

from __future__ import annotations

import math
import re

import numpy as np


class ParameterError(ValueError):
    """A refused value: ``field`` (the name it was checked under: a dataclass field, or
    the name a check was given), ``value`` and ``reason`` (what follows "<field> =
    <value>", e.g. "is not allowed: it must be > 0", naming what is allowed). The message
    is "<field> = <value> <reason>"; ``named`` gives it under the variables a user set."""

    def __init__(self, field: str, value, reason: str, *, show: bool = True,
                 variables: tuple = ()):
        self.field, self.value, self.reason, self.show = field, value, reason, show
        #: the component variables it is reported under (``named``), () for a field
        self.variables = tuple(variables)
        if len(variables) > 1:                  # a tuple field set as scalar variables
            pairs = ", ".join(f"{n} = {_shown(v)}" for n, v in zip(variables, value))
            text = f"parameters {pairs} {re.sub(r'^is ', 'are ', reason)}"
        else:
            subject = f"parameter {variables[0]}" if variables else field
            text = f"{subject} = {_shown(value)} {reason}" if show else f"{subject} {reason}"
        super().__init__(text)

    def named(self, *variables: str) -> "ParameterError":
        """The same refusal naming the component variable(s) that hold the field."""
        return ParameterError(self.field, self.value, self.reason, show=self.show,
                              variables=variables)


def _shown(value) -> str:
    if isinstance(value, np.ndarray):
        return repr(value.tolist())
    return repr(value)


def check_scalar(name: str, value, *, positive: bool = False, nonnegative: bool = False,
                 within: tuple | None = None) -> float:
    """Return ``value`` as float; raise ``ValueError`` naming ``name`` if it is not allowed
    (``within``: (low, high), inclusive, checked after the sign)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(name, value, "is not a number; a finite real is required") \
            from None
    if not math.isfinite(v):
        raise ParameterError(name, value, "is not finite; a finite real is required")
    if positive and not v > 0.0:
        raise ParameterError(name, value, "is not allowed: it must be > 0")
    if nonnegative and not v >= 0.0:
        raise ParameterError(name, value, "is not allowed: it must be >= 0")
    if within is not None and not within[0] <= v <= within[1]:
        raise ParameterError(name, value, f"is not allowed: it must be from {within[0]:g} "
                             f"to {within[1]:g}")
    return v


def check_code(name: str, value, names: tuple) -> int:
    """An enumeration's integer code (0 .. len(names) - 1); ValueError naming the allowed
    codes and their names otherwise."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
            or not 0 <= value < len(names):
        raise ParameterError(name, value, "is not allowed; allowed: "
                             + ", ".join(f"{i} ({n})" for i, n in enumerate(names)))
    return int(value)


def check_array(name: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """Return ``value`` as a float64 array of ``shape``; raise ``ValueError`` otherwise."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} is not numeric; an array of shape {shape} "
                         "of finite reals is required") from None
    if a.shape != shape:
        raise ValueError(f"{name} has shape {a.shape}; shape {shape} is required")
    if not np.all(np.isfinite(a)):
        bad = np.flatnonzero(~np.isfinite(a.ravel()))
        raise ValueError(f"{name} has non-finite entries at flat index {bad.tolist()} "
                         f"(values {a.ravel()[bad].tolist()}); finite reals are required")
    return a


def fields_from_mapping(cls, values: dict, *, vectors: dict[str, int], integers: set[str]):
    """Build a parameter dataclass from a component's parameter mapping: ``vectors`` maps
    vector fields to their required length (stored as tuples), ``integers`` names whole-
    number fields; the rest are floats. Validation stays in the class's __post_init__."""
    from dataclasses import fields as dc_fields
    kw = {}
    for f in dc_fields(cls):
        if f.name not in values:
            continue
        v = values[f.name]
        if f.name in vectors:
            a = np.asarray(v, dtype=float).reshape(-1)
            if a.size != vectors[f.name]:
                raise ParameterError(f.name, a, f"has {a.size} elements; "
                                     f"{vectors[f.name]} are required", show=False)
            kw[f.name] = tuple(float(x) for x in a)
        elif f.name in integers:
            kw[f.name] = int(v) if float(v) == int(v) else v
        else:
            kw[f.name] = float(v)
    return cls(**kw)
