"""Hostile files for the tests of issue 23 (special files, zip bombs, forged zip entries,
sparse files, deep nesting), each made small on disk and in memory: a zip that declares a
huge member is patched, not written out; a bomb is deflated from a stream of zeros."""

from __future__ import annotations

import os
import stat
import struct
import zipfile
from pathlib import Path

#: a minimal FMI 2.0 co-simulation model description (fmpy's schema accepts it)
MODEL_DESCRIPTION = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="m" guid="{0}" numberOfEventIndicators="0">
<CoSimulation modelIdentifier="m"/>
<ModelVariables>
<ScalarVariable name="y" valueReference="0" causality="output" variability="continuous">\
<Real/></ScalarVariable>
</ModelVariables>
<ModelStructure><Outputs><Unknown index="1"/></Outputs></ModelStructure>
</fmiModelDescription>
"""


def binary_name() -> str:
    from fmpy import platform, sharedLibraryExtension
    return f"binaries/{platform}/m{sharedLibraryExtension}"


def small_fmu(path: Path, extra=(), model_description: str | bytes = MODEL_DESCRIPTION
              ) -> Path:
    """A tiny FMU (model description and a dummy binary) with ``extra`` members: a
    ZipInfo or a name, and its bytes."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", model_description)
        z.writestr(binary_name(), b"\x7fELF not really")
        for info, data in extra:
            z.writestr(info, data)
    return path


def symlink_entry(name: str, target: str) -> tuple[zipfile.ZipInfo, bytes]:
    """A zip entry that unzip(1) makes a symbolic link (S_IFLNK in the external
    attributes, the target as its data)."""
    info = zipfile.ZipInfo(name)
    info.create_system = 3                       # Unix
    info.external_attr = (stat.S_IFLNK | 0o777) << 16
    return info, target.encode()


def add_member(src: Path, dst: Path, info, data: bytes) -> Path:
    """A copy of the zip ``src`` with one more member (stored as the last one)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for i in zin.infolist():
            with zin.open(i) as r, zout.open(i, "w") as w:
                while chunk := r.read(1 << 20):
                    w.write(chunk)
        zout.writestr(info, data, compress_type=zipfile.ZIP_DEFLATED)
    return dst


def declare_size(path: Path, name: str, size: int, compressed: int | None = None) -> Path:
    """Patch the uncompressed size the zip's headers declare for member ``name`` (both the
    local header and the central directory), and its compressed size if given: a 2 GB
    member that takes a few bytes (it can no longer be read, only listed)."""
    raw = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo(name)
    struct.pack_into("<I", raw, info.header_offset + 22, size)        # local header
    if compressed is not None:
        struct.pack_into("<I", raw, info.header_offset + 18, compressed)
    encoded = name.encode()
    at = raw.find(b"PK\x01\x02", 0)
    while at >= 0:                       # the central directory entry of that name
        n = struct.unpack_from("<H", raw, at + 28)[0]
        if raw[at + 46:at + 46 + n] == encoded:
            struct.pack_into("<I", raw, at + 24, size)
            if compressed is not None:
                struct.pack_into("<I", raw, at + 20, compressed)
            break
        at = raw.find(b"PK\x01\x02", at + 4)
    path.write_bytes(bytes(raw))
    return path


def bomb(path: Path, inflated: int, *, name: str = "modelDescription.xml",
         head: bytes = b'<?xml version="1.0"?>\n<fmiModelDescription fmiVersion="2.0">',
         tail: bytes = b"</fmiModelDescription>\n", base: Path | None = None) -> Path:
    """A zip whose member ``name`` inflates to ``inflated`` bytes (``head``, spaces,
    ``tail``), deflated from a stream: about inflated / 1000 bytes on disk, 1 MB of
    memory to make. The other members are ``base``'s (a zip), else a tiny FMU's."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        if base is not None:
            with zipfile.ZipFile(base) as zin:
                for i in zin.infolist():
                    z.writestr(i, zin.read(i))
        elif name != "modelDescription.xml":
            z.writestr("modelDescription.xml", MODEL_DESCRIPTION)
            z.writestr(binary_name(), b"\x7fELF not really")
        info = zipfile.ZipInfo(name)
        info.compress_type = zipfile.ZIP_DEFLATED          # (a ZipInfo's default: stored)
        with z.open(info, "w", force_zip64=inflated > zipfile.ZIP64_LIMIT) as w:
            w.write(head)
            left = inflated - len(head) - len(tail)
            chunk = b" " * (1 << 20)
            while left > 0:
                w.write(chunk[:left])
                left -= len(chunk)
            w.write(tail)
    return path


def sparse(path: Path, size: int) -> Path:
    """A file of ``size`` bytes that takes no room on the disk."""
    with open(path, "wb") as fh:
        fh.truncate(size)
    return path


def fifo(path: Path) -> Path:
    os.mkfifo(path)
    return path


def dangling(path: Path) -> Path:
    os.symlink(path.parent / "no-such-target", path)
    return path


def deep_toml(depth: int, how: str = "array") -> bytes:
    """A scenario with a value nested ``depth`` deep: arrays, inline tables or a dotted
    key (tables)."""
    head = b'preset = "mares"\nduration = 1.0\ncontroller = {type = "fbl"}\n'
    if how == "array":
        return head + b"plant = {x = " + b"[" * depth + b"]" * depth + b"}\n"
    if how == "inline":
        return head + b"plant = " + b"{a = " * depth + b"1" + b"}" * depth + b"\n"
    return head + b"plant." + b".".join(b"k%d" % i for i in range(depth)) + b" = 1\n"


def deep_xml(depth: int) -> str:
    """A model description with an element nested ``depth`` deep (in an annotation)."""
    return MODEL_DESCRIPTION.replace(
        "<ModelVariables>", "<VendorAnnotations><Tool name='t'>" + "<a>" * depth
        + "</a>" * depth + "</Tool></VendorAnnotations>\n<ModelVariables>")
