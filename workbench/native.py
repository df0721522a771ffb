"""workbench's own C++ sources built into shared libraries on first use and loaded with ctypes.

Built with g++ (found on the PATH) into the cache (``cache_dir('native')``), keyed by the source,
the build arguments, the compiler's version and ``key``; written to a temporary file and renamed,
so a concurrent or interrupted build never leaves half a library. ``build`` returns None where
that is not possible; every caller then runs its Python twin, which computes the same numbers
(the tests hold each pair equal). A build that fails warns once, with the compiler's message.

``WORKBENCH_NATIVE`` chooses: ``auto`` (default: compiled where it can be built), ``off`` (the
Python twins only), ``require`` (a part that cannot be built is an error).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path

from workbench.cache import cache_dir

__all__ = ["NativeUnavailable", "build", "for_this_cpu", "mode", "ruckig_build_args", "write_source"]

MODES = ("auto", "off", "require")


class NativeUnavailable(RuntimeError):
    """A compiled part cannot be had here although ``WORKBENCH_NATIVE=require`` asks for it."""


def mode() -> str:
    """``WORKBENCH_NATIVE`` (auto, off or require)."""
    value = os.environ.get("WORKBENCH_NATIVE", "auto").strip().lower() or "auto"
    if value not in MODES:
        raise NativeUnavailable(f"WORKBENCH_NATIVE must be one of {', '.join(MODES)}, got {value!r}")
    return value


def _unavailable(what: str) -> None:
    """A part cannot be built: an error under ``require``, else a warning once per reason."""
    if mode() == "require":
        raise NativeUnavailable(f"WORKBENCH_NATIVE=require: {what}")
    _warn_once(what)


@functools.cache
def _warn_once(what: str) -> None:
    warnings.warn(f"workbench: {what}; running the (slower) Python implementation", RuntimeWarning,
                  stacklevel=4)


def _compiler() -> tuple[str, str] | None:
    compiler = shutil.which("g++")
    if compiler is None:
        return None
    return compiler, subprocess.run([compiler, "--version"], capture_output=True, text=True).stdout


def build(source: Path, args: tuple[str, ...] = (), key: bytes = b"",
          name: str | None = None) -> ctypes.CDLL | None:
    """The shared library of ``source`` (compiled with ``args`` after it), loaded, or None. ``key``
    must hold whatever else the build reads (included headers, generated code); the library
    is cached as ``name`` (default: the source's stem) plus the hash."""
    path = shared_library(source, args, key, name)
    if path is None:
        return None
    try:
        return ctypes.CDLL(str(path))
    except OSError as exc:   # a library this machine cannot load
        _unavailable(f"cannot load {path} ({exc})")
        return None


def shared_library(source: Path, args: tuple[str, ...] = (), key: bytes = b"",
                   name: str | None = None) -> Path | None:
    """``build``'s library file (built into the cache if not there yet), or None."""
    if mode() == "off":
        return None
    found = _compiler()
    if found is None:
        _unavailable("no C++ compiler (g++) on the PATH")
        return None
    compiler, version = found
    digest = hashlib.sha256(source.read_bytes() + repr(args).encode() + version.encode()
                            + key).hexdigest()[:16]
    path = cache_dir("native") / f"{name or source.stem}-{digest}.so"
    try:
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(suffix=".so", dir=path.parent)
            os.close(fd)
            cmd = [compiler, "-O2", "-std=c++17", "-shared", "-fPIC", str(source), *args, "-o", tmp]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                os.unlink(tmp)
                _unavailable(f"building {source.name} failed:\n{proc.stderr.strip()[-2000:]}")
                return None
            os.replace(tmp, path)
        return path
    except OSError as exc:   # an unwritable cache
        _unavailable(f"cannot build {source.name} in {path.parent} ({exc})")
        return None


@functools.cache
def ruckig_build_args() -> tuple[str, ...] | None:
    """Compiler arguments for code using Ruckig's C++ library from the ruckig wheel: its headers
    and static library, found in the wheel's own file list (their folders differ between wheel
    versions), or None if it ships none."""
    from importlib import metadata

    files = metadata.files("ruckig") or []
    headers = [f.locate() for f in files if f.name == "ruckig.hpp" and f.parent.name == "ruckig"]
    libraries = [f.locate() for f in files if f.name == "libruckig.a"]
    if not headers or not libraries:
        _unavailable("the installed ruckig wheel ships no C++ headers or static library")
        return None
    return (f"-I{Path(headers[0]).resolve().parent.parent}", str(Path(libraries[0]).resolve()))


@functools.cache
def for_this_cpu() -> tuple[tuple[str, ...], bytes]:
    """(Arguments that build for this machine's CPU, ``-O3 -march=native``, and what a build with
    them must also be keyed by: the target the compiler resolves native to, so that a cache shared
    with another CPU never loads code that CPU cannot run). No arguments where the compiler cannot
    say (the build is then the portable one)."""
    found = _compiler()
    if found is None:
        return (), b""
    query = subprocess.run([found[0], "-march=native", "-Q", "--help=target"], capture_output=True, text=True)
    if query.returncode != 0 or "-march=" not in query.stdout:
        return (), b""
    return ("-O3", "-march=native"), query.stdout.encode()


def ruckig_key() -> bytes:
    """What a build against Ruckig's library must be keyed by (version and library)."""
    from importlib import metadata

    args = ruckig_build_args() or ()
    return metadata.version("ruckig").encode() + (Path(args[-1]).read_bytes()[:4096] if args else b"")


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
    except OSError as exc:
        _unavailable(f"cannot write generated code into {folder} ({exc})")
        return None
    return folder
