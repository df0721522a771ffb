"""Strict conversion of TOML tables into frozen parameter dataclasses.

``build(cls, table, where)`` checks every key against the dataclass fields (unknown keys and
missing required keys are errors), converts values by the field's type annotation and lets the
dataclass validate itself in ``__post_init__``. Every error is an ``InputError`` whose message
starts with ``where`` (file and key path), e.g. ``study.toml: cueing.translational.x.zeta: ...``.

Supported annotations: float (int accepted), int, str, bool, Literal[...], nested dataclasses,
``tuple[T, ...]`` and fixed ``tuple[T1, T2]`` (TOML arrays), and ``X | None``.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping

from workbench.errors import InputError

__all__ = ["GRAVITY_RANGE_MPS2", "MAGNITUDES", "build", "check_positive", "check_range", "in_range",
           "positive", "to_table"]

MAGNITUDES = (1e-12, 1e9)
"""Every finite number of a study other than 0 has a magnitude in this range (SI units): no
parameter of a motion simulator is outside it, and numbers beyond it only overflow or underflow
the numerics (a gravity of 1e300 m/s^2, a servo lag of 1e-300 s). Infinite values are left to
the fields that mean "none" by them."""


def in_range(value, where: str) -> float:
    """``value`` (a number) as a float, InputError naming ``where`` and its unit if it is nan or
    its magnitude is outside ``MAGNITUDES``."""
    try:
        number = float(value)
    except OverflowError:
        raise InputError(f"{where}: {_short(value)} is out of range (magnitudes "
                         f"{MAGNITUDES[0]:g} .. {MAGNITUDES[1]:g}{_unit(where)})") from None
    if math.isnan(number):
        raise InputError(f"{where}: expected a number, got nan")
    size = abs(number)
    if math.isfinite(number) and size != 0 and not MAGNITUDES[0] <= size <= MAGNITUDES[1]:
        raise InputError(f"{where}: {number:g}{_unit(where)} is out of range (magnitudes "
                         f"{MAGNITUDES[0]:g} .. {MAGNITUDES[1]:g}{_unit(where)})")
    return number


def _unit(where: str) -> str:
    from workbench.keys import unit_of

    unit = unit_of(where.rsplit(".", 1)[-1].split("[", 1)[0].strip())
    return f" {unit}" if unit else ""


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 20 else f"{text[:8]}...({len(text)} digits)"


def positive(value, where: str) -> float:
    """``value`` as a float if it is a positive finite number, else InputError naming ``where``."""
    number = not isinstance(value, bool) and isinstance(value, (int, float))
    if number and not (isinstance(value, float) and math.isnan(value)):
        value = in_range(value, where)
        if value > 0 and math.isfinite(value):
            return value
    raise InputError(f"{where} must be a positive finite number, got {_short(value)}")


GRAVITY_RANGE_MPS2 = (1.0, 30.0)
"""The gravity a study may give [m/s^2]: Earth's 9.81, or the Moon's 1.6 up to Jupiter's 24.8."""

MAX_SIZE_M = 20.0
"""The largest length or position a platform's geometry or a cueing's neutral position may give
[m]: beyond it a typo in a unit, not a simulator (a KR 500 reaches 2.8 m)."""


def check_range(obj, name: str, low: float, high: float) -> None:
    """Field ``name`` of ``obj`` lies in [low, high] (InputError naming the field and its unit)."""
    value = getattr(obj, name)
    if not low <= value <= high:
        raise InputError(f"{name}: {value:g}{_unit(name)} is outside [{low:g}, {high:g}]{_unit(name)}")


def check_positive(obj, *names: str) -> None:
    """The field rule of the parameter dataclasses: each named field of ``obj`` (a number, or a
    tuple of numbers) is positive and finite; InputError naming the field (``build`` puts the
    file and key path before it)."""
    for name in names:
        value = getattr(obj, name)
        for v in value if isinstance(value, tuple) else (value,):
            positive(v, name)


def build(cls, table, where: str):
    """Instantiate dataclass ``cls`` from the mapping ``table``; ``where`` prefixes messages."""
    if not isinstance(table, Mapping):
        raise InputError(f"{where}: expected a table, got {_describe(table)}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in table:
        if key not in fields:
            raise InputError(f"{where}: unknown key '{key}' (allowed: {', '.join(fields)})")
    kwargs = {}
    for name, f in fields.items():
        if name in table:
            kwargs[name] = _convert(hints[name], table[name], f"{where}.{name}")
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise InputError(f"{where}: missing required key '{name}'")
    try:
        return cls(**kwargs)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None


def _convert(tp, value, where: str):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(inner, value, where)
    if origin is typing.Literal:
        if value not in args:
            raise InputError(f"{where}: expected one of {', '.join(repr(a) for a in args)}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise InputError(f"{where}: expected an array, got {_describe(value)}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise InputError(f"{where}: expected an array of {len(args)} elements, got {len(value)}")
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if dataclasses.is_dataclass(tp):
        return build(tp, value, where)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{where}: expected a number, got {_describe(value)}")
        return in_range(value, where)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(f"{where}: expected an integer, got {_describe(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise InputError(f"{where}: expected true or false, got {_describe(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise InputError(f"{where}: expected a string, got {_describe(value)}")
        return value
    raise TypeError(f"config: unsupported annotation {tp!r} at {where}")  # programming error


def _describe(value) -> str:
    if isinstance(value, Mapping):
        return "a table"
    if isinstance(value, list):
        return "an array"
    return f"{type(value).__name__} {value!r}"


def to_table(obj) -> dict:
    """Inverse of ``build``: a dataclass as nested plain dicts/lists (infinite floats dropped)."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            out[f.name] = to_table(v)
        elif isinstance(v, tuple):
            out[f.name] = [to_table(x) if dataclasses.is_dataclass(x) else _plain(x) for x in v]
        elif isinstance(v, float) and math.isinf(v):
            continue
        elif v is not None:
            out[f.name] = _plain(v)
    return out


def _plain(v):
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    return v
