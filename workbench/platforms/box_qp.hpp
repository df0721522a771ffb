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

// 1 with the exact minimiser in x (KKT conditions hold), 0 when the iteration did not settle.
inline int box_least_squares(int n, const double* h, const double* g, const double* lo, const double* hi,
                         int iterations, double* x) {
    if (n > kMax || !solve(n, h, g, x)) return 0;
    bool inside = true;
    for (int i = 0; i < n; ++i) inside = inside && x[i] >= lo[i] && x[i] <= hi[i];
    if (inside) return 1;
    for (int i = 0; i < n; ++i) x[i] = std::min(std::max(x[i], lo[i]), hi[i]);
    double grad[kMax], x_new[kMax], sub[kMax * kMax], rhs[kMax], y[kMax];
    bool fixed[kMax];
    int free_index[kMax];
    for (int it = 0; it < iterations; ++it) {
        gradient(n, h, g, x, grad);
        int m = 0;
        for (int i = 0; i < n; ++i) {
            fixed[i] = (x[i] <= lo[i] && grad[i] > 0) || (x[i] >= hi[i] && grad[i] < 0);
            if (!fixed[i]) free_index[m++] = i;
        }
        std::memcpy(x_new, x, sizeof(double) * n);
        if (m > 0) {
            for (int r = 0; r < m; ++r) {
                const int i = free_index[r];
                double s = g[i];
                for (int k = 0; k < n; ++k)
                    if (fixed[k]) s -= h[i * n + k] * x[k];
                rhs[r] = s;
                for (int c = 0; c < m; ++c) sub[r * m + c] = h[i * n + free_index[c]];
            }
            if (!solve(m, sub, rhs, y)) return 0;
            for (int r = 0; r < m; ++r) x_new[free_index[r]] = y[r];
        }
        inside = true;
        for (int i = 0; i < n; ++i) inside = inside && x_new[i] >= lo[i] && x_new[i] <= hi[i];
        for (int i = 0; i < n; ++i) x[i] = std::min(std::max(x_new[i], lo[i]), hi[i]);
        if (inside) {
            gradient(n, h, g, x, grad);
            double gmax = 0.0;
            for (int i = 0; i < n; ++i) gmax = std::max(gmax, std::abs(g[i]));
            const double scale = 1e-9 * (gmax + 1.0);
            bool kkt = true;
            for (int i = 0; i < n; ++i) {
                if (!fixed[i] && std::abs(grad[i]) > scale) kkt = false;
                if (x[i] <= lo[i] && grad[i] < -scale) kkt = false;
                if (x[i] >= hi[i] && grad[i] > scale) kkt = false;
            }
            if (kkt) return 1;
        }
    }
    return 0;
}

}  // namespace wb_box
