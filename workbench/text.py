"""Reading a user's text file (study TOML, motion, telemetry and track CSVs): one way, one set of errors.

Accepted: UTF-8 with or without a byte-order mark (a spreadsheet's "CSV UTF-8" writes one), and
UTF-16 or UTF-32 that start with their byte-order mark (a spreadsheet's "Unicode text"). Anything
else that is not valid UTF-8 (Latin-1, Windows-1252, UTF-16 without a mark, a binary file) and any
NUL character is one ``InputError`` naming the file, the line and the column (characters from 1)
of the first bad byte, and saying to save the file as UTF-8. Lines end at ``\\n`` (a ``\\r``
before it belongs to the line end).

``utf8_blocks`` streams a file as UTF-8 bytes in blocks of whole lines (memory: one block,
``BLOCK_BYTES``, whatever the file's size; a line longer than ``MAX_LINE_BYTES`` is an error);
``read_text`` returns a small file's text, refusing one larger than its ``max_bytes``.
"""

from __future__ import annotations

import codecs
import gc
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from workbench.errors import InputError

__all__ = ["BLOCK_BYTES", "MAX_LINE_BYTES", "collector_paused", "reading_codec", "read_text",
           "utf8_blocks"]

BLOCK_BYTES = 1 << 22
"""Bytes read at a time [B]."""

MAX_LINE_BYTES = 1 << 20
"""The longest line a text file may have [B] (a file without line ends is not text)."""

# (byte-order mark, name in messages, stateful decoder, codec that reads the file with its mark)
_MARKS = ((codecs.BOM_UTF32_LE, "UTF-32", codecs.utf_32_le_decode, "utf-32"),
          (codecs.BOM_UTF32_BE, "UTF-32", codecs.utf_32_be_decode, "utf-32"),
          (codecs.BOM_UTF8, "UTF-8", None, "utf-8-sig"),
          (codecs.BOM_UTF16_LE, "UTF-16", codecs.utf_16_le_decode, "utf-16"),
          (codecs.BOM_UTF16_BE, "UTF-16", codecs.utf_16_be_decode, "utf-16"))


def _mark(head: bytes):
    for mark in _MARKS:
        if head.startswith(mark[0]):
            return mark
    return b"", "UTF-8", None, "utf-8"


def _open(path: Path, what: str):
    try:
        return open(path, "rb")
    except OSError as exc:
        raise InputError(f"{path}: cannot read {what} ({exc.strerror})") from None


def _read(fh, path: Path, what: str, size: int) -> bytes:
    try:
        return fh.read(size)
    except OSError as exc:
        raise InputError(f"{path}: cannot read {what} ({exc.strerror})") from None


def reading_codec(path: str | Path, what: str) -> str:
    """The Python codec that reads ``path`` as text with its byte-order mark dropped
    (``open(path, encoding=...)``); call it after ``utf8_blocks`` has checked the file."""
    path = Path(path)
    with _open(path, what) as fh:
        return _mark(_read(fh, path, what, 4))[3]


def _raw_chunks(path: Path, what: str, block_bytes: int, max_bytes: int | None) -> Iterator[bytes]:
    total = 0
    with _open(path, what) as fh:
        while chunk := _read(fh, path, what, block_bytes):
            total += len(chunk)
            if max_bytes is not None and total > max_bytes:
                raise InputError(f"{path}: larger than {max_bytes / 1e6:g} MB; a {what} is smaller "
                                 "(is it the right file?)")
            yield chunk


def _transcoded(chunks: Iterator[bytes], decode, name: str, path: Path, what: str) -> Iterator[bytes]:
    """UTF-16/UTF-32 chunks (after the mark) as UTF-8; an invalid sequence names its line and column."""
    pending, lines, column = b"", 0, 0   # undecoded bytes; line ends and characters of the line so far
    for chunk in chunks:
        data = pending + chunk
        try:
            text, used = decode(data, "strict", False)
        except UnicodeDecodeError as exc:
            good = decode(data[:exc.start], "strict", False)[0]
            line_start = good.rfind("\n") + 1
            col = (column if line_start == 0 else 0) + len(good) - line_start + 1
            line = lines + good.count("\n") + 1
            raise InputError(f"{path} line {line}, column {col}: not valid {name} "
                             f"text, though the file starts with a {name} byte-order mark; save the {what} "
                             "as UTF-8") from None
        pending = data[used:]
        line_start = text.rfind("\n") + 1
        lines += text.count("\n")
        column = (column if line_start == 0 else 0) + len(text) - line_start
        yield text.encode("utf-8")
    if pending:
        raise InputError(f"{path} line {lines + 1}, column {column + 1}: the file ends inside a {name} "
                         f"character; save the {what} as UTF-8")


def _where(block: bytes, pos: int, first_line: int) -> str:
    start = block.rfind(b"\n", 0, pos) + 1
    line = first_line + block.count(b"\n", 0, start)
    return f"line {line}, column {len(block[start:pos].decode('utf-8', 'replace')) + 1}"


def _checked(block: bytes, first_line: int, utf8: bool, path: Path, what: str) -> bytes:
    """``block`` if it is UTF-8 without a NUL, else the InputError for the first bad byte."""
    nul = block.find(b"\0")
    if utf8 and not block.isascii():
        try:
            block.decode("utf-8")
        except UnicodeDecodeError as exc:
            bad = exc.start
            if not 0 <= nul < bad:
                raise InputError(f"{path} {_where(block, bad, first_line)}: byte 0x{block[bad]:02X} is not "
                                 f"UTF-8 text; save the {what} as UTF-8") from None
    if nul >= 0:
        raise InputError(f"{path} {_where(block, nul, first_line)}: NUL character; a {what} is text "
                         "(binary, or UTF-16 without a byte-order mark?); save it as UTF-8")
    return block


def utf8_blocks(path: str | Path, what: str, block_bytes: int = BLOCK_BYTES,
                max_bytes: int | None = None) -> Iterator[tuple[int, bytes]]:
    """The file as checked UTF-8 bytes, without a byte-order mark, in blocks of whole lines (the
    last may lack its line end): (number of the block's first line, block). ``what`` names the
    file in messages ("motion CSV"); ``max_bytes``: refuse a larger file."""
    path = Path(path)
    chunks = _raw_chunks(path, what, block_bytes, max_bytes)
    first = next(chunks, b"")
    mark, name, decode, _ = _mark(first)
    rest = (c for part in ([first[len(mark):]], chunks) for c in part)
    utf8 = decode is None
    if not utf8:
        rest = _transcoded(rest, decode, name, path, what)
    carry, line = b"", 1
    for chunk in rest:
        end = chunk.rfind(b"\n") + 1
        if end == 0:
            carry += chunk
            if len(carry) > MAX_LINE_BYTES:
                raise InputError(f"{path} line {line}: longer than {MAX_LINE_BYTES // 1024} kB; a {what} "
                                 "has short lines (is it the right file?)")
            continue
        block, carry = carry + chunk[:end], chunk[end:]
        yield line, _checked(block, line, utf8, path, what)
        line += int(np.count_nonzero(np.frombuffer(block, np.uint8) == 10))   # 2x bytes.count's speed
    if carry:
        yield line, _checked(carry, line, utf8, path, what)


def read_text(path: str | Path, what: str, max_bytes: int) -> str:
    """The whole text of a small file (see the module docstring for what is accepted)."""
    return b"".join(block for _, block in utf8_blocks(path, what, max_bytes=max_bytes)).decode("utf-8")


@contextmanager
def collector_paused() -> Iterator[None]:
    """Python's cycle collector paused while a recursive parser (TOML, JSON) reads a user's text.

    A document nested deeply enough runs the parser into the recursion limit, which it reports as
    ``RecursionError``. A collection that started down there would run finalizers (of anything
    else's garbage) without the stack they need; their own ``RecursionError`` is then printed as
    "Exception ignored" beside the message, or fails a test that watches for it."""
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was_enabled:
            gc.enable()
