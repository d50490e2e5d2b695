"""A refused parameter is named as the user set it: the FMU variable (``mass_scale_true``,
``rho_nominal``), not the core field it is passed on to (``Scaling.mass``'s ``mass_scale``,
``Environment.rho``, ``L1Params.omega_bounds``). The core raises ``ParameterError`` carrying
the field; the component maps it to the variable(s) from its parameter table
(``Parameter.checked_as``), never by matching the message's text."""

import math
import re

import numpy as np
import pytest

from uvms.checks import ParameterError
from uvms.components import COMPONENTS

BAD_REALS = (-1.0, 0.0, math.nan, 1e300, -1e300)
BAD_INTEGERS = (-7, 10**6)
#: parameters no bad value is refused for: unused by the kind (SMC's law has its own
#: gains Lambda, kD; the common ControllerSettings Kp, Kd are FBL's and L1's)
UNUSED = {("controller_smc", "Kp"), ("controller_smc", "Kd")}


def refusals(kind: str, preset: str):
    """(parameter, value, message) of every refusal of a bad Real parameter value (the
    first element of a vector) at initialisation or at the first step."""
    out = []
    for p in COMPONENTS[kind](preset).PARAMETERS:
        for bad in BAD_REALS if p.kind == "real" else BAD_INTEGERS:
            c = COMPONENTS[kind](preset)
            v = c.parameters[p.name]
            if isinstance(v, np.ndarray):
                if v.size == 0:
                    continue
                v[0] = bad
            else:
                c.parameters[p.name] = bad
            try:
                c.initialize(0.0)
                c.check_step(1e-3)
                c.do_step(0.0, 1e-3)
            except ValueError as exc:
                out.append((p.name, bad, str(exc)))
    return out


def _names(name: str, message: str) -> bool:
    """The message names the variable as a parameter ("parameter Kp = ...", "parameters
    omega_lower = 0.4, omega_upper = 0.0 ...", "parameter eta0[1] = ...")."""
    return re.search(rf"\bparameters? (\S+ = \S+, )*{re.escape(name)}\b", message) is not None


@pytest.mark.parametrize("preset", ["mares", "jason_puma"])
@pytest.mark.parametrize("kind", sorted(COMPONENTS))
def test_every_refused_parameter_is_named_by_its_variable_name(kind, preset):
    """Every parameter of every kind (Real and Integer) with bad values: each one is
    refused at least once (but the UNUSED), and every refusal names the variable."""
    found = refusals(kind, preset)
    unnamed = [(n, v, m) for n, v, m in found if not _names(n, m)]
    assert not unnamed, unnamed
    sized = {p.name for p in COMPONENTS[kind](preset).PARAMETERS
             if np.size(COMPONENTS[kind](preset).parameters[p.name]) > 0}
    never = sized - {n for n, _, _ in found} - {n for k, n in UNUSED if k == kind}
    assert not never, f"{kind} ({preset}) refuses no bad value of {sorted(never)}"


def test_the_names_that_differed_from_the_core_fields():
    """The cases that named the core's field before (mass_scale, rho, omega_bounds)."""
    msgs = {(n, v): m for n, v, m in refusals("plant", "mares")}
    assert msgs[("mass_scale_true", -1.0)] == ("parameter mass_scale_true = -1.0 is not "
                                               "allowed: it must be > 0")
    assert msgs[("rho_true", 1e300)].startswith("parameter rho_true = 1e+300 is not allowed: "
                                                "it must be from 0 to 20000")
    msgs = {(n, v): m for n, v, m in refusals("controller_l1", "mares")}
    assert msgs[("mass_scale_nominal", 0.0)].startswith("parameter mass_scale_nominal = 0.0")
    assert msgs[("omega_upper", 0.0)] == ("parameters omega_lower = 0.4, omega_upper = 0.0 "
                                          "are not allowed: 0 < lower < 1 < upper")
    msgs = {(n, v): m for n, v, m in refusals("plant", "mares")}
    assert msgs[("drag_scale", math.nan)] == ("parameter drag_scale = nan is not finite; a "
                                              "finite real is required")


def test_the_refusal_carries_the_field_and_is_mapped_from_the_table():
    """ParameterError's field is the core's; the variables come from the table."""
    c = COMPONENTS["plant"]("mares")
    assert c.variables_of("rho") == ("rho_true",)
    assert c.variables_of("mass_scale") == ("mass_scale_true",)
    l1 = COMPONENTS["controller_l1"]("mares")
    assert l1.variables_of("omega_bounds") == ("omega_lower", "omega_upper")
    c.parameters["rho_true"] = 1e300         # past RHO_MAX: refused by Environment
    with pytest.raises(ParameterError) as info:
        c.initialize(0.0)
    assert (info.value.field, info.value.value, info.value.variables) == \
        ("rho", 1e300, ("rho_true",))
