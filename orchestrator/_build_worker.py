"""Build worker, run by ``orchestrator.build`` in a fresh process inside the staging folder:
pythonfmu builds each slave, then the core's numba kernels are compiled once with every
signature the FMUs use, which writes the compile cache into ``<stage>/uvms/__pycache__``.

argv: the staging folder (holding uvms/, uvms_fmi/, the slave scripts and jobs.json).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def warm_up(presets, core: str) -> None:
    """Call every compiled kernel the components use, for each preset (``core``: the
    bundled core package's name)."""
    import importlib

    import numpy as np

    Model = importlib.import_module(core).Model
    kinds = importlib.import_module(f"{core}.kinds")
    for name in presets:
        m = Model.from_preset(name, current=(0.1, 0.0, 0.0))
        n = m.ndof
        x = np.full(n, 0.1)
        m.step(x, x, x, 1e-3, x)
        m.forward_dynamics(x, x, x)
        m.mass_and_bias(x, x)
        m.drag(x, x)
        m.kinematics(x, x)
        m.energy(x, x)
        m.earth_frame(x, x)
        m.body_frames(x, x)
        # every component's compiled step (the Python call and the C entry point the
        # native runtime calls), with the argument types their FMUs pass (signal-block
        # views, the model's read-only limits), with each parameter set its kind's
        # warm_up names (uvms.kinds: both L1 adaptation laws, a delay of 2 steps)
        for kind, params in ((k.name, p) for k in kinds.KINDS.values() for p in k.warm_up):
            c = kinds.component_class(kind)(name)
            c.set_parameters(params)
            for a in c.inputs.values():
                a[:] = 0.1
            c.initialize(0.0)
            c.do_step(0.0, 1e-3)
            if not c.step_address:
                raise RuntimeError(f"{kind} has no compiled step")


def main(stage: str, warm_only: bool = False) -> int:
    stage_path = Path(stage)
    spec = json.loads((stage_path / "jobs.json").read_text())
    if warm_only:       # a second pass: the same kernels for this process's CPU target
        warm_up(spec["presets"], spec["core"])
        return 0
    from pythonfmu.builder import FmuBuilder

    for job in spec["jobs"]:
        FmuBuilder.build_FMU(
            stage_path / job["script"], dest=job["dest"],
            project_files=[stage_path / spec["core"], stage_path / spec["layer"]],
            needsExecutionTool=False, canGetAndSetFMUstate=True, canSerializeFMUstate=True)
    import importlib
    core = importlib.import_module(spec["core"])
    if not Path(core.__file__).resolve().is_relative_to(stage_path.resolve()):
        print(f"the build imported {spec['core']} from {core.__file__}, not the staged copy",
              file=sys.stderr)
        return 1
    if "uvms" in sys.modules:
        print("the build imported the unbundled uvms: a bundled file still imports it by "
              "that name", file=sys.stderr)
        return 1
    warm_up(spec["presets"], spec["core"])
    # which FMU kinds call compiled kernels (and so need the cache shipped): every kind's
    # step is compiled (uvms.steps)
    uses = {kind: True for kind in importlib.import_module(
        f"{spec['core']}.components").COMPONENTS}
    (stage_path / "built.json").write_text(json.dumps({"uses_numba": uses}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1], "--warm-only" in sys.argv[2:]))
