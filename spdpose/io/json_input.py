"""JSON a user hands us (labels, detections, result documents): one-line errors that name the
file, never a traceback, for unreadable files, bad encodings, bad syntax and nesting deeper than
the parser's recursion limit.
"""

from __future__ import annotations

import json
from pathlib import Path

from spdpose.errors import InputError


def parse_json(text: str | bytes, source: str | Path) -> object:
    """The value of a JSON text.

    Args:
        source: the file (or ``file:line``) the text came from, for the error.

    Raises:
        InputError: "not valid JSON (<reason>)".
    """
    try:
        return json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise InputError(source, f"not valid JSON ({err})") from None
    except RecursionError:  # the decoder recurses once per nested array or object
        raise InputError(source, "not valid JSON (nested too deeply)") from None


def read_json(path: str | Path) -> object:
    """The value of a UTF-8 JSON file.

    Raises:
        InputError: "cannot read (<reason>)" or "not valid JSON (<reason>)", naming the file.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror or err})") from None
    except UnicodeDecodeError as err:
        raise InputError(path, f"not valid JSON ({err})") from None
    return parse_json(text, path)
