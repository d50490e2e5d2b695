"""A scenario's component sections ([controller], [plant], [reference], [disturbance]):
their values -> the component's parameters and constant inputs, type- and size-checked
here, then checked by the component itself; and [nominal]/[uncertainty], the models they
derive (the plant holds the true values, the controller the nominal ones:
docs/architecture.md, "How data flows"). The schema is in orchestrator.scenario's
docstring."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uvms.components import COMPONENTS
from uvms.physical import RHO_MAX, SCALE_RANGE
from uvms.reference import start as reference_start_of

from .keys import Keys, ScenarioError

KEY = Keys("scenario key", ScenarioError)
#: any preset: the parameter names, sizes and vocabularies do not depend on it
PRESET_FOR_TABLES = "mares"
#: parameters set from [nominal] and [uncertainty], not directly: the plant holds the true
#: values, the controller the nominal ones (docs/architecture.md, "How data flows")
DERIVED = {"plant": ("rho_true", "mass_scale_true"),
           "controller": ("rho_nominal", "mass_scale_nominal")}
#: their names before they said which (true or nominal): refused with the same message
OLD_DERIVED = ("rho", "mass_scale", "rho_scale")
#: [nominal] key -> the controller parameter whose default it takes
NOMINAL = {"rho": "rho_nominal", "mass_scale": "mass_scale_nominal"}
#: InstanceSpec.source of our components (a user's unit: user_units.SOURCES)
OURS = "ours"
#: the component sections, in order, and each one's keys that are not the component's
RESERVED = {"controller": ("type", "rate"), "plant": ("rate",), "reference": ("rate",),
            "disturbance": ("rate",)}
#: the plant's ``eta0`` when a scenario gives none: the reference's start eta_d(t0), so that
#: the run starts on its reference (Jason's joints start at q0 = [0, -0.2, -1] rad, not 0)
START_AT_REFERENCE = "the reference's start eta_d(0)"
INT32 = (-2**31, 2**31 - 1)
"""Range of an integer parameter: an FMI 2.0 Integer is a 32-bit signed int."""


@dataclass(frozen=True)
class InstanceSpec:
    """One component instance of the system."""

    name: str
    kind: str
    """What component it is: a key of uvms.components.COMPONENTS (our FMU's kind, the
    direct backend's component); "" for a user's unit (its interface is its own:
    ``ports``)."""
    parameters: dict
    """Parameter values to set (name -> float, int or float array), the rest default."""
    inputs: dict
    """Constant values of unconnected inputs (name -> float array)."""
    rate: int = 1
    """Steps every ``rate`` base steps."""
    source: str = OURS
    """Where it comes from: ``ours`` (the component ``kind``: a core component on the
    direct backend, our built FMU on the fmu backend), or a user's unit
    (orchestrator.user_units): ``fmu`` (any FMU) or ``python`` (a class)."""
    location: str = ""
    """A user's unit: the FMU's absolute path or the class (``/abs/file.py:Class``,
    ``module:Class``); "" for ours."""
    alias: tuple = ()
    """A user's unit: ((its variable name, our signal name), ...) (``signals``)."""
    sha256: str = ""
    """A user's FMU: the file's digest when the scenario was read."""
    ports: object = field(default=None, compare=False, repr=False)
    """A user's unit: its interface (orchestrator.user_units.Ports) as read with the
    scenario, carried with it (a campaign worker on another machine wires the system
    without the file at the scenario's path)."""
    isolate: bool = False
    """A user's FMU run in its own process (``isolate = true``: orchestrator.isolation)."""

    @property
    def ours(self) -> bool:
        """One of our components (``source`` ``ours``), not a user's unit."""
        return self.source == OURS


def nominal_defaults() -> dict:
    """[nominal] defaults: the controller's (uvms.control.shared.ControllerSettings)."""
    comp = COMPONENTS["controller_fbl"](PRESET_FOR_TABLES)
    return {key: comp.parameter(name).default for key, name in NOMINAL.items()}


def models(data: dict) -> tuple[dict, dict, dict]:
    """[nominal] and [uncertainty] checked (defaults filled in), and the parameters they
    set: section -> {DERIVED name: value}."""
    nominal = KEY.table("nominal", data.get("nominal", {}))
    KEY.unknown("nominal", nominal, set(NOMINAL))
    defaults = nominal_defaults()
    rho_hat = KEY.number("nominal.rho", nominal.get("rho", defaults["rho"]))
    m_hat = KEY.number("nominal.mass_scale",
                       nominal.get("mass_scale", defaults["mass_scale"]))
    unc = KEY.table("uncertainty", data.get("uncertainty", {}))
    KEY.unknown("uncertainty", unc, {"delta_rho", "delta_M"})
    d_rho = KEY.number("uncertainty.delta_rho", unc.get("delta_rho", 0.0))
    d_M = KEY.number("uncertainty.delta_M", unc.get("delta_M", 0.0))
    for key, v in (("uncertainty.delta_rho", d_rho), ("uncertainty.delta_M", d_M)):
        if not v > -1.0:
            KEY.fail(key, v, "must be > -1 (true = (1 + delta) nominal must stay positive)")
    if rho_hat < 0:
        KEY.fail("nominal.rho", rho_hat, "must be >= 0 (kg/m3)")
    if not m_hat > 0:
        KEY.fail("nominal.mass_scale", m_hat, "must be > 0")
    lo, hi = SCALE_RANGE                        # the core's ranges (uvms.physical), with names
    if rho_hat > RHO_MAX:
        KEY.fail("nominal.rho", rho_hat, f"at most {RHO_MAX:g} kg/m3 is allowed")
    for key, raw, v, what in (
            ("nominal.mass_scale", m_hat, m_hat, "mass_scale"),
            ("uncertainty.delta_rho", d_rho, 1.0 + d_rho, "1 + delta_rho"),
            ("uncertainty.delta_M", d_M, m_hat * (1.0 + d_M),
             "the plant's inertia scale (1 + delta_M) x nominal.mass_scale")):
        if not lo <= v <= hi:
            raise ScenarioError(f"{KEY.where(key)} = {raw!r} gives {what} = {v:.6g}; from "
                                f"{lo:g} to {hi:g} is allowed")
    rho_true = rho_hat * (1.0 + d_rho)
    if rho_true > RHO_MAX:
        raise ScenarioError(f"{KEY.where('uncertainty.delta_rho')} = {d_rho!r} gives the "
                            "true water density (1 + delta_rho) x nominal.rho = "
                            f"{rho_true:.6g} kg/m3; at most {RHO_MAX:g} is allowed")
    derived = {"controller": {"rho_nominal": rho_hat, "mass_scale_nominal": m_hat},
               "plant": {"rho_true": rho_true, "mass_scale_true": m_hat * (1.0 + d_M)}}
    return ({"rho": rho_hat, "mass_scale": m_hat}, {"delta_rho": d_rho, "delta_M": d_M},
            derived)


def instances(data: dict, *, kinds: dict, preset: str, step: float, seed: int,
              derived: dict, max_rate: int) -> tuple[list[InstanceSpec], dict]:
    """One InstanceSpec per component section (``kinds``: section -> component kind; a
    section missing from ``kinds`` is a user's unit, made elsewhere), each checked by its
    component, and the sections as resolved (every parameter value)."""
    tables = {sec: KEY.table(sec, data.get(sec, {})) for sec in RESERVED}
    start = (reference_start(tables["reference"], kinds["reference"], preset)
             if "plant" in kinds and "reference" in kinds and "eta0" not in tables["plant"]
             else None)
    out, resolved = [], {}
    for sec, reserved in RESERVED.items():
        if sec not in kinds:
            continue
        kind, table = kinds[sec], tables[sec]
        rate = KEY.number(f"{sec}.rate", table.get("rate", 1), integer=True)
        if rate < 1:
            KEY.fail(sec + ".rate", rate, "must be an integer >= 1")
        if rate > max_rate:
            KEY.fail(sec + ".rate", rate, f"at most {max_rate} (the most base steps of a run)")
        params, inputs = values(sec, table, kind, preset, reserved)
        if sec == "plant" and start is not None:
            params["eta0"] = start
        if sec == "controller":
            params.setdefault("Ts", step * rate)
        elif sec == "disturbance":
            params.setdefault("seed", seed)
        params.update(derived.get(sec, {}))
        spec = InstanceSpec(sec, kind, params, inputs, rate)
        every = check_by_component(sec, kind, preset, spec, step, rate)
        out.append(spec)
        resolved[sec] = {"kind": kind, "rate": rate,
                         **{k: plain(v) for k, v in every.items()},
                         **{k: plain(v) for k, v in inputs.items()}}
    return out, resolved


def reference_start(table: dict, kind: str, preset: str):
    """eta_d(0) of our reference with the scenario's [reference] values (the core's
    uvms.reference.start; None when they are refused: the reference's own check then
    names the key)."""
    try:
        params, _ = values("reference", table, kind, preset, RESERVED["reference"])
        return reference_start_of(params, preset)
    except ValueError:
        return None


def value(path: str, v, size: int, integer: bool, enum: dict | None):
    """A parameter or input value: a number, an enum name or a list of the right size."""
    if enum and isinstance(v, str):
        if v not in enum:
            KEY.fail(path, v, "allowed values are "
                     + ", ".join(f"{k!r} ({n})" for k, n in enum.items()))
        return enum[v]
    if isinstance(v, list):
        if size == 1:
            KEY.fail(path, v, "one number is required, not a list")
        if len(v) != size:
            raise ScenarioError(f"{KEY.where(path)} has {len(v)} values; {size} are required "
                                "(or one number for all)")
        return np.array([KEY.number(f"{path}[{i + 1}]", x) for i, x in enumerate(v)])
    if integer:
        return KEY.integer(path, v, *INT32, " (a 32-bit FMI Integer)")
    x = KEY.number(path, v)
    if size == 1:
        return x
    return np.full(size, float(x))


def values(section: str, table: dict, kind: str, preset: str,
           reserved) -> tuple[dict, dict]:
    """Parameters and constant inputs of one instance section, type- and size-checked."""
    comp = COMPONENTS[kind](preset)
    params = {p.name: p for p in comp.PARAMETERS}
    inputs = {n: a.size for n, a in comp.inputs.items()}
    allowed = set(params) | set(inputs) | set(reserved)
    for k in DERIVED.get(section, ()) + (OLD_DERIVED if section in DERIVED else ()):
        allowed.discard(k)
        if k in table:
            raise ScenarioError(
                f"{KEY.where(section + '.' + k)} cannot be set directly: the {section}'s "
                "water density and mass come from [nominal] (rho, mass_scale) and, for "
                "the plant, [uncertainty] (delta_rho, delta_M)")
    KEY.unknown(section, table, allowed)
    out_p, out_i = {}, {}
    for k, v in table.items():
        if k in reserved:
            continue
        path = f"{section}.{k}"
        if k in params:
            p = params[k]
            out_p[k] = value(path, v, p.length(comp.ndof), p.kind == "integer",
                             {c: i for i, c in enumerate(p.choices)})
        else:
            val = value(path, v, inputs[k], False, None)
            out_i[k] = np.atleast_1d(np.asarray(val, dtype=float))
    return out_p, out_i


def check_by_component(section: str, kind: str, preset: str, spec: InstanceSpec,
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


def plain(v):
    """A JSON-ready copy of a value."""
    if isinstance(v, np.ndarray):
        return [float(x) for x in v]
    return v
