"""A refused parameter is named as the user set it: the FMU variable (``mass_scale_true``,
``rho_nominal``), not the core field it is passed on to (``Scaling.mass``'s ``mass_scale``,
``Environment.rho``, ``L1Params.omega_bounds``)."""

import math
import re

import numpy as np
import pytest

from uvms.components import COMPONENTS

BAD_REALS = (-1.0, 0.0, math.nan, 1e300, -1e300)


def refusals(kind: str, preset: str):
    """(parameter, value, message) of every refusal of a bad Real parameter value (the
    first element of a vector) at initialisation or at the first step."""
    out = []
    for p in COMPONENTS[kind](preset).PARAMETERS:
        if p.kind != "real":
            continue
        for bad in BAD_REALS:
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
                c.do_step(0.0, 1e-3)
            except ValueError as exc:
                out.append((p.name, bad, str(exc)))
    return out


@pytest.mark.parametrize("preset", ["mares", "jason_puma"])
@pytest.mark.parametrize("kind", sorted(COMPONENTS))
def test_every_refused_parameter_is_named_by_its_variable_name(kind, preset):
    found = refusals(kind, preset)
    unnamed = [(n, v, m) for n, v, m in found if not re.search(rf"\b{re.escape(n)}\b", m)]
    assert not unnamed, unnamed


def test_the_names_that_differed_from_the_core_fields():
    """The cases that named the core's field before (mass_scale, rho, omega_bounds)."""
    msgs = {(n, v): m for n, v, m in refusals("plant", "mares")}
    assert msgs[("mass_scale_true", -1.0)] == ("parameter mass_scale_true = -1.0 is not "
                                               "allowed: it must be > 0")
    assert msgs[("rho_true", 1e300)].startswith("parameter rho_true = 1e+300 is not allowed: "
                                                "it must be from 0 to 20000")
    msgs = {(n, v): m for n, v, m in refusals("controller_l1", "mares")}
    assert msgs[("mass_scale_nominal", 0.0)].startswith("parameter mass_scale_nominal = 0.0")
    assert msgs[("omega_upper", 0.0)].startswith(
        "parameter (omega_lower, omega_upper) = (0.4, 0.0) is not allowed")
