"""The FMU files a plan uses: built if missing, checked, their digests recorded in
campaign.json, compared on resume and by the workers (a plan never mixes FMU sets)."""

from __future__ import annotations

import json
from pathlib import Path

from ..scenario import Scenario
from .factors import BatchError
from .store import CAMPAIGN_JSON, RUNS, read_runs


def needed(plan) -> list[tuple[str, str]]:
    """(preset, kind) of every FMU of ours the plan uses."""
    return sorted({(s.scenario.preset, i.kind) for s in plan.tasks
                   for i in s.scenario.instances if i.ours})


def user_fmus(plan) -> dict:
    """``user/<sha256>.fmu`` -> the instance of every user FMU the plan uses (the file
    the scenarios were read from; a worker on another machine gets a copy at that key,
    ``units.user_fmu_path``)."""
    return {f"user/{i.sha256}.fmu": i for s in plan.tasks for i in s.scenario.instances
            if i.source == "fmu"}


def files(plan, fmu_dir: Path) -> dict:
    from ..fmu_file import check_fmu
    from ..units import fmu_path
    out = {}
    for p, k in needed(plan):
        check_fmu(fmu_path(fmu_dir, p, k), k, p)          # FMUFileError before shipping
        out[f"{p}/{k}.fmu"] = fmu_path(fmu_dir, p, k).read_bytes()
    for key, inst in user_fmus(plan).items():
        out[key] = Path(inst.location).read_bytes()
    return out


def fmu_set(plan, fmu_dir: Path, log) -> dict:
    """``<preset>/<kind>.fmu`` -> {"path", "sha256"} of every FMU the plan uses, built
    first if missing and checked (FMUFileError for a corrupt or foreign one): recorded in
    campaign.json, compared on resume, checked by the workers."""
    from ..fmu_file import check_fmu
    from ..preflight import check_present
    from ..units import fmu_path
    need = needed(plan)
    absent = set(check_present([fmu_path(fmu_dir, p, k) for p, k in need]))
    missing = sorted({p for p, k in need if fmu_path(fmu_dir, p, k) in absent})
    if missing:
        from ..build import build
        log(f"FMUs missing in {fmu_dir} for preset {', '.join(missing)}: building them "
            "(about 2 minutes a preset on 2 cores)")
        build(presets=tuple(missing), out=fmu_dir)
    out = {f"{p}/{k}.fmu": check_fmu(fmu_path(fmu_dir, p, k), k, p).record()
           for p, k in need}
    for key, inst in user_fmus(plan).items():
        out[key] = check_fmu(inst.location).record()      # FMUFileError: not usable
    return out


def check_recorded(out: Path, fmus: dict) -> None:
    """Refuse to add samples run with other FMUs than those campaign.json records (a
    folder without recorded samples, or from before FMU digests were recorded, passes)."""
    try:
        recorded = json.loads((out / CAMPAIGN_JSON).read_text()).get("fmus")
    except (OSError, ValueError, AttributeError):
        return
    if not isinstance(recorded, dict) or not recorded or not read_runs(out / RUNS):
        return
    changed = [k for k in sorted(set(recorded) | set(fmus))
               if (recorded.get(k) or {}).get("sha256") != (fmus.get(k) or {}).get("sha256")]
    if changed:
        k = changed[0]
        was, now = ((d.get(k) or {}).get("sha256") for d in (recorded, fmus))
        more = f" (and {len(changed) - 1} more)" if len(changed) > 1 else ""
        raise BatchError(
            f"{out} holds samples run with other FMUs: {k}{more} changed (sha256 "
            f"{(was or 'none')[:12]} recorded in {CAMPAIGN_JSON}, now {(now or 'none')[:12]}"
            f" in {(fmus.get(k) or recorded[k])['path']}); results are not mixed: choose "
            "another --out, rebuild or restore the same FMUs, or --force to discard them")



def same_fmus(sc: Scenario, fmu_dir: str, expected: dict) -> None:
    """The sample's FMU files are the ones the campaign recorded when it started (not a
    rebuild made while it runs): ValueError otherwise (a failed sample)."""
    from ..fmu_file import check_fmu
    from ..units import fmu_path
    for i in sc.instances:
        if not i.ours:          # a user's unit: checked by the run (preflight.user_fmus)
            continue
        key = f"{sc.preset}/{i.kind}.fmu"
        f = check_fmu(fmu_path(fmu_dir, sc.preset, i.kind), i.kind, sc.preset)
        if key in expected and f.sha256 != expected[key]:
            raise ValueError(f"FMU {f.path} changed since the campaign started (sha256 "
                             f"{f.sha256[:12]}, recorded {expected[key][:12]}); samples are "
                             "not run with another FMU set: restore it and rerun to resume")


