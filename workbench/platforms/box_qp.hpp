// The active-set box least squares of workbench/platforms/box_qp.py, step for step, for the
// IK's per-period problem: argmin 0.5 x'Hx - g'x over lo <= x <= hi, H positive definite
// (row-major n x n). Included by box_qp.cpp (its C API) and ik_loop.cpp (the robot's IK loop).
#pragma once
#include <algorithm>
#include <cmath>
#include <cstring>

namespace wb_box {

constexpr int kMax = 16;

// Solve the m x m system a y = b (row-major, copied) by Gaussian elimination with partial pivoting.
inline bool solve(int m, const double* a_in, const double* b_in, double* y) {
    double a[kMax * kMax], b[kMax];
    std::memcpy(a, a_in, sizeof(double) * m * m);
    std::memcpy(b, b_in, sizeof(double) * m);
    for (int c = 0; c < m; ++c) {
        int p = c;
        for (int r = c + 1; r < m; ++r)
            if (std::abs(a[r * m + c]) > std::abs(a[p * m + c])) p = r;
        if (a[p * m + c] == 0.0) return false;
        if (p != c) {
            for (int k = 0; k < m; ++k) std::swap(a[p * m + k], a[c * m + k]);
            std::swap(b[p], b[c]);
        }
        for (int r = c + 1; r < m; ++r) {
            const double f = a[r * m + c] / a[c * m + c];
            for (int k = c; k < m; ++k) a[r * m + k] -= f * a[c * m + k];
            b[r] -= f * b[c];
        }
    }
    for (int r = m - 1; r >= 0; --r) {
        double s = b[r];
        for (int k = r + 1; k < m; ++k) s -= a[r * m + k] * y[k];
        y[r] = s / a[r * m + r];
    }
    return true;
}

inline void gradient(int n, const double* h, const double* g, const double* x, double* grad) {
    for (int i = 0; i < n; ++i) {
        double s = 0.0;
        for (int k = 0; k < n; ++k) s += h[i * n + k] * x[k];
        grad[i] = s - g[i];
    }
}

// 1 with the exact minimiser in x (KKT conditions hold), 0 when it was not found within
// ``iterations`` active-set changes. A primal active set: from the unconstrained minimiser
// clipped into the box (its clipped variables held at their bounds), each step solves for the
// free variables with the held ones fixed; a step that would leave the box stops at the first
// bound it meets and holds that variable there; a step inside releases the held variable whose
// multiplier has the wrong sign (the largest), until none has. The cost falls at every step, so
// no working set repeats.
inline int box_least_squares(int n, const double* h, const double* g, const double* lo, const double* hi,
                             int iterations, double* x) {
    if (n > kMax || !solve(n, h, g, x)) return 0;
    bool inside = true;
    for (int i = 0; i < n; ++i) inside = inside && x[i] >= lo[i] && x[i] <= hi[i];
    if (inside) return 1;
    bool held[kMax];
    for (int i = 0; i < n; ++i) {
        held[i] = x[i] < lo[i] || x[i] > hi[i];
        x[i] = std::min(std::max(x[i], lo[i]), hi[i]);
    }
    double gmax = 0.0;
    for (int i = 0; i < n; ++i) gmax = std::max(gmax, std::abs(g[i]));
    const double tol = 1e-9 * (gmax + 1.0);
    double grad[kMax], sub[kMax * kMax], rhs[kMax], y[kMax];
    int free_index[kMax];
    for (int it = 0; it < iterations; ++it) {
        int m = 0;
        for (int i = 0; i < n; ++i)
            if (!held[i]) free_index[m++] = i;
        for (int r = 0; r < m; ++r) {
            const int i = free_index[r];
            double s = g[i];
            for (int k = 0; k < n; ++k)
                if (held[k]) s -= h[i * n + k] * x[k];
            rhs[r] = s;
            for (int c = 0; c < m; ++c) sub[r * m + c] = h[i * n + free_index[c]];
        }
        if (m > 0 && !solve(m, sub, rhs, y)) return 0;
        double step = 1.0;   // the longest step toward y that stays in the box
        int blocking = -1;
        for (int r = 0; r < m; ++r) {
            const int i = free_index[r];
            const double d = y[r] - x[i];
            const double room = d < 0 ? lo[i] - x[i] : hi[i] - x[i];
            if (d != 0.0 && room / d < step) {
                step = std::max(room / d, 0.0);
                blocking = i;
            }
        }
        for (int r = 0; r < m; ++r) {
            const int i = free_index[r];
            x[i] = (blocking < 0) ? y[r] : x[i] + step * (y[r] - x[i]);
        }
        if (blocking >= 0) {   // onto its bound exactly, and held there
            x[blocking] = (std::abs(x[blocking] - lo[blocking]) <= std::abs(x[blocking] - hi[blocking]))
                              ? lo[blocking] : hi[blocking];
            held[blocking] = true;
            continue;
        }
        gradient(n, h, g, x, grad);   // the held variables' multipliers: +grad at lo, -grad at hi
        int release = -1;
        double worst = tol;
        for (int i = 0; i < n; ++i) {
            if (!held[i]) continue;
            const double wrong = (x[i] <= lo[i]) ? -grad[i] : grad[i];
            if (wrong > worst) {
                worst = wrong;
                release = i;
            }
        }
        if (release < 0) return 1;
        held[release] = false;
    }
    return 0;
}

}  // namespace wb_box
