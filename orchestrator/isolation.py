"""An FMU in its own process: ``[units.<name>] isolate = true`` (or a controller's).

``IsolatedInstance`` is an ``fmi.Instance`` whose FMU's
binary is loaded by a small server process (``native/iso_server.c``) and every FMI call is
forwarded to it over one shared-memory page (``native/iso_channel.h``). The host side is
``native/iso_proxy.c``: its ``iso_set_real``/``iso_get_real``/``iso_do_step`` have the
signatures of ``fmi2SetReal``/``fmi2GetReal``/``fmi2DoStep`` with the page as the
component: they are the instance's ``_set_real``/``_get_real``/``_do_step`` and the page
its component, so everything of ``fmi.Instance`` that steps it (ports, the bound calls,
``native_calls`` for the master's compiled loop) is used as it is. Both are compiled with
``cc`` on first use, once per process, cached by the digest of their sources
(``orchestrator.ccache``: ``build/isolation`` in the checkout, else a private temporary
folder).

What isolation buys:
* a crash of the FMU (segfault, abort, exit) ends its process only: the call returns
  ``ISO_DIED`` and the run fails with ``<instance> at t = ... s: the FMU's process died
  (signal 11 SIGSEGV) in fmi2DoStep``, everything computed before kept (``ProcessDied``);
* a call that hangs can be ended: at the run's deadline (``guard``), or 0.5 s after
  SIGINT/SIGTERM/SIGHUP, the proxy kills the server and the call returns ``ISO_STOPPED``
  (``AbandonedCall``). The proxy sees a signal through the pipe Python's C-level handler
  writes to (``signal.set_wakeup_fd``), which works while the compiled loop holds the GIL.

What it costs: one round trip per step of the unit (the ``fmi2SetReal`` before a step is
sent with it, the outputs are read right after it), a few microseconds while both sides
spin (BENCHMARKS.md); the server spins up to 50 µs after each call before it sleeps
(``ISO_SPIN_S``, native/iso_channel.h), so an isolated unit keeps a core busy while the
master steps quickly. Not available: the FMU
state functions (get/set/serialise; nothing of a run uses them) and Python-layer FMUs
whose binary needs a Python host (pythonfmu's own layer: ``undefined symbol:
_Py_NoneStruct`` when the server loads it).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import mmap
import os
import signal
import struct
import subprocess
import threading
import time
from pathlib import Path

from . import ccache
from .fmi import ERROR, FATAL, MESSAGES, WARNING, FMUError, Instance, extracted, signals_of
from .fmu_file import check_fmu

NATIVE = Path(__file__).with_name("native")
SOURCES = ("iso_channel.h", "iso_proxy.c", "iso_server.c")
#: the statuses the proxy adds to FMI's (native/iso_channel.h)
ISO_DIED, ISO_STOPPED, ISO_BROKEN = 16, 17, 18
#: the stop reason of a call abandoned at the deadline (no signal's number)
ISO_TIMEOUT = 0x100
#: requests (native/iso_channel.h, enum iso_op)
(ISO_NONE, ISO_INSTANTIATE, ISO_SETUP, ISO_ENTER_INIT, ISO_EXIT_INIT, ISO_SET_REAL,
 ISO_GET_REAL, ISO_SET_INTEGER, ISO_SET_BOOLEAN, ISO_DO_STEP, ISO_RESET, ISO_TERMINATE,
 ISO_FREE, ISO_QUIT) = range(14)
#: the requests of the FMI functions called by name (``Instance._call``)
_OPS = {"fmi2EnterInitializationMode": ISO_ENTER_INIT,
        "fmi2ExitInitializationMode": ISO_EXIT_INIT, "fmi2Reset": ISO_RESET,
        "fmi2SetInteger": ISO_SET_INTEGER, "fmi2SetBoolean": ISO_SET_BOOLEAN}
#: seconds a closing server is given (its fmi2Terminate, fmi2FreeInstance, quitting)
#: before it is killed
QUIT_WAIT = 2.0


class ProcessDied(FMUError):
    """The isolated FMU's process ended during a call (crash, kill, exit)."""

    kind = "died"

    def __init__(self, instance, call, time, how: str, messages):
        self.how = how
        super().__init__(instance, call, ISO_DIED, time, messages)

    def reason(self, *, timed: bool = True, messages=None) -> str:
        text = f"the FMU's process died ({self.how}) in {self.call}"
        return text + (": " + "; ".join(self.messages) if self.messages else "")


class AbandonedCall(FMUError):
    """A call of an isolated FMU was still running at the run's deadline or after a signal:
    its process was killed. ``why``: ``timeout`` or the signal's name."""

    kind = "abandoned"

    def __init__(self, instance, call, time, why: str):
        self.why = why
        super().__init__(instance, call, ISO_STOPPED, time, [])

    def reason(self, *, timed: bool = True, messages=None) -> str:
        when = ("at the run's timeout" if self.why == "timeout"
                else f"0.5 s after {self.why}")
        return f"{self.call} was still running {when}; the FMU's process was killed"


# ---- the native side ---------------------------------------------------------------------
class IsolationError(RuntimeError):
    """The proxy or the server cannot be compiled here (no C compiler)."""


@functools.cache
def compile_natives() -> tuple[Path, Path]:
    """(the proxy library, the server executable), compiled once per source digest and
    looked up once per process."""
    cc = os.environ.get("CC", "cc")
    flags = {"proxy": ["-shared", "-fPIC", "-fvisibility=hidden", "iso_proxy.c"],
             "server": ["iso_server.c", "-pthread", "-ldl"]}
    key = ccache.digest(repr((cc, flags)), *((NATIVE / n).read_bytes() for n in SOURCES))
    cache = ccache.folder("isolation")
    out = {"proxy": cache / f"iso_proxy-{key}.so", "server": cache / f"iso_server-{key}"}
    for name, args in flags.items():
        ccache.compile_once(out[name], [cc, "-O2", "-Wall", *args], cwd=NATIVE,
                            error=IsolationError, what=f"the isolation {name}",
                            no_compiler=f"isolate = true needs a C compiler ({cc!r}: "
                                        "{exc}); install gcc or set CC")
    return out["proxy"], out["server"]


@functools.cache
def library():
    """The proxy, loaded once per process (compiled if needed)."""
    proxy, _ = compile_natives()
    lib = ctypes.CDLL(str(proxy))
    vp, sz, i32, f64 = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int, ctypes.c_double
    sigs = {"iso_watch": ([i32], None), "iso_set_deadline": ([f64], None),
            "iso_set_page_deadline": ([vp, f64], None),
            "iso_size_for": ([ctypes.c_uint64], sz),
            "iso_init": ([vp, ctypes.c_uint64], None), "iso_attach": ([vp, i32], None),
            "iso_ended": ([vp, ctypes.POINTER(i32)], i32),
            "iso_failed_op": ([vp], i32), "iso_call": ([vp, i32], i32),
            "iso_set_real": ([vp, vp, sz, vp], i32),
            "iso_get_real": ([vp, vp, sz, vp], i32),
            "iso_do_step": ([vp, f64, f64, i32], i32),
            "iso_ints": ([vp, i32, vp, sz, vp], i32),
            "iso_instantiate": ([vp, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p,
                                 i32], i32),
            "iso_setup": ([vp, f64, i32, f64], i32),
            "iso_take_messages": ([vp, ctypes.c_char_p, sz,
                                   ctypes.POINTER(ctypes.c_uint64)], sz)}
    for name, (args, res) in sigs.items():
        f = getattr(lib, name)
        f.argtypes, f.restype = args, res
    return lib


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
class IsolatedInstance(Instance):
    """One FMU instance in its own process: an ``fmi.Instance`` whose raw calls are the
    proxy's (the page its component). The state functions (``get_state`` ...) are not
    offered."""

    def __init__(self, fmu_path: str, name: str, *, logging_on: bool = True):
        self.name = name
        self.path = str(fmu_path)
        self.process = None
        self.md = check_fmu(self.path).model_description    # FMUFileError if unusable
        self.unzip_dir = str(Path(extracted(self.path)).resolve())   # FMUFileError ...
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.types = {v.name: v.type for v in self.md.modelVariables}
        self.signals = signals_of(self.md)
        self.dead = False
        self.time: float | None = None
        self._lib = lib = library()
        self._set_real, self._get_real, self._do_step = (lib.iso_set_real, lib.iso_get_real,
                                                         lib.iso_do_step)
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
            self._c = self.page = ctypes.addressof(self._anchor)
            lib.iso_init(self.page, cap)
            self.process = subprocess.Popen([str(compile_natives()[1]), str(fd),
                                             str(binary)], pass_fds=(fd,),
                                            stdin=subprocess.DEVNULL)
        finally:
            os.close(fd)
        lib.iso_attach(self.page, self.process.pid)
        MESSAGES.pop(name, None)
        try:
            self.check(lib.iso_call(self.page, ISO_NONE), "loading the FMU's library")
            resources = Path(self.unzip_dir, "resources").as_uri()
            status = lib.iso_instantiate(self.page, name.encode(), self.md.guid.encode(),
                                         resources.encode(), int(bool(logging_on)))
            self.check(status, "fmi2Instantiate")
        except BaseException:
            self.dead = True
            self.close()        # the server told to quit (or killed), not waited for idle
            raise

    # ---- messages ------------------------------------------------------------------------
    def logged(self) -> list[tuple[int, str, str]]:
        """The records the server logged, taken from the page first. Messages the page
        had no room for are said as one warning: ``N messages dropped``."""
        if self.process is not None:
            size = 1 << 16
            buf = ctypes.create_string_buffer(size)
            dropped = ctypes.c_uint64(0)
            n = self._lib.iso_take_messages(self.page, buf, size, ctypes.byref(dropped))
            raw, at, out = buf.raw[:n], 0, MESSAGES[self.name]
            if dropped.value:
                out.append((WARNING, "isolation", f"{dropped.value} messages dropped (the "
                            "channel keeps the latest ones between two reads)"))
            while at + 4 <= n:
                (status,) = struct.unpack_from("<i", raw, at)
                c_end = raw.index(b"\0", at + 4)
                m_end = raw.index(b"\0", c_end + 1)
                out.append((status, raw[at + 4:c_end].decode(errors="replace"),
                            raw[c_end + 1:m_end].decode(errors="replace")))
                at = m_end + 1
        return MESSAGES.get(self.name, [])

    # ---- status ------------------------------------------------------------------------------
    def check(self, status: int, call: str) -> int:
        """As ``fmi.Instance.check``; a dead server is ``ProcessDied``, an abandoned call
        ``AbandonedCall`` (both mark the instance dead). ``call``: the caller's name of
        it, replaced by the one that failed when a deferred fmi2SetReal did."""
        if status <= WARNING:
            return status
        self.dead = True if status >= ERROR else self.dead
        failed = self._lib.iso_failed_op(self.page) if self.process is not None else 0
        if status < ISO_DIED and failed == ISO_SET_REAL and call != "fmi2SetReal":
            call = f"fmi2SetReal (sent with {call})"
        if status in (ISO_DIED, ISO_STOPPED):
            code = ctypes.c_int(0)
            kind = self._lib.iso_ended(self.page, ctypes.byref(code))
            logged = [m for st, _, m in self.logged() if st > WARNING]
            self._reap()
            if status == ISO_DIED:
                raise ProcessDied(self.name, call, self.time, _how(kind, code.value), logged)
            why = ("timeout" if code.value == ISO_TIMEOUT
                   else signal.Signals(code.value).name)
            raise AbandonedCall(self.name, call, self.time, why)
        if status == ISO_BROKEN:
            raise FMUError(self.name, call, FATAL, self.time,
                           ["more values than the FMU has variables, or a damaged channel"])
        raise FMUError(self.name, call, status, self.time, self.messages())

    # ---- the raw calls: requests to the server ---------------------------------------------
    def _setup(self, start_time: float, stop_time: float | None) -> int:
        return self._lib.iso_setup(self.page, start_time, int(stop_time is not None),
                                   stop_time or 0.0)

    def _call(self, name: str, *args) -> int:
        if args:                            # fmi2SetInteger/fmi2SetBoolean (vr, n, values)
            return self._lib.iso_ints(self.page, _OPS[name], *args)
        return self._lib.iso_call(self.page, _OPS[name])

    def _state_call(self, call: str, method: str, *args):
        raise FMUError(self.name, call, ERROR, self.time, [
            "the state functions are not offered for an FMU in its own process "
            "(isolate = true)"])

    @property
    def missing_functions(self) -> list[str]:
        """Not known here (the server loads the library): an empty list."""
        return []

    # ---- the end ---------------------------------------------------------------------------
    def close(self) -> None:
        """Terminate (if still healthy) and free the instance, then end its process. The
        calls are given QUIT_WAIT seconds together (a closing unit is often outside any
        ``guard``): a server still busy then is killed."""
        if self.process is None:
            return
        lib = self._lib
        try:
            if self.process.poll() is None:
                lib.iso_set_page_deadline(self.page, time.monotonic() + QUIT_WAIT)
                if not self.dead:
                    lib.iso_call(self.page, ISO_TERMINATE)
                lib.iso_call(self.page, ISO_FREE)
                lib.iso_call(self.page, ISO_QUIT)
        finally:
            self.dead = True
            self._end()

    def _reap(self) -> None:
        """The server has ended, quit or was killed: collect it (no zombie left)."""
        try:
            self.process.wait(timeout=QUIT_WAIT)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()

    def _end(self) -> None:
        if self.process is not None:
            self._reap()
            self.process = None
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
            proc.wait()


__all__ = ["IsolatedInstance", "ProcessDied", "AbandonedCall", "guard", "compile_natives",
           "library", "IsolationError", "QUIT_WAIT"]
