"""An FMU in its own process: ``[units.<name>] isolate = true`` (or a controller's).

``IsolatedInstance`` has the surface of ``fmi.Instance`` that the units use, but the FMU's
binary is loaded by a small server process (``native/iso_server.c``) and every FMI call is
forwarded to it over one shared-memory page (``native/iso_channel.h``). The host side is
``native/iso_proxy.c``: its ``iso_set_real``/``iso_get_real``/``iso_do_step`` have the
signatures of ``fmi2SetReal``/``fmi2GetReal``/``fmi2DoStep`` with the page as the
component, so the master's compiled loop calls them by address like any FMU's functions
(``native_calls``). Both are compiled here with ``cc`` on first use, cached by the digest
of their sources (``build/isolation`` in the checkout, else a private temporary folder).

What isolation buys:
* a crash of the FMU (segfault, abort, exit) ends its process only: the call returns
  ``ISO_DIED`` and the run fails with ``<instance> at t = ... s: the FMU's process died
  (signal 11 SIGSEGV) in fmi2DoStep``, everything computed before kept (``ProcessDied``);
* a call that hangs can be ended: at the run's deadline (``guard``), or 0.5 s after
  SIGINT/SIGTERM/SIGHUP, the proxy kills the server and the call returns ``ISO_STOPPED``
  (``Abandoned``). The proxy sees a signal through the pipe Python's C-level handler
  writes to (``signal.set_wakeup_fd``), which works while the compiled loop holds the GIL.

What it costs: one round trip per step of the unit (the ``fmi2SetReal`` before a step is
sent with it, the outputs are read right after it), a few microseconds while both sides
spin (BENCHMARKS.md); the server spins up to 200 µs after each call before it sleeps, so
an isolated unit keeps a core busy while the master steps quickly. Not available: the FMU
state functions (get/set/serialise; nothing of a run uses them) and Python-layer FMUs
whose binary needs a Python host (pythonfmu's own layer: ``undefined symbol:
_Py_NoneStruct`` when the server loads it).
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import mmap
import os
import signal
import struct
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import numpy as np

from .fmi import (ERROR, FATAL, INT32_MAX, INT32_MIN, MESSAGES, WARNING, FMUError, Port,
                  extracted, signal_names)
from .fmu_file import FMUFileError, check_fmu

NATIVE = Path(__file__).with_name("native")
SOURCES = ("iso_channel.h", "iso_proxy.c", "iso_server.c")
#: the statuses the proxy adds to FMI's (native/iso_channel.h)
ISO_DIED, ISO_STOPPED, ISO_BROKEN = 16, 17, 18
#: requests (native/iso_channel.h, enum iso_op)
(ISO_NONE, ISO_INSTANTIATE, ISO_SETUP, ISO_ENTER_INIT, ISO_EXIT_INIT, ISO_SET_REAL,
 ISO_GET_REAL, ISO_SET_INTEGER, ISO_GET_INTEGER, ISO_SET_BOOLEAN, ISO_DO_STEP, ISO_RESET,
 ISO_TERMINATE, ISO_FREE, ISO_QUIT) = range(15)
OP_NAMES = {ISO_INSTANTIATE: "fmi2Instantiate", ISO_SETUP: "fmi2SetupExperiment",
            ISO_ENTER_INIT: "fmi2EnterInitializationMode",
            ISO_EXIT_INIT: "fmi2ExitInitializationMode", ISO_SET_REAL: "fmi2SetReal",
            ISO_GET_REAL: "fmi2GetReal", ISO_SET_INTEGER: "fmi2SetInteger",
            ISO_GET_INTEGER: "fmi2GetInteger", ISO_SET_BOOLEAN: "fmi2SetBoolean",
            ISO_DO_STEP: "fmi2DoStep", ISO_RESET: "fmi2Reset",
            ISO_TERMINATE: "fmi2Terminate", ISO_FREE: "fmi2FreeInstance"}
#: how the server ended (iso_ended): killed by the proxy, else waitid's si_code
KILLED_HERE = -1
#: seconds a closing server is given to quit before it is killed
QUIT_WAIT = 2.0


class ProcessDied(FMUError):
    """The isolated FMU's process ended during a call (crash, kill, exit)."""

    def __init__(self, instance, call, time, how: str, messages):
        super().__init__(instance, call, ISO_DIED, time, messages)
        self.text = f"the FMU's process died ({how}) in {call}"
        if messages:
            self.text += ": " + "; ".join(messages)
        self.args = (f"{instance}: {self.text}",)


class Abandoned(FMUError):
    """A call of an isolated FMU was still running at the run's deadline or after a signal:
    its process was killed. ``why``: ``timeout`` or the signal's name."""

    def __init__(self, instance, call, time, why: str):
        super().__init__(instance, call, ISO_STOPPED, time, [])
        self.why = why
        when = ("at the run's timeout" if why == "timeout"
                else f"0.5 s after {why}")
        self.text = f"{call} was still running {when}; the FMU's process was killed"
        self.args = (f"{instance}: {self.text}",)


# ---- the native side ---------------------------------------------------------------------
class IsolationError(RuntimeError):
    """The proxy or the server cannot be compiled here (no C compiler)."""


def _cache_dir() -> Path:
    from .defaults import STATE_ROOT
    root = STATE_ROOT / "isolation"
    try:
        root.mkdir(parents=True, exist_ok=True)
        if os.access(root, os.W_OK):
            return root
    except OSError:
        pass
    return Path(tempfile.mkdtemp(prefix="uvms-isolation-"))


def compile_natives() -> tuple[Path, Path]:
    """(the proxy library, the server executable), compiled once per source digest."""
    cc = os.environ.get("CC", "cc")
    flags = {"proxy": ["-shared", "-fPIC", "-fvisibility=hidden", "iso_proxy.c"],
             "server": ["iso_server.c", "-pthread", "-ldl"]}
    h = hashlib.sha256(repr((cc, flags)).encode())
    for name in SOURCES:
        h.update((NATIVE / name).read_bytes())
    digest = h.hexdigest()[:16]
    cache = _cache_dir()
    proxy, server = cache / f"iso_proxy-{digest}.so", cache / f"iso_server-{digest}"
    jobs = [(proxy, flags["proxy"]), (server, flags["server"])]
    for out, args in jobs:
        if out.is_file():
            continue
        tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
        cmd = [cc, "-O2", "-Wall", *args, "-o", str(tmp)]
        try:
            r = subprocess.run(cmd, cwd=NATIVE, capture_output=True, text=True)
        except OSError as exc:
            raise IsolationError(f"isolate = true needs a C compiler ({cc!r}: {exc}); "
                                 "install gcc or set CC") from None
        if r.returncode:
            raise IsolationError(f"compiling the isolation {out.name} failed "
                                 f"({' '.join(cmd)}):\n{r.stderr}")
        os.replace(tmp, out)
    return proxy, server


_LIB = None
_SERVER: Path | None = None


def library():
    """The proxy, loaded once per process (compiled if needed)."""
    global _LIB, _SERVER
    if _LIB is None:
        proxy, _SERVER = compile_natives()
        lib = ctypes.CDLL(str(proxy))
        vp, sz, i32 = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int
        sigs = {"iso_watch": ([i32], None), "iso_set_deadline": ([ctypes.c_double], None),
                "iso_size_for": ([ctypes.c_uint64], sz),
                "iso_init": ([vp, ctypes.c_uint64], None), "iso_attach": ([vp, i32], None),
                "iso_ended": ([vp, ctypes.POINTER(i32)], i32),
                "iso_failed_op": ([vp], i32), "iso_call": ([vp, i32], i32),
                "iso_set_real": ([vp, vp, sz, vp], i32),
                "iso_get_real": ([vp, vp, sz, vp], i32),
                "iso_do_step": ([vp, ctypes.c_double, ctypes.c_double, i32], i32),
                "iso_ints": ([vp, i32, vp, sz, vp], i32),
                "iso_instantiate": ([vp, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p,
                                     i32], i32),
                "iso_setup": ([vp, ctypes.c_double, i32, ctypes.c_double], i32),
                "iso_take_messages": ([vp, ctypes.c_char_p, sz,
                                       ctypes.POINTER(ctypes.c_uint64)], sz)}
        for name, (args, res) in sigs.items():
            f = getattr(lib, name)
            f.argtypes, f.restype = args, res
        _LIB = lib
    return _LIB


@contextlib.contextmanager
def guard(deadline: float | None):
    """While a run with isolated units steps: a call still running at ``deadline``
    (``time.monotonic()`` seconds, None: none) or 0.5 s after SIGINT/SIGTERM/SIGHUP is
    abandoned (its server killed). Signals are seen only where Python handles them (the
    caller's ``Interrupts``) and in the main thread (``signal.set_wakeup_fd``); elsewhere
    (a campaign's worker thread) only the deadline applies."""
    lib = library()
    lib.iso_set_deadline(float(deadline or 0.0))
    pipe, old = None, None
    if threading.current_thread() is threading.main_thread():
        pipe = os.pipe()
        for fd in pipe:
            os.set_blocking(fd, False)
        old = signal.set_wakeup_fd(pipe[1], warn_on_full_buffer=False)
        lib.iso_watch(pipe[0])
    try:
        yield
    finally:
        lib.iso_set_deadline(0.0)
        if pipe is not None:
            lib.iso_watch(-1)
            signal.set_wakeup_fd(old)
            for fd in pipe:
                os.close(fd)


def _how(kind: int, code: int) -> str:
    if kind in (os.CLD_KILLED, os.CLD_DUMPED):
        try:
            name = signal.Signals(code).name
        except ValueError:
            name = "unknown"
        return f"signal {code} {name}" + (", core dumped" if kind == os.CLD_DUMPED else "")
    return f"exit code {code}" if code >= 0 else "ended"


# ---- one instance ------------------------------------------------------------------------
class IsolatedInstance:
    """One FMU instance in its own process, with ``fmi.Instance``'s interface (names, ports,
    the bound per-step calls, ``native_calls``, life cycle, messages, ``check``). The state
    functions (``get_state`` ...) are not offered."""

    def __init__(self, fmu_path: str, name: str, *, logging_on: bool = True):
        self.name = name
        self.path = str(fmu_path)
        self.md = check_fmu(self.path).model_description    # FMUFileError if unusable
        import zipfile
        import zlib
        try:
            self.unzip_dir = str(Path(extracted(self.path)).resolve())
        except (zipfile.BadZipFile, zlib.error, EOFError) as exc:
            raise FMUFileError(self.path, f"cannot extract it: {exc}") from None
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.dead = False
        self.time: float | None = None
        self.process = None
        self._lib = lib = library()
        import fmpy
        ident = self.md.coSimulation.modelIdentifier
        binary = Path(self.unzip_dir, "binaries", fmpy.platform,
                      ident + fmpy.sharedLibraryExtension)
        cap = max(1, len(self.md.modelVariables))
        size = lib.iso_size_for(cap)
        fd = os.memfd_create(f"uvms-iso-{name}", 0)
        try:
            os.ftruncate(fd, size)
            self._map = mmap.mmap(fd, size, mmap.MAP_SHARED)
            self._anchor = ctypes.c_char.from_buffer(self._map)
            self.page = ctypes.addressof(self._anchor)
            lib.iso_init(self.page, cap)
            self.process = subprocess.Popen([str(_SERVER), str(fd), str(binary)],
                                            pass_fds=(fd,), stdin=subprocess.DEVNULL)
        finally:
            os.close(fd)
        lib.iso_attach(self.page, self.process.pid)
        MESSAGES.pop(name, None)
        try:
            self.check(lib.iso_call(self.page, ISO_NONE), "fmi2Instantiate")   # loads it
            resources = Path(self.unzip_dir, "resources").as_uri()
            status = lib.iso_instantiate(self.page, name.encode(), self.md.guid.encode(),
                                         resources.encode(), int(bool(logging_on)))
            self.check(status, "fmi2Instantiate")
        except FMUError:
            self.dead = True
            self._end()
            raise

    # ---- names and messages --------------------------------------------------------------
    def names(self, signal_name: str) -> list[str]:
        return signal_names(self.vr, signal_name, self.name)

    def port(self, *signals: str) -> Port:
        return Port([self.vr[n] for s in signals for n in self.names(s)])

    def _take_messages(self) -> None:
        if self.process is None:
            return
        size = 1 << 16
        buf = ctypes.create_string_buffer(size)
        dropped = ctypes.c_uint64(0)
        n = self._lib.iso_take_messages(self.page, buf, size, ctypes.byref(dropped))
        raw, at, out = buf.raw[:n], 0, MESSAGES[self.name]
        while at + 4 <= n:
            (status,) = struct.unpack_from("<i", raw, at)
            c_end = raw.index(b"\0", at + 4)
            m_end = raw.index(b"\0", c_end + 1)
            out.append((status, raw[at + 4:c_end].decode(errors="replace"),
                        raw[c_end + 1:m_end].decode(errors="replace")))
            at = m_end + 1

    def messages(self) -> list[str]:
        self._take_messages()
        return [m for _, _, m in MESSAGES.get(self.name, [])]

    # ---- status ------------------------------------------------------------------------------
    def check(self, status: int, call: str) -> int:
        """As ``fmi.Instance.check``; a dead server is ``ProcessDied``, an abandoned call
        ``Abandoned`` (both mark the instance dead). ``call``: the caller's name of it,
        replaced by the one that failed when a deferred fmi2SetReal did."""
        if status <= WARNING:
            return status
        self.dead = True if status >= ERROR else self.dead
        failed = self._lib.iso_failed_op(self.page) if self.process is not None else 0
        if status < ISO_DIED and failed == ISO_SET_REAL and call != "fmi2SetReal":
            call = f"fmi2SetReal (sent with {call})"
        if status == ISO_DIED:
            code = ctypes.c_int(0)
            kind = self._lib.iso_ended(self.page, ctypes.byref(code))
            self._reap()
            raise ProcessDied(self.name, call, self.time, _how(kind, code.value),
                              [m for st, _, m in self._logged() if st > WARNING])
        if status == ISO_STOPPED:
            code = ctypes.c_int(0)
            self._lib.iso_ended(self.page, ctypes.byref(code))
            self._reap()
            why = "timeout" if code.value == 1 else signal.Signals(code.value).name
            raise Abandoned(self.name, call, self.time, why)
        if status == ISO_BROKEN:
            raise FMUError(self.name, call, FATAL, self.time,
                           ["more values than the FMU has variables, or a damaged channel"])
        raise FMUError(self.name, call, status, self.time, self.messages())

    def _logged(self):
        self._take_messages()
        return MESSAGES.get(self.name, [])

    def _alive(self, call: str) -> None:
        if self.dead:
            raise FMUError(self.name, call, ERROR, self.time,
                           ["instance already failed; it may only be freed"])

    # ---- life cycle --------------------------------------------------------------------------
    def initialize(self, start_time: float = 0.0, parameters: dict | None = None,
                   stop_time: float | None = None, before_exit=None) -> None:
        self.enter_initialization(start_time, stop_time)
        for name, value in (parameters or {}).items():
            self.set(name, value)
        if before_exit is not None:
            before_exit()
        self.exit_initialization()

    def enter_initialization(self, start_time: float = 0.0,
                             stop_time: float | None = None) -> None:
        self._alive("initialize")
        self.time = start_time
        self.check(self._lib.iso_setup(self.page, start_time, int(stop_time is not None),
                                       stop_time or 0.0), "fmi2SetupExperiment")
        self.check(self._lib.iso_call(self.page, ISO_ENTER_INIT),
                   "fmi2EnterInitializationMode")

    def exit_initialization(self) -> None:
        self.check(self._lib.iso_call(self.page, ISO_EXIT_INIT), "fmi2ExitInitializationMode")
        errors = [m for st, _, m in self._logged() if st >= ERROR]
        if errors:
            self.dead = True
            raise FMUError(self.name, "fmi2ExitInitializationMode", ERROR, self.time, errors)

    def set(self, name: str, value) -> None:
        """A scalar or a whole vector signal/parameter by name (Real, Integer, Boolean)."""
        self._alive("set")
        names = self.names(name)
        values = np.atleast_1d(np.asarray(value))
        if values.size != len(names):
            raise ValueError(f"{self.name}.{name}: {values.size} values given, "
                             f"{len(names)} required")
        kind = self.types[names[0]]
        if kind in ("Integer", "Boolean"):
            ints = [int(bool(v)) if kind == "Boolean" else int(v) for v in values]
            for n, v in zip(names, ints):
                if not INT32_MIN <= v <= INT32_MAX:
                    raise ValueError(f"{self.name}.{n} = {v}: outside the range of an "
                                     f"FMI Integer ({INT32_MIN} to {INT32_MAX}); it would "
                                     "be wrapped, not refused, by the C call")
            vr = (ctypes.c_uint32 * len(names))(*[self.vr[n] for n in names])
            buf = (ctypes.c_int32 * len(names))(*ints)
            op, call = ((ISO_SET_BOOLEAN, "fmi2SetBoolean") if kind == "Boolean"
                        else (ISO_SET_INTEGER, "fmi2SetInteger"))
            self.check(self._lib.iso_ints(self.page, op, ctypes.addressof(vr), len(names),
                                          ctypes.addressof(buf)), call)
        else:
            p = Port([self.vr[n] for n in names])
            p.values[:] = values
            self.set_port(p)

    def get(self, name: str) -> np.ndarray:
        p = Port([self.vr[n] for n in self.names(name)])
        return self.get_port(p).copy()

    def set_port(self, p: Port) -> None:
        vr, buf = p.addresses()
        status = self._lib.iso_set_real(self.page, vr, p.n, buf)
        if status > WARNING:
            self.check(status, "fmi2SetReal")

    def get_port(self, p: Port) -> np.ndarray:
        vr, buf = p.addresses()
        status = self._lib.iso_get_real(self.page, vr, p.n, buf)
        if status > WARNING:
            self.check(status, "fmi2GetReal")
        return p.values

    def native_calls(self) -> dict:
        """As ``fmi.Instance.native_calls``: the page is the component, the proxy's
        functions the calls."""
        self._alive("native_calls")
        addr = lambda f: ctypes.cast(f, ctypes.c_void_p).value       # noqa: E731
        lib = self._lib
        return {"component": self.page, "set_real": addr(lib.iso_set_real),
                "get_real": addr(lib.iso_get_real), "do_step": addr(lib.iso_do_step)}

    def writer(self, p: Port, fail=None):
        f, page, (vr, buf), n = self._lib.iso_set_real, self.page, p.addresses(), p.n
        fail = fail or self.check

        def write() -> None:
            status = f(page, vr, n, buf)
            if status > WARNING:
                fail(status, "fmi2SetReal")
        return write

    def reader(self, p: Port, fail=None):
        f, page, (vr, buf), n, values = (self._lib.iso_get_real, self.page, p.addresses(),
                                         p.n, p.values)
        fail = fail or self.check

        def read() -> np.ndarray:
            status = f(page, vr, n, buf)
            if status > WARNING:
                fail(status, "fmi2GetReal")
            return values
        return read

    def stepper(self, fail=None):
        f, page, inst = self._lib.iso_do_step, self.page, self
        fail = fail or self.check

        def step(t: float, h: float) -> None:
            inst.time = t
            status = f(page, t, h, 1)
            if status > WARNING:
                fail(status, "fmi2DoStep")
        return step

    def do_step(self, t: float, h: float) -> None:
        self.stepper()(t, h)

    def reset(self) -> None:
        self._alive("fmi2Reset")
        self._take_messages()
        MESSAGES.pop(self.name, None)
        self.time = None
        self.check(self._lib.iso_call(self.page, ISO_RESET), "fmi2Reset")

    def close(self) -> None:
        """Terminate (if still healthy) and free the instance, then end its process."""
        if self.process is None:
            return
        lib = self._lib
        try:
            if self.process.poll() is None:
                if not self.dead:
                    lib.iso_call(self.page, ISO_TERMINATE)
                lib.iso_call(self.page, ISO_FREE)
                lib.iso_call(self.page, ISO_QUIT)
        finally:
            self.dead = True
            self._end()

    def _reap(self) -> None:
        """The server has ended or was killed: collect it (no zombie left)."""
        try:
            self.process.wait(timeout=QUIT_WAIT)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()

    def _end(self) -> None:
        proc, self.process = self.process, None
        if proc is not None:
            try:
                proc.wait(timeout=QUIT_WAIT)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        anchor = getattr(self, "_anchor", None)
        if anchor is not None:
            del self._anchor
            del anchor
            try:
                self._map.close()
            except BufferError:         # a view still exported: the map goes with it
                pass

    def __del__(self):
        proc = getattr(self, "process", None)
        if proc is not None and proc.poll() is None:
            proc.kill()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


__all__ = ["IsolatedInstance", "ProcessDied", "Abandoned", "guard", "compile_natives",
           "library", "IsolationError"]
