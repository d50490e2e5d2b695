"""Scenario files (TOML) -> a validated, resolved ``Scenario``.

Everything is checked before anything runs. A problem raises ``ScenarioError`` (a
``ValueError``) whose message names the key path (``controller.Kp``), the value and what is
allowed; the CLI prints it and exits with code 2.

Schema (the README has the full table; every component parameter is documented by
``uvms-cosim run --list-parameters``):

Top level
    ``name`` (str, default: the file name), ``description`` (str), ``preset``
    (``"mares"`` | ``"jason_puma"``, required), ``duration`` (s, > 0, required), ``step``
    (base communication step, s, > 0, a whole number of nanoseconds; default 1e-3),
    ``algorithm`` (``"gauss-seidel"`` default | ``"jacobi"``), ``seed`` (int >= 0: the
    disturbance seed unless ``disturbance.seed`` is given; default 0), ``settling_time``
    (s, >= 0: metrics "after settling" start here; default 10, the reference blend time).
``[controller]``
    ``type`` (``"fbl"`` | ``"smc"`` | ``"l1"``, required) and the controller's parameters
    (gains ``Kp``, ``Kd``, ..., ``Ts``, ``tau_max``, and for L1 ``law`` = ``"pwc"`` |
    ``"projection"``; see uvms.components), except ``rho`` and ``mass_scale``, which come
    from [nominal]. ``Ts`` defaults to the controller's communication step.
``[nominal]``
    The controller's model: ``rho`` (kg/m3, default 1025), ``mass_scale`` (default 1).
``[uncertainty]``
    True vs nominal (CONTROL.md §5): ``delta_rho`` (rho_true = (1 + delta_rho) rho_hat),
    ``delta_M`` (M_true = (1 + delta_M) M_hat, rigid and added mass); both > -1, default 0.
``[plant]``
    Plant parameters except the ones derived from [nominal]/[uncertainty] (``eta0``,
    ``zeta0``, ``g``, ``drag_scale``, ``h_max``) and ``current`` (NED current, m/s, 3 values,
    held constant: the plant's unconnected input).
``[reference]``, ``[disturbance]``
    Their component parameters. Enumerations may be given by name: ``vehicle_path =
    "helix"``, ``mode = "filtered"``, ``law = "projection"``.
Every component section may also hold ``rate`` (int >= 1): the instance steps every
``rate`` base steps (multi-rate), default 1.
``[outputs]``
    ``interval`` (s, a whole multiple of ``step``; default 0.01): the sampling of
    results.csv/.mat (metrics always use every base step); ``figures`` (bool, default true).
``[[connections]]``
    ``from = "controller.tau"``, ``to = "plant.tau"``: replaces the automatic wiring of that
    destination input (by signal name, uvms.signals.CONNECTIONS). A constant given to an
    input in its instance's section (``[plant] tau_ext = 0``) also replaces its automatic
    wiring; a constant on an input named in [[connections]] is refused.
``order``
    Gauss-Seidel stepping order (list of instance names); default controller, plant,
    reference, disturbance (the controller reads the plant and reference at t, the plant
    then uses the command computed at t).

Vectors of N values (N = the preset's DOF count) may be given as one number (broadcast).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uvms.components import COMPONENTS
from uvms.conventions import DEFAULT_STEP
from uvms.presets import PRESETS

INSTANCE_NAMES = ("controller", "plant", "reference", "disturbance")
LAWS = {"fbl": "controller_fbl", "smc": "controller_smc", "l1": "controller_l1"}
ALGORITHMS = ("gauss-seidel", "jacobi")
#: enumerations that may be given by name: (section, key) -> {name: value}
ENUMS = {
    ("reference", "vehicle_path"): {"hold": 0, "helix": 1, "semicircle": 2},
    ("reference", "joint_path"): {"hold": 0, "raised_cosine": 1},
    ("disturbance", "mode"): {"off": 0, "filtered": 1, "held": 2, "constant": 3},
    ("controller", "law"): {"pwc": 0, "projection": 1},   # the L1 adaptation law
    ("controller", "switching"): {"boundary_layer": 0, "sign": 1},
}
#: parameters set from [nominal] and [uncertainty], not directly
DERIVED = {"plant": ("rho", "mass_scale", "rho_scale"), "controller": ("rho", "mass_scale")}
TOP_KEYS = {"name", "description", "preset", "duration", "step", "algorithm", "seed",
            "settling_time", "order", "controller", "nominal", "uncertainty", "plant",
            "reference", "disturbance", "outputs", "connections"}
NS = 1_000_000_000


class ScenarioError(ValueError):
    """A scenario file is invalid; the message names the key path, the value, what is
    allowed."""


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
    """Overrides: ((src, output, dst, input), ...); the rest is wired by signal name."""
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
            d["duration"] = _positive_time("--duration", duration, self.step)
            _check_rates("--duration", d["duration"], self.step, self.instances)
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



def _where(path: str) -> str:
    return f"scenario key {path}"


def check_number(where: str, v, *, integer: bool = False, error=None) -> float | int:
    """``v`` as a finite float (or an int with ``integer``), else ``error`` (default
    ScenarioError) naming ``where`` (e.g. "scenario key plant.rho"), the value and what is
    required. Shared by the scenario and campaign readers."""
    error = error or ScenarioError
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        kind = "an integer" if integer else "a number"
        raise error(f"{where} = {v!r} ({type(v).__name__}): {kind} is required")
    if integer:
        if isinstance(v, float) and not v.is_integer():
            raise error(f"{where} = {v!r}: an integer is required")
        return int(v)
    if not math.isfinite(v):
        raise error(f"{where} = {v!r}: a finite number is required")
    return float(v)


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
            where = f"{path}.{k}" if path else k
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
    x = _number(path, v, integer=integer)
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
    for k in DERIVED.get(section, ()):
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
                              ENUMS.get((section, k)))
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
        if kind.startswith("controller") and spec.parameters.get("Ts"):
            ratio = comp.Ts / (step * rate)
            if abs(ratio - round(ratio)) > 1e-6 * ratio or round(ratio) < 1:
                raise ValueError(f"parameter Ts = {comp.Ts!r} s must be a whole multiple "
                                 f"of the controller's communication step {step * rate!r} s "
                                 "(step x rate)")
    except ValueError as exc:
        raise ScenarioError(f"in [{section}]: {exc}") from None
    return dict(comp.parameters)


# ---- loading ------------------------------------------------------------------------------
def load(path: str | Path) -> Scenario:
    """Read and validate a scenario file (TOML; ``.json`` with the same structure)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"cannot read scenario file {str(path)!r}: {exc.strerror}") from None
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
    if abs(step * NS - round(step * NS)) > 1e-6:
        raise ScenarioError(f"{_where('step')} = {step!r}: must be a whole number of "
                            "nanoseconds")
    duration = _positive_time("duration", data["duration"], step)
    algorithm = _choice("algorithm", data.get("algorithm", "gauss-seidel"), ALGORITHMS)
    seed = _number("seed", data.get("seed", 0), integer=True)
    if seed < 0:
        raise ScenarioError(f"{_where('seed')} = {seed!r}: must be >= 0")
    settling = _number("settling_time", data.get("settling_time", 10.0))
    if settling < 0:
        raise ScenarioError(f"{_where('settling_time')} = {settling!r}: must be >= 0 (s)")
    name = _string("name", data.get("name", name))
    description = _string("description", data.get("description", ""))

    ctrl = dict(_table("controller", data.get("controller", {})))
    if "type" not in ctrl:
        raise ScenarioError("missing scenario key controller.type; allowed: "
                            + ", ".join(repr(k) for k in LAWS))
    ctype = _choice("controller.type", ctrl.get("type"), tuple(LAWS))
    nominal = _table("nominal", data.get("nominal", {}))
    _unknown("nominal", nominal, {"rho", "mass_scale"})
    rho_hat = _number("nominal.rho", nominal.get("rho", 1025.0))
    m_hat = _number("nominal.mass_scale", nominal.get("mass_scale", 1.0))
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
        params, inputs = _component_values(sec, table, kind, preset, reserved)
        if sec == "controller":
            params.setdefault("Ts", step * rate)
            params["rho"], params["mass_scale"] = rho_hat, m_hat
        elif sec == "plant":
            params.update(rho=rho_hat, mass_scale=m_hat * (1.0 + d_M), rho_scale=1.0 + d_rho)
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
    for i, c in enumerate(data.get("connections", [])):
        path = f"connections[{i + 1}]"
        c = _table(path, c)
        _unknown(path, c, {"from", "to"})
        ends = []
        for key in ("from", "to"):
            s = _string(f"{path}.{key}", c.get(key))
            inst, _, sig = s.partition(".")
            if inst not in INSTANCE_NAMES or not sig:
                raise ScenarioError(f"{_where(path + '.' + key)} = {s!r}: must be "
                                    "'<instance>.<signal>' with instance one of "
                                    + ", ".join(INSTANCE_NAMES))
            ends.append((inst, sig))
        connections.append((ends[0][0], ends[0][1], ends[1][0], ends[1][1]))

    order = data.get("order", ["controller", "plant", "reference", "disturbance"])
    if not isinstance(order, list) or sorted(order) != sorted(INSTANCE_NAMES):
        raise ScenarioError(f"{_where('order')} = {order!r}: a list of each of "
                            + ", ".join(INSTANCE_NAMES) + " once")

    outputs = _table("outputs", data.get("outputs", {}))
    _unknown("outputs", outputs, {"interval", "figures"})
    interval = _positive_time("outputs.interval", outputs.get("interval", max(step, 0.01)),
                              step)
    figures = outputs.get("figures", True)
    if not isinstance(figures, bool):
        raise ScenarioError(f"{_where('outputs.figures')} = {figures!r}: true or false")

    scenario = Scenario(
        name=name, description=description, preset=preset, duration=duration, step=step,
        algorithm=algorithm, seed=seed, settling_time=settling, instances=tuple(instances),
        connections=tuple(connections), order=tuple(order), output_interval=interval,
        figures=figures, source=source)
    from .system import wire               # checks the connections now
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
                "connections": [{"from": f"{a}.{b}", "to": f"{c}.{d}"}
                                for a, b, c, d in connections],
                "outputs": {"interval": interval, "figures": figures}}
    import dataclasses
    return dataclasses.replace(scenario, resolved=resolved)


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
