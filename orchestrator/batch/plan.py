"""The plan: a base scenario times factors, expanded into samples, each validated as a
scenario before anything runs. A campaign file and a grid spec (``grid_spec``) both read
into a ``Plan``; the file formats are in docs/batch.md."""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import tomllib
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import scenario as scn
from ..scenario import Scenario, ScenarioError
from ..user_units import absolute
from .factors import KEY, BatchError, _flatten_factors, fmt

TOP_KEYS = {"name", "description", "base", "scenario", "factors", "samples", "seed",
            "timeout", "duration"}
#: most samples per plan (samples x grid points): each is validated as a scenario
#: before anything runs (~4 ms each, so 40 s at most) and is a row of runs.csv
MAX_SAMPLES = 10_000


@dataclass(frozen=True)
class Sample:
    """One task of a plan: a campaign's sample or a grid's cell."""

    id: str
    """``<draw>-<grid point>`` (``0003-02``) in a campaign, the cell name in a grid."""
    draw: int
    grid_point: int
    factors: dict
    """Factor path -> value of this sample."""
    scenario: Scenario
    controller: str
    condition: str
    """The gridded factors' values other than controller.type (``all`` when none)."""
    hash: str
    """Of the resolved scenario (name excluded) and the timeout: identifies the sample in
    runs.csv across sessions."""


@dataclass(frozen=True)
class Plan:
    kind: str
    """``campaign`` or ``grid``: the folder kind and the outputs written."""
    name: str
    description: str
    source: str
    factors: tuple
    samples: int
    """Random draws per grid point (1 in a grid)."""
    seed: int
    timeout: float | None
    tasks: tuple
    """Every Sample, in running order (draw-major: early results cover every grid point)."""
    grid_points: int
    resolved: dict = field(default_factory=dict)
    """The plan as recorded in campaign.json."""
    backend: str | None = None
    """The backend the file asks for (a grid spec's ``backend``); None: the caller's."""
    conditions: dict = field(default_factory=dict)
    """A grid's condition name -> its description."""

    @property
    def factor_paths(self) -> list[str]:
        return [f.path for f in self.factors]

    @property
    def unit(self) -> str:
        """What a task is called in messages."""
        return "cells" if self.kind == "grid" else "samples"


def _hash(resolved: dict, timeout: float | None) -> str:
    d = {k: v for k, v in resolved.items() if k not in ("name", "description")}
    text = json.dumps({"scenario": d, "timeout": timeout}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def expand(*, kind: str, name: str, factors: list, samples: int, seed: int,
           timeout: float | None, source: str, base_for, naming, where, limit_key: str
           ) -> tuple[list[Sample], int]:
    """Every sample: ``samples`` draws x the product of the gridded factors. ``base_for(
    values)``: the scenario dict a grid point starts from; ``naming(draw, point,
    values)``: (sample id, scenario name); ``where(sid, values)``: how an invalid sample is
    named. Draw d of factor F uses the stream ``(seed, d, crc32(F))``."""
    grid = [f for f in factors if f.gridded]
    sampled = [f for f in factors if not f.gridded]
    points = math.prod(len(f.args) for f in grid)
    if samples * points > MAX_SAMPLES:
        raise BatchError(f"{kind} key {limit_key} = {samples!r} x {points} grid points = "
                         f"{samples * points} samples; at most {MAX_SAMPLES} are allowed")
    plan = []
    for d in range(samples):
        draws = {f.path: f.draw(np.random.default_rng([seed, d, zlib.crc32(f.path.encode())]))
                 for f in sampled}
        for g, point in enumerate(itertools.product(*[f.args for f in grid])):
            values = {f.path: copy.deepcopy(v) for f, v in zip(grid, point)}
            values.update(draws)
            values = {f.path: values[f.path] for f in factors}      # declaration order
            sid, sname = naming(d, g, values)
            data = base_for(values)
            for f in factors:
                f.apply(data, values[f.path])
            data.pop("name", None)                       # the sample's name is sname
            try:
                sc = scn.from_dict(data, name=sname, source=source)
            except ScenarioError as exc:
                raise BatchError(f"{where(sid, values)}: {exc}") from None
            if sc.settling_time >= sc.duration:
                raise BatchError(
                    f"{kind} {name}: sample {sid}: scenario key settling_time = "
                    f"{sc.settling_time:g} s >= duration = {sc.duration:g} s: the errors "
                    "after settling (the metrics) would be empty; set settling_time below "
                    "the duration")
            cond = ", ".join(f"{f.path}={fmt(values[f.path])}" for f in grid
                             if f.path != "controller.type") or "all"
            plan.append(Sample(sid, d, g, values, sc, sc.controller_law, cond,
                               _hash(sc.resolved, timeout)))
    return plan, points


def fingerprint(plan: list[Sample]) -> str:
    return hashlib.sha256("".join(s.id + s.hash for s in plan).encode()).hexdigest()[:16]


def read_toml(path: Path, what: str) -> dict:
    text = scn.read_text(path, what, BatchError)
    try:
        return scn.parse_toml(text, what, path, BatchError)
    except tomllib.TOMLDecodeError as exc:
        raise BatchError(f"{path}: not valid TOML: {exc}") from None


def load(path: str | Path) -> Plan:
    """Read and validate a campaign file (and its base scenario); expand and validate every
    sample. Raises BatchError (a ValueError) naming the key path or the sample."""
    path = Path(path)
    return from_dict(read_toml(path, "campaign file"), name=path.stem, source=str(path),
                     root=path.parent)


def _base(data: dict, root) -> dict:
    base_path, scenario = data.get("base"), {}
    if base_path is not None:
        if not isinstance(base_path, str):
            KEY.fail("base", base_path, "a path (string) to a scenario file, relative to the "
                     "campaign file")
        full = Path(root) / base_path
        try:
            scenario = absolute(scn.parse_toml(scn.read_text(full, "scenario file",
                                                             BatchError),
                                               "scenario file", full, BatchError),
                                full.parent)
        except BatchError as exc:
            raise BatchError(f"{KEY.where('base')} = {base_path!r}: {exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise BatchError(f"{KEY.where('base')} = {base_path!r}: {full} is not valid TOML: "
                             f"{exc}") from None
    inline = KEY.table("scenario", data.get("scenario", {}))
    if base_path is None and not inline:
        raise BatchError("missing campaign key base (a scenario file) or [scenario] (an "
                         "inline scenario): the samples need a scenario to start from")
    # a user unit's file is relative to the file that names it
    return scn.merge(scenario, absolute(inline, root))


def from_dict(data: dict, *, name: str = "campaign", source: str = "",
              root: str | Path = ".") -> Plan:
    """Validate a campaign given as a (TOML-like) dict; ``root``: the folder ``base`` is
    relative to."""
    KEY.unknown("", data, TOP_KEYS)
    name = KEY.string("name", data.get("name", name))
    description = KEY.string("description", data.get("description", ""))
    # the default campaign folder results/<name>; samples are <name>-<draw>-<grid point>
    scn.check_name(KEY.where("name"), name, max_length=scn.MAX_NAME - len("-00000-0000"),
                   error=BatchError)
    scenario = _base(data, root)
    duration = data.get("duration")
    if duration is not None:
        duration = KEY.positive("duration", duration, "s")
        scenario["duration"] = duration
    samples = KEY.number("samples", data.get("samples", 1), integer=True)
    if samples < 1:
        KEY.fail("samples", samples, "must be >= 1")
    seed = KEY.number("seed", data.get("seed", 0), integer=True)
    if seed < 0:
        KEY.fail("seed", seed, "must be >= 0")
    timeout = data.get("timeout")
    if timeout is not None:
        timeout = KEY.positive("timeout", timeout, "wall seconds per sample")
    factors = _flatten_factors(KEY.table("factors", data.get("factors", {})))
    seen = set()
    for f in factors:
        if f.path in seen:
            raise BatchError(f"{KEY.where('factors.' + f.path)} is given twice")
        seen.add(f.path)

    def where(sid, values):
        desc = ", ".join(f"{p} = {fmt(v)}" for p, v in values.items())
        return (f"campaign {name}: sample {sid}" + (f" ({desc})" if desc else "")
                + " is not a valid scenario")

    plan, points = expand(
        kind="campaign", name=name, factors=factors, samples=samples, seed=seed,
        timeout=timeout, source=source, base_for=lambda values: copy.deepcopy(scenario),
        naming=lambda d, g, values: (f"{d:04d}-{g:02d}", f"{name}-{d:04d}-{g:02d}"),
        where=where, limit_key="samples")
    resolved = {"kind": "campaign", "name": name, "description": description,
                "source": source, "base": data.get("base"), "samples": samples,
                "seed": seed, "timeout": timeout, "duration": duration,
                "factors": {f.path: f.spec() for f in factors},
                "scenario": scenario, "grid_points": points, "planned": len(plan),
                "fingerprint": fingerprint(plan)}
    return Plan("campaign", name, description, source, tuple(factors), samples, seed,
                timeout, tuple(plan), points, resolved)
