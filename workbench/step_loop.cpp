// A CasADi step function x_{k+1}, y_k = step(x_k, u_k, c) iterated over n samples in C++: the
// compiled path of ``steps.StepLoop``. The step comes either as its instructions written out by
// steps.py (step_body.h, defining wb_step; WB_STEP_BODY set), or as CasADi's generated code
// (step_generated.c, named by the macros WB_STEP and WB_STEP_WORK).
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#ifdef WB_STEP_BODY
#include "step_body.h"
#else
extern "C" {
#include "step_generated.c"
}
#endif

extern "C" {

// n samples from state x (nx, updated in place) over inputs u (n rows of nu, row k at
// u + k * u_stride: rows may overlap) with coefficients c; writes y (ny, n): output j of sample k
// at y[j * n + k], so that each output is one contiguous series. Returns n, or the sample whose
// evaluation failed.
#ifdef WB_STEP_BODY
int64_t wb_steps(int64_t n, int64_t nx, int64_t u_stride, int64_t, double* x, const double* u,
                 const double* c, double* y) {
    std::vector<double> next(nx > 0 ? nx : 1);
    for (int64_t k = 0; k < n; ++k) {   // inlined: the step's values stay in registers
        wb_step(x, u + k * u_stride, c, next.data(), y, n, k);
        std::memcpy(x, next.data(), sizeof(double) * nx);
    }
    return n;
}
#else
int64_t wb_steps(int64_t n, int64_t nx, int64_t u_stride, int64_t ny, double* x, const double* u,
                 const double* c, double* y) {
    casadi_int sz_arg, sz_res, sz_iw, sz_w;
    WB_STEP_WORK(&sz_arg, &sz_res, &sz_iw, &sz_w);
    std::vector<const casadi_real*> arg(sz_arg > 3 ? sz_arg : 3);
    std::vector<casadi_real*> res(sz_res > 2 ? sz_res : 2);
    std::vector<casadi_int> iw(sz_iw);
    std::vector<casadi_real> w(sz_w);
    // Outputs go to a block of samples first, then to their series a block at a time (one
    // write stream per output and sample would thrash the cache).
    constexpr int64_t kBlock = 256;
    std::vector<double> next(nx > 0 ? nx : 1), block(kBlock * (ny > 0 ? ny : 1));
    arg[0] = x;
    arg[2] = c;
    res[0] = next.data();
    for (int64_t k0 = 0; k0 < n; k0 += kBlock) {
        const int64_t m = n - k0 < kBlock ? n - k0 : kBlock;
        for (int64_t i = 0; i < m; ++i) {
            arg[1] = u + (k0 + i) * u_stride;
            res[1] = block.data() + i * ny;
            if (WB_STEP(arg.data(), res.data(), iw.data(), w.data(), 0)) return k0 + i;
            std::memcpy(x, next.data(), sizeof(double) * nx);
        }
        for (int64_t j = 0; j < ny; ++j)
            for (int64_t i = 0; i < m; ++i) y[j * n + k0 + i] = block[i * ny + j];
    }
    return n;
}
#endif

}  // extern "C"
