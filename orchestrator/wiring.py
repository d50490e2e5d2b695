"""Links and signatures: which component output feeds which input.

Connections are wired by signal name from the one table ``CONNECTIONS`` (source output ->
destination input, over the signals of uvms.signals; a transport delay's output comes
before the direct source, ``INSERTED``); a scenario can replace the wiring of any input. Inputs left unconnected keep a constant value (the scenario's, or zero).

Used by ``scenario`` (to check a file's connections) and ``system`` (to build the units);
it imports neither, so neither imports the other for it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

from uvms.components import COMPONENTS
from uvms.signals import SIGNALS

from .user_units import of as user_ports

#: outputs of the transport delays (uvms.delay) -> the input they feed: where a delay
#: instance is present its output is the source of that input, before the direct one
#: (plant.eta -> sensor_delay.eta, sensor_delay.eta_delayed -> controller.eta; likewise
#: controller.tau -> actuator_delay.tau, actuator_delay.tau_delayed -> plant.tau)
INSERTED = {"eta_delayed": "eta", "eta_dot_delayed": "eta_dot", "tau_delayed": "tau"}

#: Default connections (source output -> destination input), wired by name.
CONNECTIONS = (
    ("eta", "eta"), ("eta_dot", "eta_dot"), ("eta_d", "eta_d"), ("eta_d_dot", "eta_d_dot"),
    ("eta_d_ddot", "eta_d_ddot"), ("tau", "tau"), ("d", "tau_ext"),
) + tuple(INSERTED.items())

#: inputs that may stay unconnected (held at the scenario's constant, default zero)
OPTIONAL_INPUTS = {"current", "tau_ext"}


@dataclass(frozen=True)
class Link:
    src: str
    output: str
    dst: str
    input: str


@functools.lru_cache(maxsize=None)
def signature(kind: str, preset: str) -> tuple[dict, dict]:
    """(inputs, outputs) of a component kind: name -> number of values, in block order."""
    c = COMPONENTS[kind](preset)
    return ({n: a.size for n, a in c.inputs.items()},
            {n: a.size for n, a in c.outputs.items()})


def signature_of(inst, preset: str) -> tuple[dict, dict]:
    """(inputs, outputs) of an instance, ours or a user's (its own variable names)."""
    if not inst.source:
        return signature(inst.kind, preset)
    p = user_ports(inst, preset)
    return ({n: q.size for n, q in p.inputs.items()},
            {n: q.size for n, q in p.outputs.items()})


def public(inst, name: str) -> str:
    """The name a signal of an instance goes by in wiring, results and metrics: a user
    unit's ``signals`` map (its variable -> our signal name), else its own name."""
    return dict(inst.alias).get(name, name)


def units_of(inst, name: str, preset: str) -> tuple:
    """The unit of each element of an instance's signal ("" where none is declared)."""
    if not inst.source:
        sig = SIGNALS[name]
        return tuple(sig.element_unit(i) for i in range(sig.length(_ndof(preset))))
    p = user_ports(inst, preset)
    port = p.inputs.get(name) or p.outputs[name]
    units = tuple(port.units)
    ours = public(inst, name)
    if ours != name and ours in SIGNALS:     # mapped to ours: our units where it has none
        sig = SIGNALS[ours]
        units = tuple(u or sig.element_unit(i) for i, u in enumerate(units))
    return units


def _ndof(preset: str) -> int:
    from uvms.presets import get_preset
    return get_preset(preset).ndof


def user_port_type(inst, name: str, preset: str) -> str:
    if not inst.source:
        return "Real"
    p = user_ports(inst, preset)
    return (p.inputs.get(name) or p.outputs[name]).type


def wire(scenario) -> tuple[Link, ...]:
    """The connections of a scenario: its overrides, then the rest by signal name.

    Raises ValueError for a connection between unknown signals, of different sizes or of
    different units (element by element), from an instance to itself without ``self =
    true``, an input wired twice, an ambiguous source, or a required input left
    unconnected.
    """
    preset = scenario.preset
    spec = {i.name: i for i in scenario.instances}
    sig = {i.name: signature_of(i, preset) for i in scenario.instances}
    # a user unit's signals by the names they go by (its ``signals`` map), for matching
    pub_in = {i.name: {public(i, n): n for n in sig[i.name][0]} for i in scenario.instances}
    pub_out = {i.name: {public(i, n): n for n in sig[i.name][1]} for i in scenario.instances}
    links: dict[tuple[str, str], Link] = {}
    for k, (src, out, dst, inp, loop) in enumerate(scenario.connections):
        where = f"scenario key connections[{k + 1}]"
        # an end may be named by the unit's own variable or by the signal it is mapped to
        if out not in sig[src][1]:
            out = pub_out[src].get(out, out)
        if inp not in sig[dst][0]:
            inp = pub_in[dst].get(inp, inp)
        if out not in sig[src][1]:
            what = " (it is an input)" if out in sig[src][0] else ""
            raise ValueError(f"{where}.from = '{src}.{out}': {src} has no output {out!r}"
                             f"{what}; its outputs: {', '.join(sig[src][1])}")
        if inp not in sig[dst][0]:
            what = " (it is an output)" if inp in sig[dst][1] else ""
            raise ValueError(f"{where}.to = '{dst}.{inp}': {dst} has no input {inp!r}{what}; "
                             f"its inputs: {', '.join(sig[dst][0]) or 'none'}")
        if src == dst and not loop:
            raise ValueError(f"{where}: from = '{src}.{out}', to = '{dst}.{inp}' connects "
                             f"{src} to itself (an algebraic loop, bypassing the rest of the "
                             "system); set self = true in this [[connections]] entry if that "
                             "is intended")
        if sig[src][1][out] != sig[dst][0][inp]:
            raise ValueError(f"{where}: {src}.{out} has {sig[src][1][out]} values, "
                             f"{dst}.{inp} {sig[dst][0][inp]}")
        _check_link(where, spec[src], out, spec[dst], inp, preset)
        if (dst, inp) in links:
            raise ValueError(f"{where}.to = '{dst}.{inp}': that input is already connected")
        links[(dst, inp)] = Link(src, out, dst, inp)
    for inst in scenario.instances:
        for inp in sig[inst.name][0]:
            if (inst.name, inp) in links or inp in inst.inputs:
                continue
            if user_port_type(inst, inp, preset) != "Real":
                continue        # a user FMU's Integer/Boolean input keeps its start value
            name = public(inst, inp)
            sources = [(other.name, pub_out[other.name][out]) for other in scenario.instances
                       if other.name != inst.name
                       for out, dst_sig in CONNECTIONS if dst_sig == name
                       and out in pub_out[other.name]]
            if len(sources) > 1 and any(public(spec[a], out) in INSERTED
                                        for a, out in sources):
                sources = [(a, out) for a, out in sources if public(spec[a], out) in INSERTED]
            if len(sources) > 1:
                raise ValueError(f"input {inst.name}.{inp} could come from "
                                 + " or ".join(f"{a}.{b}" for a, b in sources)
                                 + "; choose one with [[connections]]")
            if sources:
                a, out = sources[0]
                where = f"the automatic connection {a}.{out} -> {inst.name}.{inp}"
                if sig[a][1][out] != sig[inst.name][0][inp]:
                    raise ValueError(f"{where}: {a}.{out} has {sig[a][1][out]} values, "
                                     f"{inst.name}.{inp} {sig[inst.name][0][inp]}")
                _check_link(where, spec[a], out, inst, inp, preset)
                links[(inst.name, inp)] = Link(a, out, inst.name, inp)
            elif name not in OPTIONAL_INPUTS:
                raise ValueError(f"input {inst.name}.{inp} is not connected and has no "
                                 "source; connect it with [[connections]]"
                                 + (" or map it to one of our signals with "
                                    f"{_table(inst)}.signals" if inst.source else ""))
    for inst in scenario.instances:
        for inp in inst.inputs:
            if (inst.name, inp) in links:
                raise ValueError(f"scenario key {inst.name}.{inp} gives a constant value to "
                                 f"an input that is connected to "
                                 f"{links[(inst.name, inp)].src}."
                                 f"{links[(inst.name, inp)].output}")
    return tuple(links.values())


def _table(inst) -> str:
    return "controllers.<name>" if inst.name == "controller" else f"units.{inst.name}"


def _check_link(where: str, a, out: str, b, inp: str, preset: str) -> None:
    """Both ends Real (what the master moves) and of the same unit element by element where
    both declare one (ours always do: uvms.signals.Signal.element_unit), else ValueError
    naming the first mismatch."""
    for inst, name, what in ((a, out, "output"), (b, inp, "input")):
        t = user_port_type(inst, name, preset)
        if t != "Real":
            raise ValueError(f"{where}: {inst.name}.{name} is an {t} {what}; connections "
                             "carry Real signals only")
    ua, ub = units_of(a, out, preset), units_of(b, inp, preset)
    for i, (x, y) in enumerate(zip(ua, ub)):
        if x and y and x != y:
            at = f"[{i + 1}]" if len(ua) > 1 else ""
            why = (f"({out}: {SIGNALS[out].unit}, {inp}: {SIGNALS[inp].unit})"
                   if not (a.source or b.source) else "(where both declare a unit)")
            raise ValueError(f"{where}: from = '{a.name}.{out}' to '{b.name}.{inp}': "
                             f"{out}{at} is in {x}, {inp}{at} in {y}; only signals of the "
                             f"same units connect {why}")
