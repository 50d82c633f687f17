"""Where a command writes: its output directory or file, checked before any work (ConfigError: one line, exit 2)."""

import os
from pathlib import Path

from fovguard.common.config import ConfigError


def out_dir(path: str | Path, flag: str = "--out") -> Path:
    """Create the output directory `path` (and its parents); ConfigError naming `flag` when it cannot be one."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{flag} {p} exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"{flag} {p}: cannot create the directory ({err.strerror or err})") from None
    return p


def out_file(path: str | Path, flag: str = "--out") -> Path:
    """Check, before any work, that the output file `path` can be written: not a directory, and its nearest
    existing ancestor a writable directory (the rest is created on writing); ConfigError naming `flag`."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{flag} {p} is a directory; name the file to write in it")
    base = next(d for d in p.absolute().parents if d.exists())
    if not base.is_dir():
        raise ConfigError(f"{flag} {p}: {base} is not a directory")
    if not os.access(base, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {p}: cannot write in {base}")
    return p
