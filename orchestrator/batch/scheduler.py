"""The address of an existing Dask scheduler (``campaign --scheduler``), checked before
anything is written: the address must read ``tcp://HOST:PORT``, the host must resolve, a
process must accept a connection there and open it the way a Dask server does (it sends
its handshake first: an 8-byte length, then a msgpack table with ``compression``,
``python`` and ``pickle-protocol``). All of it within ``CONNECT_TIMEOUT`` seconds; what is
at the other end otherwise (nothing, a web server, a silent port, other bytes) is named in
a ``SchedulerError`` (a ValueError: bad input, exit 2). ``connect`` then opens the
``distributed.Client`` within the time that is left and turns its failures (a Dask worker's
address, a peer that stops answering) into the same error."""

from __future__ import annotations

import re
import socket
import struct
import threading
import time

from .factors import BatchError

#: seconds from the first probe to a connected client
CONNECT_TIMEOUT = 10.0
#: the longest handshake message a Dask server sends first (it is ~60 bytes)
_MAX_HANDSHAKE = 64 * 1024
EXPECTED = "tcp://HOST:PORT of a Dask scheduler (started with `dask scheduler`; port 8786 " \
           "unless told)"
_ADDRESS = re.compile(r"^(?:(?P<scheme>[A-Za-z][A-Za-z0-9+.-]*)://)?"
                      r"(?P<host>\[[0-9A-Fa-f:.]+\]|[^\s:/\[\]@]+):(?P<port>[0-9]{1,5})/?$")


class SchedulerError(BatchError):
    """``--scheduler`` names no usable Dask scheduler: the message names the address,
    what answered there, and what is expected."""


def _refuse(address: str, why: str) -> SchedulerError:
    return SchedulerError(f"--scheduler {address!r}: {why}; expected {EXPECTED}")


def parse(address: str) -> tuple[str, int]:
    """(host, port) of ``tcp://HOST:PORT`` (``HOST:PORT`` is read as tcp)."""
    m = _ADDRESS.match(address or "")
    if m is None:
        raise _refuse(address, "not an address of the form tcp://HOST:PORT")
    scheme = (m["scheme"] or "tcp").lower()
    if scheme != "tcp":
        raise _refuse(address, f"the scheme {m['scheme'] + '://'!r} is not supported "
                               "(only tcp://)")
    port = int(m["port"])
    if not 1 <= port <= 65535:
        raise _refuse(address, f"port {port} is not a TCP port (1 to 65535)")
    return m["host"].strip("[]"), port


def _resolve(address: str, host: str, port: int, timeout: float) -> list:
    """getaddrinfo in a thread, so a slow resolver cannot hold the command."""
    box: dict = {}

    def look_up():
        try:
            box["ok"] = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        except OSError as exc:
            box["error"] = exc
    t = threading.Thread(target=look_up, daemon=True)
    t.start()
    t.join(timeout)
    if "ok" in box:
        return box["ok"]
    if "error" in box:
        raise _refuse(address, f"the host {host!r} does not resolve "
                               f"({box['error'].strerror or box['error']})")
    raise _refuse(address, f"the host {host!r} did not resolve within {timeout:.0f} s")


def _recv(sock: socket.socket, n: int, deadline: float) -> bytes:
    data = b""
    while len(data) < n:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError
        sock.settimeout(left)
        chunk = sock.recv(n - len(data))
        if not chunk:
            break
        data += chunk
    return data


def _is_handshake(payload: bytes) -> bool:
    try:
        from distributed.protocol import loads
        from distributed.protocol.utils import unpack_frames
        msg = loads(unpack_frames(payload))
    except Exception:  # noqa: BLE001 - any bytes may come back: not a handshake
        return False
    return isinstance(msg, dict) and {"python", "pickle-protocol"} <= set(msg)


def _http(sock: socket.socket, deadline: float) -> bool:
    """Does the silent peer answer an HTTP request (a web server, the Dask dashboard)?"""
    try:
        sock.sendall(b"HEAD / HTTP/1.0\r\n\r\n")
        return _recv(sock, 5, deadline).upper().startswith(b"HTTP/")
    except (OSError, TimeoutError):
        return False


def probe(address: str, timeout: float = CONNECT_TIMEOUT) -> None:
    """Raise SchedulerError unless a Dask server answers at ``address`` within
    ``timeout`` seconds (address, resolution, connection and handshake)."""
    deadline = time.monotonic() + timeout
    host, port = parse(address)
    infos = _resolve(address, host, port, max(0.1, deadline - time.monotonic() - 1))
    family, kind, proto, _, where = infos[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.settimeout(max(0.1, min(5.0, deadline - time.monotonic() - 1)))
        try:
            sock.connect(where)
        except ConnectionRefusedError:
            raise _refuse(address, "the connection was refused (nothing listens on "
                                   f"port {port} of {host})") from None
        except (TimeoutError, socket.timeout):
            raise _refuse(address, f"no answer to a connection within "
                                   f"{sock.gettimeout():.0f} s (a firewall, or no such "
                                   "machine?)") from None
        except OSError as exc:
            raise _refuse(address, f"cannot connect ({exc.strerror or exc})") from None
        # a Dask server sends its handshake at once; keep a second for the HTTP question
        t_conn = time.monotonic()
        wait_until = max(t_conn + 0.1, min(deadline - 1.0, t_conn + 5.0))
        try:
            head = _recv(sock, 8, wait_until)
        except (TimeoutError, socket.timeout):
            what = ("an HTTP server (a web server or a Dask dashboard, usually port 8787)"
                    if _http(sock, min(deadline, time.monotonic() + 1.0))
                    else "a silent port")
            raise _refuse(address, "a process accepted the connection but sent no Dask "
                                   f"handshake within {wait_until - t_conn:.0f} s: "
                                   f"{what}, not a Dask scheduler") from None
        except OSError as exc:
            raise _refuse(address, "the connection was closed before a Dask handshake "
                                   f"({exc.strerror or exc}): not a Dask scheduler") from None
        if len(head) < 8:
            raise _refuse(address, "the connection was closed before a Dask handshake: "
                                   "not a Dask scheduler")
        if head.upper().startswith(b"HTTP/"):
            raise _refuse(address, "an HTTP server answered, not a Dask scheduler")
        (n,) = struct.unpack("<Q", head)
        if not 0 < n <= _MAX_HANDSHAKE:
            raise _refuse(address, f"the peer sent bytes that are not a Dask handshake "
                                   f"(a frame of {n} bytes announced): not a Dask "
                                   "scheduler")
        try:
            payload = _recv(sock, n, deadline)
        except (OSError, TimeoutError):
            payload = b""
        if len(payload) < n or not _is_handshake(payload):
            raise _refuse(address, "the peer sent bytes that are not a Dask handshake: "
                                   "not a Dask scheduler")
    finally:
        sock.close()


def connect(address: str, timeout: float = CONNECT_TIMEOUT):
    """A ``distributed.Client`` of the scheduler at ``address`` (``probe`` first), within
    ``timeout`` seconds in all."""
    t0 = time.monotonic()
    probe(address, timeout)
    from distributed import Client
    left = max(2.0, timeout - (time.monotonic() - t0))
    try:
        return Client(address, timeout=f"{left:.1f}s")
    except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, a worker's TypeError
        text = " ".join(str(exc).split())[:200] or type(exc).__name__
        raise _refuse(address, "a Dask server answered but did not take a client "
                               f"({type(exc).__name__}: {text}; a worker's or a nanny's "
                               "address?)") from None
