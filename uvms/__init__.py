"""uvms: the physics and control core of uvms-cosim (numpy/scipy/numba, no FMI imports).

Conventions (frames, units, state vectors) are stated once in :mod:`uvms.conventions`.
The public entry point is :class:`uvms.Model`.
"""

from .conventions import AttitudeSingularityError
from .model import Model
from .presets import PRESETS, get_preset

__version__ = "0.1.0"

__all__ = ["Model", "AttitudeSingularityError", "PRESETS", "get_preset", "__version__"]
