// The tracker's C API over the safety filter (ruckig_filter.hpp), for ctypes.
#include "ruckig_filter.hpp"

using namespace wb_filter;

extern "C" {

// limits: (n, 5) rows (p_min, p_max, v_max, a_max, j_max).
void* wb_filter_new(int n, const double* limits, double period, double preview) {
    auto* f = new Filter{};
    for (int j = 0; j < n; ++j) {
        const double* l = limits + 5 * j;
        f->limits.push_back({l[0], l[1], l[2], l[3], l[4]});
    }
    f->period = period;
    f->preview = preview;
    return f;
}

void wb_filter_free(void* f) { delete static_cast<Filter*>(f); }

// One period of every axis: state (n, 3) in place, refs (n, 3), braked (n). 0, or -1 on failure.
int wb_filter_step(void* handle, double* state, const double* refs, uint8_t* braked) {
    auto& f = *static_cast<Filter*>(handle);
    try {
        for (size_t j = 0; j < f.limits.size(); ++j)
            braked[j] = step(f, j, state + 3 * j, refs[3 * j], refs[3 * j + 1], refs[3 * j + 2]);
    } catch (...) {
        return -1;
    }
    return 0;
}

// Axis j over n samples from start (3): targets (n, 3) row k steps sample k to k + 1; out (n, 3)
// states, braked (n) (braked[0] = 0). 0, or -1 - k when the stop from sample k failed.
int wb_filter_track_axis(void* handle, int j, int64_t n, const double* start, const double* targets,
                         double* out, uint8_t* braked) {
    auto& f = *static_cast<Filter*>(handle);
    double state[3] = {start[0], start[1], start[2]};
    braked[0] = 0;
    int64_t k = 0;
    try {
        for (k = 0; k < n; ++k) {
            out[3 * k] = state[0];
            out[3 * k + 1] = state[1];
            out[3 * k + 2] = state[2];
            if (k + 1 == n) break;
            braked[k + 1] = step(f, j, state, targets[3 * k], targets[3 * k + 1], targets[3 * k + 2]);
        }
    } catch (...) {
        return static_cast<int>(-1 - k);
    }
    return 0;
}

}  // extern "C"
