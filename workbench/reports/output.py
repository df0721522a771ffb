"""Output folders that appear whole or not at all."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from workbench.errors import InputError

__all__ = ["atomic_directory", "write_columns"]


@contextmanager
def atomic_directory(final: str | Path) -> Iterator[Path]:
    """Yield a fresh temporary folder beside ``final``; on success it replaces ``final``.

    If the body raises (or is interrupted), the temporary folder is removed and ``final`` is left
    exactly as it was.
    """
    final = Path(final)
    if final.exists() and not final.is_dir():
        raise InputError(f"{final}: output path exists and is not a folder")
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.tmp-", dir=final.parent))
    except OSError as exc:
        raise InputError(f"{final}: cannot create output folder ({exc.strerror})") from None
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if final.exists():
        old = final.with_name(f".{final.name}.old-{os.getpid()}")
        os.rename(final, old)
        os.rename(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.rename(tmp, final)


def write_columns(path: Path, columns: dict) -> None:
    """Write named (N,) columns as CSV with a header line (10 significant digits)."""
    import numpy as np

    with open(path, "w", newline="") as fh:
        fh.write(",".join(columns) + "\n")
        np.savetxt(fh, np.column_stack(list(columns.values())), delimiter=",", fmt="%.10g")
