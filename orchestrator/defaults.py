"""The orchestrator's defaults, written once: every command, module and doc derives them
from here.

Paths are absolute, so a command run from any working directory uses the same FMU folder,
not a new ``./build`` where it happens to stand. Two layouts (docs/install.md):

- a **checkout** (``make``, ``pip install -e``): the FMU sources, the scenarios and the
  campaigns beside ``orchestrator/``; what uvms-cosim writes for itself (the FMUs, the
  compiled runtime and isolation helpers) under the checkout's ``build/``;
- an **installed wheel**: the same files carried as package data under
  ``orchestrator/shipped/`` (pyproject.toml), read-only; what uvms-cosim writes for itself
  under ``$XDG_DATA_HOME/uvms-cosim`` (``~/.local/share/uvms-cosim``), outside the
  environment, whose site-packages may be read-only or shared.

``UVMS_COSIM_FMU_DIR`` moves the FMU folder (a shared read-only install, a CI cache);
``--fmu-dir`` on a command overrides both.
"""

from __future__ import annotations

import os
from pathlib import Path

from uvms.presets import PRESETS as _PRESETS
from uvms.presets import get_preset as _get_preset

_PACKAGE = Path(__file__).resolve().parent
#: True in an installed wheel: the shipped files are package data (orchestrator/shipped/)
INSTALLED = (_PACKAGE / "shipped" / "fmus").is_dir()
#: the folder holding fmus/ (the FMI layer and slave base, the C runtime),
#: scenarios/, campaigns/ and examples/: the checkout, or the wheel's package data
PROJECT_ROOT = _PACKAGE / "shipped" if INSTALLED else _PACKAGE.parent
#: the checkout (a git work tree with pyproject.toml), None in an installed wheel
CHECKOUT = None if INSTALLED else PROJECT_ROOT
#: where uvms-cosim writes for itself: fmus/ (the built FMUs), runtime/ and isolation/
#: (compiled C, cached by digest)
STATE_ROOT = (PROJECT_ROOT / "build" if not INSTALLED else
              Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share")
              / "uvms-cosim")
#: where ``uvms-cosim build`` writes the FMUs and every command looks for them
DEFAULT_FMU_DIR = Path(os.environ.get("UVMS_COSIM_FMU_DIR") or STATE_ROOT / "fmus")
#: the scenario files shipped with the project
SCENARIOS_DIR = PROJECT_ROOT / "scenarios"
#: how a run executes its components: ``fmu`` (the built FMUs through fmpy) or ``direct``
#: (the same core components in-process); the first is the default
BACKENDS = ("fmu", "direct")
DEFAULT_BACKEND = BACKENDS[0]
#: the model presets (uvms.presets), in the order commands list them
PRESET_NAMES = tuple(_PRESETS)
#: each preset's name as a reader writes it (figures, tables): the preset's own title
#: (uvms.physical.Preset.title), beside its description
PRESET_TITLES = {name: _get_preset(name).title or name for name in PRESET_NAMES}
