"""The orchestrator's defaults, written once: every command, module and doc derives them
from here.

Paths are absolute, anchored at the project checkout (the folder holding ``orchestrator/``),
so a command run from any working directory uses the project's FMU folder, not a new
``./build`` where it happens to stand. ``UVMS_COSIM_FMU_DIR`` moves the FMU folder (a shared
read-only install, a CI cache); ``--fmu-dir`` on a command overrides both.
"""

from __future__ import annotations

import os
from pathlib import Path

from uvms.presets import PRESETS as _PRESETS
from uvms.presets import get_preset as _get_preset

#: the project checkout: orchestrator/, fmus/, scenarios/ and build/ live here
PROJECT_ROOT = Path(__file__).resolve().parents[1]
#: where ``uvms-cosim build`` writes the FMUs and every command looks for them
DEFAULT_FMU_DIR = Path(os.environ.get("UVMS_COSIM_FMU_DIR") or PROJECT_ROOT / "build" / "fmus")
#: the scenario files shipped with the project
SCENARIOS_DIR = PROJECT_ROOT / "scenarios"
#: how a run executes its components: ``fmu`` (the built FMUs through fmpy) or ``direct``
#: (the same core components in-process); the first is the default
BACKENDS = ("fmu", "direct")
DEFAULT_BACKEND = BACKENDS[0]
#: the model presets (uvms.presets), in the order commands list them
PRESET_NAMES = tuple(_PRESETS)
#: each preset's name as a reader writes it (figures, tables): the preset's own title
#: (uvms.params.Preset.title), beside its description
PRESET_TITLES = {name: _get_preset(name).title or name for name in PRESET_NAMES}
