"""workbench's own C++ sources built into shared libraries on first use and loaded with ctypes.

Built with g++ (found on the PATH) into the cache (``cache_dir('native')``), keyed by the source,
the build arguments, the compiler's version and ``key``; written to a temporary file and renamed,
so a concurrent or interrupted build never leaves half a library. ``build`` returns None where
that is not possible (no g++, a failed build); every caller then runs its Python twin, which
computes the same numbers (the tests hold each pair equal).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from workbench.cache import cache_dir

__all__ = ["build", "write_source"]


def build(source: Path, args: tuple[str, ...] = (), key: bytes = b"", name: str | None = None) -> ctypes.CDLL | None:
    """The shared library of ``source`` (compiled with ``args`` after it), or None. ``key``
    must hold whatever else the build reads (included headers, generated code); the library
    is cached as ``name`` (default: the source's stem) plus the hash."""
    compiler = shutil.which("g++")
    if compiler is None:
        return None
    version = subprocess.run([compiler, "--version"], capture_output=True, text=True).stdout
    digest = hashlib.sha256(source.read_bytes() + repr(args).encode() + version.encode() + key).hexdigest()[:16]
    path = cache_dir("native") / f"{name or source.stem}-{digest}.so"
    try:
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(suffix=".so", dir=path.parent)
            os.close(fd)
            cmd = [compiler, "-O2", "-std=c++17", "-shared", "-fPIC", str(source), *args, "-o", tmp]
            if subprocess.run(cmd, capture_output=True).returncode != 0:
                os.unlink(tmp)
                return None
            os.replace(tmp, path)
        return ctypes.CDLL(str(path))
    except OSError:   # an unwritable cache, a library this machine cannot load
        return None


def write_source(text: str, filename: str) -> Path | None:
    """``text`` as ``filename`` in a cache folder named by its hash (for generated code that a
    build includes), written atomically; None if the cache cannot be written."""
    folder = cache_dir("native") / f"src-{hashlib.sha256(text.encode()).hexdigest()[:16]}"
    target = folder / filename
    try:
        if not target.is_file():
            folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=folder)
            with os.fdopen(fd, "w") as f:
                f.write(text)
            os.replace(tmp, target)
    except OSError:
        return None
    return folder
