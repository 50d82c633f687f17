"""Reading a file a user named: its text or JSON, or one line saying why not.

The caller's error class carries the line (ConfigError, CalibrationError, ValueError), which
names the file and what it should have been: missing (with a hint how to make one), a
directory, not UTF-8, unreadable, not parseable.
"""

from __future__ import annotations

import json
from pathlib import Path


def _name(what: str, p: Path) -> str:
    return f"{what} {p}" if what else str(p)


def read_text(path: str | Path, what: str, error: type[Exception], kind: str, hint: str = "") -> str:
    """The UTF-8 text of the file at path; `error` with one line naming `what` (e.g. "config file")
    and the path when it is missing (then `hint` follows), a directory, not UTF-8 text ("is not
    {kind}") or unreadable."""
    p = Path(path)
    try:
        return p.read_text()
    except FileNotFoundError:
        raise error(f"{what or 'file'} not found: {p}{hint}") from None
    except IsADirectoryError:
        raise error(f"{_name(what, p)} is a directory") from None
    except UnicodeDecodeError:
        raise error(f"{_name(what, p)} is not {kind}: not UTF-8 text") from None
    except OSError as err:
        raise error(f"{_name(what, p)} cannot be read: {err.strerror or err}") from None


def read_json(path: str | Path, what: str, error: type[Exception], hint: str = ""):
    """The parsed JSON document of the file at path (read_text's errors, and one for bad JSON)."""
    text = read_text(path, what, error, "JSON", hint)
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise error(f"{_name(what, Path(path))} is not JSON: {err}") from None
