"""orchestrator.fmu_interface: the signals of an FMU read from its model description (the
checks of a user's connections: tests/system/test_own_units.py)."""

import pytest

from orchestrator.fmu_interface import Interface, group


@pytest.fixture(scope="module")
def fmus(fmu_dir):
    return {(p, k): Interface.read(fmu_dir / p / f"{k}.fmu")
            for p in ("mares", "jason_puma") for k in ("plant", "controller_l1")}


def test_signals_are_grouped_like_ours(fmus):
    plant = fmus["jason_puma", "plant"]
    assert [n for n, x in plant.signals.items() if x.causality == "input"] == \
        ["tau", "tau_ext", "current"]
    assert plant.signals["eta"].size == 9 and plant.signals["energy"].size == 1
    assert plant.signals["eta"].units == ("m",) * 3 + ("rad",) * 6
    assert plant.signals["tau"].units[:6] == ("N",) * 3 + ("N.m",) * 3
    assert plant.step == pytest.approx(1e-3)
    refs = plant.signals["eta"].refs
    assert len(set(refs)) == 9


class _Var:
    """What group() reads of an fmpy ScalarVariable."""

    def __init__(self, name, causality="output", type="Real", vr=0, unit=None):
        self.name, self.causality, self.type, self.valueReference = name, causality, type, vr
        self.unit, self.declaredType = unit, None


def test_grouping_rules():
    """x[1]..x[n] of one causality and type form x; a gap, a start other than 1 or mixed
    causalities leave every element its own signal; a plain name is a scalar."""
    g = group([_Var("x[2]", vr=2, unit="m"), _Var("x[1]", vr=1, unit="m"), _Var("k"),
               _Var("gap[1]"), _Var("gap[3]"), _Var("mix[1]"),
               _Var("mix[2]", causality="input"), _Var("one[1]", vr=7)])
    assert g["x"].refs == (1, 2) and g["x"].units == ("m", "m")
    assert g["k"].size == 1 and g["one"].refs == (7,)
    assert {"gap[1]", "gap[3]", "mix[1]", "mix[2]"} <= set(g)
    assert "gap" not in g and "mix" not in g
