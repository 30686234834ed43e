"""Files that survive a crash, and JSON that can always be written.

* :func:`atomic_write` replaces a file in one step (temporary file in the same folder, fsync,
  rename, fsync of the folder): a kill -9 or a power cut leaves the old content or the new one,
  never half a file.
* :func:`json_safe` turns NaN/inf into None (JSON ``null``: unknown) and numpy scalars into
  Python numbers, so a result with unknown values is still written.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
from pathlib import Path
from typing import Optional


@contextlib.contextmanager
def atomic_open(path, mode: Optional[int] = None):
    """``with atomic_open(path) as f: f.write(...)``: a binary file that replaces ``path`` in one
    step when the block ends without an exception (and is discarded otherwise). ``mode``: the
    file's permissions (default: as a new file gets them, 0666 less the umask; mkstemp alone
    would give 0600)."""
    path = Path(path)
    if mode is None:
        umask = os.umask(0)
        os.umask(umask)
        mode = 0o666 & ~umask
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fchmod(f.fileno(), mode)
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    try:  # the rename itself must survive a power cut, not only the data
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


def atomic_write(path, data: bytes, mode: Optional[int] = None) -> None:
    """Replace ``path`` with ``data`` atomically (see :func:`atomic_open`)."""
    with atomic_open(path, mode) as f:
        f.write(data)


def json_safe(d):
    """A JSON-safe copy: NaN/inf become None, numpy scalars Python numbers, keys strings."""
    if isinstance(d, dict):
        return {str(k): json_safe(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [json_safe(v) for v in d]
    if isinstance(d, float):
        return d if math.isfinite(d) else None
    if hasattr(d, "item") and hasattr(d, "dtype"):  # numpy scalar or 0-d array
        return json_safe(d.item()) if getattr(d, "ndim", 0) == 0 else json_safe(d.tolist())
    return d
