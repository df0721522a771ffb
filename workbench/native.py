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

__all__ = ["build"]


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
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".so", dir=path.parent)
        os.close(fd)
        cmd = [compiler, "-O2", "-std=c++17", "-shared", "-fPIC", str(source), *args, "-o", tmp]
        if subprocess.run(cmd, capture_output=True).returncode != 0:
            os.unlink(tmp)
            return None
        os.replace(tmp, path)
    try:
        return ctypes.CDLL(str(path))
    except OSError:   # e.g. a library this machine cannot load
        return None
