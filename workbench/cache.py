"""Where workbench keeps what it can recompute: ``$WORKBENCH_CACHE`` or ``~/.cache/workbench``."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def cache_dir(kind: str) -> Path:
    """The cache's subfolder ``kind`` (``laps``, ``native``); not created here."""
    root = os.environ.get("WORKBENCH_CACHE") or Path.home() / ".cache" / "workbench"
    return Path(root) / kind


def write_atomically(path: Path, write: Callable, binary: bool = False) -> bool:
    """``write(file)`` into a file beside ``path``, then renamed onto it (a kill leaves the last
    whole file); False, and nothing left behind, if the folder cannot be written (callers treat
    the cache as best effort)."""
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=path.suffix)
        with os.fdopen(fd, "wb" if binary else "w") as f:
            write(f)
        os.replace(tmp, path)
        return True
    except OSError:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        return False
