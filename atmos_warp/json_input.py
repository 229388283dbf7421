"""The one strict reader of the JSON files users write (parameters, priors).

Python's `json` module accepts what a user's JSON should not mean silently, and fails on some
inputs with a traceback instead of an answer:

* a duplicate key: the last one wins, without a word (refused here, naming the key);
* NaN, Infinity and numbers beyond a float (1e400, a 400-digit integer): not JSON, and no
  parameter is infinite (refused: a float's range is about +-1.8e308);
* a list nested 100000 deep: RecursionError (refused: no input of ours is deeper than
  `MAX_DEPTH`);
* a byte-order mark (Windows editors write one): accepted, as the CSV readers accept it.

Every refusal is an InputFileError on one line that starts with `source` (the file, or the
option and the file).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

from .errors import InputFileError

#: The deepest nesting of objects and lists accepted; our files need 2.
MAX_DEPTH = 32


class _Refused(Exception):
    """Raised inside the decoder's hooks; becomes an InputFileError naming the source."""


def _object_without_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    result: dict[str, Any] = {}
    for key, value in pairs:
        if key in result:
            raise _Refused(f"key {key!r} appears more than once (each key once)")
        result[key] = value
    return result


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise _Refused(f"number {text} is beyond the range of a float (about +-1.8e308)")
    return value


def _bounded_int(text: str) -> int:
    digits = len(text.lstrip("-"))
    try:
        value = int(text)
        float(value)
    except (ValueError, OverflowError):
        raise _Refused(f"integer {text[:12]}... ({digits} digits) is beyond the range of a float (about +-1.8e308)") from None
    return value


def _no_constant(name: str) -> float:
    raise _Refused(f"{name} is not a JSON number; give a finite number")


def _depth_exceeds(text: str, limit: int) -> bool:
    """Whether brackets outside strings nest deeper than `limit` (checked before parsing: no recursion)."""
    depth = 0
    in_string = escaped = False
    for character in text:
        if in_string:
            if escaped:
                escaped = False
            elif character == "\\":
                escaped = True
            elif character == '"':
                in_string = False
        elif character == '"':
            in_string = True
        elif character in "[{":
            depth += 1
            if depth > limit:
                return True
        elif character in "]}":
            depth -= 1
    return False


def parse_json_text(text: str, source: str) -> Any:
    """Parse `text` strictly (module text); errors say `source: ...` on one line."""
    text = text.removeprefix("\ufeff")
    if _depth_exceeds(text, MAX_DEPTH):
        raise InputFileError(f"{source}: nested more than {MAX_DEPTH} levels deep; expected a JSON object of numbers and lists")
    try:
        return json.loads(
            text,
            object_pairs_hook=_object_without_duplicates,
            parse_float=_finite_float,
            parse_int=_bounded_int,
            parse_constant=_no_constant,
        )
    except _Refused as error:
        raise InputFileError(f"{source}: {error}") from None
    except json.JSONDecodeError as error:
        raise InputFileError(f"{source} is not valid JSON: {error.msg} at line {error.lineno}") from None
    except RecursionError:  # (the depth check above makes this unreachable for valid nesting)
        raise InputFileError(f"{source}: nested too deeply") from None


def read_json_file(path: str | os.PathLike, what: str) -> Any:
    """The strict JSON content of the file at `path`; `what` names it in errors ('parameters file')."""
    path = Path(path)
    source = f"{what} {path}"
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError:
        raise InputFileError(f"{source} does not exist") from None
    except IsADirectoryError:
        raise InputFileError(f"{source} is a folder, not a JSON file") from None
    except (OSError, UnicodeDecodeError) as error:
        raise InputFileError(f"{source} cannot be read: {error}") from None
    return parse_json_text(text, source)
