"""Small file helpers shared by the kit: atomic writes, so a crash never leaves a torn file."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["write_json_atomic", "write_bytes_atomic", "FILE_MODE", "DIR_MODE"]

# The mode open() gives a new file (0o666 less the umask): mkstemp's temporary files are 0o600,
# and a file renamed into place keeps its mode, so without this every output were private.
_umask = os.umask(0)
os.umask(_umask)
FILE_MODE = 0o666 & ~_umask
DIR_MODE = 0o777 & ~_umask  # the same for folders built with mkdtemp (0o700) and renamed into place


def write_bytes_atomic(path: str | Path, payload: bytes) -> Path:
    """Write ``payload`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, FILE_MODE)
        with os.fdopen(fd, "wb") as f:
            f.write(payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json_atomic(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON, atomically (see :func:`write_bytes_atomic`)."""
    return write_bytes_atomic(path, (json.dumps(obj, indent=2) + "\n").encode())
