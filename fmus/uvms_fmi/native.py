"""The Python side of uvms-cosim's native FMI runtime (``fmus/runtime/uvms_fmi2.c``).

The runtime imports this module from the FMU's resources and calls ``instantiate``; the
``Bridge`` it returns hands the runtime what it needs to do the per-step work in C:

* ``block_address``, ``n_block``, ``n_inputs``: the slave's signal block (float64, inputs
  then outputs, in value-reference order), which fmi2SetReal/fmi2GetReal copy in C in
  step mode;
* ``kinds``: one byte per value reference (``i`` input, ``o`` output, ``r`` Real
  parameter, ``n`` Integer parameter), for the type and causality checks in C;
* ``pending_address``: an int32 counter of the messages the slave has logged and the
  runtime has not yet forwarded (it calls ``pop_messages`` only when it is non-zero);
* ``kernel_address``, ``kernel_args_address``: the component's compiled step (uvms.steps)
  and its argument table, which fmi2DoStep calls without Python; 0 before initialisation
  and after a failed initialisation or state restore (a refused step leaves them: the
  runtime's state then blocks every further step; it reads them after
  fmi2ExitInitializationMode, fmi2SetFMUstate and fmi2Reset);
* bound methods for everything else (initialisation, parameters, state, reset).

Only the standard library is imported at the top: a missing package (numpy, numba) is
reported by ``instantiate`` with the FMU's requirements file, not as an import error of
this module.
"""

from __future__ import annotations

import importlib
import sys


class _Queue(list):
    """The slave's log queue; every message also counts in the runtime's counter."""

    def __init__(self, counter, items=()):
        super().__init__(items)
        self.counter = counter
        counter[0] = len(self)

    def append(self, item) -> None:
        super().append(item)
        self.counter[0] += 1


def instantiate(module: str, cls: str, instance_name: str, resources: str, guid: str,
                visible: int) -> "Bridge":
    """Import the FMU's slave module and make one instance (raises with a message)."""
    _extend_path(resources)
    _share_bundle(resources)
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        raise RuntimeError(
            f"this FMU needs the Python package {exc.name!r}, which {sys.executable} "
            f"(Python {sys.version.split()[0]}) cannot import: install the packages listed "
            f"in {resources}/requirements.txt for it, or set UVMS_FMU_PYTHON to a Python "
            "executable that has them") from None
    klass = getattr(mod, cls, None)
    if klass is None:
        raise RuntimeError(f"{module} (from {getattr(mod, '__file__', '?')}) has no class "
                           f"{cls}: the FMU's resources are not the ones it was built with")
    return Bridge(klass, dict(instance_name=instance_name, resources=resources,
                              visible=bool(visible)))


def _extend_path(resources: str) -> None:
    """Append the build environment's sys.path entries (uvms_runtime.txt) that exist here
    and this interpreter lacks, when this is the Python the FMU was built with: it then
    finds what the build saw. Appended, so the host's own entries come first; another
    Python (UVMS_FMU_PYTHON, a foreign host) keeps its own packages only."""
    import os
    try:
        with open(os.path.join(resources, "uvms_runtime.txt")) as fh:
            lines = dict(line.rstrip("\n").split("=", 1) for line in fh if "=" in line)
    except OSError:
        return
    # not realpath: two venvs of one base Python differ only by their (symlinked) path
    if os.path.abspath(lines.get("executable", "")) != os.path.abspath(sys.executable):
        return
    for p in lines.get("sys_path", "").split(os.pathsep):
        if p and p not in sys.path and os.path.isdir(p):
            sys.path.append(p)


def _share_bundle(resources: str) -> None:
    """Let the bundle's packages already imported (by an earlier FMU of the same build,
    whose extraction folder a host such as fmpy.simulate_fmu may have deleted since) find
    their not-yet-imported modules in this FMU's copy too: the same sources (the bundle's
    name is their digest), so any copy is the FMU's own code."""
    import os
    layer = __name__.rpartition(".")[0]                  # uvms_fmi_<tag>
    core = "uvms_" + layer[len("uvms_fmi_"):]            # uvms_<tag>
    for name, mod in list(sys.modules.items()):
        if name.split(".")[0] not in (core, layer):
            continue
        paths = getattr(mod, "__path__", None)
        if paths is None:
            continue
        d = os.path.join(resources, *name.split("."))
        if os.path.isdir(d) and d not in paths:
            paths.append(d)


class Bridge:
    """One slave instance as the native runtime sees it."""

    def __init__(self, klass, kwargs: dict):
        import numpy as np
        self._np = np
        self._klass, self._kwargs = klass, kwargs
        self._pending = np.zeros(1, dtype=np.int32)
        self.pending_address = self._pending.ctypes.data
        self._make()
        kinds = []
        for vr in range(len(self.slave.vars)):
            var = self.slave.vars[vr]
            causality = var.causality.name
            if causality in ("input", "output"):
                kinds.append(causality[0])
            else:
                kinds.append("n" if type(var).__name__ == "Integer" else "r")
        self.kinds = "".join(kinds).encode()
        self.n_vars = len(kinds)

    def _make(self) -> None:
        slave = self._klass(**self._kwargs)
        slave._printf_escape = False          # messages reach the logger through "%s"
        slave.log_queue = _Queue(self._pending, slave.log_queue)
        block = slave._block
        if block.dtype != self._np.float64 or not block.flags.c_contiguous:
            raise RuntimeError("the slave's signal block is not contiguous float64")
        self.slave = slave
        self.block_address = block.ctypes.data
        self.n_block = block.size
        self.n_inputs = slave._n_in
        self.do_step = slave.do_step           # fmi2DoStep's Python call (if no kernel)
        self._kernel()

    @property
    def mode(self) -> int:
        """The slave's mode (0 instantiated, 1 initialisation, 2 step), which the runtime's
        fmi2SetFMUstate reads: the slave keeps it, this only passes it on."""
        return self.slave.mode

    def _kernel(self) -> None:
        """Publish the component's compiled step, once it is initialised and sound."""
        from .state import STEP
        slave = self.slave
        c = slave.component
        fn = (c.step_address if slave._failed is None and slave._initialized
              and slave.mode == STEP else 0)
        self.kernel_address = fn
        self.kernel_args_address = c.kernel_args.ctypes.data if fn else 0

    # ---- life cycle ------------------------------------------------------------------
    def setup_experiment(self, start: float, stop: float, tolerance: float) -> bool:
        self.slave.setup_experiment(start, None if stop != stop else stop,
                                    None if tolerance != tolerance else tolerance)
        return True

    def enter_initialization_mode(self) -> bool:
        self.slave.enter_initialization_mode()
        return True

    def exit_initialization_mode(self) -> bool:
        self.slave.exit_initialization_mode()
        self._kernel()
        return self.slave._failed is None

    def terminate(self) -> bool:
        self.slave.terminate()
        return True

    def reset(self) -> bool:
        """A fresh slave (parameters at their defaults); the runtime then reads the new
        block and do_step."""
        self._make()
        return True

    # ---- values (the runtime's slow path: parameters, initialisation mode) ----------
    def get_real(self, vrs) -> list:
        return self.slave.get_real(list(vrs))

    def set_real(self, vrs, values) -> bool:
        self.slave.set_real(list(vrs), list(values))
        return True

    def get_integer(self, vrs) -> list:
        return self.slave.get_integer(list(vrs))

    def set_integer(self, vrs, values) -> bool:
        self.slave.set_integer(list(vrs), list(values))
        return True

    # ---- state (uvms_fmi.state: numbers only, never a pickle) ----------------------
    def get_state(self):
        return self.slave._get_fmu_state()

    def set_state(self, state) -> bool:
        from .state import STEP
        mode = self.slave._set_fmu_state(state)
        self._kernel()
        return mode is not None and (self.slave._failed is None or mode != STEP)

    def serialize(self, state) -> bytes:
        return self.slave._fmu_state_to_bytes(state)

    def deserialize(self, data: bytes):
        """The state in ``data``, or None with the reason logged: every check of
        uvms_fmi.state is made before a number is read, and nothing in the bytes runs."""
        from .state import StateError
        try:
            return self.slave._state_from_bytes(data)
        except StateError as exc:
            self.slave._log(f"fmi2DeSerializeFMUstate: not a state of this FMU: {exc}")
            return None

    # ---- messages --------------------------------------------------------------------
    def pop_messages(self) -> list:
        q = self.slave.log_queue
        out = [(int(m.status), str(m.category), str(m.msg)) for m in q]
        q.clear()
        self._pending[0] = 0
        return out
