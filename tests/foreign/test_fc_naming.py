"""Issue 25 §3: the naming and units other tools write, with foreign FMUs in plain C
(build_fc.py): scalar channels wired element by element or grouped by a ``signals`` list,
vectors named from 0, units compared by their BaseUnit, ``units_checked = false``."""

import copy

import numpy as np
import pytest

from orchestrator import runner
from orchestrator.scenario import ScenarioError, from_dict
from orchestrator.wiring import OUR_UNITS, same_unit

#: the scalar controller's channels -> the signal of ours each is an element of
CHANNELS = {"meas": ("plant", "eta"), "vel": ("plant", "eta_dot"),
            "ref": ("reference", "eta_d")}
KP, KD, LIMIT = 20.0, 10.0, 10.0             # fc_controller.c's defaults

#: the disturbance the C controller's tests were written under (the scenario default
#: before issue 27: filtered noise, mean 1 on every channel), so the law has an error to act
#: on and its command is not ~0 (the default now: no disturbance, the plant on its reference)
DISTURBED = {"disturbance": {"mode": "filtered"}}


def _base(fmu, **table) -> dict:
    return {"preset": "mares", **DISTURBED, "duration": 0.3, "outputs": {"interval": 0.001},
            "controller": {"type": "fc"}, "controllers": {"fc": {"fmu": str(fmu), **table}}}


def _lists(names=("meas", "vel", "ref", "u")) -> dict:
    ours = {"meas": "eta", "vel": "eta_dot", "ref": "eta_d", "u": "tau"}
    return {ours[b]: [f"{b}_{k}" for k in range(1, 7)] for b in names}


def _element_connections(**extra) -> list:
    out = []
    for k in range(1, 7):
        for theirs, (src, ours) in CHANNELS.items():
            out.append({"from": f"{src}.{ours}[{k}]", "to": f"controller.{theirs}_{k}",
                        **extra})
        out.append({"from": f"controller.u_{k}", "to": f"plant.tau[{k}]", **extra})
    return out


def _run(d, fmu_dir):
    res = runner.run(from_dict(d), backend="fmu", fmu_dir=fmu_dir, keep_data=True,
                     progress=False, log=lambda m: None)
    assert res.status == "completed", res.message
    return res


def test_scalar_channels_wired_three_ways_give_the_controllers_law(fc, fmu_dir):
    """The same C controller wired element by element (``plant.eta[1] ->
    controller.meas_1``, 24 connections), by ``signals = {eta = ["meas_1", ...]}`` lists,
    and as vectors named from 0 (``meas[0..5]`` mapped by ``signals = {meas = "eta"}``):
    the three runs are identical, and the command is the C law of the recorded values
    (Gauss-Seidel: the command recorded at t_{m+1} was computed from the plant at t_m).

    Tolerance 0 between the runs: the same FMU binary on the same inputs. 1e-12 on the
    law: the C code and numpy evaluate kp*(r - y) - kd*v in the same order in float64
    (both are exact here; the margin allows an FMA contraction)."""
    elements = _run({**_base(fc["scalar"]), "connections": _element_connections()}, fmu_dir)
    grouped = _run(_base(fc["scalar"], signals=_lists()), fmu_dir)
    zero = _run(_base(fc["zero_based"], signals={"meas": "eta", "vel": "eta_dot",
                                                  "ref": "eta_d", "u": "tau"}), fmu_dir)
    for name in ("eta", "eta_dot", "tau"):
        np.testing.assert_array_equal(zero.signal(name), grouped.signal(name))
    for name in ("eta", "eta_dot"):
        np.testing.assert_array_equal(elements.signal(name), grouped.signal(name))
    # wired element by element, the outputs keep their own names
    np.testing.assert_array_equal(
        np.hstack([elements.signal(f"u_{k}") for k in range(1, 7)]), grouped.signal("tau"))
    eta, eta_dot, eta_d = (grouped.signal(n) for n in ("eta", "eta_dot", "eta_d"))
    tau = grouped.signal("tau")
    law = np.clip(KP * (eta_d - eta) - KD * eta_dot, -LIMIT, LIMIT)
    np.testing.assert_allclose(tau[1:], law[:-1], rtol=0, atol=1e-12)
    assert np.abs(tau).max() > 0.1 and np.abs(eta[-1] - eta[0]).max() > 1e-4
    # the metrics read the command the same way whatever the wiring (round-off: the
    # element-wise command is gathered from six columns, summed in another order)
    for key in ("peak", "effort"):
        np.testing.assert_allclose(elements.metrics["command"][key],
                                   grouped.metrics["command"][key], rtol=1e-12)


def test_units_are_compared_by_their_base_unit():
    """FMI 2.0 §2.2.2: BaseUnit_value = factor * Unit_value + offset; same exponents,
    factor and offset are the same unit whatever the spelling."""
    fc_defs = {"m.s-1": (0, 1, -1, 0, 0, 0, 0, 0, 1.0, 0.0),
               "N*m": (1, 2, -2, 0, 0, 0, 0, 0, 1.0, 0.0),
               "mm.s-1": (0, 1, -1, 0, 0, 0, 0, 0, 0.001, 0.0),
               "degC": (0, 0, 0, 0, 1, 0, 0, 0, 1.0, 273.15), "K": (0, 0, 0, 0, 1, 0, 0, 0,
                                                                    1.0, 0.0)}
    assert same_unit("m.s-1", fc_defs, "m/s", OUR_UNITS)
    assert same_unit("N*m", fc_defs, "N.m", OUR_UNITS)
    assert not same_unit("mm.s-1", fc_defs, "m/s", OUR_UNITS)          # factor
    assert not same_unit("degC", fc_defs, "K", fc_defs)                 # offset
    assert not same_unit("m.s-1", fc_defs, "rad/s", OUR_UNITS)          # exponents
    assert not same_unit("m.s-1", {}, "m/s", OUR_UNITS)                 # no definition
    assert same_unit("m/s", {}, "m/s", OUR_UNITS)                       # spelling


def test_units_without_a_base_unit_are_compared_by_spelling(fc, fmu_dir):
    """The C controller declaring m.s-1 and N*m without a BaseUnit is refused by spelling;
    ``units_checked = false`` on the connections the user vouches for runs it, and the run
    is the one with the BaseUnit definitions (the same arithmetic)."""
    d = _base(fc["plain_units"], signals=_lists())
    with pytest.raises(ScenarioError, match=r"the automatic connection plant\.eta_dot -> "
                       r"controller\.eta_dot.*vel_1 in m\.s-1.*compared by their "
                       r"BaseUnit where both ends define one, else by spelling; "
                       r"units_checked = false"):
        from_dict(d)
    d["connections"] = [{"from": "plant.eta_dot", "to": "controller.eta_dot",
                         "units_checked": False},
                        {"from": "controller.tau", "to": "plant.tau",
                         "units_checked": False}]
    sc = from_dict(d)
    assert sc.resolved["connections"][0]["units_checked"] is False
    plain = _run(d, fmu_dir)
    defined = _run(_base(fc["scalar"], signals=_lists()), fmu_dir)
    np.testing.assert_array_equal(plain.signal("eta"), defined.signal("eta"))


def test_a_base_unit_with_another_factor_is_refused(fc):
    d = _base(fc["mm_per_s"], signals=_lists())
    with pytest.raises(ScenarioError, match=r"eta_dot\[1\] is in m/s \(BaseUnit m=1, "
                       r"s=-1\), vel_1 in mm\.s-1 \(BaseUnit m=1, s=-1, factor=0\.001\)"):
        from_dict(d)
    # element connections name the element of each end
    d = _base(fc["mm_per_s"])
    d["connections"] = _element_connections()
    with pytest.raises(ScenarioError, match=r"connections\[2\]: from = 'plant\.eta_dot\[1\]' "
                       r"to 'controller\.vel_1': eta_dot\[1\] is in m/s .*vel_1 in mm\.s-1"):
        from_dict(d)
    for c in d["connections"]:
        if c["to"].startswith("controller.vel"):
            c["units_checked"] = False
    from_dict(d)                                    # the user's word for it


def test_a_grouped_signal_is_recorded_under_our_name_and_its_table_round_trips(fc):
    """The resolved table (run.json, a campaign's base) keeps the list form, and reads
    back to the same scenario."""
    sc = from_dict(_base(fc["scalar"], signals=_lists()))
    table = sc.resolved["controller"]
    assert table["signals"]["eta"] == [f"meas_{k}" for k in range(1, 7)]
    again = from_dict(_base(fc["scalar"], signals=copy.deepcopy(table["signals"])))
    assert again.instance("controller").alias == sc.instance("controller").alias
    ports = again.instance("controller").ports
    assert ports.inputs["eta"].names == tuple(f"meas_{k}" for k in range(1, 7))
    assert "meas_1" not in ports.inputs and ports.outputs["tau"].units[3] == "N*m"


@pytest.mark.parametrize("last", [5, 6])
def test_an_element_of_a_vector_named_from_0_is_read_by_its_own_index(fc, last):
    """``controller.meas[5]`` of a vector ``meas[0]`` .. ``meas[5]`` is its sixth element;
    ``meas[6]`` is none of them: refused naming the ones there are (before: read from 1,
    as our own names are, so it silently wired meas[5])."""
    from orchestrator.wiring import wire
    d = _base(fc["zero_based"], signals={"vel": "eta_dot", "ref": "eta_d", "u": "tau"})
    d["connections"] = [{"from": f"plant.eta[{k + 1}]", "to": f"controller.meas[{k}]"}
                        for k in range(5)]
    d["connections"].append({"from": "plant.eta[6]", "to": f"controller.meas[{last}]"})
    if last == 5:
        links = [l for l in wire(from_dict(d)) if l.dst == "controller" and l.input == "meas"]
        assert sorted((l.out_index, l.in_index) for l in links) == [(k, k) for k in range(6)]
    else:
        with pytest.raises((ScenarioError, ValueError),
                           match=r"controller\.meas\[6\]: meas has 6 elements, "
                                 r"meas\[0\] \.\. meas\[5\]"):
            wire(from_dict(d))
