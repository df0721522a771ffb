"""Where workbench keeps what it can recompute: ``$WORKBENCH_CACHE`` or ``~/.cache/workbench``."""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir(kind: str) -> Path:
    """The cache's subfolder ``kind`` (``laps``, ``native``); not created here."""
    root = os.environ.get("WORKBENCH_CACHE") or Path.home() / ".cache" / "workbench"
    return Path(root) / kind
