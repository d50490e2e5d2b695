"""FMU states as numbers only: what ``fmi2GetFMUstate`` keeps and the binary format of
``fmi2SerializeFMUstate`` / ``fmi2DeSerializeFMUstate`` (docs/fmus.md, "FMU states").

A state is a list of flat little-endian arrays (float64, int64 or uint8), in this order:

0. ``status`` int64[4]: the runtime's mode (0 instantiated, 1 initialisation, 2 step),
   initialised (0/1), failed (0/1), number of component-state arrays that follow. Only
   the combinations a slave can be in (``STATUSES``) are restored: initialised only in
   step mode, and step mode only initialised or failed;
1. ``failure`` uint8[n]: the failure message (UTF-8; empty when not failed);
2. ``signal block`` float64: the inputs and outputs, in value-reference order;
3. ``Real parameters`` float64: every Real parameter in value-reference order;
4. ``Integer parameters`` int64: every Integer parameter in value-reference order;
5. … the component's state (``Component.get_state()``), its numbers depth-first: a
   float as float64[1], an array as its float64 or int64 elements, a bool as int64[1],
   an integer as its two's-complement little-endian bytes (uint8, 1 to 32: the
   disturbance's 128-bit random-generator state). The structure (tuples, dicts, names,
   strings, None) is not stored: it is the FMU's own code's, from a live component.

Serialised, the arrays follow a header (all little-endian)::

    0   8  magic b"uvmsFMUS"
    8   4  uint32 format version (1)
    12  4  uint32 CRC-32 (zlib.crc32, IEEE) of every byte from offset 16 to the end
    16  8  uint64 total size in bytes
    24  4  uint32 number of arrays A
    28  4  zero
    32  2  uint16 length of the kind (e.g. "plant"), 2 the preset's, 2 the code's, 2 zero
    40  .  kind, preset, code (ASCII; code: the bundled core, "uvms_0_1_0_<digest>"),
           zero-padded to a multiple of 8
    .   .  A entries of 16 bytes: uint8 dtype (b"f" float64, b"i" int64, b"u" uint8),
           7 zeros, uint64 element count
    .   .  the arrays' bytes, each zero-padded to a multiple of 8

``decode`` checks the size, magic, version, total size, checksum, table and identity
(kind, preset, code) before it reads a single number, and never runs code from the
bytes: they become numpy arrays by ``np.frombuffer`` with a fixed dtype, and only those
numbers are copied into the component (``restore``). The checksum finds damage, not
forgery: a crafted state with a valid checksum is still only numbers, of the sizes this
FMU's own layout requires.
"""

from __future__ import annotations

import dataclasses
import struct
import zlib

import numpy as np

MAGIC = b"uvmsFMUS"
VERSION = 1
_HEAD = struct.Struct("<8sIIQII4H")          # 40 bytes
_ENTRY = struct.Struct("<B7xQ")              # 16 bytes
DTYPES = {ord("f"): np.dtype("<f8"), ord("i"): np.dtype("<i8"), ord("u"): np.dtype("u1")}
_CODES = {v: k for k, v in DTYPES.items()}
#: arrays in a state before the component's (status, failure, block, parameters)
FIXED = ("status", "failure message", "signal block", "Real parameters",
         "Integer parameters")
#: more arrays than any component has: a bound for the table of a crafted state
MAX_ARRAYS = 1 << 16


#: the slave's modes (``ComponentSlave.mode``; the runtime's fmi2SetFMUstate maps them)
INSTANTIATED, INITIALIZATION, STEP = 0, 1, 2
#: (mode, initialised, failed) of every slave ``capture`` can see: before initialisation
#: nothing is initialised (a refused fmi2Set* may have failed it); leaving initialisation
#: mode either initialises the component or fails (a refused parameter, or failed earlier);
#: a refused fmi2Set* in step mode fails an initialised one
STATUSES = frozenset({(INSTANTIATED, 0, 0), (INSTANTIATED, 0, 1),
                      (INITIALIZATION, 0, 0), (INITIALIZATION, 0, 1),
                      (STEP, 1, 0), (STEP, 0, 1), (STEP, 1, 1)})


class StateError(ValueError):
    """A state that cannot be restored here; the message says what is wrong."""


class Checked(list):
    """A state's arrays known to fit their slave's layout: captured from a slave of this
    FMU, or passed ``check_layout`` (``checked``). ``restore`` checks anything else."""


def _pad(n: int) -> int:
    return -n % 8


# ---- the state as arrays --------------------------------------------------------------
def capture(slave) -> Checked:
    """A copy of everything the slave's state holds, as arrays (module docstring)."""
    failed = slave._failed
    comp = []
    if slave._initialized:
        _leaves(slave.component.get_state(), comp)
    reals, ints = _parameters(slave)
    status = np.array([slave.mode, int(slave._initialized), int(failed is not None),
                       len(comp)], dtype="<i8")
    failure = np.frombuffer((failed or "").encode(), dtype="u1").copy()
    return Checked([status, failure, slave._block.astype("<f8"), reals, ints, *comp])


def _parameters(slave):
    reals, ints = [], []
    for vr in slave._parameter_refs:
        v = slave._getters[vr]()
        (ints if slave._integer[vr] else reals).append(v)
    return np.array(reals, dtype="<f8"), np.array(ints, dtype="<i8")


def _leaves(x, out: list) -> None:
    if x is None or isinstance(x, str):
        return                                  # structure: the FMU's own code's
    if isinstance(x, (bool, np.bool_)):
        out.append(np.array([int(x)], dtype="<i8"))
    elif isinstance(x, (int, np.integer)):
        v = int(x)
        out.append(np.frombuffer(v.to_bytes((v.bit_length() + 8) // 8, "little",
                                            signed=True), dtype="u1").copy())
    elif isinstance(x, (float, np.floating)):
        out.append(np.array([x], dtype="<f8"))
    elif isinstance(x, np.ndarray):
        if x.dtype.kind not in "fi":
            raise TypeError(f"a component state array of dtype {x.dtype}")
        out.append(np.ascontiguousarray(x, dtype="<f8" if x.dtype.kind == "f" else "<i8")
                   .reshape(-1).copy())
    elif isinstance(x, (tuple, list)):
        for y in x:
            _leaves(y, out)
    elif isinstance(x, dict):
        for y in x.values():
            _leaves(y, out)
    elif dataclasses.is_dataclass(x):
        for f in dataclasses.fields(x):
            _leaves(getattr(x, f.name), out)
    else:
        raise TypeError(f"a component state holds a {type(x).__name__}")


def _rebuild(template, arrays, pos: list):
    """The structure of ``template`` with the numbers of ``arrays`` (from ``pos[0]`` on),
    each checked against the template's dtype and size."""
    if template is None or isinstance(template, str):
        return template
    if isinstance(template, (tuple, list)):
        items = [_rebuild(y, arrays, pos) for y in template]
        return type(template)(items) if isinstance(template, list) else tuple(items)
    if isinstance(template, dict):
        return {k: _rebuild(v, arrays, pos) for k, v in template.items()}
    if dataclasses.is_dataclass(template) and not isinstance(template, type):
        return dataclasses.replace(template, **{
            f.name: _rebuild(getattr(template, f.name), arrays, pos)
            for f in dataclasses.fields(template)})
    i = pos[0]
    if i >= len(arrays):
        raise StateError(f"the component state has {len(arrays)} arrays; this FMU's "
                         f"has more (at least {i + 1})")
    a = arrays[i]
    pos[0] += 1
    where = f"component state array {i + 1}"
    if isinstance(template, (bool, np.bool_)):
        _want(a, where, "i", 1)
        if a[0] not in (0, 1):
            raise StateError(f"{where} = {int(a[0])}: a flag, 0 or 1 is allowed")
        return bool(a[0])
    if isinstance(template, (int, np.integer)):
        if a.dtype != DTYPES[ord("u")] or not 1 <= a.size <= 32:
            raise StateError(f"{where} holds {a.size} {a.dtype.name} values; this FMU's is "
                             "an integer (1 to 32 uint8 bytes)")
        return int.from_bytes(a.tobytes(), "little", signed=True)
    if isinstance(template, (float, np.floating)):
        _want(a, where, "f", 1)
        return float(a[0])
    if isinstance(template, np.ndarray):
        _want(a, where, "f" if template.dtype.kind == "f" else "i", template.size)
        return a.reshape(template.shape).astype(template.dtype)
    raise StateError(f"{where}: this FMU's component state holds a "
                     f"{type(template).__name__}")


def _want(a: np.ndarray, where: str, code: str, n: int) -> None:
    want = DTYPES[ord(code)]
    if a.dtype != want or a.size != n:
        raise StateError(f"{where} holds {a.size} {a.dtype.name} values; this FMU's "
                         f"holds {n} {want.name} values")


def _status_text(combos) -> str:
    return ", ".join(f"({m}, {i}, {f})" for m, i, f in sorted(combos))


def check_layout(slave, arrays: list) -> Checked:
    """The fixed part of a state against this FMU's own sizes (StateError names both);
    returns the arrays as ``Checked``."""
    if len(arrays) < len(FIXED):
        raise StateError(f"{len(arrays)} arrays; a state has at least {len(FIXED)}")
    status = arrays[0]
    _want(status, "array 1 (status)", "i", 4)
    mode, initialised, failed, n_comp = (int(v) for v in status)
    if (mode, initialised, failed) not in STATUSES:
        raise StateError(f"array 1 (status) = {status.tolist()}: (mode, initialised, "
                         f"failed) = ({mode}, {initialised}, {failed}) is no slave's; "
                         f"allowed: {_status_text(STATUSES)}")
    if n_comp != len(arrays) - len(FIXED) or (n_comp and not initialised):
        raise StateError(f"array 1 (status) announces {n_comp} component arrays "
                         f"(initialised = {initialised}); {len(arrays) - len(FIXED)} follow")
    if arrays[1].dtype != DTYPES[ord("u")] or (arrays[1].size > 0) != bool(failed):
        raise StateError("array 2 (failure message) must be uint8 bytes, empty exactly "
                         "when the status says not failed")
    try:
        arrays[1].tobytes().decode("utf-8")
    except UnicodeDecodeError:
        raise StateError("array 2 (failure message) is not UTF-8 text") from None
    for k, (name, code, n) in enumerate((("signal block", "f", slave._block.size),
                                         ("Real parameters", "f", slave._n_reals),
                                         ("Integer parameters", "i", slave._n_ints))):
        _want(arrays[2 + k], f"array {3 + k} ({name})", code, n)
    return arrays if isinstance(arrays, Checked) else Checked(arrays)


def restore(slave, arrays: list) -> int:
    """Copy a state's numbers into the slave and its component; returns the mode. The
    layout is checked here unless it was (``Checked``: captured, or checked when its bytes
    were read); the component part is checked against the live component's own state (its
    sizes depend on parameters, e.g. a delay's steps)."""
    if not isinstance(arrays, Checked):
        check_layout(slave, arrays)
    mode, initialised, failed, _ = (int(v) for v in arrays[0])
    reals, ints = iter(arrays[3].tolist()), iter(arrays[4].tolist())
    changed = False
    for vr in slave._parameter_refs:
        v = next(ints) if slave._integer[vr] else next(reals)
        cur = slave._getters[vr]()
        if not (cur == v or (cur != cur and v != v)):   # NaN == NaN here
            changed = True
        slave._setters[vr](v)
    slave._block[:] = arrays[2]
    if initialised:
        c = slave.component
        if changed or not slave._initialized:   # other parameters: the component anew
            c.initialize(slave._start_time)
        pos = [0]
        comp = arrays[len(FIXED):]
        state = _rebuild(c.get_state(), comp, pos)
        if pos[0] != len(comp):
            raise StateError(f"the component state has {len(comp)} arrays; this FMU's has "
                             f"{pos[0]}")
        c.set_state(state)
        slave._block[:] = arrays[2]             # the outputs as saved
    slave._initialized = bool(initialised)
    slave.mode = mode
    slave._in_init = slave._stale = mode == INITIALIZATION
    slave._failed = arrays[1].tobytes().decode() if failed else None
    return mode


# ---- bytes -------------------------------------------------------------------------------
def encode(identity: tuple[str, str, str], arrays: list) -> bytes:
    """The serialised state (module docstring): identity = (kind, preset, code)."""
    names = [s.encode("ascii") for s in identity]
    strings = b"".join(names)
    parts = [strings, bytes(_pad(len(strings)))]
    for a in arrays:
        parts.append(_ENTRY.pack(_CODES[a.dtype], a.size))
    for a in arrays:
        b = a.tobytes()
        parts += [b, bytes(_pad(len(b)))]
    body = b"".join(parts)
    total = _HEAD.size + len(body)
    head = _HEAD.pack(MAGIC, VERSION, 0, total, len(arrays), 0, *map(len, names), 0)
    crc = zlib.crc32(head[16:] + body)
    return _HEAD.pack(MAGIC, VERSION, crc, total, len(arrays), 0, *map(len, names), 0) \
        + body


def _describe(kind: str, preset: str, code: str) -> str:
    return f"the {kind} FMU of preset {preset} (code {code})"


def decode(identity: tuple[str, str, str], data: bytes) -> list[np.ndarray]:
    """The arrays of a serialised state, every check made before a number is read;
    StateError says what is wrong (and names both FMUs for another FMU's state)."""
    data = bytes(data)
    n = len(data)
    if n < _HEAD.size:
        raise StateError(f"{n} bytes: a state has at least {_HEAD.size} (truncated?)")
    magic, version, crc, total, count, zero, lk, lp, lc, z2 = _HEAD.unpack_from(data)
    if magic != MAGIC:
        hint = (" (it looks like a pickle, as FMUs before state format 1 wrote: pickles "
                "are never loaded)" if b"\x80" in data[:9] else "")
        raise StateError(f"it starts with {data[:8]!r}; a state starts with {MAGIC!r}"
                         f"{hint}")
    if version != VERSION:
        raise StateError(f"state format version {version}; this FMU reads version "
                         f"{VERSION}")
    if total != n:
        raise StateError(f"its header says {total} bytes, {n} were given (truncated or "
                         "padded)")
    have = zlib.crc32(data[16:])
    if have != crc:
        raise StateError(f"the checksum does not match (stored 0x{crc:08x}, computed "
                         f"0x{have:08x}): the bytes changed after the state was saved")
    if zero or z2 or count > MAX_ARRAYS:
        raise StateError(f"a malformed header (reserved fields {zero}, {z2}; {count} "
                         f"arrays, at most {MAX_ARRAYS})")
    pos = _HEAD.size
    end = pos + lk + lp + lc
    if end + _pad(end - pos) + count * _ENTRY.size > n:
        raise StateError("its header announces more than the state holds")
    try:
        theirs = (data[pos:pos + lk].decode("ascii"),
                  data[pos + lk:pos + lk + lp].decode("ascii"),
                  data[pos + lk + lp:end].decode("ascii"))
    except UnicodeDecodeError:
        raise StateError("its kind, preset or code is not ASCII text") from None
    if theirs != tuple(identity):
        raise StateError(f"it is a state of {_describe(*theirs)}; this FMU is "
                         f"{_describe(*identity)}: a state restores only into the kind, "
                         "preset and build that saved it")
    pos = end + _pad(end - _HEAD.size)
    table = []
    for i in range(count):
        code, size = _ENTRY.unpack_from(data, pos)
        pos += _ENTRY.size
        if code not in DTYPES:
            raise StateError(f"array {i + 1} has dtype code {code}; allowed: "
                             + ", ".join(repr(chr(c)) for c in DTYPES))
        table.append((DTYPES[code], size))
    arrays = []
    for i, (dtype, size) in enumerate(table):
        nbytes = size * dtype.itemsize
        if nbytes > n - pos:
            raise StateError(f"array {i + 1} needs {nbytes} bytes, {n - pos} are left")
        arrays.append(np.frombuffer(data, dtype=dtype, count=size, offset=pos).copy())
        pos += nbytes + _pad(nbytes)
    if pos != n:
        raise StateError(f"the arrays end at byte {pos}; the state has {n} bytes")
    return arrays
