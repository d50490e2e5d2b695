"""The files the CLI reads (scenario, grid spec and campaign files, the files they name,
FMUs): each must be a regular file of a bounded size, and is opened so that a FIFO or a
device never blocks or streams forever. The bounds are stated here, once, with their
reasons; ``UnusableFile`` (a ValueError) says what the path is and what is allowed.

Only stdlib imports: the FMU check (``fmu_file``) uses this before the core is imported.
"""

from __future__ import annotations

import os
import re
import stat

MB = 1 << 20
GB = 1 << 30
TB = 1 << 40

MAX_SPEC_BYTES = 1 * MB
"""A scenario, grid spec or campaign file (and a Python unit's file one names): the
largest in the project is ~4 kB; a megabyte of TOML is a program's output gone wrong, not
a scenario (tomllib takes ~1 s a MB and ~10x that in memory)."""
MAX_MODEL_DESCRIPTION_BYTES = 10 * MB
"""An FMU's modelDescription.xml, uncompressed: ours are ~60 kB; an FMU with 10 000
variables has ~5 MB; fmpy's tree of it takes ~10x its size in memory."""
MAX_FMU_BYTES = 1 * GB
"""An FMU file: ours are ~5 MB, FMUs that bundle a Python environment ~100-300 MB; it is
hashed (streamed) and extracted whole for every run."""
MAX_MEMBER_BYTES = 1 * GB
"""One member of an FMU, uncompressed as its zip entry declares (zipfile never inflates
an entry beyond its declared size: a lie ends in a CRC error)."""
MAX_EXTRACTED_BYTES = 2 * GB
"""All members of an FMU together, uncompressed: what one extraction writes to TMPDIR."""
MAX_RATIO = 200
"""Uncompressed / compressed size of a member above RATIO_FROM_BYTES: binaries, Python
bytecode and XML deflate 2:1 to 30:1 (ours at most 4.5:1); deflate reaches ~1000:1 only
on a run of one byte, which is what a zip bomb is."""
RATIO_FROM_BYTES = 1 * MB
"""Members below this size are not held to MAX_RATIO (a small file of spaces is fine)."""
MAX_TOML_DEPTH = 64
"""Nesting of tables and arrays in a scenario, grid spec or campaign file (the root
table is 1): the deepest the schema uses is ~7 (a campaign factor's vector bounds);
tomllib recurses per level of arrays and inline tables and slows quadratically with the
parts of a dotted key, so deeper is refused before it is parsed."""
MAX_XML_DEPTH = 64
"""Element nesting in a model description: the FMI 2.0 schema nests 4-5 levels, vendor
annotations some more; fmpy's parser (libxml2) gives up at 256."""


def size_text(n: int) -> str:
    """Bytes as a short text (binary multiples: the bounds above are written so); every
    size a message names is written by it."""
    for unit, m in (("TB", TB), ("GB", GB), ("MB", MB), ("kB", 1 << 10)):
        if n >= m:
            return f"{n / m:.3g} {unit}"
    return f"{n} bytes"


class UnusableFile(ValueError):
    """A file the CLI reads is not a readable regular file of the allowed size.
    ``path``: as given; ``reason``: what is wrong ("it is a FIFO (named pipe), not a
    regular file; ..."); the message: ``cannot read <what> '<path>': <reason>``."""

    def __init__(self, what: str, path, reason: str):
        self.what, self.path, self.reason = what, str(path), reason
        super().__init__(f"cannot read {what} {str(path)!r}: {reason}")


_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


def _kind(mode: int) -> str:
    return next((text for test, text in _KINDS if test(mode)), "a special file")


def absent(path) -> bool:
    """True when there is no directory entry at all at ``path`` (not even a dangling
    symbolic link): the only case in which a missing FMU may be built."""
    return not os.path.lexists(path)


def check_regular(path, what: str, limit: int) -> os.stat_result:
    """The stat of ``path`` (symbolic links followed) if it is a regular file of at most
    ``limit`` bytes; else UnusableFile naming what it is."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        if os.path.islink(path):
            raise UnusableFile(what, path, f"it is a symbolic link to "
                               f"{os.readlink(path)!r}, which does not exist") from None
        raise UnusableFile(what, path, "No such file or directory") from None
    except OSError as exc:
        raise UnusableFile(what, path, exc.strerror or str(exc)) from None
    if not stat.S_ISREG(st.st_mode):
        raise UnusableFile(what, path, f"it is {_kind(st.st_mode)}, not a regular file; a "
                           f"regular file of at most {size_text(limit)} is required")
    if st.st_size > limit:
        raise UnusableFile(what, path, f"it has {st.st_size} bytes ({size_text(st.st_size)}); "
                           f"at most {size_text(limit)} is allowed")
    return st


def open_regular(path, what: str, limit: int):
    """``path`` opened for binary reading (a file object) if it is a regular file of at
    most ``limit`` bytes: checked before it is opened, opened with O_NONBLOCK (a FIFO put
    in its place meanwhile does not block the open) and checked again on the open file."""
    check_regular(path, what, limit)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_NOCTTY
                     | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise UnusableFile(what, path, exc.strerror or str(exc)) from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode) or st.st_size > limit:
        os.close(fd)
        raise UnusableFile(what, path, "it changed while it was opened (now "
                           f"{_kind(st.st_mode) if not stat.S_ISREG(st.st_mode) else 'larger'}"
                           f"); a regular file of at most {size_text(limit)} is required")
    return os.fdopen(fd, "rb")


def read_bytes(path, what: str, limit: int) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes (``open_regular``); a file
    that grows past the limit while it is read (a regular file in /proc says size 0) is
    refused too."""
    with open_regular(path, what, limit) as fh:
        try:
            data = fh.read(limit + 1)
        except OSError as exc:
            raise UnusableFile(what, path, exc.strerror or str(exc)) \
                from None
    if len(data) > limit:
        raise UnusableFile(what, path, f"it has more than {size_text(limit)}; at most "
                           f"{size_text(limit)} is allowed")
    return data


# ---- nesting ----------------------------------------------------------------------------
def depth(data) -> int:
    """Nesting of dicts and lists (a flat dict is 1), counted without recursion."""
    top, stack = 0, [(data, 1)]
    while stack:
        node, d = stack.pop()
        if isinstance(node, (dict, list)):
            top = max(top, d)
            stack.extend((v, d + 1) for v in (node.values() if isinstance(node, dict)
                                              else node))
    return top


#: TOML tokens: strings (multi-line first), comments, the characters that give structure,
#: and runs of anything else (a float's dot is a token too: it is ignored outside keys)
_TOML_TOKEN = re.compile(r'''"""(?:\\.|[^\\])*?"""(?!")|'\'\'.*?\'\'\'(?!')|"(?:\\.|[^"\\\n])*"
                             |'[^'\n]*'|\#[^\n]*|[\[\]{}=,.\n]|[^\s\[\]{}=,."'\#]+|\s+''',
                         re.S | re.X)


def toml_depth(text: str) -> int:
    """The nesting a TOML text would parse to (as ``depth`` counts it), from its tokens
    alone (linear in its length; never recursing): header parts, dotted-key parts,
    arrays and inline tables. For text that is not TOML, some number (tomllib then says
    what is wrong)."""
    top = table = slot = 1   # the current [table]'s depth (root: 1); a value's slot
    stack: list[tuple[str, int]] = []    # open arrays "[" and inline tables "{", depths
    mode, parts, header, aot = "key", 1, 0, False
    for m in _TOML_TOKEN.finditer(text):
        tok = m.group()
        if tok[0] == "#" or tok.isspace() and tok != "\n":
            continue
        if mode == "header":                     # [a.b] or [[a.b]]
            if tok == "[":
                aot = True
            elif tok == ".":
                parts += 1
            elif tok == "]":
                header -= 1
                if header <= 0 or not aot:
                    table = 1 + parts + aot
                    top = max(top, table)
                    mode = "key"
            continue
        if tok == "\n":
            if not stack:
                mode, parts = "key", 1
            continue
        if mode == "key":
            if tok == "[" and not stack:
                mode, parts, header, aot = "header", 1, 1, False
            elif tok == ".":
                parts += 1
            elif tok == "=":
                slot = (stack[-1][1] if stack else table) + parts - 1
                top = max(top, slot)
                mode = "value"
            elif tok == "}":                     # {} or a trailing comma
                mode = "value"
            if mode == "key":
                continue
            if tok != "}":
                continue
        if tok in ("[", "{"):
            stack.append((tok, slot + 1))
            top = max(top, slot + 1)
            if tok == "{":
                mode, parts = "key", 1
            else:
                slot += 1
        elif tok in ("]", "}"):
            if stack:
                stack.pop()
            if stack and stack[-1][0] == "[":
                slot = stack[-1][1]
        elif tok == ",":
            if stack and stack[-1][0] == "{":
                mode, parts = "key", 1
            elif stack:
                slot = stack[-1][1]
    return top
