// One window of the offline optimum as fatrop's optimal-control problem, its derivatives the
// stage's own compiled functions (workbench/optimal/stage.py, generated into
// optimal_ocp_stage.c and included below), solved by the fatrop of the casadi wheel through its
// C interface. Stages k = 0 .. K-1: u_k the jerk (none on the last), x_k the state; dynamics
// x_{k+1} = F(x_k, u_k); x_0 = start (equality on stage 0); the legs of each period in their
// bounds (inequalities on stages 0 .. K-2); cost sum of the stage costs plus the terminal one.
// fatrop orders each stage's variables (u, x); the generated functions already give theirs so.
#include <blasfeo.h>
#include <csignal>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <stdexcept>
#include <vector>

#include "fatrop/ocp/OCPCInterface.h"

extern "C" {
#include "optimal_ocp_stage.c"
}

namespace {

struct Window {
  int K, nx, nu, nh;
  const double* constants;   // the stage's constants input
  const double* factors;     // (6,) error factors, already divided by the window's samples
  double jerk_weight;        // per period (already divided by the periods)
  const double* ref;         // (K, 6) perceived reference per sample
  const double* weight;      // (K,) weight per sample
  const double* start;       // (nx,)
  const double* lower;       // (nh,) bounds of the legs
  const double* upper;
  const double* x_guess;     // (K, nx)
  const double* u_guess;     // (K - 1, nu)
};

struct Work {
  const Window* w;
  std::vector<double> a, b, c, d;   // scratch: outputs of the generated functions
  std::vector<double> jac_out, jac;  // the last Jacobian evaluated, at (jac_x, jac_u)
  const double* jac_x = nullptr;
  const double* jac_u = nullptr;
  std::vector<const double*> arg;   // the generated functions' work (sized by their _work)
  std::vector<double*> res;
  std::vector<casadi_int> iw;
  std::vector<double> rw;
  double one = 1.0;
};

using Generated = int (*)(const casadi_real**, casadi_real**, casadi_int*, casadi_real*, int);

int call(Work* m, Generated f, std::initializer_list<const double*> in, std::initializer_list<double*> out) {
  int i = 0;
  for (const double* p : in) m->arg[i++] = p;
  i = 0;
  for (double* p : out) m->res[i++] = p;
  return f(m->arg.data(), m->res.data(), m->iw.data(), m->rw.data(), 0);
}

// A stop signal (SIGINT, SIGTERM) during a solve: the handler the process had (Python's, which
// records it) runs, and the next evaluation throws, which fatrop_ocp_c_solve catches: the window
// ends within one evaluation instead of running to its end. The caller watches the signals
// (wb_watch_stop_signals) before it calls wb_fatrop_solve and stops watching after: a signal in
// between (while fatrop builds its solver, say) is then recorded here too, not only by Python.
volatile std::sig_atomic_t stop_signal = 0;
struct sigaction previous[2];

struct sigaction& previous_of(int signo) { return previous[signo == SIGINT ? 0 : 1]; }

void on_stop(int signo) {
  struct sigaction& before = previous_of(signo);
  if (!(before.sa_flags & SA_SIGINFO) && before.sa_handler == SIG_IGN) return;
  stop_signal = signo;
  if (before.sa_flags & SA_SIGINFO) {
    if (before.sa_sigaction != nullptr) before.sa_sigaction(signo, nullptr, nullptr);
  } else if (before.sa_handler == SIG_DFL) {
    sigaction(signo, &before, nullptr);   // the default action: end the process as it would have
    raise(signo);
  } else {
    before.sa_handler(signo);
  }
}

void check_stop() {
  if (stop_signal) throw std::runtime_error("stopped by a signal");
}

Work* work(void* user_data) { return static_cast<Work*>(user_data); }

// (x_next, legs) and their Jacobian in (u, x) at (x, u): fatrop asks for the legs' rows and then
// the dynamics' of the same stage, so the last evaluation is kept (same arrays, same values)
void jacobian(Work* m, const double* x, const double* u) {
  if (x == m->jac_x && u == m->jac_u) return;
  call(m, optimal_ocp_jacobian, {x, u, m->w->constants}, {m->jac_out.data(), m->jac.data()});
  m->jac_x = x;
  m->jac_u = u;
}
void pack(int m, int n, const double* a, int lda, struct blasfeo_dmat* res, int i, int j) {
  blasfeo_pack_dmat(m, n, const_cast<double*>(a), lda, res, i, j);
}

fatrop_int get_nx(fatrop_int, void* ud) { return work(ud)->w->nx; }
fatrop_int get_nu(fatrop_int k, void* ud) { return k < work(ud)->w->K - 1 ? work(ud)->w->nu : 0; }
fatrop_int get_ng(fatrop_int k, void* ud) { return k == 0 ? work(ud)->w->nx : 0; }
fatrop_int get_ng_ineq(fatrop_int k, void* ud) { return k < work(ud)->w->K - 1 ? work(ud)->w->nh : 0; }
fatrop_int get_zero_k(fatrop_int, void*) { return 0; }
fatrop_int get_zero(void*) { return 0; }
fatrop_int no_params_k(double*, fatrop_int, void*) { return 0; }
fatrop_int no_params(double*, void*) { return 0; }
fatrop_int horizon(void* ud) { return work(ud)->w->K; }

// [B^T; A^T; (F - x_{k+1})^T]: the Jacobian's rows of x_next are d F / d(u, x), transposed
fatrop_int eval_BAbt(const double* x_next, const double* u, const double* x, const double*, const double*,
                     struct blasfeo_dmat* res, fatrop_int, void* ud) {
  Work* m = work(ud);
  const Window* w = m->w;
  int nz = w->nu + w->nx, no = w->nx + w->nh;
  jacobian(m, x, u);
  blasfeo_pack_tran_dmat(w->nx, nz, m->jac.data(), no, res, 0, 0);
  for (int i = 0; i < w->nx; ++i) m->c[i] = m->jac_out[i] - x_next[i];
  pack(1, w->nx, m->c.data(), 1, res, nz, 0);
  m->jac_x = nullptr;   // fatrop may evaluate other values in the same arrays next
  return 0;
}

fatrop_int eval_b(const double* x_next, const double* u, const double* x, const double*, const double*,
                  double* res, fatrop_int, void* ud) {
  check_stop();
  Work* m = work(ud);
  call(m, optimal_ocp_step, {x, u, m->w->constants}, {m->a.data(), m->a.data() + m->w->nx});
  for (int i = 0; i < m->w->nx; ++i) res[i] = m->a[i] - x_next[i];
  return 0;
}

// the legs' Jacobian transposed, then their values
fatrop_int eval_Ggt_ineq(const double* u, const double* x, const double*, const double*,
                         struct blasfeo_dmat* res, fatrop_int k, void* ud) {
  Work* m = work(ud);
  const Window* w = m->w;
  if (k == w->K - 1) return 0;   // no legs after the last sample
  int nz = w->nu + w->nx, no = w->nx + w->nh;
  jacobian(m, x, u);
  blasfeo_pack_tran_dmat(w->nh, nz, m->jac.data() + w->nx, no, res, 0, 0);
  pack(1, w->nh, m->jac_out.data() + w->nx, 1, res, nz, 0);
  return 0;
}

fatrop_int eval_gineq(const double* u, const double* x, const double*, const double*, double* res,
                      fatrop_int k, void* ud) {
  Work* m = work(ud);
  if (k == m->w->K - 1) return 0;
  call(m, optimal_ocp_step, {x, u, m->w->constants}, {m->a.data(), res});
  return 0;
}

// stage 0: x_0 - start = 0 (identity in the x rows)
fatrop_int eval_Ggt(const double*, const double* x, const double*, const double*, struct blasfeo_dmat* res,
                    fatrop_int k, void* ud) {
  Work* m = work(ud);
  const Window* w = m->w;
  m->jac_x = nullptr;   // a stage's Jacobian is kept from its legs' rows to its dynamics' only
  if (k != 0) return 0;
  int nu = w->K > 1 ? w->nu : 0;
  blasfeo_dgese(nu + w->nx + 1, w->nx, 0.0, res, 0, 0);
  for (int i = 0; i < w->nx; ++i) m->c[i] = 1.0;
  for (int i = 0; i < w->nx; ++i) pack(1, 1, &m->c[i], 1, res, nu + i, i);
  for (int i = 0; i < w->nx; ++i) m->c[i] = x[i] - w->start[i];
  pack(1, w->nx, m->c.data(), 1, res, nu + w->nx, 0);
  return 0;
}

fatrop_int eval_g(const double*, const double* x, const double*, const double*, double* res, fatrop_int k,
                  void* ud) {
  const Window* w = work(ud)->w;
  if (k == 0)
    for (int i = 0; i < w->nx; ++i) res[i] = x[i] - w->start[i];
  return 0;
}

bool last(const Window* w, int k) { return k == w->K - 1; }

// Hessian of the stage's Lagrangian in (u, x), then its gradient
fatrop_int eval_RSQrqt(const double* scale, const double* u, const double* x, const double* lam_dyn,
                       const double* lam_eq, const double* lam_ineq, const double*, const double*,
                       struct blasfeo_dmat* res, fatrop_int k, void* ud) {
  check_stop();
  Work* m = work(ud);
  const Window* w = m->w;
  const double* ref = w->ref + 6 * k;
  const double* weight = w->weight + k;
  if (last(w, k)) {
    call(m, optimal_ocp_terminal, {x, w->constants, ref, weight, w->factors, scale},
         {m->d.data(), m->a.data(), m->b.data()});
    pack(w->nx, w->nx, m->b.data(), w->nx, res, 0, 0);
    pack(1, w->nx, m->a.data(), 1, res, w->nx, 0);
    return 0;
  }
  int nz = w->nu + w->nx;
  for (int i = 0; i < w->nx; ++i) m->c[i] = lam_dyn[i];
  for (int i = 0; i < w->nh; ++i) m->c[w->nx + i] = lam_ineq[i];
  call(m, optimal_ocp_hessian,
       {x, u, w->constants, m->c.data(), scale, ref, weight, w->factors, &w->jerk_weight},
       {m->b.data(), m->a.data()});
  if (k == 0)
    for (int i = 0; i < w->nx; ++i) m->a[w->nu + i] += lam_eq[i];
  pack(nz, nz, m->b.data(), nz, res, 0, 0);
  pack(1, nz, m->a.data(), 1, res, nz, 0);
  return 0;
}

// stage k's cost (into value) and its gradient in (u, x) (into grad), both times scale
void stage_cost(Work* m, const double* scale, const double* u, const double* x, int k, double* value,
                double* grad) {
  const Window* w = m->w;
  const double* ref = w->ref + 6 * k;
  const double* weight = w->weight + k;
  if (last(w, k))
    call(m, optimal_ocp_terminal, {x, w->constants, ref, weight, w->factors, scale},
         {value, grad, m->b.data()});
  else
    call(m, optimal_ocp_cost, {x, u, w->constants, ref, weight, w->factors, &w->jerk_weight, scale},
         {value, grad});
}

fatrop_int eval_rq(const double* scale, const double* u, const double* x, const double*, const double*,
                   double* res, fatrop_int k, void* ud) {
  Work* m = work(ud);
  stage_cost(m, scale, u, x, k, m->d.data(), res);
  return 0;
}

fatrop_int eval_L(const double* scale, const double* u, const double* x, const double*, const double*,
                  double* res, fatrop_int k, void* ud) {
  Work* m = work(ud);
  stage_cost(m, scale, u, x, k, res, m->a.data());
  return 0;
}

fatrop_int get_bounds(double* lower, double* upper, fatrop_int k, void* ud) {
  const Window* w = work(ud)->w;
  if (k == w->K - 1) return 0;   // asked for every stage, also the last, which has no legs
  std::memcpy(lower, w->lower, sizeof(double) * w->nh);
  std::memcpy(upper, w->upper, sizeof(double) * w->nh);
  return 0;
}

fatrop_int initial_x(double* x, fatrop_int k, void* ud) {
  const Window* w = work(ud)->w;
  std::memcpy(x, w->x_guess + k * w->nx, sizeof(double) * w->nx);
  return 0;
}

fatrop_int initial_u(double* u, fatrop_int k, void* ud) {
  const Window* w = work(ud)->w;
  if (k < w->K - 1) std::memcpy(u, w->u_guess + k * w->nu, sizeof(double) * w->nu);
  return 0;
}

// The objective and its gradient over all stages (1: evaluated whole; fatrop 1.1.8's stage-wise
// fallback for these two returns after the first stage)
fatrop_int full_obj(double scale, const double* z, const double*, const double*, double* res,
                    const struct FatropOcpCDims* dims, void* ud) {
  *res = 0.0;
  for (int k = 0; k < dims->K; ++k) {
    double value;
    const double* uk = z + dims->ux_offs[k];
    eval_L(&scale, uk, uk + dims->nu[k], nullptr, nullptr, &value, k, ud);
    *res += value;
  }
  return 1;
}

fatrop_int full_obj_grad(double scale, const double* z, const double*, const double*, double* res,
                         const struct FatropOcpCDims* dims, void* ud) {
  for (int k = 0; k < dims->K; ++k) {
    const double* uk = z + dims->ux_offs[k];
    eval_rq(&scale, uk, uk + dims->nu[k], nullptr, nullptr, res + dims->ux_offs[k], k, ud);
  }
  return 1;
}

// 0: not evaluated whole, fatrop falls back to the stage-wise callbacks
fatrop_int no_lag_hess(double, const double*, const double*, const double*, const double*,
                       struct blasfeo_dmat*, const struct FatropOcpCDims*, void*) { return 0; }
fatrop_int no_constr_jac(const double*, const double*, const double*, struct blasfeo_dmat*,
                         struct blasfeo_dmat*, struct blasfeo_dmat*, const struct FatropOcpCDims*, void*) {
  return 0;
}
fatrop_int no_contr_viol(const double*, const double*, const double*, double*, const struct FatropOcpCDims*,
                         void*) { return 0; }

void quiet(const char*, int) {}
void no_flush() {}
void to_stderr(const char* text, int n) { std::fwrite(text, 1, static_cast<size_t>(n), stderr); }
void flush_stderr() { std::fflush(stderr); }

void size(Work* m, int (*work_of)(casadi_int*, casadi_int*, casadi_int*, casadi_int*)) {
  casadi_int n_arg, n_res, n_iw, n_w;
  work_of(&n_arg, &n_res, &n_iw, &n_w);   // a function calling others uses arg and res beyond its own
  if (static_cast<size_t>(n_arg) > m->arg.size()) m->arg.resize(n_arg);
  if (static_cast<size_t>(n_res) > m->res.size()) m->res.resize(n_res);
  if (static_cast<size_t>(n_iw) > m->iw.size()) m->iw.resize(n_iw);
  if (static_cast<size_t>(n_w) > m->rw.size()) m->rw.resize(n_w);
}

}  // namespace

extern "C" {

// From here until wb_unwatch_stop_signals, SIGINT and SIGTERM are recorded for wb_fatrop_solve
// (then passed on to the handlers they had)
void wb_watch_stop_signals() {
  stop_signal = 0;
  struct sigaction action {};
  action.sa_handler = on_stop;
  sigemptyset(&action.sa_mask);
  sigaction(SIGINT, &action, &previous[0]);
  sigaction(SIGTERM, &action, &previous[1]);
}

void wb_unwatch_stop_signals() {
  sigaction(SIGINT, &previous[0], nullptr);
  sigaction(SIGTERM, &previous[1], nullptr);
  stop_signal = 0;
}

struct WbFatropStats {
  int iterations;
  double primal_infeasibility;   // max violation of the dynamics, the start and the legs' bounds
  double dual_infeasibility;     // max |d Lagrangian / d(u, x)| at the solution, unscaled
  double search_direction_s;     // fatrop's time in its search directions (Riccati recursions) [s]
  double evaluation_s;           // its time in the stage's functions and derivatives [s]
};

// Solve one window from the guess; writes x (K, nx), u (K - 1, nu). Returns fatrop's return flag
// (its IpSolverReturnFlag: 0 solved), -1 where fatrop raised or a stop signal was recorded.
int wb_fatrop_solve(const Window* w, double tol, double constr_viol_tol, int max_iter, int print_level,
                    int n_options, const char** option_names, const double* option_values,
                    double* x_out, double* u_out, WbFatropStats* stats) {
  Work m;
  m.w = w;
  int nz = w->nu + w->nx, no = w->nx + w->nh;
  m.a.resize(nz + no);
  m.b.resize(nz * nz + no * nz);
  m.c.resize(nz + no);
  m.d.resize(4);
  m.jac_out.resize(no);
  m.jac.resize(no * nz);
  size(&m, optimal_ocp_step_work);
  size(&m, optimal_ocp_jacobian_work);
  size(&m, optimal_ocp_hessian_work);
  size(&m, optimal_ocp_cost_work);
  size(&m, optimal_ocp_terminal_work);
  FatropOcpCInterface ocp{};
  ocp.get_nx = get_nx;
  ocp.get_nu = get_nu;
  ocp.get_ng = get_ng;
  ocp.get_n_stage_params = get_zero_k;
  ocp.get_n_global_params = get_zero;
  ocp.get_default_stage_params = no_params_k;
  ocp.get_default_global_params = no_params;
  ocp.get_ng_ineq = get_ng_ineq;
  ocp.get_horizon_length = horizon;
  ocp.eval_BAbt = eval_BAbt;
  ocp.eval_RSQrqt = eval_RSQrqt;
  ocp.eval_Ggt = eval_Ggt;
  ocp.eval_Ggt_ineq = eval_Ggt_ineq;
  ocp.eval_b = eval_b;
  ocp.eval_g = eval_g;
  ocp.eval_gineq = eval_gineq;
  ocp.eval_rq = eval_rq;
  ocp.eval_L = eval_L;
  ocp.get_bounds = get_bounds;
  ocp.get_initial_xk = initial_x;
  ocp.get_initial_uk = initial_u;
  ocp.full_eval_lag_hess = no_lag_hess;
  ocp.full_eval_constr_jac = no_constr_jac;
  ocp.full_eval_contr_viol = no_contr_viol;
  ocp.full_eval_obj_grad = full_obj_grad;
  ocp.full_eval_obj = full_obj;
  ocp.user_data = &m;
  FatropOcpCSolver* solver = fatrop_ocp_c_create(&ocp, print_level > 0 ? to_stderr : quiet,
                                                 print_level > 0 ? flush_stderr : no_flush);
  if (solver == nullptr) return -1;
  fatrop_ocp_c_set_option_double(solver, "tol", tol);
  fatrop_ocp_c_set_option_double(solver, "constr_viol_tol", constr_viol_tol);
  fatrop_ocp_c_set_option_int(solver, "max_iter", max_iter);
  fatrop_ocp_c_set_option_int(solver, "print_level", print_level);
  // fatrop's fast monotone decrease of the barrier (several decreases in one iteration) left the
  // Monza lap's second window at mu = 1.6e-4 with steps of 1e-2 for 470 iterations, unconverged
  // at the 500-iteration cap; without it: 196 iterations, converged, the optimum IPOPT finds
  fatrop_ocp_c_set_option_bool(solver, "mu_allow_fast_monotone_decrease", 0);
  for (int i = 0; i < n_options; ++i) {   // further options by name: a double, an int or a bool
    const char* name = option_names[i];
    int kind = fatrop_ocp_c_option_type(name);
    if (kind == 0) fatrop_ocp_c_set_option_double(solver, name, option_values[i]);
    else if (kind == 1) fatrop_ocp_c_set_option_int(solver, name, static_cast<int>(option_values[i]));
    else if (kind == 2) fatrop_ocp_c_set_option_bool(solver, name, option_values[i] != 0.0);
  }
  int solved = stop_signal ? -1 : fatrop_ocp_c_solve(solver);
  if (solved < 0 || stop_signal) {
    fatrop_ocp_c_destroy(solver);
    return -1;
  }
  const FatropOcpCDims* dims = fatrop_ocp_c_get_dims(solver);
  const blasfeo_dvec* primal = fatrop_ocp_c_get_primal(solver);
  const blasfeo_dvec* dual = fatrop_ocp_c_get_dual(solver);
  std::vector<double> z(primal->m), lam(dual->m);
  blasfeo_unpack_dvec(primal->m, const_cast<blasfeo_dvec*>(primal), 0, z.data(), 1);
  blasfeo_unpack_dvec(dual->m, const_cast<blasfeo_dvec*>(dual), 0, lam.data(), 1);
  const FatropOcpCStats* s = fatrop_ocp_c_get_stats(solver);
  stats->iterations = s->iterations_count;
  stats->search_direction_s = s->compute_sd_time;
  stats->evaluation_s = s->eval_hess_time + s->eval_jac_time + s->eval_cv_time + s->eval_grad_time +
                        s->eval_obj_time;
  int flag = s->return_flag;
  // the solution, its constraint violation and the stationarity of its Lagrangian
  double inf_pr = 0.0, inf_du = 0.0;
  std::vector<double> grad(nz), lam_stage(no);
  for (int k = 0; k < w->K; ++k) {
    const double* zk = z.data() + dims->ux_offs[k];
    int nu = dims->nu[k];
    const double* xk = zk + nu;
    std::memcpy(x_out + k * w->nx, xk, sizeof(double) * w->nx);
    const double* ref = w->ref + 6 * k;
    const double* weight = w->weight + k;
    if (k == w->K - 1) {
      call(&m, optimal_ocp_terminal, {xk, w->constants, ref, weight, w->factors, &m.one},
           {m.d.data(), grad.data(), m.b.data()});
    } else {
      std::memcpy(u_out + k * w->nu, zk, sizeof(double) * w->nu);
      const double* xn = z.data() + dims->ux_offs[k + 1] + dims->nu[k + 1];
      call(&m, optimal_ocp_step, {xk, zk, w->constants}, {m.a.data(), m.a.data() + w->nx});
      for (int i = 0; i < w->nx; ++i) inf_pr = std::fmax(inf_pr, std::fabs(m.a[i] - xn[i]));
      for (int i = 0; i < w->nh; ++i) {
        double v = m.a[w->nx + i];
        inf_pr = std::fmax(inf_pr, std::fmax(w->lower[i] - v, v - w->upper[i]));
      }
      for (int i = 0; i < w->nx; ++i) lam_stage[i] = lam[dims->dyn_eq_offs[k] + i];
      for (int i = 0; i < w->nh; ++i) lam_stage[w->nx + i] = lam[dims->g_ineq_offs[k] + i];
      call(&m, optimal_ocp_hessian,
           {xk, zk, w->constants, lam_stage.data(), &m.one, ref, weight, w->factors, &w->jerk_weight},
           {m.b.data(), grad.data()});
    }
    if (k == 0)
      for (int i = 0; i < w->nx; ++i) {
        grad[nu + i] += lam[dims->g_offs[0] + i];
        inf_pr = std::fmax(inf_pr, std::fabs(xk[i] - w->start[i]));
      }
    if (k > 0)   // x_k enters the previous period's dynamics as -x_{k+1}
      for (int i = 0; i < w->nx; ++i) grad[nu + i] -= lam[dims->dyn_eq_offs[k - 1] + i];
    for (int i = 0; i < nu + w->nx; ++i) inf_du = std::fmax(inf_du, std::fabs(grad[i]));
  }
  stats->primal_infeasibility = inf_pr;
  stats->dual_infeasibility = inf_du;
  fatrop_ocp_c_destroy(solver);
  return flag;
}

}  // extern "C"
