"""Checks shared by the readers of scenario, grid spec and campaign files: each raises an
error (``ScenarioError`` unless told another) whose message names the key or the file, the
value and what is allowed, on one line."""

from __future__ import annotations

import math
import re
import tomllib
import unicodedata
from pathlib import Path

from . import input_files


class ScenarioError(ValueError):
    """A scenario file is invalid; the message names the key path, the value, what is
    allowed."""


MAX_NAME = 100
"""Longest scenario name (characters): it is the default run folder's name."""


def read_text(path: str | Path, what: str, error=None) -> str:
    """The text of a UTF-8 file, else ``error`` (default ScenarioError) naming ``what``
    ("scenario file") and the path: not a regular file of at most MAX_SPEC_BYTES (a FIFO,
    a device, a dangling symbolic link: input_files), cannot read, not a text file (a NUL
    byte), not valid UTF-8. Shared by the scenario, grid and campaign readers."""
    error = error or ScenarioError
    try:
        data = input_files.read_bytes(path, what, input_files.MAX_SPEC_BYTES)
    except input_files.UnusableFile as exc:
        raise error(str(exc)) from None
    nul = data.find(b"\0")
    if nul >= 0:
        raise error(f"{what} {str(path)!r} is not a text file (a NUL byte at offset {nul}); "
                    "a UTF-8 text file is required")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{what} {str(path)!r} is not valid UTF-8 (byte 0x{data[exc.start]:02x} "
                    f"at offset {exc.start}); a UTF-8 text file is required") from None


def _too_deep(what: str, path, found) -> str:
    deep = f"{found} levels deep" if found else "deeper than Python can parse"
    return (f"{what} {str(path)!r} nests tables and arrays {deep}; at most "
            f"{input_files.MAX_TOML_DEPTH} levels are allowed")


def parse_toml(text: str, what: str, path, error=None) -> dict:
    """``tomllib.loads(text)``, refused with ``error`` (default ScenarioError) naming the
    file when it nests deeper than MAX_TOML_DEPTH: told from the text before it is
    parsed (tomllib recurses per level and slows quadratically on long dotted keys), and
    checked again on the result. A TOMLDecodeError is left to the caller to word."""
    error = error or ScenarioError
    found = input_files.toml_depth(text)
    if found > input_files.MAX_TOML_DEPTH:
        raise error(_too_deep(what, path, found))
    return _bounded(tomllib.loads, text, what, path, error)


def parse_json(text: str, what: str, path, error=None):
    """``json.loads(text)`` with the nesting bound of TOML files; a ValueError (not JSON)
    is left to the caller to word."""
    import json
    return _bounded(json.loads, text, what, path, error or ScenarioError)


def _bounded(parse, text: str, what: str, path, error):
    """``parse(text)``, its nesting checked against the bound of TOML files."""
    try:
        data = parse(text)
    except RecursionError:
        raise error(_too_deep(what, path, None)) from None
    found = input_files.depth(data)
    if found > input_files.MAX_TOML_DEPTH:
        raise error(_too_deep(what, path, found))
    return data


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


class Keys:
    """The key checks of one kind of file: each message starts ``{what} {path}``
    ("scenario key controller.Kp", "campaign key samples") and each error is ``error``."""

    def __init__(self, what: str = "scenario key", error=ScenarioError):
        self.what, self.error = what, error

    def where(self, path: str) -> str:
        return f"{self.what} {path}"

    def fail(self, path: str, v, rule: str):
        """Raise: ``<what> <path> = <v!r>: <rule>``."""
        raise self.error(f"{self.where(path)} = {v!r}: {rule}")

    def number(self, path: str, v, *, integer: bool = False) -> float | int:
        return check_number(self.where(path), v, integer=integer, error=self.error)

    def integer(self, path: str, v, low: int, high: int, why: str = "") -> int:
        """An integer from low to high (inclusive); ``why`` ends the message."""
        x = self.number(path, v, integer=True)
        if not low <= x <= high:
            self.fail(path, v, f"an integer from {low} to {high} is required{why}")
        return x

    def positive(self, path: str, v, unit: str = "seconds") -> float:
        x = self.number(path, v)
        if not x > 0:
            self.fail(path, v, f"must be > 0 ({unit})")
        return x

    def positive_time(self, path: str, v, step: float | None = None) -> float:
        """Seconds, > 0; with ``step``, a whole multiple of it."""
        x = self.positive(path, v)
        if step is not None:
            n = x / step
            if abs(n - round(n)) > 1e-9 * max(1.0, n) or round(n) < 1:
                self.fail(path, v, f"must be a whole multiple of step = {step!r} s")
        return x

    def choice(self, path: str, v, allowed):
        if v not in allowed:
            self.fail(path, v, "allowed values are " + ", ".join(repr(a) for a in allowed))
        return v

    def string(self, path: str, v) -> str:
        if not isinstance(v, str):
            self.fail(path, v, "a string is required")
        return v

    def table(self, path: str, v) -> dict:
        if not isinstance(v, dict):
            self.fail(path, v, f"a table ([{path}]) is required")
        return v

    def unknown(self, path: str, table: dict, allowed) -> None:
        """Every key of ``table`` (at ``path``, "" the top level) is one of ``allowed``."""
        for k in table:
            if k not in allowed:
                where = f"{path}.{show_key(k)}" if path else show_key(k)
                raise self.error(f"unknown {self.where(where)}; allowed keys"
                                 f"{' in [' + path + ']' if path else ''}: "
                                 + ", ".join(sorted(allowed)))
