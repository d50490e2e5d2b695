"""The checks before a run steps: the folder claim (orchestrator.folders), the disk space its
results will need, and the FMUs (built if missing, then checked). Each refuses with a
ValueError naming what is wrong (exit 2 from the CLI); nothing has run then."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

from . import folders
from .input_files import size_text
from .results import run_files
from .scenario import Scenario
from .units import fmu_path, user_fmu_path
from .wiring import signature_of


class RunError(ValueError):
    """The run cannot start (output folder exists, FMUs missing ...): a clear message."""


class NoSpaceError(RunError):
    """The disk has not the room the results need (``check_space``): the run did not
    start; a grid or campaign runs it again once there is space."""


def prepare_output(out: Path, force: bool, figure_format: str) -> folders.Claim:
    """Claim ``out`` as this process's run folder (folders.claim: refused with a
    FolderError, exit 2, when it is another process's, not uvms-cosim's, copied, or an
    existing run without ``force``; or when a file the run would write is in the way and
    the folder's marker does not list it: the user's, never replaced)."""
    return folders.claim(out, "run", force=force, what="run folder",
                         files=run_files(figure_format), replace=True,
                         command=" ".join(sys.argv[:1] + sys.argv[1:3]))


#: bytes per value of the results on disk: raw float64 stream 8 + CSV text (12 significant
#: digits, sign, exponent, comma) <= 20 + results.mat 8 (zlib never grows it by much)
_BYTES_PER_VALUE = 36
#: head room left free on the disk (figures, json, the file system's own needs)
_DISK_MARGIN = 1 << 20


def output_size(scenario: Scenario) -> tuple[int, int, int]:
    """(rows, columns, bytes) the run folder of ``scenario`` will need at most."""
    cols = 1 + sum(sum(signature_of(i, scenario.preset)[1].values())
                   for i in scenario.instances)
    every = round(scenario.output_interval / scenario.step)
    rows = scenario.steps() // every + 2
    return rows, cols, rows * cols * _BYTES_PER_VALUE + _DISK_MARGIN


def check_space(scenario: Scenario, out: Path) -> None:
    rows, cols, need = output_size(scenario)
    free = shutil.disk_usage(out).free
    if need > free:
        raise NoSpaceError(f"the results of {scenario.name} would take about "
                           f"{size_text(need)} ({rows} rows x {cols} columns, "
                           f"outputs.interval = {scenario.output_interval:g} s over "
                           f"{scenario.duration:g} s) and {out} has {size_text(free)} free: "
                           "raise outputs.interval, shorten the duration or free some space")


def ensure_fmus(scenario: Scenario, fmu_dir: Path, log=print) -> dict:
    """Build the scenario's preset's FMUs into fmu_dir if any is missing, then check each
    (``fmu_file.check_fmu``: FMUFileError, a ValueError, for a corrupt FMU or one of another
    kind or preset). Returns instance name -> {"path", "sha256"} (run.json's ``fmus``).

    Only an FMU with no directory entry at all is missing: a FIFO, a device, a dangling
    symbolic link or an unreadable file in its place is refused (``check_present``)
    before anything is built."""
    from .fmu_file import check_fmu
    ours = [i for i in scenario.instances if i.ours]
    missing = check_present([fmu_path(fmu_dir, scenario.preset, i.kind)
                             for i in ours])
    missing = [i.kind for i in ours
               if fmu_path(fmu_dir, scenario.preset, i.kind) in missing]
    if missing:
        from .build import build
        log(f"FMUs missing in {fmu_dir}/{scenario.preset} ({', '.join(missing)}): building "
            "them (about 1.5 minutes on 2 cores)")
        build(presets=(scenario.preset,), out=fmu_dir)
    out = {i.name: check_fmu(fmu_path(fmu_dir, scenario.preset, i.kind), i.kind,
                             scenario.preset).record() for i in ours}
    out.update(user_fmus(scenario, fmu_dir))
    return out


def check_present(paths) -> list[Path]:
    """The FMU files of ``paths`` that are absent (no directory entry: they may be built);
    FMUFileError (a ValueError) for the first one present but not a readable regular file
    of at most MAX_FMU_BYTES (nothing is built over it)."""
    from .fmu_file import FMUFileError
    from .input_files import MAX_FMU_BYTES, UnusableFile, absent, check_regular
    out = []
    for p in paths:
        if absent(p):
            out.append(p)
            continue
        try:
            check_regular(p, "FMU", MAX_FMU_BYTES)
        except UnusableFile as exc:
            raise FMUFileError(os.path.abspath(p), f"cannot be read: {exc.reason}",
                               invalid=False, layout=True) from None
    return out


def user_fmus(scenario: Scenario, fmu_dir: Path | None = None) -> dict:
    """The user's FMUs of a scenario, checked (a readable FMI 2.0 co-simulation FMU for
    this platform, the same file as when the scenario was read): instance -> {"path",
    "sha256"}; RunError (a ValueError) otherwise."""
    from .fmu_file import FMUFileError, check_fmu
    out = {}
    for i in scenario.instances:
        if i.source != "fmu":
            continue
        path = user_fmu_path(i, fmu_dir)
        try:
            f = check_fmu(path)
        except FMUFileError as exc:
            raise RunError(f"FMU {path} ({i.name}) is not a usable FMU: {exc.reason}") \
                from None
        if i.sha256 and f.sha256 != i.sha256:
            raise RunError(f"FMU {f.path} ({i.name}) changed since the scenario was "
                           f"read (sha256 {f.sha256[:12]}, then {i.sha256[:12]}): read the "
                           "scenario again")
        out[i.name] = f.record()
    return out
