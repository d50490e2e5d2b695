"""A thin, fast layer over fmpy's FMI 2.0 co-simulation calls; every status check here.

* One logger callback per process, registered once and kept alive (fmpy's logger proxy
  keeps a single C global: a second registration redirects every instance's messages, and
  a garbage-collected one crashes the host). Messages are kept per instance name.
* ``Instance`` wraps one FMU instance: named vector signals, preallocated value-reference
  and value buffers (``Port``: ``port(*signals)``, then ``set_port``/``get_port``, or the
  bound ``writer(port)``/``reader(port)``/``stepper()`` of a hot loop), raw
  ``fmi2SetReal``/``fmi2GetReal``/``fmi2DoStep`` calls (fmpy's own wrappers add a Python
  call and a status check per call), and ``FMUError`` carrying the instance, the time,
  the status and the FMU's logged messages. Nothing outside this module touches an
  instance's private parts (tests/unit/test_layers.py checks).
* After ``fmi2Error`` or ``fmi2Fatal`` an instance is never called again except to be
  freed (docs/orchestration.md, "Errors"; a second call after fatal crashed hosts).
* No file is extracted before ``fmu_file.check_fmu`` has read it: a corrupt or foreign
  FMU is an ``FMUFileError`` (a ValueError naming the file), not a zip or XML traceback;
  ``fmu_file.extract`` checks every entry again before it writes any, and a write that
  fails (a full TMPDIR, a file-size limit) is an ``ExtractionError`` naming the path.
* A library may leave out the functions its capability flags say it does not support
  (``fmi2GetFMUstate`` .. with ``canGetAndSetFMUstate="false"``, FMI 2.0 §4.3.1): loading
  does not need them (``_Library``: a left-out function answers fmi2Error with a logged
  message), the state calls are refused by the flags before any call, and only the
  functions every run calls (``REQUIRED``) must be there.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import shutil
import stat
import tempfile
from collections import defaultdict

import numpy as np
from fmpy.fmi1 import calloc, free
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2Real,
    fmi2ValueReference,
)
from fmpy.logging import addLoggerProxy

from .fmu_file import check_fmu, extract
from .fmu_interface import group

OK, WARNING, DISCARD, ERROR, FATAL, PENDING = range(6)
#: fmi2Integer is a C int (32 bits on every FMI platform)
INT32_MIN, INT32_MAX = -2**31, 2**31 - 1
STATUS_NAMES = {OK: "ok", WARNING: "warning", DISCARD: "discard", ERROR: "error",
                FATAL: "fatal", PENDING: "pending"}

#: instance name -> list of (status, category, message), filled by the logger callback
MESSAGES: dict[str, list[tuple[int, str, str]]] = defaultdict(list)
_CALLBACKS = None
#: FMU path -> its extraction folder, shared by all instances of that FMU in this process
#: (pythonfmu imports the slave module once per process; a second extraction of the same
#: FMU then fails to find the slave class: measured)
_EXTRACTED: dict[str, str] = {}


#: extraction folders are ``<tmp>/uvms-fmu-<host>-<pid>-<random>``, each holding the
#: marker ``EXTRACTION_MARKER`` (JSON: host, pid, the folder's name), written before the
#: FMU is unpacked into it. Only a folder whose marker says it was made by a process of
#: this host that no longer runs is ever removed: never a folder by its name alone (a
#: user's ``uvms-fmu-backup`` stays), never another host's (a TMPDIR shared between
#: machines), never one whose pid runs (maybe reused by another program)
_PREFIX = "uvms-fmu-"
EXTRACTION_MARKER = ".uvms-cosim-extraction"
_SWEPT = False


def host_name() -> str:
    """This host's name as it appears in extraction folder names."""
    import socket
    return socket.gethostname().replace(os.sep, "_").replace("-", "_") or "host"


def _marker_of(folder: os.DirEntry) -> dict | None:
    """The extraction marker of a folder (None: not one of ours)."""
    import json
    try:
        fd = os.open(os.path.join(folder.path, EXTRACTION_MARKER),
                     os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError:
        return None                  # none, or a symbolic link
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return None
        data = json.loads(os.read(fd, 4096))
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    finally:
        os.close(fd)
    if not isinstance(data, dict) or data.get("folder") != folder.name:
        return None                  # a copied marker belongs to another folder
    pid = data.get("pid")
    if not isinstance(pid, int) or isinstance(pid, bool) or pid <= 0:
        return None
    return data


def remove_stale_extractions(tmp: str | None = None) -> list[str]:
    """Delete the extraction folders of this host's processes that no longer run (a
    killed run leaves one of ~9 MB); returns the folders removed. Done once per process,
    at the first extraction. Only folders named ``uvms-fmu-*`` that carry our marker
    (``EXTRACTION_MARKER``) naming this host and a pid that is not running are removed."""
    tmp = tmp or tempfile.gettempdir()
    host = host_name()
    removed = []
    try:
        entries = list(os.scandir(tmp))
    except OSError:
        return removed
    for e in entries:
        try:
            if not e.name.startswith(_PREFIX) or not e.is_dir(follow_symlinks=False):
                continue
            mark = _marker_of(e)
            if mark is None or mark.get("host") != host or mark["pid"] == os.getpid():
                continue
            try:
                os.kill(mark["pid"], 0)
                continue                 # alive (or another user's): keep
            except ProcessLookupError:
                pass
            except PermissionError:
                continue
            shutil.rmtree(e.path)
            removed.append(e.path)
        except OSError:
            pass
    return removed


def _new_extraction_folder() -> str:
    """A new extraction folder, marked as ours before anything is unpacked into it."""
    import json
    d = tempfile.mkdtemp(prefix=f"{_PREFIX}{host_name()}-{os.getpid()}-")
    try:
        with open(os.path.join(d, EXTRACTION_MARKER), "w") as fh:
            json.dump({"host": host_name(), "pid": os.getpid(),
                       "folder": os.path.basename(d),
                       "note": "an FMU extracted by uvms-cosim; removed at exit, or by the "
                               "next uvms-cosim process once this pid has ended"}, fh)
    except BaseException:
        shutil.rmtree(d, ignore_errors=True)
        raise
    return d


def extracted(path: str) -> str:
    global _SWEPT
    key = os.path.abspath(path)
    if key not in _EXTRACTED:
        if not _SWEPT:
            _SWEPT = True
            remove_stale_extractions()
        d = _new_extraction_folder()
        try:
            _EXTRACTED[key] = extract(key, d)      # every entry checked before
        except BaseException:
            shutil.rmtree(d, ignore_errors=True)
            raise
    return _EXTRACTED[key]


def remove_extracted() -> None:
    """Delete the extraction folders (after every instance is freed)."""
    for d in _EXTRACTED.values():
        shutil.rmtree(d, ignore_errors=True)
    _EXTRACTED.clear()


atexit.register(remove_extracted)


def _logger(env, instance_name, status, category, message):
    # called from C; must never raise
    try:
        MESSAGES[instance_name.decode(errors="replace")].append(
            (int(status), category.decode(errors="replace") if category else "",
             message.decode(errors="replace") if message else ""))
    except Exception:  # noqa: BLE001
        pass


def callbacks() -> fmi2CallbackFunctions:
    """The process-wide callbacks (created and registered with fmpy's proxy once)."""
    global _CALLBACKS
    if _CALLBACKS is None:
        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(_logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        addLoggerProxy(ctypes.byref(cb))
        _CALLBACKS = cb
    return _CALLBACKS


def _hot_calls(dll, python_fmu: bool):
    """(fmi2SetReal, fmi2GetReal, fmi2DoStep) of a loaded FMU library, for the per-step calls.

    fmpy loads the library with ``ctypes.CDLL``, which releases the GIL around every call;
    an FMU with a Python slave (``resources/slavemodule.txt``: the project's runtime and
    pythonfmu's both) takes it back first (``PyGILState_Ensure``), so each call pays a GIL
    hand-over for nothing. For such an FMU the three per-step functions are taken from the
    same library opened with ``ctypes.PyDLL``, which keeps the GIL (measured about 0.5 µs
    less per call here; both layers clear any Python error before they return, so PyDLL's
    error check finds none). Any other FMU keeps fmpy's CDLL functions: its native code
    then runs without the GIL.
    """
    lib = ctypes.PyDLL(dll._name) if python_fmu else dll
    out = []
    for name in ("fmi2SetReal", "fmi2GetReal", "fmi2DoStep"):
        f, ref = getattr(lib, name), getattr(dll, name)
        f.argtypes, f.restype = ref.argtypes, ref.restype
        out.append(f)
    return tuple(out)


#: the functions every run calls: an FMU whose library lacks one cannot be run at all
REQUIRED = ("fmi2Instantiate", "fmi2FreeInstance", "fmi2SetupExperiment",
            "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate",
            "fmi2SetReal", "fmi2GetReal", "fmi2DoStep")
#: the state functions and the capability flag that has to be true for each
STATE_FLAGS = {"fmi2GetFMUstate": "canGetAndSetFMUstate",
               "fmi2SetFMUstate": "canGetAndSetFMUstate",
               "fmi2FreeFMUstate": "canGetAndSetFMUstate",
               "fmi2SerializeFMUstate": "canSerializeFMUstate",
               "fmi2DeSerializeFMUstate": "canSerializeFMUstate"}


class _Missing:
    """A function the FMU's library does not export: called, it logs why and returns
    fmi2Error (fmpy sets ``argtypes``/``restype`` on it as on a ctypes function)."""

    def __init__(self, name: str, instance: str):
        self.name, self.instance = name, instance

    def __call__(self, *args):
        MESSAGES[self.instance].append((ERROR, "logStatusError",
                                        f"the FMU's library has no {self.name}"))
        return ERROR


class _Library:
    """The FMU's loaded library as fmpy sees it, with every function it leaves out a
    ``_Missing`` (fmpy binds all the FMI functions when it loads a library, and a missing
    optional one was an AttributeError: "undefined symbol: fmi2DeSerializeFMUstate")."""

    def __init__(self, dll, instance: str):
        self._dll, self._instance, self.missing = dll, instance, []

    def __getattr__(self, name):
        try:
            return getattr(self._dll, name)
        except AttributeError:
            if not name.startswith("fmi2"):
                raise
            self.missing.append(name)
            stub = _Missing(name, self._instance)
            setattr(self, name, stub)
            return stub


class FMU2LenientSlave(FMU2Slave):
    """fmpy's co-simulation slave loading through ``_Library`` (fmpy picks the FMI version
    by the class name's prefix ``FMU2``)."""

    def _loadFunctions(self) -> None:
        self.dll = _Library(self.dll, self.instanceName)
        super()._loadFunctions()


class FMUError(RuntimeError):
    """An FMU call returned discard, error or fatal (or a pending the master cannot use).

    ``kind``: what a host records it as (the status's name; orchestrator.isolation's
    errors say ``died`` or ``abandoned``), ``why``: for an abandoned call, ``timeout`` or
    the signal's name (None otherwise)."""

    why: str | None = None

    def __init__(self, instance: str, call: str, status: int, time: float | None,
                 messages: list[str]):
        self.instance, self.call, self.status, self.time = instance, call, status, time
        self.messages = messages
        super().__init__(f"{instance}: {self.reason()}")

    @property
    def kind(self) -> str:
        return STATUS_NAMES.get(self.status, "error")

    def reason(self, *, timed: bool = True, messages: list[str] | None = None) -> str:
        """The message without the instance's name (a host that names it itself);
        ``timed``: with the time, ``messages``: these instead of the error's own."""
        at = f" at t = {self.time:.6g} s" if timed and self.time is not None else ""
        messages = messages or self.messages
        text = "; ".join(messages) if messages else "no message logged"
        return f"{self.call} returned {STATUS_NAMES.get(self.status, self.status)}{at}: {text}"


def signals_of(md) -> dict[str, tuple]:
    """Signal -> the variables of its elements, as ``fmu_interface.group`` groups an FMU's
    variables (``x[1]`` .. or ``x[0]`` .. into ``x``; any other name a scalar)."""
    return {s.name: s.names for s in group(md.modelVariables).values()}


class Port:
    """Preallocated value references and values for a group of Real variables."""

    def __init__(self, vrs: list[int]):
        self.n = len(vrs)
        self.refs = tuple(vrs)
        self._vr = (fmi2ValueReference * self.n)(*vrs)
        self._buf = (fmi2Real * self.n)()
        self.values = np.ctypeslib.as_array(self._buf) if self.n else np.zeros(0)

    def addresses(self) -> tuple[int, int]:
        """(value references, values): the addresses of the two buffers, fixed for the
        port's life (for a compiled host loop; ``values`` is the buffer ``values`` views)."""
        return ctypes.addressof(self._vr), ctypes.addressof(self._buf)


class Instance:
    """One FMU instance (co-simulation) with named vector signals."""

    def __init__(self, fmu_path: str, name: str, *, logging_on: bool = True):
        self.name = name
        self.path = str(fmu_path)
        self.md = check_fmu(self.path).model_description    # FMUFileError if unusable
        self.unzip_dir = extracted(self.path)   # FMUFileError, ExtractionError
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.signals = signals_of(self.md)
        MESSAGES.pop(name, None)
        self._slave = FMU2LenientSlave(
            guid=self.md.guid, unzipDirectory=self.unzip_dir,
            modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        lacking = [f for f in REQUIRED if f in self._slave.dll.missing]
        if lacking:
            self.dead = True
            raise FMUError(name, "loading the FMU's library", FATAL, None, [
                f"it lacks {', '.join(lacking)}, which every FMI 2.0 co-simulation FMU "
                "exports"])
        self._set_real, self._get_real, self._do_step = _hot_calls(
            self._slave.dll, python_fmu=os.path.isfile(
                os.path.join(self.unzip_dir, "resources", "slavemodule.txt")))
        self.dead = False      # True after error/fatal: only free from then on
        self.time: float | None = None
        try:
            self._slave.instantiate(loggingOn=logging_on, callbacks=callbacks())
        except Exception:
            self.dead = True
            raise FMUError(name, "fmi2Instantiate", FATAL, None, self.messages()) from None
        self._c = self._slave.component

    # ---- names -------------------------------------------------------------------------
    def names(self, signal: str) -> list[str]:
        """The variables of a signal (``signals``: ``sig[1]``.., ``sig[0]``.., a scalar),
        or the variable itself; KeyError if none."""
        if signal in self.vr:
            return [signal]
        try:
            return list(self.signals[signal])
        except KeyError:
            raise KeyError(f"{self.name}: no variable or vector signal named "
                           f"{signal!r}") from None

    def port(self, *signals: str) -> Port:
        return Port([self.vr[n] for s in signals for n in self.names(s)])

    def messages(self) -> list[str]:
        return [m for _, _, m in self.logged()]

    def logged(self) -> list[tuple[int, str, str]]:
        """The (status, category, message) records logged since instantiation or reset."""
        return MESSAGES.get(self.name, [])

    # ---- status ------------------------------------------------------------------------
    def check(self, status: int, call: str) -> int:
        """The status of ``call``: returned if ok or warning, else FMUError (after error or
        fatal the instance is marked dead: it may only be freed)."""
        if status <= WARNING:
            return status
        if status >= ERROR:
            self.dead = True
        raise FMUError(self.name, call, status, self.time, self.messages())

    def _alive(self, call: str) -> None:
        if self.dead:
            raise FMUError(self.name, call, ERROR, self.time,
                           ["instance already failed; it may only be freed"])

    # ---- life cycle --------------------------------------------------------------------
    def initialize(self, start_time: float = 0.0, parameters: dict | None = None,
                   stop_time: float | None = None, before_exit=None) -> None:
        """setupExperiment, enterInitializationMode, set parameters (and inputs: any
        variable by name), call ``before_exit()`` if given, exitInitializationMode."""
        self.enter_initialization(start_time, stop_time)
        for name, value in (parameters or {}).items():
            self.set(name, value)
        if before_exit is not None:
            before_exit()
        self.exit_initialization()

    def enter_initialization(self, start_time: float = 0.0,
                             stop_time: float | None = None) -> None:
        """fmi2SetupExperiment and fmi2EnterInitializationMode (then set values by name)."""
        self._alive("initialize")
        self.time = start_time
        self.check(self._setup(start_time, stop_time), "fmi2SetupExperiment")
        self.check(self._call("fmi2EnterInitializationMode"), "fmi2EnterInitializationMode")

    def exit_initialization(self) -> None:
        """fmi2ExitInitializationMode. A value the slave rejects when leaving
        initialisation mode is fmi2Error from the project's runtime; pythonfmu's prebuilt
        layer ignores that status, so there it only shows as a logged error: either way it
        is raised here as FMUError rather than left to the first doStep."""
        self.check(self._call("fmi2ExitInitializationMode"), "fmi2ExitInitializationMode")
        errors = [m for st, _, m in self.logged() if st >= ERROR]
        if errors:
            self.dead = True
            raise FMUError(self.name, "fmi2ExitInitializationMode", ERROR, self.time, errors)

    def set(self, name: str, value) -> None:
        """Set a scalar or a whole vector signal/parameter by name (Real, Integer or
        Boolean)."""
        self._alive("set")
        names = self.names(name)
        values = np.atleast_1d(np.asarray(value))
        if values.size != len(names):
            raise ValueError(f"{self.name}.{name}: {values.size} values given, "
                             f"{len(names)} required")
        kind = self.types[names[0]]
        if kind in ("Integer", "Boolean"):
            ints = [(1 if bool(v) else 0) if kind == "Boolean" else int(v) for v in values]
            for n, v in zip(names, ints):
                if not INT32_MIN <= v <= INT32_MAX:
                    raise ValueError(f"{self.name}.{n} = {v}: outside the range of an "
                                     f"FMI Integer ({INT32_MIN} to {INT32_MAX}); it would "
                                     "be wrapped, not refused, by the C call")
            vr = (fmi2ValueReference * len(names))(*[self.vr[n] for n in names])
            buf = (ctypes.c_int * len(names))(*ints)
            call = f"fmi2Set{kind}"
            self.check(self._call(call, vr, len(names), buf), call)
        else:
            p = Port([self.vr[n] for n in names])
            p.values[:] = values
            self.set_port(p)

    def get(self, name: str) -> np.ndarray:
        p = Port([self.vr[n] for n in self.names(name)])
        return self.get_port(p).copy()

    def set_port(self, p: Port) -> None:
        """Send ``p.values`` (fmi2SetReal)."""
        status = self._set_real(self._c, p._vr, p.n, p._buf)
        if status > WARNING:
            self.check(status, "fmi2SetReal")

    def get_port(self, p: Port) -> np.ndarray:
        """Read into ``p.values`` (a view, overwritten by the next read) and return it."""
        status = self._get_real(self._c, p._vr, p.n, p._buf)
        if status > WARNING:
            self.check(status, "fmi2GetReal")
        return p.values

    def native_calls(self) -> dict:
        """The raw per-step entry points, for a host loop compiled outside Python:
        ``component`` (the fmi2Component pointer) and the addresses of the ``fmi2SetReal``,
        ``fmi2GetReal`` and ``fmi2DoStep`` functions this instance calls (the same
        functions ``writer``/``reader``/``stepper`` call). A caller that uses them owns
        the status checks it skips: it passes every status above warning to ``check``
        (with ``time`` set to the communication point of the last doStep) and calls
        nothing of a failed instance again."""
        self._alive("native_calls")
        addr = lambda f: ctypes.cast(f, ctypes.c_void_p).value       # noqa: E731
        return {"component": int(self._c), "set_real": addr(self._set_real),
                "get_real": addr(self._get_real), "do_step": addr(self._do_step)}

    # ---- the raw calls of the life cycle (the status returned, checked by the caller) ---
    def _setup(self, start_time: float, stop_time: float | None) -> int:
        return self._slave.dll.fmi2SetupExperiment(
            self._c, 0, 0.0, start_time, 1 if stop_time is not None else 0, stop_time or 0.0)

    def _call(self, name: str, *args) -> int:
        """The FMI function ``name`` on this instance with ``args``."""
        return getattr(self._slave.dll, name)(self._c, *args)

    # ---- the per-step calls, bound once (a co-simulation master's hot loop) -------------
    # Each is one C call and one status test. A status above warning goes to
    # ``fail(status, call)``, by default ``check`` (FMUError); a host that reports errors
    # its own way passes a function that calls ``check`` and translates the FMUError.
    def writer(self, p: Port, fail=None):
        """``write()``: ``set_port(p)`` with the call and its arguments bound once."""
        f, c, vr, n, buf = self._set_real, self._c, p._vr, p.n, p._buf
        fail = fail or self.check

        def write() -> None:
            status = f(c, vr, n, buf)
            if status > WARNING:
                fail(status, "fmi2SetReal")
        return write

    def reader(self, p: Port, fail=None):
        """``read() -> p.values``: ``get_port(p)`` with the call and its arguments bound."""
        f, c, vr, n, buf, values = self._get_real, self._c, p._vr, p.n, p._buf, p.values
        fail = fail or self.check

        def read() -> np.ndarray:
            status = f(c, vr, n, buf)
            if status > WARNING:
                fail(status, "fmi2GetReal")
            return values
        return read

    def stepper(self, fail=None):
        """``step(t, h)``: ``do_step`` with the call bound once."""
        f, c, inst = self._do_step, self._c, self
        fail = fail or self.check

        def step(t: float, h: float) -> None:
            inst.time = t
            status = f(c, t, h, 1)
            if status > WARNING:
                fail(status, "fmi2DoStep")
        return step

    def reset(self) -> None:
        """fmi2Reset: back to the state after instantiation (parameters at their defaults).
        Not allowed after an error or fatal status (the instance may only be freed)."""
        self._alive("fmi2Reset")
        self.logged()
        MESSAGES.pop(self.name, None)
        self.time = None
        self.check(self._call("fmi2Reset"), "fmi2Reset")

    def do_step(self, t: float, h: float) -> None:
        """fmi2DoStep from t over h (a whole step, no rollback)."""
        self.time = t
        status = self._do_step(self._c, t, h, 1)
        if status > WARNING:
            self.check(status, "fmi2DoStep")

    # ---- state -------------------------------------------------------------------------
    def can(self, call: str) -> bool:
        """The model description's capability flag for a state function is true."""
        return bool(getattr(self.md.coSimulation, STATE_FLAGS[call], False))

    def _state_call(self, call: str, method: str, *args):
        """fmpy's slave ``method`` for the state function ``call``, refused by the flag."""
        from fmpy.fmi1 import FMICallException
        if not self.can(call):     # refused without calling: the instance stays usable
            raise FMUError(self.name, call, ERROR, self.time, [
                f"the FMU declares {STATE_FLAGS[call]}=\"false\": its state cannot be "
                + ("saved or restored" if STATE_FLAGS[call] == "canGetAndSetFMUstate"
                   else "serialized") + "; make a new instance instead"])
        try:
            return getattr(self._slave, method)(*args)
        except FMICallException as exc:
            self.check(exc.status, call)

    def get_state(self):
        self._alive("fmi2GetFMUstate")
        return self._state_call("fmi2GetFMUstate", "getFMUstate")

    def set_state(self, state) -> None:
        self._alive("fmi2SetFMUstate")
        self._state_call("fmi2SetFMUstate", "setFMUstate", state)

    def serialize_state(self, state) -> bytes:
        return bytes(self._state_call("fmi2SerializeFMUstate", "serializeFMUstate",
                                      state))

    def deserialize_state(self, data: bytes):
        return self._state_call("fmi2DeSerializeFMUstate", "deSerializeFMUstate",
                                data)

    def free_state(self, state) -> None:
        self._state_call("fmi2FreeFMUstate", "freeFMUstate", state)

    @property
    def missing_functions(self) -> list[str]:
        """The FMI functions the FMU's library does not export."""
        return list(self._slave.dll.missing)

    def close(self) -> None:
        """Terminate (if still healthy) and free the instance."""
        s = self._slave.dll
        try:
            if not self.dead:
                s.fmi2Terminate(self._c)
            s.fmi2FreeInstance(self._c)
        finally:
            # the shared library stays loaded: pythonfmu's objects live in this interpreter
            self.dead = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
