"""Jerk-limited online tracking with Ruckig, plus a safety filter that keeps every axis in range.

Each axis is its own 1-DOF Ruckig problem, updated once per control period: from the current
state (p, v, a) to the reference state ``preview_s`` ahead (position clipped into the range,
velocity and acceleration clipped to the limits), with that preview as minimum duration. Ruckig
keeps velocity, acceleration and jerk inside their limits.

Position limits: Ruckig's community edition accepts ``min_position``/``max_position`` but does not
enforce them (a target outside the range is simply reached; tests/test_tracking.py checks this
still holds for the installed version), and its ``position_extrema`` are wrong for the velocity
interface, so the stop's position range is computed here from the profile. The range is therefore
enforced here by invariance: a state is *safe* when the time-optimal stop from it (Ruckig's
velocity interface to v = a = 0) stays inside the range. The start state is at rest inside the
range, hence safe. Each period the tracking candidate is accepted only if its own stop is safe and
it does not already carry an acceleration that must push the velocity past its limit under the jerk
limit; otherwise the axis follows its stop from the current (safe) state, and the rest of a stop is
again a safe stop. So by induction every sample, and the motion between samples, stays inside the
range.

Most states are far from the range's ends: a closed-form bound of the stop's excursion
(``stop_excursion_bound``) proves them safe without planning the stop. The filter also exists
compiled (``ruckig_native``, the same algorithm in C++ over Ruckig's library), used when it can
be built; both give the same states (tests/test_tracking.py). The compiled one plans a trajectory
that lasts the preview with Ruckig's step 2 alone, half the time of Ruckig's whole calculation
and the same trajectory but where Ruckig's two steps disagree by round-off on whether the preview
is long enough (``planned_to_preview`` in ruckig_filter.hpp).
"""

from __future__ import annotations

import math

import numpy as np
import ruckig

from workbench.config import positive
from workbench.errors import InputError
from workbench.evaluation.limits import AxisLimits, mean_jerk
from workbench.tracking import ruckig_native
from workbench.tracking.base import TrackedMotion, Tracker

__all__ = ["RuckigTracker"]

_OK = (ruckig.Result.Working, ruckig.Result.Finished)
_RANGE_TOL_M = 1e-12
_SEGMENT_TOL = 1e-12
"""How closely (share of the velocity limit, of the position range) a target must be where one
constant-jerk period leads (``one_jerk_segment``)."""


def _shown(values) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in values) + "]"


def _position_range(traj, p0: float) -> tuple[float, float]:
    """(min, max) position over a 1-DOF Ruckig trajectory, from its jerk-constant phases.

    Ruckig's ``position_extrema`` is not usable for velocity-interface trajectories (0.19.4 reports
    a minimum of 0 regardless of the position), so extrema are found here: phase ends and the
    instants inside a phase where the velocity v0 + a0 t + j t^2 / 2 crosses zero.
    """
    prof = traj.profiles[0][0]
    if abs(prof.p[0] - p0) > 1e-12:  # a brake pre-phase we do not model: sample densely instead
        ts = np.linspace(0.0, traj.duration, 2001)
        ps = [traj.at_time(t)[0][0] for t in ts]
        return min(ps), max(ps)
    lo = hi = p0
    for k, dt in enumerate(prof.t):
        if dt <= 0:
            continue
        p, v, a, jk = prof.p[k], prof.v[k], prof.a[k], prof.j[k]
        for tau in (dt, *_velocity_zeros(v, a, jk)):
            if 0 < tau <= dt:
                x = p + v * tau + a * tau * tau / 2 + jk * tau**3 / 6
                lo, hi = min(lo, x), max(hi, x)
    return lo, hi


def _roundoff(x: float, lo: float, hi: float) -> float:
    """x clipped to [lo, hi] when it is outside by floating-point round-off only (< 1e-9 of the span)."""
    tol = 1e-9 * (hi - lo)
    if hi < x <= hi + tol:
        return hi
    if lo - tol <= x < lo:
        return lo
    return x


def one_jerk_segment(lim: AxisLimits, period_s: float, p: float, v: float, a: float, pt: float, vt: float,
                     at: float) -> bool:
    """Whether constant jerk over one period leads from (p, v, a) to (pt, vt, at) (to
    ``_SEGMENT_TOL``) inside the jerk, acceleration and velocity limits (the velocity's extremum
    within the period included). Then Ruckig's trajectory to that target with the period as its
    minimum duration lasts exactly the period (the segment is a feasible way, so the time-optimal
    one is no longer) and ends there: the filter takes the target without calling Ruckig. The
    serial robot's IK asks for such targets (its wish, reached with constant jerk)."""
    T = period_s
    j = (at - a) / T
    if abs(j) > lim.max_jerk or abs(a) > lim.max_acceleration or abs(at) > lim.max_acceleration:
        return False
    if abs(v) > lim.max_velocity or abs(vt) > lim.max_velocity:
        return False
    v_end = v + a * T + j * T * T / 2
    p_end = p + v * T + a * T * T / 2 + j * T * T * T / 6
    if abs(v_end - vt) > _SEGMENT_TOL * lim.max_velocity:
        return False
    if abs(p_end - pt) > _SEGMENT_TOL * (lim.max_position - lim.min_position):
        return False
    if j != 0.0 and 0.0 < -a / j < T:
        return abs(v - a * a / (2 * j)) <= lim.max_velocity
    return True


def stop_excursion_bound(v: float, a: float, lim: AxisLimits) -> float:
    """Upper bound [m] of |p(t) - p(0)| over the time-optimal stop (to v = a = 0) from (v, a).

    Along that stop |v(t)| <= |v| + a^2 / (2 j): the acceleration is first brought to zero
    with full jerk (any overshoot through zero is at most a^2 / (2 j)). Its duration is at most
    that of a feasible, slower stop: level the acceleration (|a| / j), then stop from at most
    that speed w with a jerk-limited trapezoid (w / a_max + a_max / j, or 2 sqrt(w / j) when
    a_max is not reached). Peak speed times duration, with 25 % margin.
    """
    peak_v = abs(v) + a * a / (2.0 * lim.max_jerk)
    j, a_max = lim.max_jerk, lim.max_acceleration
    t_stop = peak_v / a_max + a_max / j if peak_v > a_max * a_max / j else 2.0 * math.sqrt(peak_v / j)
    return 1.25 * peak_v * (abs(a) / j + t_stop)


def _velocity_zeros(v: float, a: float, j: float) -> tuple[float, ...]:
    """Times tau > 0 where v + a tau + j tau^2 / 2 = 0 (closed form; the hot path of the filter)."""
    if j == 0.0:
        return (-v / a,) if a != 0.0 else ()
    disc = a * a - 2.0 * j * v
    if disc < 0.0:
        return ()
    r = math.sqrt(disc)
    return ((-a + r) / j, (-a - r) / j)


class RuckigTracker(Tracker):
    """Ruckig tracking of n axes with the limits of each, every ``period_s``."""

    def __init__(self, limits: tuple[AxisLimits, ...], period_s: float, preview_s: float | None = None,
                 native: bool | None = None):
        """``native``: run the compiled filter (True: required, None: when it can be built,
        False: the Python implementation)."""
        positive(period_s, "tracking period [s]")
        preview_s = period_s if preview_s is None else preview_s
        if not (math.isfinite(preview_s) and preview_s >= period_s * (1 - 1e-9)):
            raise InputError(f"tracking.preview_s must be at least the control period {period_s} s, "
                             f"got {preview_s!r}")
        self.limits = tuple(limits)
        self.period_s = float(period_s)
        self.preview_s = float(preview_s)
        self._otg = ruckig.Ruckig(1)
        self._traj = ruckig.Trajectory(1)
        self._stop_traj = ruckig.Trajectory(1)
        self._inputs = [self._make_input(lim) for lim in self.limits]
        lib = ruckig_native.load() if native is not False else None
        if native and lib is None:
            raise RuntimeError("the compiled Ruckig filter cannot be built here "
                               "(needs g++ and the ruckig wheel's headers)")
        if any(lim.max_jerk is None for lim in self.limits):
            raise ValueError("RuckigTracker: every axis needs a jerk limit")
        table = [lim.row() for lim in self.limits]
        self._native = (None if lib is None
                        else ruckig_native.NativeFilter(lib, table, self.period_s, self.preview_s))

    @property
    def native(self) -> bool:
        """True when the compiled safety filter runs."""
        return self._native is not None

    @staticmethod
    def _make_input(lim: AxisLimits):
        inp = ruckig.InputParameter(1)
        inp.max_velocity = [lim.max_velocity]
        inp.max_acceleration = [lim.max_acceleration]
        inp.max_jerk = [lim.max_jerk]
        return inp

    # -- single-axis primitives -------------------------------------------------------------

    def _stop(self, j: int, p: float, v: float, a: float, traj=None):
        """Time-optimal stop from (p, v, a) (into ``traj`` if given), or None when already at rest."""
        if v == 0.0 and a == 0.0:
            return None
        traj = self._stop_traj if traj is None else traj
        inp = self._inputs[j]
        inp.control_interface = ruckig.ControlInterface.Velocity
        inp.current_position, inp.current_velocity, inp.current_acceleration = [p], [v], [a]
        inp.target_velocity, inp.target_acceleration = [0.0], [0.0]
        inp.minimum_duration = None
        if self._otg.calculate(inp, traj) not in _OK:
            # not reachable from a valid state
            raise RuntimeError(f"ruckig could not stop axis {j} from ({p}, {v}, {a})")
        return traj

    def _is_safe(self, j: int, p: float, v: float, a: float) -> bool:
        """The stop from (p, v, a) stays inside the range, and no velocity overshoot is inevitable
        (|v| + a^2 / (2 j) <= v_max while a pushes v further from zero)."""
        lim = self.limits[j]
        pushing = a * v > 0 or v == 0.0
        if abs(v) + (a * a / (2.0 * lim.max_jerk) if pushing else 0.0) > lim.max_velocity * (1 + 1e-12):
            return False
        reach = stop_excursion_bound(v, a, lim)
        if p - reach >= lim.min_position and p + reach <= lim.max_position:
            return True
        traj = self._stop(j, p, v, a)
        lo, hi = (p, p) if traj is None else _position_range(traj, p)
        return lo >= lim.min_position - _RANGE_TOL_M and hi <= lim.max_position + _RANGE_TOL_M

    def _toward(self, j: int, p, v, a, pt, vt, at, duration):
        """State after one period on the time-optimal way to (pt, vt, at), or None if infeasible."""
        if duration == self.period_s and one_jerk_segment(self.limits[j], duration, p, v, a, pt, vt, at):
            return pt, vt, at   # Ruckig's trajectory of that minimum duration ends there
        inp = self._inputs[j]
        inp.control_interface = ruckig.ControlInterface.Position
        inp.current_position, inp.current_velocity, inp.current_acceleration = [p], [v], [a]
        inp.minimum_duration = duration
        # A target whose acceleration must carry it past a velocity limit is unreachable as given;
        # then aim for the same position and velocity without acceleration.
        for target_acc in (at, 0.0) if at != 0.0 else (0.0,):
            inp.target_position, inp.target_velocity, inp.target_acceleration = [pt], [vt], [target_acc]
            try:
                result = self._otg.calculate(inp, self._traj)
            except ruckig.RuckigError:
                continue
            if result in _OK:
                pos, vel, acc = self._traj.at_time(self.period_s)
                return pos[0], vel[0], acc[0]
        return None

    def _target(self, j: int, p_ref: float, v_ref: float, a_ref: float):
        lim = self.limits[j]
        pt = min(max(p_ref, lim.min_position), lim.max_position)
        vt = min(max(v_ref, -lim.max_velocity), lim.max_velocity)
        at = min(max(a_ref, -lim.max_acceleration), lim.max_acceleration)
        if (pt >= lim.max_position and vt > 0) or (pt <= lim.min_position and vt < 0):
            vt = 0.0
        # A target still accelerating out of reach (v at its limit, a pushing further, or a stop
        # that would leave the range) is made to arrive without acceleration.
        if abs(vt) >= lim.max_velocity * (1 - 1e-9) or vt == 0.0:
            at = 0.0
        return pt, vt, at

    def step(self, j: int, p: float, v: float, a: float, p_ref: float, v_ref: float, a_ref: float):
        """One control period of axis j from the safe state (p, v, a) towards the reference state
        (reached after ``preview_s``): the next state and whether the safety filter braked."""
        nxt = self._toward(j, p, v, a, *self._target(j, p_ref, v_ref, a_ref), self.preview_s)
        braked = nxt is None or not self._is_safe(j, *nxt)
        if braked:
            stop = self._stop(j, p, v, a)
            if stop is None:
                return p, 0.0, 0.0, True
            pos, vel, acc = stop.at_time(self.period_s)
            nxt = (pos[0], vel[0], acc[0])
        lim = self.limits[j]
        # Ruckig meets its limits to floating-point round-off (seen: 1.2999000000000045 for 1.2999);
        # such excess, below 1e-9 of the limit, is clipped so that reports compare exactly.
        return (_roundoff(nxt[0], lim.min_position, lim.max_position),
                _roundoff(nxt[1], -lim.max_velocity, lim.max_velocity),
                _roundoff(nxt[2], -lim.max_acceleration, lim.max_acceleration), braked)

    def step_all(self, p, v, a, p_ref, v_ref, a_ref):
        """``step`` for every axis at once, arrays (n,): next (p, v, a) and braked."""
        if self._native is not None:
            got = self._native.step(p, v, a, p_ref, v_ref, a_ref)
            if got is None:
                raise RuntimeError(f"ruckig could not stop an axis from {list(zip(p, v, a))}")
            return got
        rows = [self.step(j, *args) for j, args in enumerate(zip(p, v, a, p_ref, v_ref, a_ref))]
        return tuple(np.array(col) for col in zip(*rows))

    # -- Tracker interface ------------------------------------------------------------------

    def track(self, t_s, position_m, velocity_mps, acceleration_mps2, start_position_m=None) -> TrackedMotion:
        """Track the references from rest at ``start_position_m`` (default: first reference, clipped)."""
        t = np.asarray(t_s, dtype=float)
        ref_p, ref_v, ref_a = (np.asarray(x, dtype=float)
                               for x in (position_m, velocity_mps, acceleration_mps2))
        n, m = ref_p.shape
        if m != len(self.limits):
            raise ValueError(f"RuckigTracker: {len(self.limits)} axes configured, references have {m}")
        tp = t + self.preview_s
        out_p, out_v, out_a = np.empty((n, m)), np.empty((n, m)), np.empty((n, m))
        braking = np.zeros((n, m), dtype=bool)
        for j, lim in enumerate(self.limits):
            p0 = ref_p[0, j] if start_position_m is None else float(start_position_m[j])
            p, v, a = min(max(p0, lim.min_position), lim.max_position), 0.0, 0.0
            # Reference state one preview ahead of every sample (linear interpolation, held at the end).
            tgt_p, tgt_v, tgt_a = (np.interp(tp, t, ref[:, j]) for ref in (ref_p, ref_v, ref_a))
            if self._native is not None:
                states, braking[:, j] = self._native.track_axis(j, np.array([p, v, a]),
                                                                np.column_stack([tgt_p, tgt_v, tgt_a]))
                out_p[:, j], out_v[:, j], out_a[:, j] = states.T
                continue
            for k in range(n):
                out_p[k, j], out_v[k, j], out_a[k, j] = p, v, a
                if k + 1 == n:
                    break
                p, v, a, braking[k + 1, j] = self.step(j, p, v, a, tgt_p[k], tgt_v[k], tgt_a[k])
        return TrackedMotion(t, out_p, out_v, out_a, mean_jerk(out_a, self.period_s), braking)

    def move(self, t0_s: float, from_m: np.ndarray, to_m: np.ndarray) -> TrackedMotion:
        """Jerk-limited rest-to-rest move of every axis (all axes arrive together), from t0_s.

        Rest-to-rest moves are monotonic, so a move between two positions inside the ranges stays
        inside. The last sample is exactly ``to_m`` at rest.
        """
        from_m = np.asarray(from_m, dtype=float)
        to_m = np.clip(np.asarray(to_m, dtype=float), [lim.min_position for lim in self.limits],
                       [lim.max_position for lim in self.limits])
        m = len(self.limits)
        otg = ruckig.Ruckig(m)
        inp = ruckig.InputParameter(m)
        traj = ruckig.Trajectory(m)
        inp.current_position, inp.current_velocity, inp.current_acceleration = (
            list(from_m), [0.0] * m, [0.0] * m)
        inp.target_position, inp.target_velocity, inp.target_acceleration = list(to_m), [0.0] * m, [0.0] * m
        inp.max_velocity = [lim.max_velocity for lim in self.limits]
        inp.max_acceleration = [lim.max_acceleration for lim in self.limits]
        inp.max_jerk = [lim.max_jerk for lim in self.limits]
        try:
            planned = otg.calculate(inp, traj) in _OK
        except ValueError:   # a result the binding does not know, e.g. -101: too long to plan
            planned = False
        if not planned:
            raise InputError(
                f"tracking: Ruckig cannot plan the rest-to-rest move from {_shown(from_m)} to "
                f"{_shown(to_m)} within the limits (velocity {_shown(inp.max_velocity)}, acceleration "
                f"{_shown(inp.max_acceleration)}, jerk {_shown(inp.max_jerk)}): too small for the distance?")
        steps = int(math.ceil(traj.duration / self.period_s - 1e-9))
        times = np.arange(steps + 1) * self.period_s
        states = [traj.at_time(min(tk, traj.duration)) for tk in times]
        p = np.array([s[0] for s in states]).reshape(-1, m)
        v = np.array([s[1] for s in states]).reshape(-1, m)
        a = np.array([s[2] for s in states]).reshape(-1, m)
        p[-1], v[-1], a[-1] = to_m, 0.0, 0.0
        return TrackedMotion(t0_s + times, p, v, a, mean_jerk(a, self.period_s),
                             np.zeros(p.shape, dtype=bool))

    def stop(self, t0_s: float, position_m, velocity_mps, acceleration_mps2) -> TrackedMotion:
        """Time-optimal stop of every axis from the given state, sampled until all are at rest."""
        m = len(self.limits)
        trajs = [
            self._stop(j, float(position_m[j]), float(velocity_mps[j]), float(acceleration_mps2[j]),
                       ruckig.Trajectory(1))
            for j in range(m)
        ]
        duration = max((tr.duration for tr in trajs if tr is not None), default=0.0)
        steps = int(math.ceil(duration / self.period_s - 1e-9))
        times = np.arange(steps + 1) * self.period_s
        p, v, a = (np.empty((steps + 1, m)) for _ in range(3))
        for j, tr in enumerate(trajs):
            for k, tk in enumerate(times):
                if tr is None:
                    p[k, j], v[k, j], a[k, j] = position_m[j], 0.0, 0.0
                else:
                    pos, vel, acc = tr.at_time(min(tk, tr.duration))
                    p[k, j], v[k, j], a[k, j] = pos[0], vel[0], acc[0]
        v[-1], a[-1] = 0.0, 0.0
        return TrackedMotion(t0_s + times, p, v, a, mean_jerk(a, self.period_s), np.ones(p.shape, dtype=bool))
