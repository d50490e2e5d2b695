"""``ComponentSlave``: a pythonfmu FMI 2.0 co-simulation slave around one core component.

Each FMU is a subclass naming its ``COMPONENT`` (a kind of the table ``uvms.kinds``) and a
``PRESET``, which ``uvms-cosim build`` writes once per kind and preset
(``uvms.kinds.slave_source``) under a unique module and class name (the FMI model
identifier, e.g. ``uvms_controller_fbl_mares_0_1_0``); all the work is the component's.

Thin by design: it registers the component's variables (``uvms_fmi.table``), moves values
between FMI and the component's arrays, and turns every failure into a logged message
plus a refusal (``do_step`` returning False: fmi2Discard; a parameter refused at
``exit_initialization_mode``: fmi2Error from the project's runtime), never an exception
(an exception in a pythonfmu callback is ``fmi2Fatal``, after which pythonfmu's layer may
crash the host). The native layer is normally the project's runtime (``native.py``,
``fmus/runtime/``); with pythonfmu's prebuilt one (``--runtime pythonfmu``) this relies
on its measured 0.7.0 behaviour:
* the return value of ``exit_initialization_mode`` is ignored, so a bad parameter is
  logged there and reported by the next ``do_step``;
* log text is used as a printf format by its C++ layer: ``%`` is escaped
  (``_printf_escape``; the project's runtime passes it through "%s");
* ``get_real`` must return a list; ``_fmu_state_to_bytes``/``_from_bytes`` are called on
  the class (class methods here: they need its kind and preset).
"""

from __future__ import annotations

import os
import sys

# Compile numba code for a generic CPU so that the compile cache shipped inside the FMU
# (built the same way) hits on any machine. Only effective if the host has not imported
# numba already (then host-CPU code is compiled, with the same results).
if "numba" not in sys.modules:
    os.environ.setdefault("NUMBA_CPU_NAME", "generic")

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Initial, Fmi2Slave, Fmi2Variability, Integer, Real
from pythonfmu.enums import Fmi2Status

import uvms
from uvms.components import COMPONENTS

from . import state as fmu_state
from .table import variables

#: (pythonfmu's prebuilt layer only; with the project's runtime they just stay unused.)
#: Extra references to the slave module's namespace: one when the FMU class is defined
#: (the module is being imported) and one per instance. pythonfmu 0.7.0's instantiation
#: (its class lookup) releases one reference to the module's ``__dict__`` that it does not
#: own. Measured: after one instance the module's namespace is freed memory, a second
#: instance of the same FMU fails with "module has no attribute ..." (or segfaults), and
#: at interpreter exit the module's deallocation frees the namespace again: glibc aborts
#: with "corrupted double-linked list". The references balance the extra release; they
#: are never given back (a few bytes per instance).
_MODULE_REFS: list = []


class ComponentSlave(Fmi2Slave):
    """Base slave; a concrete FMU subclasses it and sets COMPONENT and PRESET."""

    COMPONENT = ""
    PRESET = ""
    author = "uvms-cosim"
    license = "MIT"
    version = uvms.__version__

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        _MODULE_REFS.append(vars(sys.modules[cls.__module__]))

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        _MODULE_REFS.append(vars(sys.modules[type(self).__module__]))
        self.component = COMPONENTS[self.COMPONENT](self.PRESET)
        self.description = (f"uvms-cosim {self.COMPONENT} ({self.PRESET}), core uvms "
                            f"{uvms.__version__}")
        self._failed: str | None = None
        self._start_time = 0.0
        self._initialized = False
        #: the FMI mode (uvms_fmi.state: INSTANTIATED, INITIALIZATION, STEP): the one
        #: record of it, which the native runtime's bridge and the states read
        self.mode = fmu_state.INSTANTIATED
        self._stale = False
        # the build bundles the core under a name unique to its sources (orchestrator.build):
        # this is the FMU's own code, or an identical copy from another FMU of its build
        self._log(f"core {uvms.__name__} (uvms {uvms.__version__}) from "
                  f"{os.path.dirname(uvms.__file__)}", Fmi2Status.ok)
        self._block = self.component.signal_block
        self._n_in = self.component.n_input_values
        self._setters = []
        table = variables(self.component)
        for var in table:
            self._register(var)
        # the parameters a state holds (uvms_fmi.state), in value-reference order
        self._parameter_refs = [vr for vr, v in enumerate(table) if v.causality == "parameter"]
        self._integer = [v.kind == "integer" for v in table]
        self._n_ints = sum(self._integer[vr] for vr in self._parameter_refs)
        self._n_reals = len(self._parameter_refs) - self._n_ints
        self._getters = [v.getter for v in self.vars.values()]
        self._get_index: dict = {}
        self._set_index: dict = {}

    # ---- registration ------------------------------------------------------------------
    def _register(self, var) -> None:
        c = self.component
        # the array, key and index are bound as default arguments, at registration
        if var.causality in ("input", "output"):
            arr = (c.inputs if var.causality == "input" else c.outputs)[var.key]

            def getter(a=arr, i=var.index):
                return float(a[i])

            def setter(v, a=arr, i=var.index):
                a[i] = v
        elif var.index is None:
            conv = float if var.kind == "real" else int

            def getter(k=var.key, f=conv):
                return f(c.parameters[k])

            def setter(v, k=var.key):
                c.parameters[k] = v
        else:
            arr = c.parameters[var.key]

            def getter(a=arr, i=var.index):
                return float(a[i])

            def setter(v, a=arr, i=var.index):
                a[i] = v
        if var.causality == "output":
            # every output depends on parameters (eta0 ...) or initial inputs: calculated
            # at initialisation (listed in InitialUnknowns by the build)
            fmi_var = Real(var.name, causality=Fmi2Causality.output,
                           variability=Fmi2Variability.continuous,
                           initial=Fmi2Initial.calculated,
                           description=var.description, getter=getter)
            setter = None
        elif var.causality == "input":
            fmi_var = Real(var.name, causality=Fmi2Causality.input,
                           variability=Fmi2Variability.continuous,
                           description=var.description, getter=getter, setter=setter)
        else:
            cls = Real if var.kind == "real" else Integer
            fmi_var = cls(var.name, causality=Fmi2Causality.parameter,
                          variability=Fmi2Variability.fixed, description=var.description,
                          getter=getter, setter=setter)
        self.register_variable(fmi_var)
        self._setters.append(setter)

    # ---- messages ----------------------------------------------------------------------
    #: pythonfmu's own C++ layer uses the text as a printf format; uvms-cosim's runtime
    #: (uvms_fmi.native) passes it through "%s" and sets this False
    _printf_escape = True

    def _log(self, msg: str, status=Fmi2Status.error) -> None:
        msg = str(msg)
        self.log(msg.replace("%", "%%") if self._printf_escape else msg, status)

    # ---- life cycle --------------------------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._start_time = float(start_time)

    def enter_initialization_mode(self):
        self.mode, self._stale = fmu_state.INITIALIZATION, True

    def _refresh_in_init(self) -> None:
        """In initialisation mode, compute the outputs from the parameters and inputs set so
        far, so an importer that reads outputs there (libcosim propagates values between
        FMUs before leaving initialisation mode) sees the initial outputs, not zeros. A
        failure is left to exit_initialization_mode to report."""
        self._stale = False
        if self._failed is None:
            try:
                self.component.initialize(self._start_time)
            except Exception:  # noqa: BLE001 - reported when leaving initialisation mode
                pass

    def exit_initialization_mode(self):
        self.mode = fmu_state.STEP
        if self._failed is not None:
            return True
        try:
            self.component.initialize(self._start_time)
            self._initialized = True
        except Exception as exc:  # noqa: BLE001 - every failure becomes a message
            self._failed = f"initialisation failed: {exc}"
            self._log(f"{self.instance_name}: {self._failed}")
        return True

    def do_step(self, current_time, step_size):
        # a refused step is fmi2Discard, and logged as a Discard
        if self._failed is not None:
            self._log(f"{self.instance_name}: cannot step at t = {current_time!r} s: "
                      f"{self._failed}", Fmi2Status.discard)
            return False
        try:
            if not step_size > 0.0:
                raise ValueError(f"communication step {step_size!r} s: must be > 0")
            self.component.do_step(current_time, step_size)
            return True
        except Exception as exc:  # noqa: BLE001 - the component is left unchanged
            self._log(f"{self.instance_name}: step from t = {current_time!r} s "
                      f"(h = {step_size!r} s) refused: {exc}", Fmi2Status.discard)
            return False

    # ---- vectorised access ----------------------------------------------------------
    # A host repeats the same value-reference lists every step: each list is mapped once to
    # a slice (contiguous) or an index array into the signal block, then reused. The fast
    # paths (two per step) are one dict lookup and one vectorised copy.
    def _block_index(self, vrs, limit: int, cache: dict):
        key = tuple(vrs)
        idx = cache.get(key)
        if idx is None:
            if not key or max(key) >= limit or min(key) < 0:
                return None
            a, b = key[0], key[-1] + 1
            idx = slice(a, b) if key == tuple(range(a, b)) else np.array(key, dtype=np.intp)
            cache[key] = idx
        return idx

    def get_real(self, vrs):
        idx = self._get_index.get(tuple(vrs))
        in_init = self.mode == fmu_state.INITIALIZATION
        if idx is None or in_init:
            if in_init and self._stale:
                self._refresh_in_init()
            idx = self._block_index(vrs, self._block.size, self._get_index)
            if idx is None:                         # parameters (beyond the block)
                return [float(self._getters[vr]()) for vr in vrs]
        return self._block[idx].tolist()

    def set_real(self, vrs, values):
        self._stale = True
        idx = self._set_index.get(tuple(vrs))
        if idx is None:
            idx = self._block_index(vrs, self._n_in, self._set_index)
            if idx is None:                         # parameters, or a bad reference
                self._set_each(vrs, values)
                return
        self._block[idx] = values                   # inputs: one vectorised copy

    def set_integer(self, vrs, values):
        self._stale = True
        self._set_each(vrs, values)

    def _set_each(self, vrs, values):
        for vr, v in zip(vrs, values):
            setter = self._setters[vr] if 0 <= vr < len(self._setters) else None
            if setter is None:
                self._failed = f"variable with value reference {vr} cannot be set"
                self._log(f"{self.instance_name}: {self._failed}")
                continue
            setter(v)

    # ---- state (uvms_fmi.state: numbers only, never a pickle) ----------------------------
    @classmethod
    def state_identity(cls) -> tuple[str, str, str]:
        """(kind, preset, code): whose states this FMU restores."""
        return (cls.COMPONENT, cls.PRESET, uvms.__name__)

    def _get_fmu_state(self):
        return fmu_state.capture(self)

    def _set_fmu_state(self, state) -> int | None:
        """Restore a state (from _get_fmu_state or _fmu_state_from_bytes); returns its mode,
        or None when refused (logged, and the slave is marked failed)."""
        try:
            return fmu_state.restore(self, state)
        except Exception as exc:  # noqa: BLE001 - StateError, or the component refusing
            self._failed = f"state restore failed: {exc}"
            self._log(f"{self.instance_name}: {self._failed}")
            return None

    @classmethod
    def _fmu_state_to_bytes(cls, state) -> bytes:
        return fmu_state.encode(cls.state_identity(), state)

    @classmethod
    def _fmu_state_from_bytes(cls, data: bytes):
        """The arrays of a serialised state, checked (StateError says why not; the sizes
        are checked against the instance's by _set_fmu_state, as pythonfmu's layer calls
        this on the class)."""
        return fmu_state.decode(cls.state_identity(), data)

    def _state_from_bytes(self, data: bytes):
        """The arrays of a serialised state, every check made (header, identity, and the
        layout against this instance's sizes): StateError says why not."""
        return fmu_state.check_layout(self, fmu_state.decode(self.state_identity(), data))
