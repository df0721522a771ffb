"""The ``[tracking]`` section of a study: how actuators follow their references.

Layout (per-actuator keys take one number for all or an array of one each)::

    [tracking]                           # optional; default tracker = "ideal" (no actuator dynamics)
    tracker = "ruckig"                   # jerk-limited tracking at the study's sample period
    preview_s = 0.01                     # reference taken this far ahead (>= one period)
    jerk_mps3 = 20.0                     # jerk limit [m/s^3]
    # velocity_mps, acceleration_mps2, stroke_m: tracker limits, default [limits]
    # park_m: park position of every actuator, default its rest position
    [tracking.servo]                     # optional servo lag after the tracker, per actuator
    kind = "first_order"                 # "none", "first_order" (time_constant_s),
    time_constant_s = 0.05               # "second_order" (omega_n_radps, zeta)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from workbench.config import build, positive
from workbench.errors import InputError
from workbench.evaluation.limits import AxisLimits
from workbench.tracking.servo import ServoLag

__all__ = ["DEFAULT_JERK_MPS3", "DEFAULT_TRACKER", "LIMIT_DEFAULTS", "LIMIT_KEYS", "TRACKERS",
           "TRACKING_KEYS", "TrackingSpec", "parse_actuator_limits", "parse_tracking", "per_actuator"]

DEFAULT_JERK_MPS3 = 20.0
"""Actuator jerk limit when a study gives none. Seed 001 publishes no jerk limit; 20 m/s^3 is ten
times its 2 m/s^2 acceleration limit per second (unverified, configurable)."""

LIMIT_KEYS = ("stroke_m", "velocity_mps", "acceleration_mps2")
LIMIT_DEFAULTS = {"stroke_m": 0.1, "velocity_mps": 0.2, "acceleration_mps2": 2.0}
"""Seed 001 Table 1: 0.1 m stroke, 0.2 m/s, 2 m/s^2."""
TRACKERS = ("ideal", "ruckig")
DEFAULT_TRACKER = "ideal"
TRACKING_KEYS = ("tracker", "preview_s", "jerk_mps3", "park_m", "servo") + LIMIT_KEYS
"""The keys of [tracking] (workbench/keys.py describes each)."""
_SERVO_KEYS = tuple(f.name for f in dataclasses.fields(ServoLag))


@dataclass(frozen=True)
class TrackingSpec:
    """How the actuators follow their references (per-actuator tuples, one entry each).

    tracker: "ideal" (exactly) or "ruckig" (jerk-limited, position-safe). limits: the tracker's
    limits per actuator, jerk included. park_m: park position per actuator (None: the rest
    position). servo: lag after the tracker.
    """

    tracker: str = DEFAULT_TRACKER
    preview_s: float | None = None
    limits: tuple[AxisLimits, ...] = ()
    park_m: tuple[float, ...] | None = None
    servo: tuple[ServoLag, ...] = ()

    @property
    def has_servo(self) -> bool:
        return any(lag.kind != "none" for lag in self.servo)


def per_actuator(table, keys: tuple[str, ...], n: int, where: str) -> list[dict]:
    """Split {key: number or array of n} into n dicts; unknown keys are errors."""
    if not isinstance(table, dict):
        raise InputError(f"{where}: expected a table")
    per_axis: list[dict] = [{} for _ in range(n)]
    for key, value in table.items():
        if key not in keys:
            raise InputError(f"{where}: unknown key '{key}' (allowed: {', '.join(keys)})")
        values = value if isinstance(value, list) else [value] * n
        if len(values) != n:
            raise InputError(f"{where}.{key}: expected a number or an array of {n}, got {len(values)} values")
        for axis, v in zip(per_axis, values):
            axis[key] = v
    return per_axis


def parse_actuator_limits(table, rest_m, where: str, defaults=None) -> tuple[AxisLimits, ...]:
    """[limits]-style table (stroke_m, velocity_mps, acceleration_mps2, each one for all or one
    per actuator) -> the actuators' ``AxisLimits`` about their rest lengths ``rest_m`` [m]."""
    defaults = defaults or [LIMIT_DEFAULTS] * len(rest_m)
    out = []
    for i, (axis, l0) in enumerate(zip(per_actuator(table, LIMIT_KEYS, len(rest_m), where), rest_m)):
        values = {k: positive(axis.get(k, defaults[i][k]), f"{where}.{k}") for k in LIMIT_KEYS}
        if values["stroke_m"] >= l0:
            raise InputError(f"{where}.stroke_m: {values['stroke_m']} m for actuator {i + 1} is not less "
                             f"than its rest length {l0:.4f} m; the leg cannot shorten that far")
        out.append(AxisLimits.about(float(l0), values["stroke_m"], values["velocity_mps"],
                                    values["acceleration_mps2"]))
    return tuple(out)


def parse_tracking(table, rest_m, limits: tuple[AxisLimits, ...], where: str) -> TrackingSpec:
    """The [tracking] table for actuators resting at ``rest_m`` whose own limits are ``limits``."""
    if not isinstance(table, dict):
        raise InputError(f"{where}: expected a table")
    table = dict(table)
    tracker = table.pop("tracker", DEFAULT_TRACKER)
    if tracker not in TRACKERS:
        raise InputError(f"{where}.tracker: expected {' or '.join(map(repr, TRACKERS))}, got {tracker!r}")
    preview = table.pop("preview_s", None)
    preview = None if preview is None else positive(preview, f"{where}.preview_s")
    servo_table = table.pop("servo", {})
    n = len(rest_m)
    per_axis = per_actuator(table, TRACKING_KEYS, n, where)
    jerk = [positive(axis.pop("jerk_mps3", DEFAULT_JERK_MPS3), f"{where}.jerk_mps3") for axis in per_axis]
    park = [axis.pop("park_m", None) for axis in per_axis]
    own = [{"stroke_m": lim.half_range, "velocity_mps": lim.max_velocity,
            "acceleration_mps2": lim.max_acceleration} for lim in limits]
    given = {k: [a[k] for a in per_axis] for k in LIMIT_KEYS if k in per_axis[0]}
    tracker_limits = tuple(dataclasses.replace(lim, max_jerk=j)
                           for lim, j in zip(parse_actuator_limits(given, rest_m, where, own), jerk))
    park_m = None
    if any(p is not None for p in park):
        park_m = []
        for i, (p, l0, lim) in enumerate(zip(park, rest_m, tracker_limits)):
            p = l0 if p is None else p
            number = not isinstance(p, bool) and isinstance(p, (int, float))
            if not (number and lim.min_position <= p <= lim.max_position):
                raise InputError(f"{where}.park_m: {p!r} for actuator {i + 1} is outside its range "
                                 f"{lim.min_position:.4f} .. {lim.max_position:.4f} m")
            park_m.append(float(p))
        park_m = tuple(park_m)
    servo = tuple(build(ServoLag, axis, f"{where}.servo")
                  for axis in per_actuator(servo_table, _SERVO_KEYS, n, f"{where}.servo"))
    if tracker == "ideal" and (preview is not None or any(lag.kind != "none" for lag in servo)):
        raise InputError(f"{where}: preview_s and servo need tracker = 'ruckig'")
    return TrackingSpec(tracker, preview, tracker_limits, park_m, servo)
