// The box least squares' C API (box_qp.hpp), for ctypes.
#include "box_qp.hpp"

extern "C" int wb_box_least_squares(int n, const double* h, const double* g, const double* lo, const double* hi,
                                    int iterations, double* x) {
    return wb_box::box_least_squares(n, h, g, lo, hi, iterations, x);
}
