// Three of BLASFEO's panel-major ("lib4") kernels, written for the CPU the library is built on.
//
// The casadi wheel's BLASFEO is its generic build: scalar C kernels, one accumulator each. On the
// 3-DOF Monza optimum they take 55 % of the solve (perf: kernel_dgemm_nt_4x4_lib4 34 %,
// kernel_dgemv_t_4_lib4 15 %, kernel_dgemv_n_4_lib4 6 %), inside fatrop's Riccati recursion.
// Loaded with RTLD_GLOBAL before the wheel's libblasfeo.so (fatrop_native), these definitions
// come first in the process' global scope, so libblasfeo's own calls to the kernels (through its
// PLT) reach them. They form the same products, four lanes at a time, summed into independent
// partial sums (fused multiply-adds where the CPU has them): the results differ from the generic
// kernels' in rounding only. tests/test_blasfeo_kernels.py holds each to the wheel's own.
//
// Layout (BLASFEO's lib4): a panel holds 4 rows, column by column, element (i, l) of a 4-row
// panel at [i + 4 l]; consecutive panels of a matrix are 4 sda doubles apart.

#include <atomic>

typedef double v4 __attribute__((vector_size(32)));

namespace {

// kernel_dgemm_nt_4x4_lib4's calls, so a caller can see these kernels are the ones run: relaxed
// loads and stores (no locked increment per call; concurrent callers may lose a count, not more)
std::atomic<long> calls{0};

inline v4 load4(const double* p) {
  v4 v;
  __builtin_memcpy(&v, p, sizeof v);
  return v;
}

inline void store4(double* p, v4 v) { __builtin_memcpy(p, &v, sizeof v); }

inline v4 splat(double x) { return v4{x, x, x, x}; }

inline double sum4(v4 v) { return (v[0] + v[1]) + (v[2] + v[3]); }

}  // namespace

extern "C" {

// D = beta C + alpha A B^T: A, B 4 x k panels, C, D 4 x 4 (C is read for any beta, as BLASFEO does)
void kernel_dgemm_nt_4x4_lib4(int k, const double* alpha, const double* A, const double* B,
                              const double* beta, const double* C, double* D) {
  calls.store(calls.load(std::memory_order_relaxed) + 1, std::memory_order_relaxed);
  v4 c0 = splat(0.0), c1 = c0, c2 = c0, c3 = c0;
  for (int l = 0; l < k; ++l) {
    v4 a = load4(A + 4 * l);
    const double* b = B + 4 * l;
    c0 += a * b[0];
    c1 += a * b[1];
    c2 += a * b[2];
    c3 += a * b[3];
  }
  v4 al = splat(*alpha), be = splat(*beta);
  store4(D, be * load4(C) + al * c0);
  store4(D + 4, be * load4(C + 4) + al * c1);
  store4(D + 8, be * load4(C + 8) + al * c2);
  store4(D + 12, be * load4(C + 12) + al * c3);
}

// z = beta y + alpha A x: A a 4 x k panel, x (k), y and z (4)
void kernel_dgemv_n_4_lib4(int k, const double* alpha, const double* A, const double* x,
                           const double* beta, const double* y, double* z) {
  v4 s0 = splat(0.0), s1 = s0, s2 = s0, s3 = s0;   // four chains: a sum is not latency-bound
  int l = 0;
  for (; l + 4 <= k; l += 4) {
    s0 += load4(A + 4 * l) * x[l];
    s1 += load4(A + 4 * l + 4) * x[l + 1];
    s2 += load4(A + 4 * l + 8) * x[l + 2];
    s3 += load4(A + 4 * l + 12) * x[l + 3];
  }
  for (; l < k; ++l) s0 += load4(A + 4 * l) * x[l];
  store4(z, splat(*beta) * load4(y) + splat(*alpha) * ((s0 + s1) + (s2 + s3)));
}

// z = beta y + alpha A^T x: A k x 4, its first row row offsetA of its first panel (A points at
// that row's first element), x (k), y and z (4)
void kernel_dgemv_t_4_lib4(int k, const double* alpha, int offsetA, const double* A, int sda,
                           const double* x, const double* beta, const double* y, double* z) {
  double head[4] = {0.0, 0.0, 0.0, 0.0};
  const double* panel = A - offsetA;
  int i = 0;
  if (offsetA != 0) {   // the rest of the first panel
    for (; i < k && offsetA + i < 4; ++i)
      for (int j = 0; j < 4; ++j) head[j] += panel[offsetA + i + 4 * j] * x[i];
    if (i < k) panel += 4 * sda;
  }
  v4 s0 = splat(0.0), s1 = s0, s2 = s0, s3 = s0;   // column j's products, four rows at a time
  for (; i + 4 <= k; i += 4, panel += 4 * sda) {
    v4 xv = load4(x + i);
    s0 += load4(panel) * xv;
    s1 += load4(panel + 4) * xv;
    s2 += load4(panel + 8) * xv;
    s3 += load4(panel + 12) * xv;
  }
  for (int r = 0; i < k; ++i, ++r)
    for (int j = 0; j < 4; ++j) head[j] += panel[r + 4 * j] * x[i];
  const double sums[4] = {sum4(s0), sum4(s1), sum4(s2), sum4(s3)};
  for (int j = 0; j < 4; ++j) z[j] = *beta * y[j] + *alpha * (head[j] + sums[j]);
}

long wb_blasfeo_kernel_calls() { return calls.load(std::memory_order_relaxed); }

}  // extern "C"
