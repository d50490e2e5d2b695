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


def wire(scenario) -> tuple[Link, ...]:
    """The connections of a scenario: its overrides, then the rest by signal name.

    Raises ValueError for a connection between unknown signals, of different sizes or of
    different units (element by element), from an instance to itself without ``self =
    true``, an input wired twice, an ambiguous source, or a required input left
    unconnected.
    """
    sig = {i.name: signature(i.kind, scenario.preset) for i in scenario.instances}
    links: dict[tuple[str, str], Link] = {}
    for k, (src, out, dst, inp, loop) in enumerate(scenario.connections):
        where = f"scenario key connections[{k + 1}]"
        if out not in sig[src][1]:
            raise ValueError(f"{where}.from = '{src}.{out}': {src} has no output {out!r}; "
                             f"its outputs: {', '.join(sig[src][1])}")
        if inp not in sig[dst][0]:
            raise ValueError(f"{where}.to = '{dst}.{inp}': {dst} has no input {inp!r}; "
                             f"its inputs: {', '.join(sig[dst][0]) or 'none'}")
        if src == dst and not loop:
            raise ValueError(f"{where}: from = '{src}.{out}', to = '{dst}.{inp}' connects "
                             f"{src} to itself (an algebraic loop, bypassing the rest of the "
                             "system); set self = true in this [[connections]] entry if that "
                             "is intended")
        if sig[src][1][out] != sig[dst][0][inp]:
            raise ValueError(f"{where}: {src}.{out} has {sig[src][1][out]} values, "
                             f"{dst}.{inp} {sig[dst][0][inp]}")
        _check_units(where, src, out, dst, inp, sig[src][1][out])
        if (dst, inp) in links:
            raise ValueError(f"{where}.to = '{dst}.{inp}': that input is already connected")
        links[(dst, inp)] = Link(src, out, dst, inp)
    for inst in scenario.instances:
        for inp in sig[inst.name][0]:
            if (inst.name, inp) in links or inp in inst.inputs:
                continue
            sources = [(other.name, out) for other in scenario.instances
                       if other.name != inst.name
                       for out, dst_sig in CONNECTIONS if dst_sig == inp
                       and out in sig[other.name][1]]
            if len(sources) > 1 and any(out in INSERTED for _, out in sources):
                sources = [(a, out) for a, out in sources if out in INSERTED]
            if len(sources) > 1:
                raise ValueError(f"input {inst.name}.{inp} could come from "
                                 + " or ".join(f"{a}.{b}" for a, b in sources)
                                 + "; choose one with [[connections]]")
            if sources:
                links[(inst.name, inp)] = Link(sources[0][0], sources[0][1], inst.name, inp)
            elif inp not in OPTIONAL_INPUTS:
                raise ValueError(f"input {inst.name}.{inp} is not connected and has no "
                                 "source; connect it with [[connections]]")
    for inst in scenario.instances:
        for inp in inst.inputs:
            if (inst.name, inp) in links:
                raise ValueError(f"scenario key {inst.name}.{inp} gives a constant value to "
                                 f"an input that is connected to "
                                 f"{links[(inst.name, inp)].src}."
                                 f"{links[(inst.name, inp)].output}")
    return tuple(links.values())


def _check_units(where: str, src: str, out: str, dst: str, inp: str, n: int) -> None:
    """Source and destination signals carry the same unit element by element
    (uvms.signals.Signal.element_unit), else ValueError naming the first mismatch."""
    a, b = SIGNALS[out], SIGNALS[inp]
    for i in range(n):
        ua, ub = a.element_unit(i), b.element_unit(i)
        if ua != ub:
            raise ValueError(f"{where}: from = '{src}.{out}' to '{dst}.{inp}': {out}[{i + 1}] "
                             f"is in {ua}, {inp}[{i + 1}] in {ub}; only signals of the same "
                             f"units connect ({out}: {a.unit}, {inp}: {b.unit})")
