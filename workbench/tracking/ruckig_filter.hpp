// The position safety filter of workbench/tracking/ruckig_tracker.py, in C++ over Ruckig's own
// library: the same algorithm, step by step, so that a whole run needs one call from Python; where
// Ruckig's trajectory lasts the preview, it comes from Ruckig's step 2 alone (planned_to_preview).
// tests/test_tracking.py holds both implementations equal. Units as there: positions [m or rad],
// velocities per s, accelerations per s^2, jerk per s^3. Included by ruckig_filter.cpp (the
// tracker's C API) and by platforms/ik_loop.cpp (the serial robot's IK loop).
#pragma once

#include <ruckig/ruckig.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <optional>
#include <tuple>
#include <vector>

namespace wb_filter {

using namespace ruckig;

constexpr double kRangeTol = 1e-12;   // _RANGE_TOL_M
constexpr double kSegmentTol = 1e-12;   // _SEGMENT_TOL

struct Limits {
    double p_min, p_max, v_max, a_max, j_max;
};

struct Filter {
    std::vector<Limits> limits;
    double period, preview;
    Ruckig<1> otg;
    InputParameter<1> input;
    Trajectory<1> trajectory, stop_trajectory;
};

struct Failure {};   // a stop Ruckig could not plan (not reachable from a valid state)

inline bool ok(Result r) { return r == Result::Working || r == Result::Finished; }

inline double roundoff(double x, double lo, double hi) {
    const double tol = 1e-9 * (hi - lo);
    if (hi < x && x <= hi + tol) return hi;
    if (lo - tol <= x && x < lo) return lo;
    return x;
}

inline void set_limits(Filter& f, const Limits& lim) {
    f.input.max_velocity[0] = lim.v_max;
    f.input.max_acceleration[0] = lim.a_max;
    f.input.max_jerk[0] = lim.j_max;
}

// Time-optimal stop from (p, v, a) into traj; false when already at rest.
inline bool stop(Filter& f, const Limits& lim, double p, double v, double a, Trajectory<1>& traj) {
    if (v == 0.0 && a == 0.0) return false;
    set_limits(f, lim);
    f.input.control_interface = ControlInterface::Velocity;
    f.input.current_position[0] = p;
    f.input.current_velocity[0] = v;
    f.input.current_acceleration[0] = a;
    f.input.target_velocity[0] = 0.0;
    f.input.target_acceleration[0] = 0.0;
    f.input.minimum_duration = std::nullopt;
    if (!ok(f.otg.calculate(f.input, traj))) throw Failure{};
    return true;
}

inline void position_range(const Trajectory<1>& traj, double p0, double& lo, double& hi) {
    const auto profiles = traj.get_profiles();
    const Profile& prof = profiles[0][0];
    if (std::abs(prof.p[0] - p0) > 1e-12) {   // a brake pre-phase: sample densely
        const double duration = traj.get_duration();
        lo = hi = p0;
        for (int i = 0; i <= 2000; ++i) {
            const double t = (i == 2000) ? duration : i * (duration / 2000.0);
            double pos, vel, acc, jerk;
            size_t section;
            traj.at_time(t, pos, vel, acc, jerk, section);
            if (i == 0) lo = hi = pos;
            lo = std::min(lo, pos);
            hi = std::max(hi, pos);
        }
        return;
    }
    lo = hi = p0;
    for (size_t k = 0; k < prof.t.size(); ++k) {
        const double dt = prof.t[k];
        if (dt <= 0) continue;
        const double p = prof.p[k], v = prof.v[k], a = prof.a[k], jk = prof.j[k];
        double taus[3] = {dt, NAN, NAN};
        if (jk == 0.0) {
            if (a != 0.0) taus[1] = -v / a;
        } else {
            const double disc = a * a - 2.0 * jk * v;
            if (disc >= 0.0) {
                const double r = std::sqrt(disc);
                taus[1] = (-a + r) / jk;
                taus[2] = (-a - r) / jk;
            }
        }
        for (double tau : taus) {
            if (0 < tau && tau <= dt) {
                const double x = p + v * tau + a * tau * tau / 2 + jk * std::pow(tau, 3.0) / 6;
                lo = std::min(lo, x);
                hi = std::max(hi, x);
            }
        }
    }
}

// Upper bound of |x(t) - p| over the time-optimal stop (see stop_excursion_bound in Python).
inline double stop_excursion_bound(const Limits& lim, double v, double a) {
    const double peak_v = std::abs(v) + a * a / (2.0 * lim.j_max);
    const double t_level = std::abs(a) / lim.j_max;
    const double t_stop = (peak_v > lim.a_max * lim.a_max / lim.j_max)
        ? peak_v / lim.a_max + lim.a_max / lim.j_max : 2.0 * std::sqrt(peak_v / lim.j_max);
    return 1.25 * peak_v * (t_level + t_stop);
}

inline bool is_safe(Filter& f, const Limits& lim, double p, double v, double a) {
    const bool pushing = a * v > 0 || v == 0.0;
    if (std::abs(v) + (pushing ? a * a / (2.0 * lim.j_max) : 0.0) > lim.v_max * (1 + 1e-12)) return false;
    const double reach = stop_excursion_bound(lim, v, a);
    if (p - reach >= lim.p_min && p + reach <= lim.p_max) return true;
    double lo = p, hi = p;
    if (stop(f, lim, p, v, a, f.stop_trajectory)) position_range(f.stop_trajectory, p, lo, hi);
    return lo >= lim.p_min - kRangeTol && hi <= lim.p_max + kRangeTol;
}

// Whether constant jerk over one period T leads from (p, v, a) to (pt, vt, at) inside the jerk,
// acceleration and velocity limits (see one_jerk_segment in Python).
inline bool one_jerk_segment(const Limits& lim, double T, double p, double v, double a, double pt, double vt,
                             double at) {
    const double j = (at - a) / T;
    if (std::abs(j) > lim.j_max || std::abs(a) > lim.a_max || std::abs(at) > lim.a_max) return false;
    if (std::abs(v) > lim.v_max || std::abs(vt) > lim.v_max) return false;
    const double v_end = v + a * T + j * T * T / 2;
    const double p_end = p + v * T + a * T * T / 2 + j * T * T * T / 6;
    if (std::abs(v_end - vt) > kSegmentTol * lim.v_max) return false;
    if (std::abs(p_end - pt) > kSegmentTol * (lim.p_max - lim.p_min)) return false;
    if (j != 0.0 && 0.0 < -a / j && -a / j < T) return std::abs(v - a * a / (2 * j)) <= lim.v_max;
    return true;
}

// Whether Ruckig accepts (vt, at) as a target (InputParameter::validate): no acceleration that
// must carry the velocity past its limit under the jerk limit.
inline bool valid_target(const Limits& lim, double vt, double at) {
    if (at < 0 && vt + at * at / (2 * lim.j_max) > lim.v_max) return false;
    return !(at > 0 && vt - at * at / (2 * lim.j_max) < -lim.v_max);
}

// The state at time t, before the end of a trajectory made of profile prof alone, as
// Trajectory::at_time gives it (its acceleration held past the profile's phases, which may sum to
// a little less than the duration).
inline void sample(const Profile& prof, double t, double out[3]) {
    const double end = prof.t_sum.back();
    if (t >= end) {
        std::tie(out[0], out[1], out[2]) = integrate(t - end, prof.p.back(), prof.v.back(), prof.a.back(), 0.0);
        return;
    }
    const size_t k = std::upper_bound(prof.t_sum.begin(), prof.t_sum.end(), t) - prof.t_sum.begin();
    std::tie(out[0], out[1], out[2]) =
        integrate(k > 0 ? t - prof.t_sum[k - 1] : t, prof.p[k], prof.v[k], prof.a[k], prof.j[k]);
}

// Ruckig's trajectory to the target when it lasts the preview, from Ruckig's step 2 alone; false
// where that is not known without its step 1. For one axis with a minimum duration T, Ruckig's
// calculate() (0.19, calculator_target.hpp) plans no brake pre-trajectory from a state that will
// not exceed its limits; its step 1 finds the shortest and the blocked durations, and where T is
// neither, its step 2 plans the profile of duration T. Step 2 finding that profile shows T is
// feasible, so the trajectory is the same; step 1 is about half the time of a calculate(). On the
// 3-DOF tracked study at 1 kHz (preview 10 periods) 99 % of the periods take this way, their
// states bit for bit those of calculate(). Of 3 M random states and targets (previews of 1-12
// periods), 5 differ, by up to 0.026 m/s^2 and 3e-9 m: T at the shortest duration or at a blocked
// interval's edge, where step 1 and step 2 disagree by round-off on whether T is feasible. Both
// trajectories meet the limits, and the safety check follows either.
inline bool planned_to_preview(const Filter& f, const Limits& lim, double p, double v, double a, double pt,
                               double vt, double at, double out[3]) {
    if (!std::isfinite(pt + vt + at)) return false;   // calculate() rejects it (validate)
    BrakeProfile brake;
    brake.get_position_brake_trajectory(v, a, lim.v_max, -lim.v_max, lim.a_max, -lim.a_max, lim.j_max);
    if (brake.t[0] > 0.0 || brake.t[1] > 0.0) return false;
    const double candidates[2] = {at, 0.0};
    for (int i = (at != 0.0 ? 0 : 1); i < 2; ++i) {
        if (!valid_target(lim, vt, candidates[i])) continue;   // calculate() rejects it as toward does
        Profile prof;
        prof.set_boundary(p, v, a, pt, vt, candidates[i]);
        PositionThirdOrderStep2 step2{f.preview, p, v, a, pt, vt, candidates[i], lim.v_max, -lim.v_max,
                                      lim.a_max, -lim.a_max, lim.j_max};
        if (!step2.get_profile(prof)) return false;   // a longer trajectory: Ruckig decides
        sample(prof, f.period, out);   // the period ends before the preview (toward asks so)
        return true;
    }
    return false;
}

inline bool toward(Filter& f, const Limits& lim, double p, double v, double a, double pt, double vt, double at,
            double out[3]) {
    if (f.preview == f.period && one_jerk_segment(lim, f.period, p, v, a, pt, vt, at)) {
        out[0] = pt;   // Ruckig's trajectory of that minimum duration ends there
        out[1] = vt;
        out[2] = at;
        return true;
    }
    // A preview of one period leaves targets that the period only just reaches (T at the shortest
    // duration, where step 1 and step 2 disagree by round-off): those stay with calculate().
    if (f.preview > f.period && planned_to_preview(f, lim, p, v, a, pt, vt, at, out)) return true;
    set_limits(f, lim);
    f.input.control_interface = ControlInterface::Position;
    f.input.current_position[0] = p;
    f.input.current_velocity[0] = v;
    f.input.current_acceleration[0] = a;
    f.input.minimum_duration = f.preview;
    const double candidates[2] = {at, 0.0};
    for (int i = (at != 0.0 ? 0 : 1); i < 2; ++i) {
        f.input.target_position[0] = pt;
        f.input.target_velocity[0] = vt;
        f.input.target_acceleration[0] = candidates[i];
        if (ok(f.otg.calculate(f.input, f.trajectory))) {
            f.trajectory.at_time(f.period, out[0], out[1], out[2]);
            return true;
        }
    }
    return false;
}

// One period of axis j: state (p, v, a) in place, returns whether the filter braked.
inline bool step(Filter& f, size_t j, double state[3], double p_ref, double v_ref, double a_ref) {
    const Limits& lim = f.limits[j];
    const double p = state[0], v = state[1], a = state[2];
    double pt = std::min(std::max(p_ref, lim.p_min), lim.p_max);
    double vt = std::min(std::max(v_ref, -lim.v_max), lim.v_max);
    double at = std::min(std::max(a_ref, -lim.a_max), lim.a_max);
    if ((pt >= lim.p_max && vt > 0) || (pt <= lim.p_min && vt < 0)) vt = 0.0;
    if (std::abs(vt) >= lim.v_max * (1 - 1e-9) || vt == 0.0) at = 0.0;
    double next[3];
    bool braked = !toward(f, lim, p, v, a, pt, vt, at, next) || !is_safe(f, lim, next[0], next[1], next[2]);
    if (braked) {
        if (!stop(f, lim, p, v, a, f.stop_trajectory)) {
            state[1] = state[2] = 0.0;
            return true;
        }
        f.stop_trajectory.at_time(f.period, next[0], next[1], next[2]);
    }
    state[0] = roundoff(next[0], lim.p_min, lim.p_max);
    state[1] = roundoff(next[1], -lim.v_max, lim.v_max);
    state[2] = roundoff(next[2], -lim.a_max, lim.a_max);
    return braked;
}

}  // namespace wb_filter

