// The serial robot's IK loop (best_feasible_motion in serial_robot.py) in C++: per period the
// generated code of the CasADi function _ik_period, the box least squares (box_qp.hpp) and the
// Ruckig safety filter (tracking/ruckig_filter.hpp), so that a whole run is one call from Python.
// Built per generated code (it carries the robot and IK parameters) by ik_native.py;
// tests/test_serial_robot.py holds it equal to the Python loop.
#include <cmath>
#include <cstdint>
#include <vector>

#include "box_qp.hpp"
#include "ruckig_filter.hpp"

extern "C" {
#include "ik_period_generated.c"
}

namespace {

struct IkLoop {
    wb_filter::Filter filter;
    std::vector<const casadi_real*> arg;
    std::vector<casadi_real*> res;
    std::vector<casadi_int> iw;
    std::vector<casadi_real> w;
    double dt;
};

}  // namespace

extern "C" {

// limits: (6, 5) rows (q_min, q_max, v_max, a_max, j_max) per joint; period [s].
void* wb_ik_new(const double* limits, double period) {
    auto* loop = new IkLoop{};
    for (int j = 0; j < 6; ++j) {
        const double* l = limits + 5 * j;
        loop->filter.limits.push_back({l[0], l[1], l[2], l[3], l[4]});
    }
    loop->filter.period = loop->filter.preview = loop->dt = period;
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    ik_period_work(&sz_arg, &sz_res, &sz_iw, &sz_w);
    loop->arg.resize(sz_arg);
    loop->res.resize(sz_res);
    loop->iw.resize(sz_iw);
    loop->w.resize(sz_w);
    return loop;
}

void wb_ik_free(void* loop) { delete static_cast<IkLoop*>(loop); }

// Periods k0 .. n - 1 from state (q, q', q''_prev: 18, updated in place) over refs (n, 18).
// wish0: the joint accelerations to use in period k0 (NULL: solve for them). Writes out_q,
// out_dq, out_ddq, err (n, 6) and braked (n, 6). Returns n when done; k when period k's box
// problem did not settle (the state is period k's, Python solves it and calls again with
// wish0); -1 - k when a stop could not be planned.
int64_t wb_ik_run(void* handle, int64_t k0, int64_t n, double* state, const double* refs, const double* wish0,
                  double* out_q, double* out_dq, double* out_ddq, double* err, uint8_t* braked) {
    auto& loop = *static_cast<IkLoop*>(handle);
    double* q = state;
    double* dq = state + 6;
    double* ddq = state + 12;
    double h[36], g[6], lo[6], hi[6], e[6], a[72], b[12], wish[6];
    const double dt = loop.dt, dt3 = std::pow(dt, 3.0);
    for (int64_t k = k0; k < n; ++k) {
        loop.arg[0] = q;
        loop.arg[1] = dq;
        loop.arg[2] = ddq;
        loop.arg[3] = refs + 18 * k;
        double* outputs[7] = {h, g, lo, hi, e, a, b};
        for (int i = 0; i < 7; ++i) loop.res[i] = outputs[i];
        ik_period(loop.arg.data(), loop.res.data(), loop.iw.data(), loop.w.data(), 0);
        for (int i = 0; i < 6; ++i) err[6 * k + i] = e[i];
        if (k == k0 && wish0 != nullptr) {
            for (int i = 0; i < 6; ++i) wish[i] = wish0[i];
        } else if (!wb_box::box_least_squares(6, h, g, lo, hi, 50, wish)) {
            return k;
        }
        for (int i = 0; i < 6; ++i) {
            out_q[6 * k + i] = q[i];
            out_dq[6 * k + i] = dq[i];
            out_ddq[6 * k + i] = ddq[i];
        }
        try {
            for (int i = 0; i < 6; ++i) {   // the wish as a state one period ahead, with constant jerk
                const double jerk = (wish[i] - ddq[i]) / dt;
                const double target_v = dq[i] + 0.5 * (ddq[i] + wish[i]) * dt;
                const double target_q = q[i] + dq[i] * dt + 0.5 * ddq[i] * dt * dt + jerk * dt3 / 6;
                double joint[3] = {q[i], dq[i], ddq[i]};
                braked[6 * k + i] = wb_filter::step(loop.filter, i, joint, target_q, target_v, wish[i]);
                q[i] = joint[0];
                dq[i] = joint[1];
                ddq[i] = joint[2];
            }
        } catch (...) {
            return -1 - k;
        }
    }
    return n;
}

}  // extern "C"
