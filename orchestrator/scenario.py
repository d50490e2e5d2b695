"""Scenario files (TOML) -> a validated, resolved ``Scenario``.

Everything is checked before anything runs. A problem raises ``ScenarioError`` (a
``ValueError``) whose message names the key path (``controller.Kp``), the value and what is
allowed; the CLI prints it and exits with code 2.

Schema (docs/scenarios.md has it all, generated from this docstring and the parameter
table by ``python -m orchestrator.scenario_docs``; every component parameter, its unit,
default and allowed values: ``uvms-cosim parameters [KIND] [--preset P]``):

Top level
    ``name`` (str, default: the file name; a plain file name, the default run folder
    ``results/<name>``: not empty, ``.`` or ``..``, no ``/``, ``\\``, NUL or control
    characters, at most MAX_NAME characters), ``description`` (str), ``preset``
    (``"mares"`` | ``"jason_puma"``, required), ``duration`` (s, > 0, at most MAX_STEPS
    base steps, required), ``step`` (base communication step, s, MIN_STEP to MAX_STEP, a
    whole number of nanoseconds; default 1e-3), ``algorithm`` (``"gauss-seidel"`` default
    | ``"jacobi"``), ``seed`` (int, 0 to 2^31 - 1: the disturbance seed unless
    ``disturbance.seed`` is given; default 0), ``settling_time`` (s, >= 0: metrics "after
    settling" start here; default 10, the reference blend time).
``[controller]``
    ``type`` (``"fbl"`` | ``"smc"`` | ``"l1"``, required) and the controller's parameters
    (gains ``Kp``, ``Kd``, ..., ``Ts``, ``tau_max``, and for L1 ``law`` = ``"pwc"`` |
    ``"projection"``), except ``rho_nominal`` and ``mass_scale_nominal``, which come from
    [nominal]. ``Ts`` defaults to the controller's communication step (step x rate).
``[nominal]``
    The controller's model: ``rho`` (kg/m3, default 1025), ``mass_scale`` (default 1):
    its ``rho_nominal`` and ``mass_scale_nominal``.
``[uncertainty]``
    True vs nominal (CONTROL.md §5): ``delta_rho`` (rho_true = (1 + delta_rho) rho_hat),
    ``delta_M`` (M_true = (1 + delta_M) M_hat, rigid and added mass); both > -1, default 0.
    The plant holds the true values: ``rho_true = (1 + delta_rho) rho``, ``mass_scale_true
    = (1 + delta_M) mass_scale`` (of [nominal]).
``[plant]``
    Plant parameters except the true ones derived from [nominal]/[uncertainty] (``eta0``,
    ``zeta0``, ``g``, ``drag_scale``, ``h_max``) and ``current`` (NED current, m/s, 3 values,
    held constant: the plant's unconnected input).
``[reference]``, ``[disturbance]``
    Their component parameters. Enumerations are given by name (or code): ``vehicle_path =
    "helix"``, ``mode = "filtered"``, ``law = "projection"``; another spelling is an error
    naming the allowed ones.
Every component section may also hold ``rate`` (int >= 1): the instance steps every
``rate`` base steps (multi-rate), default 1. Each instance's communication step (``step``
x ``rate``) is checked by its component (``check_step``): a controller's ``Ts`` a whole
multiple of it, at most 1000 plant RK4 substeps (``h_max``) and 1000 disturbance noise
samples (``sample_rate``, ``hold_time``) per step.
``[outputs]``
    ``interval`` (s, a whole multiple of ``step``; default 0.01; at most MAX_OUTPUT_ROWS
    rows per run): the sampling of results.csv/.mat (metrics always use every base step);
    ``figures`` (bool, default true).
``[[connections]]``
    ``from = "controller.tau"``, ``to = "plant.tau"``: replaces the automatic wiring of that
    destination input (by signal name, orchestrator.wiring.CONNECTIONS). Both ends must have the
    same size and the same unit element by element (uvms.signals: metres never feed an m/s
    input); an instance feeding itself (an algebraic loop) needs ``self = true`` in that
    entry. A constant given to an input in its instance's section (``[plant] tau_ext =
    0``) also replaces its automatic wiring; a constant on an input named in
    [[connections]] is refused.
``order``
    Gauss-Seidel stepping order (list of instance names); default controller, plant,
    reference, disturbance (the controller reads the plant and reference at t, the plant
    then uses the command computed at t).

Vectors of N values (N = the preset's DOF count) may be given as one number (broadcast).
Integer parameters are 32-bit (FMI 2.0 Integer). Files must be UTF-8 text.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uvms.components import COMPONENTS
from uvms.conventions import DEFAULT_STEP
from uvms.params import RHO_MAX, SCALE_RANGE
from uvms.presets import PRESETS

# the shared checks, re-exported: grid and campaign readers use them as scenario.<name>
from .inputs import (MAX_NAME, ScenarioError, check_name, check_number,  # noqa: F401
                     read_text, show_key)
from .wiring import wire

INSTANCE_NAMES = ("controller", "plant", "reference", "disturbance")
LAWS = {"fbl": "controller_fbl", "smc": "controller_smc", "l1": "controller_l1"}
ALGORITHMS = ("gauss-seidel", "jacobi")
#: any preset: the parameter names, sizes and vocabularies do not depend on it
PRESET_FOR_TABLES = "mares"
#: parameters set from [nominal] and [uncertainty], not directly: the plant holds the true
#: values, the controller the nominal ones (spec/CONTROL.md §5)
DERIVED = {"plant": ("rho_true", "mass_scale_true"),
           "controller": ("rho_nominal", "mass_scale_nominal")}
#: their names before they said which (true or nominal): refused with the same message
OLD_DERIVED = ("rho", "mass_scale", "rho_scale")
#: [nominal] key -> the controller parameter whose default it takes
NOMINAL = {"rho": "rho_nominal", "mass_scale": "mass_scale_nominal"}


TOP_KEYS = {"name", "description", "preset", "duration", "step", "algorithm", "seed",
            "settling_time", "order", "controller", "nominal", "uncertainty", "plant",
            "reference", "disturbance", "outputs", "connections"}
NS = 1_000_000_000
#: bounds of time, each with its reason:
MIN_STEP = 1e-6
"""Smallest base step, s: 1000x below the default, far below any time constant of these
models (the plant's own RK4 substep is 2 ms); smaller only costs time."""
MAX_STEP = 1.0
"""Largest base step, s: longer cannot resolve the closed loops (bandwidths of 1-100
rad/s) and the plant would need more than its 1000 substeps."""
MAX_STEPS = 10**8
"""Most base steps per run: at ~100-300 us per step (BENCHMARKS.md) that is 3-8 hours of
wall time; more is a typo (duration = 1e300), and step indices stay exact integers."""
MAX_OUTPUT_ROWS = 10**6
"""Most rows of results.csv/.mat per run (duration / outputs.interval): they stream to
disk, but results.mat is made in memory from them at the end, ~110 columns x 8 bytes for
the widest system, so about 1 GB at most."""
INT32 = (-2**31, 2**31 - 1)
"""Range of an integer parameter: an FMI 2.0 Integer is a 32-bit signed int."""


@dataclass(frozen=True)
class InstanceSpec:
    """One component instance of the system."""

    name: str
    kind: str
    """A key of uvms.components.COMPONENTS (the FMU kind)."""
    parameters: dict
    """Parameter values to set (name -> float, int or float array), the rest default."""
    inputs: dict
    """Constant values of unconnected inputs (name -> float array)."""
    rate: int = 1
    """Steps every ``rate`` base steps."""


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    preset: str
    duration: float
    step: float
    algorithm: str
    seed: int
    settling_time: float
    instances: tuple
    connections: tuple
    """Overrides: ((src, output, dst, input, self), ...), ``self`` True when the entry
    allows an instance to feed itself; the rest is wired by signal name."""
    order: tuple
    output_interval: float
    figures: bool
    source: str = ""
    resolved: dict = field(default_factory=dict)
    """The scenario as resolved (every default filled in), for run.json."""

    @property
    def controller_law(self) -> str:
        return self.instance("controller").kind.removeprefix("controller_")

    def instance(self, name: str) -> InstanceSpec:
        for i in self.instances:
            if i.name == name:
                return i
        raise KeyError(name)

    def steps(self) -> int:
        return round(self.duration * NS) // round(self.step * NS)

    def with_overrides(self, *, duration: float | None = None,
                       algorithm: str | None = None) -> "Scenario":
        """A copy with the duration / algorithm replaced (validated like the file's)."""
        import dataclasses
        d = dict(self.resolved)
        if duration is not None:
            d["duration"] = _duration("--duration", duration, self.step)
            _check_rates("--duration", d["duration"], self.step, self.instances)
            _check_rows("--duration", d["duration"], self.output_interval)
        if algorithm is not None:
            d["algorithm"] = _choice("--algorithm", algorithm, ALGORITHMS)
        return dataclasses.replace(self, duration=d["duration"], algorithm=d["algorithm"],
                                   resolved=d)


# ---- checking helpers -------------------------------------------------------------------
def _check_rates(key: str, duration: float, step: float, instances) -> None:
    """Every instance must end on the last base step: duration / step a multiple of each
    rate."""
    n = round(duration * NS) // round(step * NS)
    for inst in instances:
        if n % inst.rate:
            raise ScenarioError(f"{_where(key)} = {duration!r} s is {n} base steps, not a "
                                f"whole number of {inst.name}'s steps ({inst.name}.rate = "
                                f"{inst.rate}); make it a multiple of {inst.rate * step!r} s")



def _duration(path: str, v, step: float) -> float:
    """A duration: > 0, a whole multiple of step, at most MAX_STEPS base steps."""
    x = _number(path, v)
    if x > 0 and x / step > MAX_STEPS:
        raise ScenarioError(f"{_where(path)} = {v!r}: at most {MAX_STEPS} base steps of "
                            f"step = {step!r} s are allowed per run (duration <= "
                            f"{MAX_STEPS * step:g} s)")
    return _positive_time(path, v, step)


def _check_rows(key: str, duration: float, interval: float) -> None:
    """At most MAX_OUTPUT_ROWS rows on the output grid."""
    if duration / interval > MAX_OUTPUT_ROWS:
        raise ScenarioError(f"{_where(key)} = {duration!r} s with outputs.interval = "
                            f"{interval!r} s gives {duration / interval:.3g} result rows; at "
                            f"most {MAX_OUTPUT_ROWS} are allowed (outputs.interval >= "
                            f"{duration / MAX_OUTPUT_ROWS:g} s)")


def _where(path: str) -> str:
    return f"scenario key {path}"


def _integer(path: str, v, low: int, high: int, why: str = "") -> int:
    """An integer from low to high (inclusive)."""
    x = _number(path, v, integer=True)
    if not low <= x <= high:
        raise ScenarioError(f"{_where(path)} = {v!r}: an integer from {low} to {high} is "
                            f"required{why}")
    return x


def _number(path: str, v, *, integer: bool = False) -> float | int:
    return check_number(_where(path), v, integer=integer)


def _choice(path: str, v, allowed) -> str:
    if v not in allowed:
        raise ScenarioError(f"{_where(path)} = {v!r}: allowed values are "
                            + ", ".join(repr(a) for a in allowed))
    return v


def _positive_time(path: str, v, step: float | None = None) -> float:
    x = _number(path, v)
    if not x > 0:
        raise ScenarioError(f"{_where(path)} = {v!r}: must be > 0 (seconds)")
    if step is not None:
        n = x / step
        if abs(n - round(n)) > 1e-9 * max(1.0, n) or round(n) < 1:
            raise ScenarioError(f"{_where(path)} = {v!r}: must be a whole multiple of step "
                                f"= {step!r} s")
    return x


def _string(path: str, v) -> str:
    if not isinstance(v, str):
        raise ScenarioError(f"{_where(path)} = {v!r}: a string is required")
    return v


def _table(path: str, v) -> dict:
    if not isinstance(v, dict):
        raise ScenarioError(f"{_where(path)} = {v!r}: a table ([{path}]) is required")
    return v


def _unknown(path: str, table: dict, allowed) -> None:
    for k in table:
        if k not in allowed:
            where = f"{path}.{show_key(k)}" if path else show_key(k)
            raise ScenarioError(f"unknown {_where(where)}; allowed keys"
                                f"{' in [' + path + ']' if path else ''}: "
                                + ", ".join(sorted(allowed)))


def _value(path: str, v, size: int, integer: bool, enum: dict | None):
    """A parameter or input value: a number, an enum name or a list of the right size."""
    if enum and isinstance(v, str):
        if v not in enum:
            raise ScenarioError(f"{_where(path)} = {v!r}: allowed values are "
                                + ", ".join(f"{k!r} ({n})" for k, n in enum.items()))
        return enum[v]
    if isinstance(v, list):
        if size == 1:
            raise ScenarioError(f"{_where(path)} = {v!r}: one number is required, "
                                "not a list")
        if len(v) != size:
            raise ScenarioError(f"{_where(path)} has {len(v)} values; {size} are required "
                                "(or one number for all)")
        return np.array([_number(f"{path}[{i + 1}]", x) for i, x in enumerate(v)])
    if integer:
        return _integer(path, v, *INT32, " (a 32-bit FMI Integer)")
    x = _number(path, v)
    if size == 1:
        return x
    return np.full(size, float(x))


def _component_values(section: str, table: dict, kind: str, preset: str,
                      reserved: dict) -> tuple[dict, dict]:
    """Parameters and constant inputs of one instance section, type- and size-checked."""
    comp = COMPONENTS[kind](preset)
    params = {p.name: p for p in comp.PARAMETERS}
    inputs = {n: a.size for n, a in comp.inputs.items()}
    allowed = set(params) | set(inputs) | set(reserved)
    for k in DERIVED.get(section, ()) + (OLD_DERIVED if section in DERIVED else ()):
        allowed.discard(k)
        if k in table:
            raise ScenarioError(
                f"{_where(section + '.' + k)} cannot be set directly: the {section}'s "
                "water density and mass come from [nominal] (rho, mass_scale) and, for "
                "the plant, [uncertainty] (delta_rho, delta_M)")
    _unknown(section, table, allowed)
    out_p, out_i = {}, {}
    for k, v in table.items():
        if k in reserved:
            continue
        path = f"{section}.{k}"
        if k in params:
            p = params[k]
            out_p[k] = _value(path, v, p.length(comp.ndof), p.kind == "integer",
                              {c: i for i, c in enumerate(p.choices)})
        else:
            val = _value(path, v, inputs[k], False, None)
            out_i[k] = np.atleast_1d(np.asarray(val, dtype=float))
    return out_p, out_i


def _check_by_component(section: str, kind: str, preset: str, spec: InstanceSpec,
                        step: float, rate: int) -> dict:
    """Let the core component validate the values (ranges, consistency) now; returns every
    parameter value (defaults included)."""
    comp = COMPONENTS[kind](preset)
    comp.set_parameters(spec.parameters)
    try:
        comp.initialize(0.0)
        try:
            comp.check_step(step * rate)
        except ValueError as exc:
            raise ValueError(f"{exc} (the {section}'s communication step is step x rate = "
                             f"{step!r} s x {rate})") from None
    except ValueError as exc:
        raise ScenarioError(f"in [{section}]: {exc}") from None
    return dict(comp.parameters)


# ---- loading ------------------------------------------------------------------------------
def load(path: str | Path) -> Scenario:
    """Read and validate a scenario file (TOML; ``.json`` with the same structure)."""
    path = Path(path)
    text = read_text(path, "scenario file")
    if path.suffix == ".json":          # a scenario written by a program (grid cells)
        import json
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise ScenarioError(f"{path}: not valid JSON: {exc}") from None
        if not isinstance(data, dict):
            raise ScenarioError(f"{path}: a JSON object is required")
        return from_dict(data, name=path.stem, source=str(path))
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return from_dict(data, name=path.stem, source=str(path))


def from_dict(data: dict, *, name: str = "scenario", source: str = "") -> Scenario:
    """Validate a scenario given as a (TOML-like) dict."""
    _unknown("", data, TOP_KEYS)
    if "preset" not in data:
        raise ScenarioError("missing scenario key preset; allowed: " + ", ".join(PRESETS))
    preset = _choice("preset", data["preset"], tuple(PRESETS))
    if "duration" not in data:
        raise ScenarioError("missing scenario key duration (simulated seconds, > 0)")
    step = _positive_time("step", data.get("step", DEFAULT_STEP))
    if step > MAX_STEP:
        raise ScenarioError(f"{_where('step')} = {step!r}: at most {MAX_STEP:g} s is allowed")
    if abs(step * NS - round(step * NS)) > 1e-6:
        raise ScenarioError(f"{_where('step')} = {step!r}: must be a whole number of "
                            "nanoseconds")
    if step < MIN_STEP:
        raise ScenarioError(f"{_where('step')} = {step!r}: at least {MIN_STEP:g} s is "
                            "required")
    duration = _duration("duration", data["duration"], step)
    algorithm = _choice("algorithm", data.get("algorithm", "gauss-seidel"), ALGORITHMS)
    seed = _number("seed", data.get("seed", 0), integer=True)
    if seed < 0:
        raise ScenarioError(f"{_where('seed')} = {seed!r}: must be >= 0")
    seed = _integer("seed", seed, 0, INT32[1], " (the disturbance seed, a 32-bit FMI "
                                               "Integer)")
    settling = _number("settling_time", data.get("settling_time", 10.0))
    if settling < 0:
        raise ScenarioError(f"{_where('settling_time')} = {settling!r}: must be >= 0 (s)")
    name = check_name(_where("name"), data.get("name", name))
    description = _string("description", data.get("description", ""))

    ctrl = dict(_table("controller", data.get("controller", {})))
    if "type" not in ctrl:
        raise ScenarioError("missing scenario key controller.type; allowed: "
                            + ", ".join(repr(k) for k in LAWS))
    ctype = _choice("controller.type", ctrl.get("type"), tuple(LAWS))
    nominal = _table("nominal", data.get("nominal", {}))
    _unknown("nominal", nominal, set(NOMINAL))
    defaults = nominal_defaults()
    rho_hat = _number("nominal.rho", nominal.get("rho", defaults["rho"]))
    m_hat = _number("nominal.mass_scale", nominal.get("mass_scale", defaults["mass_scale"]))
    unc = _table("uncertainty", data.get("uncertainty", {}))
    _unknown("uncertainty", unc, {"delta_rho", "delta_M"})
    d_rho = _number("uncertainty.delta_rho", unc.get("delta_rho", 0.0))
    d_M = _number("uncertainty.delta_M", unc.get("delta_M", 0.0))
    for key, v in (("uncertainty.delta_rho", d_rho), ("uncertainty.delta_M", d_M)):
        if not v > -1.0:
            raise ScenarioError(f"{_where(key)} = {v!r}: must be > -1 (true = (1 + delta) "
                                "nominal must stay positive)")
    if rho_hat < 0:
        raise ScenarioError(f"{_where('nominal.rho')} = {rho_hat!r}: must be >= 0 (kg/m3)")
    if not m_hat > 0:
        raise ScenarioError(f"{_where('nominal.mass_scale')} = {m_hat!r}: must be > 0")
    lo, hi = SCALE_RANGE                        # the core's ranges (uvms.params), with names
    if rho_hat > RHO_MAX:
        raise ScenarioError(f"{_where('nominal.rho')} = {rho_hat!r}: at most {RHO_MAX:g} "
                            "kg/m3 is allowed")
    for key, raw, v, what in (
            ("nominal.mass_scale", m_hat, m_hat, "mass_scale"),
            ("uncertainty.delta_rho", d_rho, 1.0 + d_rho, "1 + delta_rho"),
            ("uncertainty.delta_M", d_M, m_hat * (1.0 + d_M),
             "the plant's inertia scale (1 + delta_M) x nominal.mass_scale")):
        if not lo <= v <= hi:
            raise ScenarioError(f"{_where(key)} = {raw!r} gives {what} = {v:.6g}; from "
                                f"{lo:g} to {hi:g} is allowed")
    rho_true = rho_hat * (1.0 + d_rho)
    if rho_true > RHO_MAX:
        raise ScenarioError(f"{_where('uncertainty.delta_rho')} = {d_rho!r} gives the true "
                            f"water density (1 + delta_rho) x nominal.rho = {rho_true:.6g} "
                            f"kg/m3; at most {RHO_MAX:g} is allowed")

    sections = {
        "controller": (LAWS[ctype], ctrl, {"type": None, "rate": None}),
        "plant": ("plant", _table("plant", data.get("plant", {})), {"rate": None}),
        "reference": ("reference", _table("reference", data.get("reference", {})),
                      {"rate": None}),
        "disturbance": ("disturbance", _table("disturbance", data.get("disturbance", {})),
                        {"rate": None}),
    }
    instances, resolved_sections = [], {}
    for sec, (kind, table, reserved) in sections.items():
        rate = _number(f"{sec}.rate", table.get("rate", 1), integer=True)
        if rate < 1:
            raise ScenarioError(f"{_where(sec + '.rate')} = {rate!r}: must be an integer >= 1")
        if rate > MAX_STEPS:
            raise ScenarioError(f"{_where(sec + '.rate')} = {rate!r}: at most {MAX_STEPS}"
                                " (the most base steps of a run)")
        params, inputs = _component_values(sec, table, kind, preset, reserved)
        if sec == "controller":
            params.setdefault("Ts", step * rate)
            params.update(rho_nominal=rho_hat, mass_scale_nominal=m_hat)
        elif sec == "plant":
            params.update(rho_true=rho_true, mass_scale_true=m_hat * (1.0 + d_M))
        elif sec == "disturbance":
            params.setdefault("seed", seed)
        spec = InstanceSpec(sec, kind, params, inputs, rate)
        every = _check_by_component(sec, kind, preset, spec, step, rate)
        instances.append(spec)
        resolved_sections[sec] = {"kind": kind, "rate": rate,
                                  **{k: _plain(v) for k, v in every.items()},
                                  **{k: _plain(v) for k, v in inputs.items()}}

    _check_rates("duration", duration, step, instances)
    connections = []
    entries = data.get("connections", [])
    if not isinstance(entries, list):
        raise ScenarioError(f"{_where('connections')} = {entries!r}: a list of tables "
                            "([[connections]] entries with from, to and optionally self) is "
                            "required")
    for i, c in enumerate(entries):
        path = f"connections[{i + 1}]"
        c = _table(path, c)
        _unknown(path, c, {"from", "to", "self"})
        loop = c.get("self", False)
        if not isinstance(loop, bool):
            raise ScenarioError(f"{_where(path + '.self')} = {loop!r}: true or false (true "
                                "allows an instance to feed its own input)")
        ends = []
        for key in ("from", "to"):
            s = _string(f"{path}.{key}", c.get(key))
            inst, _, sig = s.partition(".")
            if inst not in INSTANCE_NAMES or not sig:
                raise ScenarioError(f"{_where(path + '.' + key)} = {s!r}: must be "
                                    "'<instance>.<signal>' with instance one of "
                                    + ", ".join(INSTANCE_NAMES))
            ends.append((inst, sig))
        connections.append((ends[0][0], ends[0][1], ends[1][0], ends[1][1], loop))

    order = data.get("order", ["controller", "plant", "reference", "disturbance"])
    if not isinstance(order, list) or not all(isinstance(o, str) for o in order) \
            or sorted(order) != sorted(INSTANCE_NAMES):
        raise ScenarioError(f"{_where('order')} = {order!r}: a list of each of "
                            + ", ".join(INSTANCE_NAMES) + " once")

    outputs = _table("outputs", data.get("outputs", {}))
    _unknown("outputs", outputs, {"interval", "figures"})
    interval = _positive_time("outputs.interval", outputs.get("interval", max(step, 0.01)),
                              step)
    if interval / step > MAX_STEPS:
        raise ScenarioError(f"{_where('outputs.interval')} = {interval!r}: at most "
                            f"{MAX_STEPS} base steps ({MAX_STEPS * step:g} s)")
    _check_rows("duration", duration, interval)
    figures = outputs.get("figures", True)
    if not isinstance(figures, bool):
        raise ScenarioError(f"{_where('outputs.figures')} = {figures!r}: true or false")

    scenario = Scenario(
        name=name, description=description, preset=preset, duration=duration, step=step,
        algorithm=algorithm, seed=seed, settling_time=settling, instances=tuple(instances),
        connections=tuple(connections), order=tuple(order), output_interval=interval,
        figures=figures, source=source)
    try:
        wire(scenario)
    except ValueError as exc:
        raise ScenarioError(str(exc)) from None
    resolved = {"name": name, "description": description, "preset": preset,
                "duration": duration, "step": step, "algorithm": algorithm, "seed": seed,
                "settling_time": settling, "order": list(order),
                "nominal": {"rho": rho_hat, "mass_scale": m_hat},
                "uncertainty": {"delta_rho": d_rho, "delta_M": d_M},
                **resolved_sections,
                "connections": [{"from": f"{a}.{b}", "to": f"{c}.{d}", **({"self": True}
                                                                          if e else {})}
                                for a, b, c, d, e in connections],
                "outputs": {"interval": interval, "figures": figures}}
    import dataclasses
    return dataclasses.replace(scenario, resolved=resolved)


def nominal_defaults() -> dict:
    """[nominal] defaults: the controller's (uvms.control.shared.ControllerSettings)."""
    comp = COMPONENTS["controller_fbl"](PRESET_FOR_TABLES)
    return {key: comp.parameter(name).default for key, name in NOMINAL.items()}


def merge(base: dict, over: dict) -> dict:
    """``over`` merged into a copy of ``base``: tables recursively, other values replaced
    (a grid condition or a campaign's inline scenario over a base scenario)."""
    import copy
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _plain(v):
    """A JSON-ready copy of a value."""
    if isinstance(v, np.ndarray):
        return [float(x) for x in v]
    return v
