"""Build the FMUs: stage -> pythonfmu build -> warm numba cache -> XML post-processing ->
ship the cache and the runtime -> validate.

``<out>/<preset>/<kind>.fmu`` for every preset and FMU kind. Each FMU bundles the core
package and the FMI layer as resources, under names unique to the bundled code
(``uvms_<version>_<digest>`` and ``uvms_fmi_<version>_<digest>``, the digest of their
sources): an FMU runs the code bundled in it, never a host's installed ``uvms``, and FMUs
of different builds run side by side in one process, each its own code. Its slave class
is named ``uvms_<kind>_<preset>_<version>`` (the FMI model identifier; the module adds
``_slave_<digest>``), unique across presets, kinds and versions (a host imports every
FMU's modules by name into its one interpreter); the slave itself is written from
the table of kinds (``uvms.kinds.slave_source``).

The native binary (``binaries/linux64/<modelIdentifier>.so``) is, by default, the
project's own FMI runtime (``fmus/runtime/``, compiled here with the system's C compiler
and cached in ``build/runtime``), with its manifest ``resources/uvms_runtime.txt`` (the
Python it was built with, the FMU's GUID) and ``resources/requirements.txt``; pythonfmu's
win64 DLL is then left out (a different native layer). ``runtime="pythonfmu"`` keeps
pythonfmu's prebuilt binaries (linux64 and win64).

Post-processing of modelDescription.xml (pythonfmu 0.7.0 writes none of these):
``UnitDefinitions`` and a ``unit`` on every Real, ``dependencies=""`` on every output (all
outputs are computed in doStep: none depends directly on an input), ``InitialUnknowns``
with their ``dependencies`` (the parameters, and the inputs for the kinds that read them at
initialisation), the core version in ``generationTool``. Then
``fmpy.validation.validate_fmu`` must report no problem.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
import zipfile
from dataclasses import dataclass
from pathlib import Path

import uvms
from uvms.components import COMPONENTS
from uvms.kinds import KINDS as _KINDS
from uvms.kinds import slave_source
from uvms.presets import PRESETS
from uvms.signals import UNITS

from .defaults import CHECKOUT, DEFAULT_FMU_DIR, PRESET_NAMES, STATE_ROOT
from .defaults import PROJECT_ROOT as ROOT
from .input_files import size_text

FMU_SOURCES = ROOT / "fmus"
RUNTIME_SOURCES = FMU_SOURCES / "runtime"
#: the core package an FMU bundles: the one this process imports (the checkout's uvms/, or
#: the installed wheel's)
CORE_SOURCE = Path(uvms.__file__).resolve().parent


def dependency_bounds() -> list[str]:
    """The project's dependency bounds (``numpy>=2.0``, ...): pyproject.toml's in a
    checkout, the installed distribution's metadata otherwise (the same list: the wheel's
    Requires-Dist is written from pyproject.toml)."""
    if CHECKOUT is not None:
        import tomllib
        return tomllib.loads((CHECKOUT / "pyproject.toml").read_text())["project"]["dependencies"]
    import importlib.metadata as md
    return [r for r in md.requires("uvms-cosim") or [] if "extra ==" not in r]


RUNTIMES = ("uvms", "pythonfmu")
#: the packages each FMU's Python needs (their bounds: pyproject.toml's dependencies)
FMU_PACKAGES = ("numpy", "numba", "scipy")

#: the FMU kinds (uvms.kinds: the one table of kinds)
KINDS = tuple(_KINDS)

# children of fmiModelDescription, in the order of fmi2ModelDescription.xsd
_MD_ORDER = ["ModelExchange", "CoSimulation", "UnitDefinitions", "TypeDefinitions",
             "LogCategories", "DefaultExperiment", "VendorAnnotations", "ModelVariables",
             "ModelStructure"]


#: inside each FMU: the digest of what it was built from (``build_digest``)
DIGEST_ENTRY = "resources/uvms_build_digest.txt"


class BuildError(RuntimeError):
    """A build step failed; the message says which FMU and why."""


@dataclass(frozen=True)
class BuiltFMU:
    path: Path
    kind: str
    preset: str
    model_identifier: str


def model_identifier(kind: str, preset: str) -> str:
    return _KINDS[kind].model_identifier(preset)


def compile_runtime(cache: Path | None = None) -> Path:
    """The runtime's shared library for this Python, compiled once per source digest
    (``build/runtime/uvms_fmi2-<digest>.so``; ``orchestrator.ccache``). Raises BuildError
    with the compiler's output when it cannot be built."""
    import sysconfig

    from . import ccache
    sources = sorted(RUNTIME_SOURCES.glob("*.[ch]"))
    include = sysconfig.get_paths()["include"]
    cc = os.environ.get("CC", "cc")
    key = ccache.digest(f"{sys.version}|{include}|{cc}", *(f.read_bytes() for f in sources))
    lib = ccache.folder("runtime", cache) / f"uvms_fmi2-{key}.so"
    cmd = [cc, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-Wall",
           "-Wno-format-truncation", f"-I{include}", str(RUNTIME_SOURCES / "uvms_fmi2.c"),
           "-ldl", "-lpthread", "-lm"]
    return ccache.compile_once(
        lib, cmd, error=BuildError, what="the FMU runtime",
        no_compiler=f"cannot run the C compiler {cc!r} for the FMU runtime: {{exc}}; "
                    "install gcc, or build with --runtime pythonfmu")


def _python_manifest() -> dict:
    """Where this Python is, for a runtime that has to start one (uvms_runtime.txt)."""
    import sysconfig
    libdir, name = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
    lib = Path(libdir or "", name or "")
    # the build's sys.path: entries the runtime's Python lacks are appended (native.py)
    path = os.pathsep.join(p for p in sys.path if p and os.path.isabs(p) and os.path.isdir(p))
    return {"python_version": f"{sys.version_info.major}.{sys.version_info.minor}",
            "executable": sys.executable, "libpython": str(lib), "sys_path": path}


def _requirements() -> str:
    import importlib.metadata as md
    lines = [f"# what the Python that runs this FMU needs (Python "
             f"{sys.version_info.major}.{sys.version_info.minor}, built with the versions "
             "in the comments); point UVMS_FMU_PYTHON at it on another machine"]
    import re
    deps = dependency_bounds()
    bounds = {re.match(r"[A-Za-z0-9_.-]+", d).group(0).lower(): d for d in deps}
    for pkg in FMU_PACKAGES:
        try:
            have = md.version(pkg)
        except md.PackageNotFoundError:
            have = "?"
        lines.append(f"{bounds.get(pkg, pkg)}    # built with {have}")
    return "\n".join(lines) + "\n"


def bundle_tag(stage: Path) -> str:
    """``<version>_<digest>``: the digest of the staged core and FMI layer sources and of
    so of the slaves, which uvms.kinds writes (any change of the code an FMU runs changes
    its names)."""
    import hashlib
    h = hashlib.sha256()
    for d in ("uvms", "uvms_fmi"):
        for f in sorted((stage / d).rglob("*.py")):
            h.update(f.relative_to(stage).as_posix().encode() + b"\0" + f.read_bytes())
    return f"{uvms.__version__.replace('.', '_')}_{h.hexdigest()[:10]}"


def _rename_imports(text: str, core: str, layer: str) -> str:
    """The absolute imports of ``uvms`` and ``uvms_fmi`` in a bundled file, renamed to the
    bundle's packages (``import uvms`` keeps the local name ``uvms``)."""
    import re
    text = re.sub(r"^(\s*)import uvms\s*$", rf"\1import {core} as uvms", text,
                  flags=re.M)
    text = re.sub(r"^(\s*)from uvms(\.|\s)", rf"\1from {core}\2", text, flags=re.M)
    text = re.sub(r"^(\s*)from uvms_fmi(\.|\s)", rf"\1from {layer}\2", text, flags=re.M)
    return text


def _units_and_descriptions(kind: str, preset: str) -> dict[str, str | None]:
    sys.path.insert(0, str(FMU_SOURCES))
    try:
        from uvms_fmi.table import variables
    finally:
        sys.path.pop(0)
    return {v.name: v.unit for v in variables(COMPONENTS[kind](preset))}


def postprocess_model_description(xml: bytes, units: dict[str, str | None],
                                  tool: str, initial_from_inputs: bool = True) -> bytes:
    """Add units, output dependencies, initial-unknown dependencies and the tool/core
    version to a modelDescription. ``initial_from_inputs``: the component computes its
    outputs at initialisation from its inputs too, not only from its parameters
    (``Component.INITIAL_OUTPUTS_READ_INPUTS``)."""
    root = ET.fromstring(xml)
    svs = root.find("ModelVariables").findall("ScalarVariable")
    used, problems = set(), []
    for sv in svs:
        name = sv.get("name")
        if not sv.get("description"):
            problems.append(f"{name}: no description")
        real = sv.find("Real")
        if real is not None:
            unit = units.get(name)
            if unit not in UNITS:
                problems.append(f"{name}: unit {unit!r} is not defined in uvms.signals.UNITS")
                continue
            real.set("unit", unit)
            used.add(unit)
    if problems:
        raise BuildError("modelDescription: " + "; ".join(problems))
    ud = ET.Element("UnitDefinitions")
    for u in sorted(used):
        ET.SubElement(ET.SubElement(ud, "Unit", name=u), "BaseUnit",
                      {k: str(v) for k, v in UNITS[u].items()})
    children = list(root)
    pos = max(i for i, c in enumerate(children) if c.tag in ("ModelExchange", "CoSimulation"))
    root.insert(pos + 1, ud)
    outputs = root.find("ModelStructure/Outputs")
    for unknown in (outputs if outputs is not None else []):
        unknown.set("dependencies", "")       # computed in doStep: no direct feedthrough
    structure = root.find("ModelStructure")
    initial = structure.find("InitialUnknowns")
    if initial is not None:
        structure.remove(initial)
    # the outputs are initial="calculated": every one is an initial unknown, computed from
    # the parameters (and, for a kind that reads them at initialisation, the inputs). The
    # list is given: without it FMI means "every known", and an importer sees a loop
    # plant.tau -> plant.eta -> controller.eta -> controller.tau -> plant.tau in
    # initialisation mode (OMSimulator reports an algebraic loop) that is not there.
    knowns = [str(i) for i, sv in enumerate(svs, start=1)
              if sv.get("causality") == "parameter"
              or (initial_from_inputs and sv.get("causality") == "input")]
    initial = ET.Element("InitialUnknowns")
    for unknown in (outputs if outputs is not None else []):
        ET.SubElement(initial, "Unknown", index=unknown.get("index"),
                      dependencies=" ".join(knowns))
    if len(initial):
        kids = list(structure)
        structure.insert(kids.index(outputs) + 1, initial)
    # start 0, the default communication step (importers use it: fmpy, FMU Container)
    if root.find("DefaultExperiment") is None:
        from uvms.conventions import DEFAULT_STEP
        de = ET.Element("DefaultExperiment", startTime="0.0", stepSize=repr(DEFAULT_STEP))
        kids = list(root)
        root.insert(kids.index(root.find("ModelVariables")), de)
    root.set("generationTool", f"{root.get('generationTool')}; {tool}")
    tags = [c.tag for c in root]
    if tags != sorted(tags, key=_MD_ORDER.index):
        raise BuildError(f"modelDescription children out of schema order: {tags}")
    ET.indent(root)
    return ET.tostring(root, encoding="UTF-8", xml_declaration=True)


def _rewrite(fmu: Path, model_description: bytes, extra: list[tuple[str, Path]],
             replace: dict | None = None, drop: tuple[str, ...] = ()) -> None:
    """The FMU with a new modelDescription.xml, ``extra`` files added, the entries of
    ``replace`` (archive name -> file) swapped and those under the folders ``drop`` left
    out."""
    replace = dict(replace or {})
    tmp = fmu.with_suffix(".fmu.tmp")
    with zipfile.ZipFile(fmu) as zin, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            if info.filename in replace:
                zout.write(replace.pop(info.filename), arcname=info.filename)
            elif info.filename.startswith(drop):
                continue
            elif info.filename != "modelDescription.xml":
                zout.writestr(info.filename, zin.read(info), compress_type=zipfile.ZIP_DEFLATED)
        if replace:
            raise BuildError(f"{fmu.name}: pythonfmu wrote no {', '.join(replace)}")
        zout.writestr("modelDescription.xml", model_description)
        for arcname, src in extra:
            zout.write(src, arcname=arcname)
    os.replace(tmp, fmu)


def fmu_files(presets, kinds) -> list[str]:
    """The files a build writes into its folder: ``<preset>/<kind>.fmu``."""
    return [f"{p}/{k}.fmu" for p in presets for k in kinds]


def _ours_by_construction(out: Path) -> bool:
    """The project's own build folder (``build/`` of the checkout, where DEFAULT_FMU_DIR
    lives unless UVMS_COSIM_FMU_DIR moves it): uvms-cosim's by construction (git ignores
    it; nothing but ``uvms-cosim build`` writes there), so a folder there from before the
    marker listed its FMUs is taken as ours."""
    try:
        return Path(out).resolve().is_relative_to(STATE_ROOT.resolve())
    except OSError:
        return False


def claim_fmu_folder(out: str | Path, presets, kinds, *, force: bool = False,
                     targets: list[str] | None = None):
    """Claim ``out`` as a build's FMU folder (orchestrator.folders, kind ``fmus``) and check
    the FMUs it would write, before anything is built: an FMU in the way is replaced only
    with ``force`` and only if the folder's marker lists it (FolderError, exit 2,
    otherwise: a file of the user's is never replaced). A folder under the project's
    ``build/`` without a marker (an earlier uvms-cosim's) is ours by construction: its
    FMUs of these names are listed as ours. ``targets``: the FMUs to be written, if not every
    one of ``presets`` x ``kinds``. Returns the claim (the caller releases it)."""
    from . import folders
    every = fmu_files(presets, kinds)
    targets = every if targets is None else targets
    claim = folders.claim(out, "fmus", what="FMU folder", command="uvms-cosim build")
    try:
        if claim.previous.kind is None and _ours_by_construction(out):
            claim.adopt(*every)
        claim.check_writable(targets, replace=force, hint="pass --force to rebuild it")
    except BaseException:
        claim.abandon()
        raise
    return claim


def build_digest(core_source: Path, runtime: str, runtime_lib: Path | None) -> str:
    """The digest of everything an FMU is made from: the core's sources (with the presets'
    parameter values, uvms/presets.py, and every parameter default), the FMI layer, the
    slaves (uvms.kinds, among the core), this build code, the runtime's library (its C
    sources, compiler and Python: ``compile_runtime``'s name), the project's dependency
    bounds and the versions of Python and of the packages the build bundles or runs. A
    (preset, kind) adds itself (``_fmu_digest``)."""
    import hashlib
    import importlib.metadata as md
    h = hashlib.sha256()
    for tree, pattern in ((core_source, "*.py"), (FMU_SOURCES / "uvms_fmi", "*.py")):
        for f in sorted(tree.rglob(pattern)):
            if "__pycache__" not in f.parts:
                h.update(f.relative_to(tree).as_posix().encode() + b"\0" + f.read_bytes())
    for f in [Path(__file__), Path(__file__).with_name("_build_worker.py")]:
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    h.update("\n".join(dependency_bounds()).encode())
    versions = [sys.version, runtime, runtime_lib.name if runtime_lib else ""]
    for pkg in (*FMU_PACKAGES, "pythonfmu", "fmpy"):
        try:
            versions.append(f"{pkg}={md.version(pkg)}")
        except md.PackageNotFoundError:
            versions.append(f"{pkg}=?")
    h.update("|".join(versions).encode())
    return h.hexdigest()


def _fmu_digest(common: str, preset: str, kind: str) -> str:
    import hashlib
    return hashlib.sha256(f"{common}|{preset}|{kind}".encode()).hexdigest()[:20]


def built_digest(fmu: Path) -> str | None:
    """The build digest stored in an FMU (None: no FMU there, not a zip, or built before
    the digest was stored)."""
    from .input_files import MAX_FMU_BYTES, UnusableFile, check_regular
    try:
        check_regular(fmu, "FMU", MAX_FMU_BYTES)    # a FIFO or a device is not opened
        with zipfile.ZipFile(fmu) as z:
            return z.read(DIGEST_ENTRY).decode().strip()
    except (OSError, KeyError, zipfile.BadZipFile, UnicodeDecodeError, UnusableFile):
        return None


def build(presets=PRESET_NAMES, out: str | Path = DEFAULT_FMU_DIR,
          kinds=tuple(KINDS), log=print, runtime: str = "uvms",
          core_source: str | Path | None = None, force: bool = False) -> list[BuiltFMU]:
    """Build every (preset, kind) FMU into ``out/<preset>/<kind>.fmu``; validate each.
    ``runtime``: "uvms" (the project's native layer, default) or "pythonfmu" (pythonfmu's
    prebuilt binary: also win64, but see the README's known issues). ``core_source``: the
    core package to bundle (default: this checkout's ``uvms``; e.g. an edited copy).
    An FMU already there and current (the digest stored in it, ``build_digest``, equals
    this build's) is kept and named in the log, unless ``force``; a stale one is rebuilt if
    the folder's marker lists it as built by uvms-cosim, and a file it does not list is
    never replaced (``claim_fmu_folder``: checked before anything is built). Returns the
    FMUs built."""
    if runtime not in RUNTIMES:
        raise ValueError(f"runtime = {runtime!r}: allowed values are "
                         + ", ".join(repr(r) for r in RUNTIMES))
    for p in presets:
        if p not in PRESETS:
            raise ValueError(f"preset = {p!r} is unknown; allowed: {sorted(PRESETS)}")
    for k in kinds:
        if k not in KINDS:
            raise ValueError(f"FMU kind = {k!r} is unknown; allowed: {sorted(KINDS)}")
    runtime_lib = compile_runtime() if runtime == "uvms" else None
    t0 = time.perf_counter()
    common = build_digest(Path(core_source) if core_source else CORE_SOURCE, runtime,
                          runtime_lib)
    current = [] if force else [
        (p, k) for p in presets for k in kinds
        if built_digest(Path(out) / p / f"{k}.fmu") == _fmu_digest(common, p, k)]
    todo = [(p, k) for p in presets for k in kinds if (p, k) not in current]
    # a stale FMU of ours is rebuilt (bringing the folder up to date is the build's own
    # work), a current one only with --force; a file the marker does not list: never
    claim = claim_fmu_folder(out, presets, kinds, force=True,
                             targets=[f"{p}/{k}.fmu" for p, k in todo])
    try:
        for p, k in current:
            log(f"current {claim.path / p / f'{k}.fmu'} (built from these sources: kept; "
                "--force rebuilds)")
        if not todo:
            log(f"{len(current)} FMUs current, none built "
                f"({time.perf_counter() - t0:.1f} s; --force rebuilds)")
            return []
        return _build(todo, current, claim, log, runtime, runtime_lib, core_source,
                      common, t0)
    except BaseException:
        claim.abandon()
        raise
    finally:
        claim.release()


def _build(todo, current, claim, log, runtime, runtime_lib, core_source, common,
           t0) -> list[BuiltFMU]:
    from .atomic import atomic_write
    out = claim.path
    presets = tuple(dict.fromkeys(p for p, _ in todo))
    with tempfile.TemporaryDirectory(prefix="uvms-build-") as tmp:
        stage = Path(tmp)
        ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
        shutil.copytree(Path(core_source) if core_source else CORE_SOURCE, stage / "uvms",
                        ignore=ignore)
        shutil.copytree(FMU_SOURCES / "uvms_fmi", stage / "uvms_fmi", ignore=ignore)
        tag = bundle_tag(stage)
        core, layer = f"uvms_{tag}", f"uvms_fmi_{tag}"
        os.rename(stage / "uvms", stage / core)
        os.rename(stage / "uvms_fmi", stage / layer)
        for f in [*(stage / core).rglob("*.py"), *(stage / layer).glob("*.py")]:
            f.write_text(_rename_imports(f.read_text(), core, layer))
        jobs = []
        for preset, kind in todo:
            mid = model_identifier(kind, preset)
            # module name != class name: with equal names a second instance of the FMU
            # in one process fails to find its class (pythonfmu 0.7.0, measured); the
            # bundle's digest in it: FMUs of two builds import their own slave modules
            script = f"{mid}_slave_{tag.rsplit('_', 1)[1]}.py"
            (stage / script).write_text(
                _rename_imports(slave_source(kind, preset), core, layer))
            dest = stage / "out" / preset / f"{kind}.fmu"
            dest.parent.mkdir(parents=True, exist_ok=True)
            jobs.append({"script": script, "dest": str(dest), "kind": kind,
                         "preset": preset, "mid": mid})
        (stage / "jobs.json").write_text(json.dumps({"jobs": jobs, "presets": list(presets),
                                                     "core": core, "layer": layer}))
        env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
        env.update(PYTHONPATH=str(stage), NUMBA_CPU_NAME="generic", PYTHONDONTWRITEBYTECODE="1")
        # the worker by its path (this checkout's, whatever package is installed), -P: its
        # folder is not put on sys.path (only the stage is)
        r = subprocess.run([sys.executable, "-P", str(Path(__file__).with_name(
            "_build_worker.py")), str(stage)], cwd=stage, env=env, capture_output=True,
            text=True)
        if r.returncode != 0:
            raise BuildError(f"pythonfmu build failed:\n{r.stdout}\n{r.stderr}")
        # the same cache for this machine's CPU: a host that imported numba before the FMU
        # (a Dask worker, this orchestrator) compiles for its own CPU, not the generic one;
        # numba keeps both entries in each index (other CPUs compile at the first step)
        env_host = {k: v for k, v in env.items() if k != "NUMBA_CPU_NAME"}
        r = subprocess.run([sys.executable, "-P", str(Path(__file__).with_name(
            "_build_worker.py")), str(stage), "--warm-only"], cwd=stage, env=env_host,
            capture_output=True, text=True)
        if r.returncode != 0:
            raise BuildError(f"warming the compile cache failed:\n{r.stdout}\n{r.stderr}")
        info = json.loads((stage / "built.json").read_text())
        # every package folder's cache (the core's kernels and the L1 law's, in control/)
        cache = sorted((stage / core).glob("**/__pycache__/*.nb[ic]"))
        # with the digest of the sources it was made from (uvms._jit: a cache whose
        # digest differs is dropped at import)
        from uvms._jit import SOURCES_MARKER
        cache += sorted((stage / core).glob(f"__pycache__/{SOURCES_MARKER}"))
        extra = [(f"resources/{f.relative_to(stage).as_posix()}", f) for f in cache]
        import numba
        tool = (f"uvms-cosim build: uvms {uvms.__version__} as {core}, numba "
                f"{numba.__version__}, {len(cache)} compile-cache files for "
                f"NUMBA_CPU_NAME=generic and the build host CPU, runtime {runtime}")
        (stage / "requirements.txt").write_text(_requirements())
        from fmpy.validation import validate_fmu
        built = []
        for job in jobs:
            fmu = Path(job["dest"])
            with zipfile.ZipFile(fmu) as z:
                md = z.read("modelDescription.xml")
            md = postprocess_model_description(
                md, _units_and_descriptions(job["kind"], job["preset"]), tool,
                COMPONENTS[job["kind"]].INITIAL_OUTPUTS_READ_INPUTS)
            digest = stage / f"{job['mid']}_digest.txt"
            digest.write_text(_fmu_digest(common, job["preset"], job["kind"]) + "\n")
            files = (extra if info["uses_numba"][job["kind"]] else []) + [
                ("resources/requirements.txt", stage / "requirements.txt"),
                (DIGEST_ENTRY, digest)]
            replace, drop = {}, ()
            if runtime_lib is not None:
                # pythonfmu's win64 DLL is its own native layer, not this runtime (and was
                # never run by a test): no Windows binary rather than a different one
                drop = ("binaries/win64/",)
                manifest = stage / f"{job['mid']}_runtime.txt"
                manifest.write_text("".join(f"{k}={v}\n" for k, v in {
                    **_python_manifest(), "adapter": f"{layer}.native",
                    "module": job["script"].removesuffix(".py"),
                    "class": job["mid"], "guid": ET.fromstring(md).get("guid")}.items()))
                files.append(("resources/uvms_runtime.txt", manifest))
                replace[f"binaries/linux64/{job['mid']}.so"] = runtime_lib
            _rewrite(fmu, md, files, replace, drop)
            problems = validate_fmu(str(fmu))
            if problems:
                raise BuildError(f"{fmu.name} ({job['preset']}): fmpy validate: {problems}")
            claim.make_dir(job["preset"])
            target = out / job["preset"] / f"{job['kind']}.fmu"
            # listed in the folder's marker, written atomically (a running run keeps the
            # FMU it opened)
            atomic_write(target, lambda tmp, src=fmu: shutil.copyfile(src, tmp))
            built.append(BuiltFMU(target, job["kind"], job["preset"], job["mid"]))
            log(f"built {target}  ({job['mid']}, {size_text(target.stat().st_size)}, "
                "validated)")
    log(f"{len(built)} FMUs built in {time.perf_counter() - t0:.1f} s"
        + (f", {len(current)} current kept" if current else ""))
    return built
