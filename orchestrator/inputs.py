"""Checks shared by the readers of scenario, grid spec and campaign files: each raises an
error (``ScenarioError`` unless told another) whose message names the key or the file, the
value and what is allowed, on one line."""

from __future__ import annotations

import math
import re
import unicodedata
from pathlib import Path


class ScenarioError(ValueError):
    """A scenario file is invalid; the message names the key path, the value, what is
    allowed."""


MAX_NAME = 100
"""Longest scenario name (characters): it is the default run folder's name."""


def read_text(path: str | Path, what: str, error=None) -> str:
    """The text of a UTF-8 file, else ``error`` (default ScenarioError) naming ``what``
    ("scenario file") and the path: cannot read, not a text file (a NUL byte), not valid
    UTF-8. Shared by the scenario, grid and campaign readers."""
    error = error or ScenarioError
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise error(f"cannot read {what} {str(path)!r}: {exc.strerror or exc}") from None
    nul = data.find(b"\0")
    if nul >= 0:
        raise error(f"{what} {str(path)!r} is not a text file (a NUL byte at offset {nul}); "
                    "a UTF-8 text file is required")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{what} {str(path)!r} is not valid UTF-8 (byte 0x{data[exc.start]:02x} "
                    f"at offset {exc.start}); a UTF-8 text file is required") from None


#: characters refused in names: control, format (bidi overrides), surrogate, line separators
_BAD_NAME_CATEGORIES = {"Cc", "Cf", "Cs", "Zl", "Zp"}


def check_name(where: str, v, *, max_length: int = MAX_NAME, error=None) -> str:
    """``v`` if it is a plain file name (it names a folder), else ``error`` (default
    ScenarioError) naming ``where``, the value and what is allowed."""
    error = error or ScenarioError
    if not isinstance(v, str):
        raise error(f"{where} = {v!r} ({type(v).__name__}): a string is required")
    rule = (f"a plain file name (it is the default run folder results/<name>) is required: "
            f"1 to {max_length} characters, not '.' or '..', no '/', '\\', NUL or control "
            "characters")
    bad = next((c for c in v if c in "/\\" or unicodedata.category(c) in
                _BAD_NAME_CATEGORIES), None)
    if bad is not None:
        raise error(f"{where} = {v!r} contains {bad!r}: {rule}")
    if v in ("", ".", "..") or len(v) > max_length:
        shown = v if len(v) <= 2 * max_length else v[:max_length] + "..."
        what = f" has {len(v)} characters" if len(v) > max_length else ""
        raise error(f"{where} = {shown!r}{what}: {rule}")
    return v


def check_number(where: str, v, *, integer: bool = False, error=None) -> float | int:
    """``v`` as a finite float (or an int with ``integer``), else ``error`` (default
    ScenarioError) naming ``where`` (e.g. "scenario key plant.rho"), the value and what is
    required. Shared by the scenario and campaign readers."""
    error = error or ScenarioError
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        kind = "an integer" if integer else "a number"
        raise error(f"{where} = {v!r} ({type(v).__name__}): {kind} is required")
    if integer:
        if isinstance(v, float) and not v.is_integer():
            raise error(f"{where} = {v!r}: an integer is required")
        return int(v)
    try:
        x = float(v)
    except OverflowError:                 # an int beyond the float range
        x = math.inf
    if not math.isfinite(x):
        raise error(f"{where} = {v!r}: a finite number is required")
    return x


def show_key(k: str, *, dotted: bool = False) -> str:
    """A key as written in messages: plain keys (``dotted``: also with dots) as they are,
    any other quoted (repr), so spaces, control characters or line breaks in a key cannot
    hide in or break a message."""
    return k if re.fullmatch(r"[A-Za-z0-9_.-]+" if dotted else r"[A-Za-z0-9_-]+", k) \
        else repr(k)
