"""orchestrator.fmu_interface: the signals of an FMU read from its model description, and
the checks of a connection between two FMUs (names, causality, type, size, units)."""

import pytest

from orchestrator.fmu_interface import Interface, Signal, check_link


@pytest.fixture(scope="module")
def fmus(fmu_dir):
    return {(p, k): Interface.read(fmu_dir / p / f"{k}.fmu")
            for p in ("mares", "jason_puma") for k in ("plant", "controller_l1")}


def test_signals_are_grouped_like_ours(fmus):
    plant = fmus["jason_puma", "plant"]
    assert list(plant.of("input")) == ["tau", "tau_ext", "current"]
    assert plant.signals["eta"].size == 9 and plant.signals["energy"].size == 1
    assert plant.signals["eta"].units == ("m",) * 3 + ("rad",) * 6
    assert plant.signals["tau"].units[:6] == ("N",) * 3 + ("N.m",) * 3
    assert plant.step == pytest.approx(1e-3)
    refs = plant.signals["eta"].refs
    assert len(set(refs)) == 9


def test_a_matching_link_passes(fmus):
    a, b = check_link("x", "plant", fmus["mares", "plant"], "eta", "controller",
                      fmus["mares", "controller_l1"], "eta")
    assert a.size == b.size == 6


@pytest.mark.parametrize("src,out,dst,inp,match", [
    (("mares", "plant"), "foo", ("mares", "controller_l1"), "eta",
     r"plant \(plant.fmu\) has no output 'foo'; its outputs: eta, zeta, eta_dot, energy"),
    (("mares", "plant"), "tau", ("mares", "controller_l1"), "eta",
     r"plant.tau is an input variable, not an output"),
    (("mares", "plant"), "eta", ("mares", "controller_l1"), "tau",
     r"controller.tau is an output variable, not an input"),
    (("mares", "plant"), "eta", ("jason_puma", "controller_l1"), "eta",
     r"plant.eta has 6 element\(s\) and controller.eta 9: the sizes must match"),
    (("mares", "plant"), "eta", ("mares", "controller_l1"), "eta_dot",
     r"plant.eta\[1\] is in 'm' and controller.eta_dot\[1\] in 'm/s'"),
])
def test_bad_links_are_refused_naming_both_ends(fmus, src, out, dst, inp, match):
    with pytest.raises(ValueError, match=match):
        check_link("connections[1]", "plant", fmus[src], out, "controller", fmus[dst], inp)


def test_types_must_match_and_undeclared_units_pass():
    def iface(**signals):
        return Interface("x.fmu", "x", signals, None)
    a = iface(y=Signal("y", "output", "Integer", (0,), ("",)))
    b = iface(u=Signal("u", "input", "Real", (0,), ("m",)))
    with pytest.raises(ValueError, match="a.y is Integer and b.u is Real"):
        check_link("w", "a", a, "y", "b", b, "u")
    a = iface(y=Signal("y", "output", "Real", (0,), ("",)))
    assert check_link("w", "a", a, "y", "b", b, "u")[0].name == "y"
