// The compiled step kernel of cjik: one call does the whole default step of the "cj" and
// "qp" solvers (cjik/solvers/kernel.py wraps it; cjik/solvers/{base,cj,qp}.py are the
// readable reference whose numbers it reproduces).
//
// Per step, at q (seed paper's notation; twists [v; ω]):
//   kinematics   J_e (world-aligned, end effector), J_r^B (F_r, body: Ad_{g_ra} J_0a^B, eq. 8),
//                c = H [d; log3(R_refᵀ R_r)], d = R_rᵀ (p_r − o)  (the opening error)
//                A = H J_r^B (eq. 11), J_c = H [[I, [d]×], [0, Jlog3]] J_r^B (exact ∂c/∂q)
//   bounds       max(−v, min(0, (q_min − q)/T)) ≤ θ̇ ≤ min(v, max(0, (q_max − q)/T)), the
//                flipper height's exact per-step bounds; given the previous speeds θ̇⁻, the
//                braking speed towards each range end and [θ̇⁻ − aT, θ̇⁻ + aT] clamped into
//                them (the speed and the range win) (cjik.limits)
//   equality     A θ̇ = −k c (velocity level), or in the discrete-time form the sequential
//                linearisation of c(q + θ̇T) = (1 − min(kT, 1)) c(q), with backtracking and
//                the no-growth guard (cjik.solvers.base)
//   cj           θ̇ = x_p + Z ν, x_p = A^† b, Z an orthonormal basis of null(A), ν = B^† (ū − J_e x_p),
//                B = J_e Z = J_r (eq. 17-20, null-space form); on a bound: the scaling of
//                cjik.solvers.cj ("scale")
//   qp           min ½‖W^½(J_e θ̇ − ū)‖² + ½λ‖θ̇‖² s.t. A θ̇ = b, bounds: the null-space
//                method, y = Bᵀ(BBᵀ + λI)⁻¹ d (no bound active: closed form); with bounds
//                active a primal-dual active-set iteration whose every subproblem is that
//                exact solve, accepted only at a verified KKT point; infeasible: the
//                bounded least squares of the equality, then the QP at the reachable target
//                (cjik.solvers.qp)
// Small products are written lazyProduct (coefficient loops inlined where they are used, not
// Eigen's general matrix-vector kernels: less code for a first step to fetch).
//
// Anything else (a singular or nearly singular configuration, a failed or unverified
// active set, an unexpected condition) returns HANDBACK and the readable path computes it.

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>

// NumPy's C API for the step's own arguments and record: a float64 vector is read and the
// record made in a few nanoseconds (nanobind's ndarray casts go through DLPack capsules).
// Built against NumPy 2's headers for the oldest NumPy cjik runs on (pyproject.toml).
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#define NPY_TARGET_VERSION NPY_1_24_API_VERSION
#include <numpy/arrayobject.h>

#include "numpy_vector.hpp"  // vector_data

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/spatial/explog.hpp>
#include <pinocchio/spatial/skew.hpp>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/QR>
#include <Eigen/SVD>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <limits>
#include <string>
#include <thread>
#include <vector>

namespace nb = nanobind;

void cjik_load_model(pinocchio::Model& model, const std::string& text);  // model_text.cpp

namespace {

constexpr int NMAX = 16;  // most joints the kernel takes (stack storage, no allocation)
using Mat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, NMAX, NMAX>;
using Vec = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, NMAX, 1>;
using Mat6x = Eigen::Matrix<double, 6, Eigen::Dynamic, 0, 6, NMAX>;
using Mat6 = Eigen::Matrix<double, 6, 6>;
using Vec6 = Eigen::Matrix<double, 6, 1>;
using Mat3 = Eigen::Matrix3d;
using Vec3 = Eigen::Vector3d;
using Clock = std::chrono::steady_clock;

constexpr double NaN = std::numeric_limits<double>::quiet_NaN();
constexpr double INF = std::numeric_limits<double>::infinity();
constexpr double TRACKING_TOL = 1e-6;  // cjik.solvers.base.TRACKING_TOL
constexpr double BOUND_TOL = 1e-12;    // cjik.solvers.base.BOUND_TOL
constexpr double ACTIVE_TOL = 1e-9;    // cjik.limits.active_bounds
constexpr double LS_REGULARISATION = 1e-10;  // cjik.solvers.qp.LEAST_SQUARES_REGULARISATION
constexpr double A_REGULAR = 1e-6;     // σ_min(A) certified above this (readable: rank at 1e-9)
constexpr int CORRECTION_ROUNDS = 3;   // cjik.solvers.qp._CORRECTION_ROUNDS
constexpr double MAX_TWIST = 1e6;      // cjik.validation.MAX_TWIST [m/s, rad/s]
constexpr double MIN_DT = 1e-6, MAX_DT = 1e3;  // cjik.validation.MIN_DT, MAX_DT [s]
// multipliers carry round-off of about ε · (1 + ‖A‖/σ_min(A)) · ‖J‖(‖J‖‖x‖ + ‖ū‖); one
// within MULTIPLIER_ROUNDOFF times that of zero is a tie the sign cannot settle
constexpr double MULTIPLIER_ROUNDOFF = 1e3 * std::numeric_limits<double>::epsilon();
const double LINE_SEARCH[4] = {1.0, 0.5, 0.25, 0.125};

// result codes (flags of the record; see cjik/solvers/kernel.py)
enum Flag : int {
  HANDBACK = 1,
  LIMITED_SCALE = 2,     // cj: homogeneous part scaled (LIMITED)
  SCALE_ALL = 4,         // cj: all of θ̇ scaled, drift included (CORRECTION_LIMITED)
  RELAXED = 8,           // the equality met only to within the bounds' reach (CORRECTION_LIMITED)
  NO_GROWTH = 16,        // discrete: θ̇ scaled so |c| does not grow (CORRECTION_LIMITED)
  DECAY = 32,            // discrete: promise not met (CORRECTION_LIMITED)
  ACTIVE = 64,           // a bound is active (LIMITED)
  MISSED = 128,          // twist missed with no bound active (SINGULAR)
  BOUNDED = 256,         // with DECAY: the last iterate on a bound or relaxed (the bounds' doing)
};

// why the last step was handed back (kernel.py: HANDBACK_REASONS)
enum Reason : int {
  R_NONE,
  R_INPUT,        // bad or non-finite input, or the constraint not engaged
  R_SINGULAR,     // σ_min(J_r) not certified above 2 · singular_threshold, or k < 6
  R_CONSTRAINT,   // A (or A on the free joints) not certified regular
  R_ACTIVE_SET,   // no verified optimum within 3n + 3 active-set iterations
  R_REACHABLE,    // the bounded least squares or the QP at its target not verified
  R_RESIDUAL,     // the equality broken beyond constraint_tol
  R_LIMITS,       // a speed beyond its bound (LIMITS_EXCEEDED)
  R_NEAR_BOUND,   // cj: a speed within round-off of a bound (scaled or not: the readable path)
  R_REDUNDANT,    // qp: a bound active with self-motions free (n − r > 6): the readable QP
};

// record layout: the Python side reads it by these offsets (kernel.py: _Layout)
enum Scalar : int {
  S_FLAGS,
  S_CONSTRAINT_RESIDUAL,
  S_BOUND_VIOLATION,
  S_DISCRETE_RESIDUAL,
  S_PREDICTED,
  S_KINEMATICS_TIME,
  S_TOTAL_TIME,
  S_LIMITED_SCALE,
  S_SCALE_ALL,
  S_RELAX_RESIDUAL,
  S_NO_GROWTH_SCALE,
  S_STANDING,
  S_PROMISED,
  S_MISS,
  S_RANK,
  S_CONSTRAINT_RANK,
  S_NO_GROWTH_MET,  // with NO_GROWTH: 1 the ceiling met, 0 the least growth (zero outside the bounds)
  S_COUNT
};

double max_abs(const Vec& x) { return x.size() ? x.cwiseAbs().maxCoeff() : 0.0; }

// The eigenvalues (ascending) of a symmetric 6×6 — the batch's J_r J_rᵀ, per configuration:
// Householder tridiagonalisation (H = I − τvvᵀ, A ← HAH as a rank-2 update), then the
// implicit QL iteration with Wilkinson's shift, eigenvalues only (what Eigen's
// SelfAdjointEigenSolver does, on fixed storage: a quarter less time at this size, the
// same eigenvalues to a few ε·λ_max). False if QL has not converged after 40 sweeps.
bool eigenvalues6(const Mat6& G, double* out) {
  constexpr int n = 6;
  double a[n][n];
  for (int i = 0; i < n; ++i) for (int j = 0; j < n; ++j) a[i][j] = G(i, j);
  double d[n], e[n];
  for (int k = 0; k < n - 2; ++k) {
    const int s = k + 1;  // the block a[s.., s..]
    double tail = 0.0;
    for (int i = s + 1; i < n; ++i) tail += a[i][k] * a[i][k];
    const double x0 = a[s][k];
    if (tail == 0.0) { e[k] = x0; continue; }
    double alpha = std::sqrt(x0 * x0 + tail);
    if (x0 > 0.0) alpha = -alpha;
    double v[n];
    v[s] = x0 - alpha;
    for (int i = s + 1; i < n; ++i) v[i] = a[i][k];
    // τ = 2/(vᵀv), vᵀv = (x0 − α)² + tail = 2α² − 2αx0 = −2α v_s
    const double t2 = -1.0 / (alpha * v[s]);
    e[k] = alpha;
    double p[n], K = 0.0;
    for (int i = s; i < n; ++i) {
      double acc = 0.0;
      for (int j = s; j < n; ++j) acc += a[i][j] * v[j];
      p[i] = t2 * acc;
      K += v[i] * p[i];
    }
    K *= 0.5 * t2;
    for (int i = s; i < n; ++i) p[i] -= K * v[i];  // w = p − (τ/2)(vᵀp) v
    for (int i = s; i < n; ++i)
      for (int j = s; j < n; ++j) a[i][j] -= v[i] * p[j] + p[i] * v[j];
  }
  for (int i = 0; i < n; ++i) d[i] = a[i][i];
  e[n - 2] = a[n - 1][n - 2];
  e[n - 1] = 0.0;
  const double eps = std::numeric_limits<double>::epsilon();
  for (int l = 0; l < n; ++l) {
    for (int iter = 0;; ++iter) {
      int m = l;
      for (; m < n - 1; ++m) if (std::abs(e[m]) <= eps * (std::abs(d[m]) + std::abs(d[m + 1]))) break;
      if (m == l) break;
      if (iter == 40) return false;
      double g = (d[l + 1] - d[l]) / (2.0 * e[l]);
      double r = std::sqrt(g * g + 1.0);
      g = d[m] - d[l] + e[l] / (g + std::copysign(r, g));
      double s = 1.0, c = 1.0, p = 0.0;
      bool split = false;
      for (int i = m - 1; i >= l; --i) {
        const double f = s * e[i], b = c * e[i];
        r = std::sqrt(f * f + g * g);
        e[i + 1] = r;
        if (r == 0.0) { d[i + 1] -= p; e[m] = 0.0; split = true; break; }
        s = f / r, c = g / r;
        g = d[i + 1] - p;
        r = (d[i] - g) * s + 2.0 * c * b;
        p = s * r;
        d[i + 1] = g + p;
        g = c * r - b;
      }
      if (split) continue;
      d[l] -= p, e[l] = g, e[m] = 0.0;
    }
  }
  std::sort(d, d + n);
  for (int i = 0; i < n; ++i) out[i] = d[i];
  return true;
}

// ---------------------------------------------------------------------------------------
// The Householder QR of A_Fᵀ (m × r, r ≤ 6 ≤ m ≤ 16): A_Fᵀ = Q [R; 0], Q = H_0 ⋯ H_{r−1},
// H_k = I − τ_k v_k v_kᵀ (v_k zero above k, one at k, its tail in v[k]) — the factorisation
// and reflectors of Eigen's HouseholderQR (makeHouseholder's choice of sign and τ), on fixed
// storage: every linearisation factors one, and at these sizes the dynamic-size dispatch
// cost more than the arithmetic.
struct SmallQR {
  int m = 0, r = 0;
  double v[6][NMAX];  // v[k][j], j > k: the reflectors' tails
  double tau[6];
  double R[6][6];     // R[i][j], i ≤ j
  bool compute(const Mat& AF) {  // AF: r × m, factors AFᵀ
    r = (int)AF.rows(), m = (int)AF.cols();
    if (r > 6 || m > NMAX || m < r) return false;
    double w[6][NMAX];  // the columns of AFᵀ, reduced in place
    for (int i = 0; i < r; ++i)
      for (int j = 0; j < m; ++j) w[i][j] = AF(i, j);
    for (int k = 0; k < r; ++k) {
      double tail = 0.0;
      for (int j = k + 1; j < m; ++j) tail += w[k][j] * w[k][j];
      const double c0 = w[k][k];
      double beta = c0;
      if (tail <= std::numeric_limits<double>::min()) {
        tau[k] = 0.0;
        for (int j = k + 1; j < m; ++j) v[k][j] = 0.0;
      } else {
        beta = std::sqrt(c0 * c0 + tail);
        if (c0 >= 0.0) beta = -beta;
        const double scale = 1.0 / (c0 - beta);
        for (int j = k + 1; j < m; ++j) v[k][j] = w[k][j] * scale;
        tau[k] = (beta - c0) / beta;
      }
      R[k][k] = beta;
      for (int i = k + 1; i < r; ++i) {  // H_k on the later columns
        double t = w[i][k];
        for (int j = k + 1; j < m; ++j) t += v[k][j] * w[i][j];
        t *= tau[k];
        w[i][k] -= t;
        for (int j = k + 1; j < m; ++j) w[i][j] -= t * v[k][j];
        R[k][i] = w[i][k];
      }
    }
    return true;
  }
  // x ← H_k x
  void reflect(Vec& x, int k) const {
    double t = x[k];
    for (int j = k + 1; j < m; ++j) t += v[k][j] * x[j];
    t *= tau[k];
    x[k] -= t;
    for (int j = k + 1; j < m; ++j) x[j] -= t * v[k][j];
  }
  void apply_q(Vec& x) const {  // x ← Q x
    for (int k = r - 1; k >= 0; --k) reflect(x, k);
  }
  void apply_qt(Vec& x) const {  // x ← Qᵀ x
    for (int k = 0; k < r; ++k) reflect(x, k);
  }
  void right_q(Mat6x& M) const {  // M ← M Q (six rows at once)
    for (int k = 0; k < r; ++k) {
      Vec6 t = M.col(k);
      for (int j = k + 1; j < m; ++j) t += v[k][j] * M.col(j);
      t *= tau[k];
      M.col(k) -= t;
      for (int j = k + 1; j < m; ++j) M.col(j) -= v[k][j] * t;
    }
  }
};

// ---------------------------------------------------------------------------------------
// The equality-constrained least squares every problem of the kernel reduces to.
//
//   min ½‖B_w y − d‖² + ½λ‖x_F‖² over x_F = x_p + Z y, A_F x_F = b'     (null-space method)
//
// A_Fᵀ = Q R (Householder), x_p = Q_1 R⁻ᵀ b', Z = Q_2; B = W^½ J_F Z; y = Bᵀ(BBᵀ + λI)⁻¹ d when
// Z has ≥ 6 columns (the 6×6 Gram: well conditioned where J_r is regular, whatever λ), else
// (BᵀB + λI)⁻¹ Bᵀ d. Multipliers: ν = −R⁻¹ Q_1ᵀ g_F, z = g + Aᵀν (the reduced gradient whose
// sign on a fixed variable tells whether the bound holds it).
struct Subproblem {
  Vec x;      // (n) full solution (fixed entries at their values)
  Vec z;      // (n) reduced gradient g + Aᵀν (filled when asked)
  Mat6x B;    // (6×k) unweighted J_e Z of the full free set (for σ_min(J_r))
  double certificate = 0.0;  // lower bound of σ_min(J_e Z) (full free set only)
  double sigma_A = 0.0;      // lower bound of σ_min(A_F)
  SmallQR qr;  // A_Fᵀ = QR
  Vec v;       // [R⁻ᵀ b'; y]: x_F = Q v (so x_p = Q [v_1..r; 0])

  // the particular part x_p = A_F^† b' (minimum norm), on the free joints
  Vec particular(int r) const {
    Vec w = Vec::Zero(v.size());
    w.head(r) = v.head(r);
    qr.apply_q(w);
    return w;
  }
};

}  // namespace

class StepKernel {
 public:
  StepKernel(const std::string& model_text, int ee, int frame_a,
             nb::ndarray<const double, nb::shape<4, 4>, nb::c_contig, nb::device::cpu> placement,
             nb::ndarray<const double, nb::shape<-1, 6>, nb::c_contig, nb::device::cpu> H,
             nb::ndarray<const double, nb::shape<-1>, nb::c_contig, nb::device::cpu> vlim,
             nb::ndarray<const double, nb::shape<-1>, nb::c_contig, nb::device::cpu> alim,
             nb::ndarray<const double, nb::shape<-1>, nb::c_contig, nb::device::cpu> qmin,
             nb::ndarray<const double, nb::shape<-1>, nb::c_contig, nb::device::cpu> qmax,
             int flipper_index, double flipper_length, double alpha_min, double alpha_max,
             double flipper_speed, bool qp) {
    cjik_load_model(model_, model_text);
    n_ = model_.nv;
    if (n_ > NMAX || model_.nq != model_.nv)
      throw std::invalid_argument("the step kernel takes at most 16 joints, one coordinate each");
    if (ee < 0 || ee >= (int)model_.nframes || frame_a < 0 || frame_a >= (int)model_.nframes)
      throw std::invalid_argument("frame index out of range");
    ee_ = ee;
    Eigen::Map<const Eigen::Matrix<double, 4, 4, Eigen::RowMajor>> P(placement.data());
    const pinocchio::SE3 ar(Mat3(P.block<3, 3>(0, 0)), Vec3(P.block<3, 1>(0, 3)));
    const auto& fa = model_.frames[frame_a];
    fr_ = (int)model_.addFrame(pinocchio::Frame("cjik_insertion_frame", fa.parentJoint, frame_a,
                                                fa.placement * ar, pinocchio::OP_FRAME));
    data_ = pinocchio::Data(model_);
    for (const pinocchio::JointIndex j : model_.supports[model_.frames[fr_].parentJoint])
      if (j > 0) chain_.push_back(j);  // (root first: parents before children)
    for (pinocchio::JointIndex j = 1; j < (pinocchio::JointIndex)model_.njoints; ++j)
      joints_.push_back(j);
    r_ = (int)H.shape(0);
    if (r_ < 1 || r_ > 6) throw std::invalid_argument("H must have 1 to 6 rows");
    H_.resize(r_, 6);
    for (int i = 0; i < r_; ++i)
      for (int j = 0; j < 6; ++j) H_(i, j) = H(i, j);
    rotation_rows_ = H_.rightCols<3>().cwiseAbs().maxCoeff() > 0.0;
    // H rows that pick a position axis of F_r (the paper's hole): A = rows of J_r^B
    unit_rows_ = true;
    for (int i = 0; i < r_; ++i) {
      int hits = 0, at = -1;
      for (int j = 0; j < 6; ++j)
        if (H_(i, j) != 0.0) ++hits, at = j;
      if (hits != 1 || H_(i, at) != 1.0) unit_rows_ = false;
      rows_[i] = at;
    }
    if ((int)vlim.shape(0) != n_ || (int)alim.shape(0) != n_ || (int)qmin.shape(0) != n_ ||
        (int)qmax.shape(0) != n_)
      throw std::invalid_argument("limits must have nv entries");
    vlim_.resize(n_), alim_.resize(n_), qmin_.resize(n_), qmax_.resize(n_);
    for (int i = 0; i < n_; ++i) {
      vlim_[i] = vlim(i), alim_[i] = alim(i), qmin_[i] = qmin(i), qmax_[i] = qmax(i);
      if (!(alim_[i] > 0.0)) throw std::invalid_argument("acceleration limits must be > 0 (inf: none)");
    }
    flip_ = flipper_index;
    lf_ = flipper_length, amin_ = alpha_min, amax_ = alpha_max, aspeed_ = flipper_speed;
    qp_ = qp;
    sqrt_w_.setOnes();
    Je_.setZero(6, n_);
    opening_.setZero();
    Rref_.setIdentity();
  }

  void set_opening(nb::ndarray<const double, nb::shape<3>, nb::device::cpu> o,
                   nb::ndarray<const double, nb::shape<3, 3>, nb::device::cpu> R, bool has_R,
                   long version) {
    version_ = version;
    for (int i = 0; i < 3; ++i) opening_[i] = o(i);
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) Rref_(i, j) = R(i, j);
    has_ref_ = has_R;
    engaged_ = true;
  }

  void set_options(double drift_gain, double constraint_tol, bool discrete, int iterations,
                   double discrete_tol, double singular_threshold, double damping,
                   nb::ndarray<const double, nb::shape<6>, nb::device::cpu> weights) {
    k_ = drift_gain, ctol_ = constraint_tol, discrete_ = discrete && drift_gain > 0.0;
    iterations_ = iterations, dtol_ = discrete_tol, threshold_ = singular_threshold;
    damping_ = damping;
    weighted_ = false;
    for (int i = 0; i < 6; ++i) {
      sqrt_w_[i] = std::sqrt(weights(i));
      if (weights(i) != 1.0) weighted_ = true;
    }
  }

  // the flipper height in q read as h_c = h_0 + g (h − h_0) (cjik.limits.HeightReading)
  void set_height_reading(double gain, double origin) {
    if (!(gain > 0.0) || !std::isfinite(gain) || !std::isfinite(origin))
      throw std::invalid_argument("set_height_reading: a finite gain > 0 and origin");
    gain_ = gain, h0_ = origin;
  }

  // What the wrapper's step needs of Python (kernel.py: CompiledStep), kept for ``call``
  void bind(nb::object fallback, nb::object constraint, nb::object solution_type,
            nb::object layout, nb::tuple conditions) {
    if (!PyType_Check(solution_type.ptr()) || nb::len(conditions) < 512)
      throw std::invalid_argument("bind: a Solution type and 512 conditions");
    fallback_ = std::move(fallback), constraint_ = std::move(constraint);
    solution_type_ = std::move(solution_type), layout_ = std::move(layout);
    conditions_ = std::move(conditions);
  }

  // The solver's solve: Python to its Solution in one call. q (nv), the twist (6) and the
  // previous speeds (nv, or None: no acceleration bound) are read in place when they are
  // float64 vectors, C-contiguous, aligned, in native byte order; the record, θ̇ (a view of
  // it, kernel.py: _Layout) and the KernelSolution are made here. Where the constraint's
  // opening changed since it was sent, an argument cannot be read in place, or the step is
  // handed back, the bound ``fallback(q, twist, dt, previous, reason)`` answers (reason −1:
  // not solved; else why it was handed back).
  nb::object call(nb::handle q_in, nb::handle u_in, nb::handle dt, nb::handle prev_in) {
    if (!fallback_.is_valid()) throw std::logic_error("the compiled step is not bound");
    nb::object version = nb::steal(PyObject_GetAttr(constraint_.ptr(), key_version_.ptr()));
    if (!version.is_valid()) throw nb::python_error();
    const long v = PyLong_AsLong(version.ptr());
    if (v == -1 && PyErr_Occurred()) throw nb::python_error();
    // a Python float or int only (a bool, a string, anything else: the fallback says so)
    const bool real = !PyBool_Check(dt.ptr()) && (PyFloat_Check(dt.ptr()) || PyLong_Check(dt.ptr()));
    double T = real ? PyFloat_AsDouble(dt.ptr()) : NaN;
    if (T == -1.0 && PyErr_Occurred()) PyErr_Clear(), T = NaN;
    const double* q = vector_data(q_in.ptr(), n_);
    const double* u = vector_data(u_in.ptr(), 6);
    const bool given = prev_in.ptr() != Py_None;
    const double* prev = given ? vector_data(prev_in.ptr(), n_) : nullptr;
    if (v != version_ || q == nullptr || u == nullptr || (given && prev == nullptr) ||
        !(T > 0.0 && T < INF))
      return fallback_(q_in, u_in, dt, prev_in, -1);
    nb::object record, qdot;
    const int flags = run(q, u, T, prev, record, qdot);
    if (flags & HANDBACK) return fallback_(q_in, u_in, dt, prev_in, reason_);
    PyObject* conditions = PyTuple_GET_ITEM(conditions_.ptr(), flags);
    nb::object fields = nb::steal(PyDict_New());
    nb::object solution = nb::steal(PyBaseObject_Type.tp_new(
        reinterpret_cast<PyTypeObject*>(solution_type_.ptr()), empty_.ptr(), nullptr));
    if (!fields.is_valid() || !solution.is_valid() ||
        PyDict_SetItem(fields.ptr(), key_record_.ptr(), record.ptr()) < 0 ||
        PyDict_SetItem(fields.ptr(), key_layout_.ptr(), layout_.ptr()) < 0 ||
        PyDict_SetItem(fields.ptr(), key_qdot_.ptr(), qdot.ptr()) < 0 ||
        PyDict_SetItem(fields.ptr(), key_status_.ptr(), PyTuple_GET_ITEM(conditions, 0)) < 0 ||
        PyDict_SetItem(fields.ptr(), key_conditions_.ptr(), conditions) < 0 ||
        PyObject_SetAttr(solution.ptr(), key_dict_.ptr(), fields.ptr()) < 0)
      throw nb::python_error();
    return solution;
  }

  // The step into a new record (and θ̇, a view of it) unless handed back; returns the flags
  int run(const double* q, const double* u, double T, const double* prev, nb::object& record,
          nb::object& qdot) {
    npy_intp size = record_size();
    record = nb::steal(PyArray_SimpleNew(1, &size, NPY_DOUBLE));
    if (!record.is_valid()) throw nb::python_error();
    auto* rec = reinterpret_cast<PyArrayObject*>(record.ptr());
    const int flags = solve(q, u, T, prev, static_cast<double*>(PyArray_DATA(rec)));
    if (flags & HANDBACK) return flags;
    npy_intp n = n_;
    qdot = nb::steal(PyArray_New(&PyArray_Type, 1, &n, NPY_DOUBLE, nullptr,
                                 PyArray_BYTES(rec) + S_COUNT * sizeof(double), 0,
                                 NPY_ARRAY_CARRAY, nullptr));
    if (!qdot.is_valid()) throw nb::python_error();
    if (PyArray_SetBaseObject(reinterpret_cast<PyArrayObject*>(qdot.ptr()),
                              record.inc_ref().ptr()) < 0)
      throw nb::python_error();
    return flags;
  }

  // (cyclic GC: the bound Python objects; the fallback refers back to this kernel)
  int traverse(visitproc visit, void* arg) const {
    for (const nb::object* o : {&fallback_, &constraint_, &solution_type_, &layout_, &conditions_})
      Py_VISIT(o->ptr());
    return 0;
  }
  void clear() {
    fallback_.reset(), constraint_.reset(), solution_type_.reset(), layout_.reset();
    conditions_.reset();
  }

  // The whole step: ``out`` (record_size doubles) receives the record; returns the flags.
  // ``prev``: the previous step's speeds (nv), or nullptr (no acceleration bound).
  int solve(const double* q_in, const double* u_in, double T, const double* prev, double* out) {
    const auto t0 = Clock::now();
    reason_ = R_INPUT;
    if (!engaged_ || !(T >= MIN_DT && T <= MAX_DT)) return HANDBACK;
    q_ = Eigen::Map<const Eigen::VectorXd>(q_in, n_);
    u_ = Eigen::Map<const Vec6>(u_in);
    if (!q_.allFinite() || !u_.allFinite() || !(u_.cwiseAbs().maxCoeff() <= MAX_TWIST))
      return HANDBACK;
    has_prev_ = prev != nullptr;
    if (has_prev_) {
      prev_ = Eigen::Map<const Eigen::VectorXd>(prev, n_);
      if (!prev_.allFinite()) return HANDBACK;
    }
    reason_ = R_NONE;
    T_ = T;
    unorm_ = u_.norm();
    tol_ = ctol_ * std::max(1.0, unorm_);

    // kinematics at q: J_e, J_r^B, c, A
    kinematics(data_, q_);
    c0_ = error_;
    A0_ = constraint_rows(jacobian_r_);  // (jacobian_r_ is F_r's at q until the first q⁺)
    bounds();
    const auto t1 = Clock::now();

    Attempt att;
    double residual = NaN, predicted = NaN, standing = NaN, promised = NaN;
    int flags = 0;
    if (discrete_) {
      if (!solve_discrete(att, residual, predicted, standing, promised, flags)) return HANDBACK;
    } else {
      Vec b = -k_ * c0_;
      if (!attempt(A0_, b, att)) return HANDBACK;
    }
    return finish(att, residual, predicted, standing, promised, flags, t0, t1, out);
  }

  long opening_version() const { return version_; }

  int record_size() const { return S_COUNT + n_ + r_ + r_ + 6 + n_ + 6 * (n_ - r_) + r_ * n_; }

  // Batch: J_r's singular values (and θ̇ for twists, b = 0) at N configurations, threads
  // over the rows, the GIL released (cjik.analysis.batch.evaluate).
  void evaluate(nb::ndarray<const double, nb::shape<-1, -1>, nb::c_contig, nb::device::cpu> qs,
                nb::ndarray<const double, nb::shape<-1, 6>, nb::c_contig, nb::device::cpu> twists,
                bool with_twists,
                nb::ndarray<double, nb::shape<-1, 6>, nb::c_contig, nb::device::cpu> sigma,
                nb::ndarray<int, nb::shape<-1>, nb::c_contig, nb::device::cpu> rank,
                nb::ndarray<int, nb::shape<-1>, nb::c_contig, nb::device::cpu> constraint_rank,
                nb::ndarray<double, nb::shape<-1, -1>, nb::c_contig, nb::device::cpu> qdot,
                int threads) {
    const size_t N = qs.shape(0);
    if ((int)qs.shape(1) != n_ || sigma.shape(0) != N || rank.shape(0) != N ||
        constraint_rank.shape(0) != N || (with_twists && (twists.shape(0) != N ||
                                                          qdot.shape(0) != N ||
                                                          (int)qdot.shape(1) != n_)))
      throw std::invalid_argument("batch arrays have inconsistent shapes");
    const double* Q = qs.data();
    const double* U = twists.data();
    double* S6 = sigma.data();
    int* R = rank.data();
    int* CR = constraint_rank.data();
    double* X = qdot.data();
    auto work = [&](pinocchio::Data& data, size_t begin, size_t end) {
      Mat6x Je(6, n_), Jr(6, n_);
      Vec q(n_);
      for (size_t i = begin; i < end; ++i) {
        q = Eigen::Map<const Eigen::VectorXd>(Q + i * n_, n_);
        joint_kinematics(data, q, joints_);
        joint_jacobians(data, joints_);
        Je.setZero(), Jr.setZero();
        pinocchio::getFrameJacobian(model_, data, ee_, pinocchio::LOCAL_WORLD_ALIGNED, Je);
        pinocchio::getFrameJacobian(model_, data, fr_, pinocchio::LOCAL, Jr);
        Mat A = H_.lazyProduct(Jr);
        // rank of A as the readable batch counts it: eigenvalues of AAᵀ (σ²) above
        // 1e-18 · max(1, σ_max²)
        Mat S = A.lazyProduct(A.transpose());
        double sA[6];  // ascending (closed forms for r ≤ 2, as the NumPy path)
        if (r_ == 1) {
          sA[0] = S(0, 0);
        } else if (r_ == 2) {
          const double h = 0.5 * (S(0, 0) + S(1, 1));
          const double det = S(0, 0) * S(1, 1) - S(0, 1) * S(0, 1);
          const double root = std::sqrt(std::max(h * h - det, 0.0));
          sA[0] = h - root, sA[1] = h + root;
        } else {
          Eigen::SelfAdjointEigenSolver<Mat> eigA(S, Eigen::EigenvaluesOnly);
          for (int j = 0; j < r_; ++j) sA[j] = eigA.eigenvalues()[j];
        }
        int cr = 0;
        for (int j = 0; j < r_; ++j)
          if (sA[j] > 1e-18 * std::max(1.0, sA[r_ - 1])) ++cr;
        CR[i] = cr;
        for (int j = 0; j < 6; ++j) S6[i * 6 + j] = 0.0;
        R[i] = 0;
        if (with_twists)
          for (int j = 0; j < n_; ++j) X[i * n_ + j] = 0.0;
        if (cr < r_) continue;
        // Z from Aᵀ = QR; J_r J_rᵀ = B Bᵀ, B = J_e Z: its eigenvalues are σ_i(J_r)²
        SmallQR qr;
        if (!qr.compute(A)) continue;
        const int k = n_ - r_;
        Mat6x JQ = Je;
        qr.right_q(JQ);
        const auto B = JQ.rightCols(k);
        Mat6 G = B.lazyProduct(B.transpose());
        Vec6 ev;  // ascending
        if (!eigenvalues6(G, ev.data()))
          ev = Eigen::SelfAdjointEigenSolver<Mat6>(G, Eigen::EigenvaluesOnly).eigenvalues();
        double s[6];
        for (int j = 0; j < 6; ++j) s[j] = std::sqrt(std::max(ev[5 - j], 0.0));  // descending
        int rk = 0;
        for (int j = 0; j < 6; ++j) {
          S6[i * 6 + j] = s[j];
          if (s[j] > 1e-9 * std::max(s[0], 1e-300)) ++rk;
        }
        R[i] = rk;
        if (with_twists && rk == 6) {
          // the minimum-norm θ̇ of [J_e; A] θ̇ = [ū; 0]: θ̇ = Z y, y the minimum-norm solution
          // of B y = ū: B square (n = 6 + r), y = B⁻¹ ū by LU with partial pivoting; else
          // from Bᵀ = Q_B R_B, y = Q_B R_B⁻ᵀ ū (either accurate to cond(J_r) ε, where the
          // Gram matrix would square it)
          const Vec6 u = Eigen::Map<const Vec6>(U + i * 6);
          Vec v = Vec::Zero(n_);
          if (k == 6) {
            v.tail(6) = Eigen::PartialPivLU<Mat6>(Mat6(B)).solve(u);
          } else {
            Eigen::HouseholderQR<Mat> qb(B.transpose());
            Vec6 w = qb.matrixQR().topRows(6).template triangularView<Eigen::Upper>().transpose().solve(u);
            Vec yb = Vec::Zero(k);
            yb.head(6) = w;
            v.tail(k) = qb.householderQ() * yb;
          }
          qr.apply_q(v);
          for (int j = 0; j < n_; ++j) X[i * n_ + j] = v[j];
        }
      }
    };
    threads = std::max(1, std::min<int>(threads, (int)std::max<size_t>(N / 64, 1)));
    nb::gil_scoped_release release;
    if (threads == 1) {
      pinocchio::Data data(model_);
      work(data, 0, N);
      return;
    }
    // blocks of 64 configurations taken in turn: a core slowed by other work takes fewer
    // (each configuration's numbers do not depend on which thread computes them)
    std::atomic<size_t> next{0};
    auto worker = [&]() {
      pinocchio::Data data(model_);
      for (size_t b; (b = next.fetch_add(64)) < N;) work(data, b, std::min(N, b + 64));
    };
    std::vector<std::thread> pool;
    for (int t = 1; t < threads; ++t) pool.emplace_back(worker);
    worker();  // (this thread is one of them)
    for (auto& th : pool) th.join();
  }

 private:
  struct Attempt {
    Vec qdot;
    bool relaxed = false;
    double limited_scale = NaN, scale_all = NaN, relax_residual = NaN;
    Mat6x B;  // J_e Z of the attempt's equality (σ_min(J_r))
    Mat A;    // the attempt's equality rows (σ_min(A))
  };

  // (cold: the failure paths leave the hot code, which a first step after other code has to
  // fetch line by line)
  [[gnu::cold]] bool fail(int reason) const {
    if (reason_ == R_NONE) reason_ = reason;  // the first cause
    return false;
  }

  // -- kinematics ------------------------------------------------------------------------
  // At q into ``data``: J_e, J_r^B, c and d (J_c needs the joint Jacobians).
  void kinematics(pinocchio::Data& data, const Vec& q) {
    joint_kinematics(data, q, joints_);
    joint_jacobians(data, joints_);
    jacobian_r_.setZero(6, n_);
    pinocchio::getFrameJacobian(model_, data, fr_, pinocchio::LOCAL, jacobian_r_);
    Je_.setZero(6, n_);
    pinocchio::getFrameJacobian(model_, data, ee_, pinocchio::LOCAL_WORLD_ALIGNED, Je_);
    error_at(data);
  }

  // c = H [d; log3(R_refᵀ R_r)] at ``data`` (F_r's placement computed here)
  void error_at(pinocchio::Data& data) {
    const pinocchio::SE3& oMr = pinocchio::updateFramePlacement(model_, data, fr_);
    d_ = oMr.rotation().transpose() * (oMr.translation() - opening_);
    Vec6 e;
    e.head<3>() = d_;
    e.tail<3>().setZero();
    if (rotation_rows_ && has_ref_) {
      Rerr_ = Rref_.transpose() * oMr.rotation();
      e.tail<3>() = pinocchio::log3(Rerr_);
    }
    error_ = H_.lazyProduct(e);
  }

  // c only, at a predicted q⁺ (the line search's and the no-growth guard's trial points):
  // the forward kinematics of F_r's supporting joints only (pinocchio::forwardKinematics,
  // joint by joint, stopped at F_r's joint)
  void placement_error(const Vec& q) {
    joint_kinematics(data_, q, chain_);
    error_at(data_);
  }

  // pinocchio::computeJointJacobians(model, data, q), joint by joint over ``joints`` (root
  // first): the forward kinematics step (placements) ...
  void joint_kinematics(pinocchio::Data& data, const Vec& q,
                        const std::vector<pinocchio::JointIndex>& joints) const {
    using Pass = pinocchio::impl::ForwardKinematicZeroStep<
        double, 0, pinocchio::JointCollectionDefaultTpl, Vec>;
    for (const pinocchio::JointIndex i : joints)
      Pass::run(model_.joints[i], data.joints[i], Pass::ArgsType(model_, data, q));
  }

  // ... then J's columns from the placements (the same operations in the same order: the
  // step at q, its q⁺ and the batch run one code path)
  void joint_jacobians(pinocchio::Data& data,
                       const std::vector<pinocchio::JointIndex>& joints) const {
    using Pass = pinocchio::impl::JointJacobiansForwardStep2<
        double, 0, pinocchio::JointCollectionDefaultTpl>;
    for (const pinocchio::JointIndex i : joints)
      Pass::run(model_.joints[i], data.joints[i], Pass::ArgsType(data));
  }

  // J_r^B at the last placement_error's q⁺: the supporting joints' columns of data.J from
  // their placements (pinocchio::computeJointJacobians(model, data), F_r's chain only;
  // getFrameJacobian reads no other column)
  void chain_jacobian() {
    joint_jacobians(data_, chain_);
    jacobian_r_.setZero(6, n_);
    pinocchio::getFrameJacobian(model_, data_, fr_, pinocchio::LOCAL, jacobian_r_);
  }

  Mat constraint_rows(const Mat6x& J) const {
    if (unit_rows_) {
      Mat A(r_, n_);
      for (int i = 0; i < r_; ++i) A.row(i) = J.row(rows_[i]);
      return A;
    }
    return H_.lazyProduct(J);
  }

  // J_c = H [[I, [d]×], [0, Jlog3(R_refᵀ R_r)]] J_r^B at the last kinematics
  Mat error_jacobian() const {
    Mat6x EJ(6, n_);
    EJ.topRows<3>() = jacobian_r_.topRows<3>() + pinocchio::skew(d_) * jacobian_r_.bottomRows<3>();
    if (rotation_rows_ && has_ref_) {
      Mat3 Jl;
      pinocchio::Jlog3(Rerr_, Jl);
      EJ.bottomRows<3>() = Jl * jacobian_r_.bottomRows<3>();
    } else {
      EJ.bottomRows<3>() = jacobian_r_.bottomRows<3>();
    }
    return constraint_rows(EJ);
  }

  // -- bounds (cjik.limits.StepBounds) ------------------------------------------------------
  // joint i's coordinate as the flippers make it: the measured height of a height read
  // with a gain (cjik.limits.StepBounds: bounds at h = h_0 + (h_c − h_0)/g, then × g)
  double measured(int i, double x) const {
    return (i == flip_ && gain_ != 1.0) ? h0_ + (x - h0_) / gain_ : x;
  }

  void bounds() {
    lo_.resize(n_), hi_.resize(n_), rest_.resize(n_);
    for (int i = 0; i < n_; ++i) {
      const double v = vlim_[i], x = measured(i, q_[i]);
      double lo = (qmin_[i] - x) / T_;
      lo = lo < -v ? -v : (lo > 0.0 ? 0.0 : lo);
      double hi = (qmax_[i] - x) / T_;
      hi = hi > v ? v : (hi < 0.0 ? 0.0 : hi);
      lo_[i] = lo, hi_[i] = hi;
    }
    if (flip_ >= 0) {  // Flipper.height_step_bounds
      const double hmin = lf_ * std::cos(amax_), hmax = lf_ * std::cos(amin_);
      const double h = std::min(std::max(measured(flip_, q_[flip_]), hmin), hmax);
      const double alpha = std::acos(std::min(std::max(h / lf_, -1.0), 1.0));
      const double swing = aspeed_ * T_, c = std::cos(alpha);
      const double up = lf_ * (std::cos(std::max(alpha - swing, amin_)) - c) / T_;
      const double down = lf_ * (std::cos(std::min(alpha + swing, amax_)) - c) / T_;
      lo_[flip_] = std::max(lo_[flip_], std::min(down, 0.0));
      hi_[flip_] = std::min(hi_[flip_], std::max(up, 0.0));
    }
    moving_ = false;
    if (has_prev_) {
      for (int i = 0; i < n_; ++i) {
        const double acc = alim_[i];
        if (acc == INF) continue;
        double lo = lo_[i], hi = hi_[i];
        const double step = acc * T_, x = measured(i, q_[i]);
        // braking: the fastest speed towards a range end that a_max still stops before it
        double room = qmax_[i] - x;
        double brake = room > 0.0 ? std::sqrt(step * step + 2.0 * acc * room) - step : 0.0;
        hi = brake < hi ? brake : hi;
        room = x - qmin_[i];
        brake = room > 0.0 ? step - std::sqrt(step * step + 2.0 * acc * room) : 0.0;
        lo = brake > lo ? brake : lo;
        // [p − aT, p + aT] ∩ [lo, hi]; disjoint: the end of [lo, hi] nearest it (ranges win)
        const double p = i == flip_ && gain_ != 1.0 ? prev_[i] / gain_ : prev_[i];
        double down = p - step, up = p + step;
        down = down < lo ? lo : down;
        lo_[i] = down > hi ? hi : down;
        up = up > hi ? hi : up;
        hi_[i] = up < lo ? lo : up;
      }
    }
    if (flip_ >= 0 && gain_ != 1.0) lo_[flip_] *= gain_, hi_[flip_] *= gain_;
    // the speeds closest to standing still (cjik.limits.slowest): zero where it is inside
    for (int i = 0; i < n_; ++i) {
      rest_[i] = std::min(std::max(0.0, lo_[i]), hi_[i]);
      if (rest_[i] != 0.0) moving_ = true;
    }
  }

  // a speed within ACTIVE_TOL of a bound (cjik.limits.active_bounds)
  bool on_a_bound(const Vec& x) const {
    for (int i = 0; i < n_; ++i) {
      const double t = ACTIVE_TOL * std::max(1.0, std::max(std::abs(lo_[i]), std::abs(hi_[i])));
      if (x[i] >= hi_[i] - t || x[i] <= lo_[i] + t) return true;
    }
    return false;
  }

  bool inside(const Vec& x) const {
    for (int i = 0; i < n_; ++i)
      if (!(x[i] <= hi_[i] && x[i] >= lo_[i])) return false;
    return true;
  }

  // largest s in [0, 1] with lo ≤ base + s·dir ≤ hi (0 if base is outside): cjik.limits
  double largest_feasible_scale(const Vec& base, const Vec& dir) const {
    for (int i = 0; i < n_; ++i)
      if (base[i] > hi_[i] || base[i] < lo_[i]) return 0.0;
    double s = 1.0;
    for (int i = 0; i < n_; ++i) {
      if (dir[i] > 0) s = std::min(s, (hi_[i] - base[i]) / dir[i]);
      if (dir[i] < 0) s = std::min(s, (lo_[i] - base[i]) / dir[i]);
    }
    return std::max(0.0, s);
  }

  // -- the equality-constrained solve (see Subproblem) --------------------------------------
  // free[i]: x_i free; else fixed at fixed[i]. kind 0: cj (λ = 0, W = I, min-norm ν);
  // 1: the QP's objective; 2: the bounded least squares of the equality (no J_e term);
  // 3: the least-norm speed that holds the equality, min ½‖x‖² (cj's origin: cjik.solvers.qp.reachable).
  // σ_min(B) ≥ 1/‖L⁻¹‖_F with BBᵀ = LLᵀ (from the solve's factor G = B Bᵀ + λI when unweighted:
  // then σ_min(B)² ≥ 1/‖L⁻¹‖²_F − λ); sets sp.certificate and sp.B (false: no factor)
  template <typename BType>
  bool certify(const BType& B, const Eigen::LLT<Mat6>& llt, bool weighted, double lam,
               Subproblem& sp) const {
    Mat6 Lw;
    if (weighted) {
      Eigen::LLT<Mat6> l0(Mat6(B * B.transpose()));
      if (l0.info() != Eigen::Success) return false;
      Lw = l0.matrixL();
    } else {
      Lw = llt.matrixL();
    }
    double Linv[6][6] = {}, inv[6], l = 0.0;
    for (int i = 0; i < 6; ++i) inv[i] = 1.0 / Lw(i, i);  // (six independent divisions)
    for (int c = 0; c < 6; ++c) {
      for (int i = c; i < 6; ++i) {
        double t = i == c ? 1.0 : 0.0;
        for (int j = c; j < i; ++j) t -= Lw(i, j) * Linv[j][c];
        Linv[i][c] = t * inv[i];
        l += Linv[i][c] * Linv[i][c];
      }
    }
    const double bound = 1.0 / l - (weighted ? 0.0 : lam);
    sp.certificate = std::isfinite(bound) && bound > 0 ? std::sqrt(bound) : 0.0;
    sp.B = B;
    return true;
  }

  bool subproblem(const Mat& A, const Vec& b, const bool* free, const Vec& fixed, int kind,
                  bool full, bool gradient, Subproblem& sp) const {
    int idx[NMAX], nf = 0;
    for (int i = 0; i < n_; ++i)
      if (free[i]) idx[nf++] = i;
    sp.x = fixed;
    for (int j = 0; j < nf; ++j) sp.x[idx[j]] = 0.0;
    const bool all = nf == n_;  // (then x is zero: no products with it)
    const Vec bp = all ? b : Vec(b - A.lazyProduct(sp.x));  // b' = b − A_X v
    Mat AF(r_, nf);
    for (int j = 0; j < nf; ++j) AF.col(j) = A.col(idx[j]);
    if (kind == 2) {
      // min ½‖A_F x_F − b'‖² + ½ε‖x_F‖²: x_F = A_Fᵀ(A_F A_Fᵀ + εI)⁻¹ b'
      const double eps = LS_REGULARISATION * std::max(1.0, A.squaredNorm());
      Mat G = AF.lazyProduct(AF.transpose());
      G.diagonal().array() += eps;
      Eigen::LLT<Mat> llt(G);
      if (llt.info() != Eigen::Success) return fail(R_CONSTRAINT);
      Vec xF = AF.transpose().lazyProduct(llt.solve(bp));
      for (int j = 0; j < nf; ++j) sp.x[idx[j]] = xF[j];
      if (gradient) sp.z = A.transpose().lazyProduct(A.lazyProduct(sp.x) - b) + eps * sp.x;
      return true;
    }
    if (nf < r_) return fail(R_CONSTRAINT);
    const int r = r_, k = nf - r_;
    if (!sp.qr.compute(AF)) return fail(R_CONSTRAINT);
    const SmallQR& qr = sp.qr;
    // σ_min(A_F) = σ_min(R) ≥ 1/‖R⁻¹‖_F (back substitution on the r×r triangle)
    double Rinv[6][6] = {}, rdiag[6];
    for (int i = 0; i < r; ++i) rdiag[i] = 1.0 / qr.R[i][i];
    for (int c = 0; c < r; ++c) {
      for (int i = c; i >= 0; --i) {
        double v = i == c ? 1.0 : 0.0;
        for (int j = i + 1; j <= c; ++j) v -= qr.R[i][j] * Rinv[j][c];
        Rinv[i][c] = v * rdiag[i];
      }
    }
    double rinv = 0.0;
    for (int i = 0; i < r; ++i)
      for (int c = i; c < r; ++c) rinv += Rinv[i][c] * Rinv[i][c];
    rinv = std::sqrt(rinv);
    sp.sigma_A = std::isfinite(rinv) && rinv > 0 ? 1.0 / rinv : 0.0;
    if (!(sp.sigma_A >= A_REGULAR)) return fail(R_CONSTRAINT);
    // the multipliers z = g + Aᵀν, ν = −R⁻¹ (Qᵀ g_F)[:r], of a gradient g at sp.x
    auto multipliers = [&](const Vec& g) {
      Vec t(nf);
      for (int j = 0; j < nf; ++j) t[j] = g[idx[j]];
      qr.apply_qt(t);
      Vec nu(r);
      for (int i = 0; i < r; ++i) {
        double acc = 0.0;
        for (int j = i; j < r; ++j) acc += Rinv[i][j] * t[j];
        nu[i] = -acc;
      }
      sp.z = g + A.transpose().lazyProduct(nu);
    };
    // x_p = Q [R⁻ᵀ b'; 0]; J_F Q = [J_F Q_1, B]: B = J_F Z, and J_F x_p = (J_F Q_1) w
    Vec& v = sp.v;
    v.setZero(nf);
    for (int i = 0; i < r; ++i) {
      double t = 0.0;
      for (int j = 0; j <= i; ++j) t += Rinv[j][i] * bp[j];
      v[i] = t;
    }
    if (kind == 3) {
      // x_F = Q [R⁻ᵀ b'; 0] = A_F^† b'; g = x, ν = −R⁻¹ (Qᵀ x_F)[:r], z = x + Aᵀν
      Vec xF = v;
      qr.apply_q(xF);
      for (int j = 0; j < nf; ++j) sp.x[idx[j]] = xF[j];
      if (gradient) multipliers(sp.x);  // (g = x: its free part is x_F)
      return true;
    }
    Mat6x JQ(6, nf);
    for (int j = 0; j < nf; ++j) JQ.col(j) = Je_.col(idx[j]);
    qr.right_q(JQ);  // J_F Q
    Vec6 d = u_ - JQ.leftCols(r).lazyProduct(v.head(r));
    if (!all) d -= Je_.lazyProduct(sp.x);
    if (k > 0) {
      const auto B = JQ.rightCols(k);  // unweighted J_e Z
      const double lam = kind == 1 ? damping_ : 0.0;
      const bool w = kind == 1 && weighted_;
      Mat6x Bw;
      if (k != 6) Bw = w ? Mat6x(sqrt_w_.asDiagonal() * B) : Mat6x(B);
      const Vec6 dw = w ? Vec6(sqrt_w_.asDiagonal() * d) : d;
      if (k == 6) {
        // the square case (n = 6 + r free): fixed 6×6 types throughout
        const Mat6 Bf = JQ.template rightCols<6>();
        const Mat6 Bwf = w ? Mat6(sqrt_w_.asDiagonal() * Bf) : Bf;
        Mat6 G = Bwf * Bwf.transpose();
        G.diagonal().array() += lam;
        Eigen::LLT<Mat6> llt(G);
        if (llt.info() != Eigen::Success) return fail(R_SINGULAR);
        v.tail(6) = Bwf.transpose() * llt.solve(dw);
        if (full && !certify(Bf, llt, w, lam, sp)) return fail(R_SINGULAR);
      } else if (k > 6) {
        Mat6 G = Bw.lazyProduct(Bw.transpose());
        G.diagonal().array() += lam;
        Eigen::LLT<Mat6> llt(G);
        if (llt.info() != Eigen::Success) return fail(R_SINGULAR);
        v.tail(k) = Bw.transpose().lazyProduct(llt.solve(dw));
        if (full && !certify(B, llt, w, lam, sp)) return fail(R_SINGULAR);
      } else {
        if (kind == 0 || full) return fail(R_SINGULAR);  // J_r cannot track 6-D: readable
        Mat G = Bw.transpose().lazyProduct(Bw);
        G.diagonal().array() += lam;
        Eigen::LLT<Mat> llt(G);
        if (llt.info() != Eigen::Success) return fail(R_SINGULAR);
        v.tail(k) = llt.solve(Bw.transpose().lazyProduct(dw));
      }
    } else if (full) {
      return fail(R_SINGULAR);
    }
    Vec xF = v;
    qr.apply_q(xF);  // x_p + Z y = Q v
    for (int j = 0; j < nf; ++j) sp.x[idx[j]] = xF[j];
    if (gradient) {
      // g = Jᵀ W (J x − ū) + λ x; ν = −R⁻¹ (Qᵀ g_F)[:r]; z = g + Aᵀ ν
      Vec6 res = Je_.lazyProduct(sp.x) - u_;
      if (weighted_) res = (sqrt_w_.array() * sqrt_w_.array() * res.array()).matrix();
      multipliers(Je_.transpose().lazyProduct(res) + damping_ * sp.x);
    }
    return true;
  }

  // -- the solvers' problems ----------------------------------------------------------------
  // The attempt for one equality A θ̇ = b (Solver._attempt around cj / qp ._solve).
  bool attempt(const Mat& A, const Vec& b, Attempt& att) {
    bool all[NMAX];
    std::fill(all, all + n_, true);
    Vec zero = Vec::Zero(n_);
    Subproblem sp;
    if (!subproblem(A, b, all, zero, qp_ ? 1 : 0, true, false, sp)) return false;
    // no damping due (cj), no SINGULAR note (qp), rank 6, with a margin over round-off
    if (!(sp.certificate >= 2.0 * threshold_)) return fail(R_SINGULAR);
    att.B = sp.B;
    att.A = A;
    att.relaxed = false;
    att.limited_scale = att.scale_all = att.relax_residual = NaN;
    if (!qp_) {
      // the law's θ̇, scaled if it leaves a bound; a speed within round-off of a bound makes
      // "inside or not" (and the scale) a toss-up the readable path must call itself
      att.qdot = sp.x;
      if (near_a_bound(att.qdot)) return fail(R_NEAR_BOUND);
      if (!inside(att.qdot) && !scale(sp, A, b, att)) return fail(R_NEAR_BOUND);
    } else if (inside(sp.x)) {
      att.qdot = sp.x;
    } else if (n_ - r_ > 6) {
      // the closed form is the least-norm self-motion (y ⊥ null(B)), the readable QP's rule
      // (cjik.solvers.qp); with a bound active that rule is the readable path's to apply
      return fail(R_REDUNDANT);
    } else if (!bounded_qp(A, b, att)) {
      return false;
    }
    const double residual = max_abs(A.lazyProduct(att.qdot) - b);
    if (att.relaxed) {
      att.relax_residual = residual;
    } else if (residual > tol_) {
      return fail(R_RESIDUAL);  // CONSTRAINT_VIOLATED: the readable path says so
    }
    return true;
  }

  // cj's on_limit="scale" (cjik.solvers.cj)
  bool near_a_bound(const Vec& x) const {
    for (int i = 0; i < n_; ++i) {
      const double m = 2e-9 * std::max(1.0, std::max(std::abs(lo_[i]), std::abs(hi_[i])));
      if (std::abs(x[i] - hi_[i]) <= m || std::abs(x[i] - lo_[i]) <= m) return true;
    }
    return false;
  }

  // false where a round-off-sized part of θ̇ meets a bound it sits on (the scale is then 0
  // or not by the sign of round-off)
  // The origin o of the blend o + s(θ̇ − o), A o = b (cjik.solvers.cj): the minimum-norm
  // particular part x_p = A^† b of the law's θ̇ (zero on the joints after the point), from the
  // all-free subproblem's factorisation; where it is outside the bounds and zero is too (the
  // acceleration bounds), the bounded least squares of the equality (cjik.solvers.qp.reachable:
  // the slowest speeds inside the bounds that hold A o = b; none holds it: the readable path)
  [[gnu::noinline]] bool scale(const Subproblem& sp, const Mat& A, const Vec& b, Attempt& att) {
    Vec qdot = att.qdot;
    Vec base = sp.particular(r_);
    bool outside = false;
    for (int i = 0; i < n_; ++i) {
      const double slack = BOUND_TOL * std::max(1.0, std::max(std::abs(lo_[i]), std::abs(hi_[i])));
      if (base[i] > hi_[i] + slack || base[i] < lo_[i] - slack) outside = true;
    }
    if (outside && moving_) {
      Vec xls = rest_;  // (inside the bounds: a feasible start)
      if (!primal_active_set(A, b, 2, xls)) return fail(R_REACHABLE);
      if (!enforce(A, b, xls)) return fail(R_REACHABLE);  // relaxed: the readable path
      // from that feasible point, the least-norm one (a problem of condition 1)
      if (!primal_active_set(A, b, 3, xls)) return fail(R_REACHABLE);
      if (!enforce(A, b, xls)) return fail(R_REACHABLE);
      base = xls;
      outside = false;
    }
    Vec homogeneous = qdot - base;
    Vec from = rest_, dir = qdot - rest_;
    if (!outside) {
      for (int i = 0; i < n_; ++i) base[i] = std::min(std::max(base[i], lo_[i]), hi_[i]);
      from = base;
      dir = homogeneous;
    }
    for (int i = 0; i < n_; ++i) {
      const double m = 1e-12 * std::max(1.0, std::max(std::abs(lo_[i]), std::abs(hi_[i])));
      if (std::abs(dir[i]) <= m && (hi_[i] - from[i] <= m || from[i] - lo_[i] <= m)) return false;
    }
    const double s = largest_feasible_scale(from, dir);
    if (outside) {
      att.qdot = rest_ + s * dir;
      att.relaxed = true;
      att.scale_all = s;
    } else {
      att.qdot = base + s * homogeneous;
      att.limited_scale = s;
    }
    return true;
  }

  // Active set on the bounds (QP: kind 1; bounded least squares: kind 2), from the guess in
  // lower/upper: each iteration solves the subproblem exactly, then fixes the free speed
  // furthest beyond its bound, or else frees the fixed one whose multiplier has the wrong
  // sign (the one most wrong); true at a verified KKT point (free speeds inside their
  // bounds, fixed ones held by their bound: the unique optimum).
  [[gnu::noinline]] bool active_set(const Mat& A, const Vec& b, int kind, bool* lower, bool* upper, Vec& x,
                  bool& infeasible) const {
    infeasible = false;
    bool free[NMAX];
    Vec fixed(n_);
    Subproblem sp;
    for (int i = 0; i < n_; ++i)
      if (lo_[i] == hi_[i]) lower[i] = true, upper[i] = false;  // a pinned speed stays fixed
    for (int it = 0; it < 3 * n_ + 3; ++it) {
      reason_ = R_NONE;
      for (int i = 0; i < n_; ++i) {
        free[i] = !(lower[i] || upper[i]);
        fixed[i] = lower[i] ? lo_[i] : (upper[i] ? hi_[i] : 0.0);
      }
      if (!subproblem(A, b, free, fixed, kind, false, true, sp)) {
        infeasible = true;
        return false;
      }
      int beyond = -1, held = -1;
      double worst = 0.0, wrong = 0.0;
      const double tie = multiplier_tol(A, b, kind, sp);
      for (int i = 0; i < n_; ++i) {
        const double scale = std::max(1.0, std::max(std::abs(lo_[i]), std::abs(hi_[i])));
        if (free[i]) {
          const double excess = std::max(sp.x[i] - hi_[i], lo_[i] - sp.x[i]) / scale;
          if (excess > worst) worst = excess, beyond = i;
        } else if (lo_[i] != hi_[i]) {
          // the bound must push back: z ≥ 0 at a lower bound, z ≤ 0 at an upper one (a pull
          // within round-off of zero is a tie: the bound stays, the speed is the same)
          const double pull = (lower[i] ? -sp.z[i] : sp.z[i]);
          if (pull > tie && pull / scale > wrong) wrong = pull / scale, held = i;
        }
      }
      if (beyond >= 0) {
        if (sp.x[beyond] > hi_[beyond]) upper[beyond] = true;
        else lower[beyond] = true;
      } else if (held >= 0) {
        lower[held] = upper[held] = false;
      } else {
        x = sp.x;
        return true;
      }
    }
    return fail(R_ACTIVE_SET);
  }

  // Primal active set (the textbook method, from a feasible x): each iteration solves the
  // subproblem with the working set W fixed where x is, steps towards its optimum as far as
  // the bounds allow (the first bound met joins W: [A; E_W] stays independent, so A_F keeps
  // full rank), and at the optimum of W frees the fixed speed whose multiplier has the wrong
  // sign. True at a verified KKT point.
  [[gnu::noinline]] bool primal_active_set(const Mat& A, const Vec& b, int kind, Vec& x) const {
    bool fixedset[NMAX], free[NMAX];
    for (int i = 0; i < n_; ++i) fixedset[i] = lo_[i] == hi_[i];  // pinned speeds stay fixed
    // x's speeds on a bound join W while A_F keeps full rank (greedy, in joint order)
    for (int i = 0; i < n_; ++i) {
      if (fixedset[i] || !(x[i] <= lo_[i] || x[i] >= hi_[i])) continue;
      fixedset[i] = true;
      int idx[NMAX], nf = 0;
      for (int j = 0; j < n_; ++j)
        if (!fixedset[j]) idx[nf++] = j;
      bool regular = nf >= r_;
      if (regular) {
        Mat AF(r_, nf);
        for (int j = 0; j < nf; ++j) AF.col(j) = A.col(idx[j]);
        Eigen::JacobiSVD<Mat> svd(AF);
        regular = svd.singularValues()[r_ - 1] >= A_REGULAR;
      }
      if (!regular) fixedset[i] = false;
    }
    Subproblem sp;
    for (int it = 0; it < 4 * n_ + 4; ++it) {
      reason_ = R_NONE;
      for (int i = 0; i < n_; ++i) free[i] = !fixedset[i];
      if (!subproblem(A, b, free, x, kind, false, true, sp)) return false;
      Vec p = sp.x - x;
      double alpha = 1.0;
      int block = -1;
      for (int i = 0; i < n_; ++i) {
        if (!free[i]) continue;
        if (p[i] > 0.0 && x[i] + p[i] > hi_[i]) {
          const double a = (hi_[i] - x[i]) / p[i];
          if (a < alpha) alpha = a, block = i;
        } else if (p[i] < 0.0 && x[i] + p[i] < lo_[i]) {
          const double a = (lo_[i] - x[i]) / p[i];
          if (a < alpha) alpha = a, block = i;
        }
      }
      if (block >= 0) {
        x += std::max(alpha, 0.0) * p;
        x[block] = p[block] > 0.0 ? hi_[block] : lo_[block];
        for (int i = 0; i < n_; ++i) x[i] = std::min(std::max(x[i], lo_[i]), hi_[i]);
        fixedset[block] = true;
        continue;
      }
      x = sp.x;
      int held = -1;
      double wrong = 0.0;
      const double tie = multiplier_tol(A, b, kind, sp);
      for (int i = 0; i < n_; ++i) {
        if (free[i] || lo_[i] == hi_[i]) continue;
        const double scale = std::max(1.0, std::max(std::abs(lo_[i]), std::abs(hi_[i])));
        const bool at_lower = x[i] <= lo_[i];
        const double pull = (at_lower ? -sp.z[i] : sp.z[i]);
        if (pull > tie && pull / scale > wrong) wrong = pull / scale, held = i;
      }
      if (held < 0) return true;
      fixedset[held] = false;
    }
    return fail(R_ACTIVE_SET);
  }

  // The round-off a subproblem's reduced gradient z can carry (kind 1: the QP, whose ν
  // amplifies g's round-off by up to ‖A‖/σ_min(A_F); 2: the bounded least squares)
  double multiplier_tol(const Mat& A, const Vec& b, int kind, const Subproblem& sp) const {
    const double a = A.norm(), x = sp.x.norm();
    if (kind == 2) return MULTIPLIER_ROUNDOFF * a * (a * x + b.norm());
    if (kind == 3) return MULTIPLIER_ROUNDOFF * (1.0 + (sp.sigma_A > 0.0 ? a / sp.sigma_A : INF)) * x;
    const double j = Je_.norm() * (weighted_ ? sqrt_w_.maxCoeff() : 1.0);
    const double amplification = 1.0 + (sp.sigma_A > 0.0 ? a / sp.sigma_A : INF);
    return MULTIPLIER_ROUNDOFF * amplification * (j * (j * x + unorm_) + damping_ * x);
  }

  // The QP with bounds active (cjik.solvers.qp: the backend, then _best_reachable)
  [[gnu::noinline]] bool bounded_qp(const Mat& A, const Vec& b, Attempt& att) {
    bool lower[NMAX], upper[NMAX];
    Vec x;
    bool infeasible = false;
    // warm start: the active set of the last bounded solve (the discrete-time form's next
    // linearisation, the next control step: usually the same bounds); then from the closed
    // form (all free), the speed furthest beyond its bound fixed first. Either way the
    // answer is the verified, unique optimum.
    if (warm_) {
      std::copy(warm_lower_, warm_lower_ + n_, lower);
      std::copy(warm_upper_, warm_upper_ + n_, upper);
      if (active_set(A, b, 1, lower, upper, x, infeasible)) return keep_active(x, att);
    }
    std::fill(lower, lower + n_, false);
    std::fill(upper, upper + n_, false);
    if (active_set(A, b, 1, lower, upper, x, infeasible)) return keep_active(x, att);
    // (a guess that fixed too much, or a cycle): the textbook method from a feasible point,
    // which the bounded least squares of the equality gives when there is one
    reason_ = R_NONE;
    // the bounded least squares of the equality: the target the bounds can reach
    Vec xls = rest_;  // (inside the bounds: a feasible start)
    if (!primal_active_set(A, b, 2, xls)) return fail(R_REACHABLE);
    if (!enforce(A, b, xls)) return fail(R_REACHABLE);  // (readable: keeps x_ls; rare)
    Vec reached = A * xls;
    const bool relaxed = max_abs(reached - b) > tol_;
    const Vec& target = relaxed ? reached : b;
    x = xls;
    if (!primal_active_set(A, target, 1, x)) return fail(R_REACHABLE);
    att.qdot = x;
    att.relaxed = relaxed;
    return true;
  }

  bool keep_active(const Vec& x, Attempt& att) {
    att.qdot = x;
    for (int i = 0; i < n_; ++i) {
      warm_lower_[i] = lo_[i] < hi_[i] ? x[i] <= lo_[i] : true;
      warm_upper_[i] = lo_[i] < hi_[i] && x[i] >= hi_[i];
    }
    warm_ = true;
    return true;
  }

  // cjik.solvers.qp.enforce: clip, restore A x = b on the free joints (minimum-norm steps)
  [[gnu::noinline]] bool enforce(const Mat& A, const Vec& b, Vec& x) const {
    for (int i = 0; i < n_; ++i) x[i] = std::min(std::max(x[i], lo_[i]), hi_[i]);
    Vec residual = b - A * x;
    double worst = max_abs(residual);
    for (int round = 0; round < CORRECTION_ROUNDS; ++round) {
      if (worst <= 1e-3 * tol_) break;
      int idx[NMAX], nf = 0;
      for (int i = 0; i < n_; ++i)
        if (x[i] > lo_[i] && x[i] < hi_[i]) idx[nf++] = i;
      if (nf == 0) break;
      Mat AF(r_, nf);
      for (int j = 0; j < nf; ++j) AF.col(j) = A.col(idx[j]);
      Eigen::JacobiSVD<Mat> svd(AF, Eigen::ComputeThinU | Eigen::ComputeThinV);
      svd.setThreshold(std::numeric_limits<double>::epsilon() * std::max(r_, nf));
      Vec delta = svd.solve(residual);
      for (int j = 0; j < nf; ++j) x[idx[j]] += delta[j];
      for (int i = 0; i < n_; ++i) x[i] = std::min(std::max(x[i], lo_[i]), hi_[i]);
      residual = b - A * x;
      worst = max_abs(residual);
    }
    return worst <= tol_;
  }

  // -- the discrete-time form (Solver._solve_discrete) --------------------------------------
  bool solve_discrete(Attempt& att, double& residual, double& predicted, double& standing,
                      double& promised, int& flags) {
    const double kT = std::min(k_ * T_, 1.0);
    const Vec goal = (1.0 - kT) * c0_;
    Mat J = error_jacobian();  // at q (the last kinematics is at q)
    Vec b = (goal - c0_) / T_;
    if (!attempt(J, b, att)) return false;
    placement_error(Vec(q_ + att.qdot * T_));
    Vec c = error_;
    residual = max_abs(c - goal);
    for (int it = 0; it < iterations_; ++it) {
      if (residual <= dtol_) break;
      // J_c at the accepted q⁺: its placements are the last computed (data_), the joint
      // Jacobians follow from them
      chain_jacobian();
      J = error_jacobian();
      b = (goal - c) / T_ + J.lazyProduct(att.qdot);
      Attempt trial;
      if (!attempt(J, b, trial)) return false;  // (readable: keeps θ̇_j and reports; rare)
      const Vec direction = trial.qdot - att.qdot;
      bool found = false;
      double alpha = 1.0, trial_residual = NaN;
      Vec qdot, trial_c;
      for (double a : LINE_SEARCH) {
        alpha = a;
        qdot = a < 1.0 ? Vec(att.qdot + a * direction) : trial.qdot;
        placement_error(Vec(q_ + qdot * T_));
        trial_c = error_;
        trial_residual = max_abs(trial_c - goal);
        if (trial_residual < residual) {
          found = true;
          break;
        }
      }
      if (!found) break;  // no step along the iterate gets closer: keep θ̇_j
      if (alpha < 1.0) trial.qdot = qdot;
      att = trial;
      c = trial_c;
      residual = trial_residual;
    }
    predicted = c.norm();
    if (residual > dtol_) {
      if (att.relaxed || on_a_bound(att.qdot)) flags |= BOUNDED;
      standing = c0_.norm();
      promised = goal.norm();
      const double ceiling = std::max(standing, dtol_ / kT);
      if (predicted > ceiling) {
        // θ̇ blended towards the slowest speeds θ̇_0 (zero where the bounds contain it),
        // θ̇_0 + s(θ̇ − θ̇_0), by the largest 2⁻ʲ (j ≤ 20, else 0) with |c(q⁺)| ≤ ceiling; with
        // θ̇_0 ≠ 0 and no blend meeting it, the blend (θ̇ itself among them) of least |c(q⁺)|
        const Vec dir = att.qdot - rest_;
        double s = 1.0, best_norm = predicted, best_s = 1.0;
        bool met = false, have_best = false, guard = true;
        Vec best_c;
        for (int j = 0; j < 20; ++j) {
          s *= 0.5;
          placement_error(Vec(q_ + (rest_ + s * dir) * T_));
          const double norm = error_.norm();
          if (norm <= ceiling) {
            met = true;
            break;
          }
          if (norm < best_norm) best_norm = norm, best_s = s, best_c = error_, have_best = true;
        }
        Vec cn = error_;
        if (!met) {
          s = 0.0;
          if (!moving_) {
            met = true;
            cn = c0_;
          } else {
            placement_error(Vec(q_ + rest_ * T_));
            const double norm = error_.norm();
            cn = error_;
            met = norm <= ceiling;
            if (!met && norm >= best_norm) {
              if (have_best) s = best_s, cn = best_c;
              else guard = false;  // θ̇ itself grows the error least
            }
          }
        }
        if (guard) {
          att.qdot = rest_ + s * dir;
          att.relaxed = true;
          no_growth_scale_ = s;
          no_growth_met_ = met;
          flags |= NO_GROWTH;
          predicted = cn.norm();
          residual = max_abs(cn - goal);
        }
      }
      flags |= DECAY;
    }
    return true;
  }

  // -- the Solution's numbers (Solver._classify, Solver._solution) ----------------------------
  int finish(Attempt& att, double residual, double predicted, double standing, double promised,
             int flags, Clock::time_point t0, Clock::time_point t1, double* o) {
    const Vec& x = att.qdot;
    if (!x.allFinite()) {
      reason_ = R_RESIDUAL;
      return HANDBACK;
    }
    double violation = 0.0;
    bool active = false;
    double* act = o + S_COUNT + n_ + 2 * r_ + 6;
    for (int i = 0; i < n_; ++i) {
      const double scale = std::max(1.0, std::max(std::abs(lo_[i]), std::abs(hi_[i])));
      const double excess = std::max(x[i] - hi_[i], lo_[i] - x[i]);
      if (excess > BOUND_TOL * scale) {  // LIMITS_EXCEEDED: not the kernel's
        reason_ = R_LIMITS;
        return HANDBACK;
      }
      violation = std::max(violation, excess);
      const double t = ACTIVE_TOL * scale;
      const bool on = x[i] >= hi_[i] - t || x[i] <= lo_[i] + t;
      act[i] = on ? 1.0 : 0.0;
      active = active || on;
    }
    Vec6 twist_error = Je_.lazyProduct(x) - u_;
    double miss = NaN;
    if (active) {
      flags |= ACTIVE;
    } else {
      miss = twist_error.norm();
      if (miss > TRACKING_TOL * std::max(1.0, unorm_)) flags |= MISSED;
    }
    if (!std::isnan(att.limited_scale)) flags |= LIMITED_SCALE;
    if (!std::isnan(att.scale_all)) flags |= SCALE_ALL;
    if (!std::isnan(att.relax_residual)) flags |= RELAXED;
    Vec achieved = A0_.lazyProduct(x);
    Vec target = -k_ * c0_;
    o[S_CONSTRAINT_RESIDUAL] = max_abs(achieved - target);
    o[S_BOUND_VIOLATION] = std::max(0.0, violation);
    o[S_DISCRETE_RESIDUAL] = residual;
    o[S_PREDICTED] = predicted;
    o[S_LIMITED_SCALE] = att.limited_scale;
    o[S_SCALE_ALL] = att.scale_all;
    o[S_RELAX_RESIDUAL] = att.relax_residual;
    o[S_NO_GROWTH_SCALE] = (flags & NO_GROWTH) ? no_growth_scale_ : NaN;
    o[S_NO_GROWTH_MET] = (flags & NO_GROWTH) ? (no_growth_met_ ? 1.0 : 0.0) : NaN;
    o[S_STANDING] = standing;
    o[S_PROMISED] = promised;
    o[S_MISS] = miss;
    o[S_RANK] = 6;
    o[S_CONSTRAINT_RANK] = r_;
    double* p = o + S_COUNT;
    for (int i = 0; i < n_; ++i) *p++ = x[i];
    for (int i = 0; i < r_; ++i) *p++ = achieved[i];
    for (int i = 0; i < r_; ++i) *p++ = target[i];
    for (int i = 0; i < 6; ++i) *p++ = twist_error[i];
    p += n_;  // the active mask, written above
    for (int j = 0; j < n_ - r_; ++j)
      for (int i = 0; i < 6; ++i) *p++ = att.B(i, j);  // column-major (6, n − r)
    for (int j = 0; j < n_; ++j)
      for (int i = 0; i < r_; ++i) *p++ = att.A(i, j);  // column-major (r, n)
    const auto t2 = Clock::now();
    o[S_KINEMATICS_TIME] = std::chrono::duration<double>(t1 - t0).count();
    o[S_TOTAL_TIME] = std::chrono::duration<double>(t2 - t0).count();
    o[S_FLAGS] = flags;
    return flags;
  }

  pinocchio::Model model_;
  // one Data for q and the predicted q⁺ (what the step needs at q is copied out first: a
  // smaller working set for the first step after other code ran)
  pinocchio::Data data_;
  int n_ = 0, r_ = 0, ee_ = 0, fr_ = 0, flip_ = -1;
  Eigen::Matrix<double, Eigen::Dynamic, 6, 0, 6, 6> H_;
  int rows_[6] = {0, 0, 0, 0, 0, 0};
  bool unit_rows_ = false, rotation_rows_ = false, qp_ = false;
  Vec vlim_, alim_, qmin_, qmax_;
  double lf_ = 0, amin_ = 0, amax_ = 0, aspeed_ = 0;
  double gain_ = 1.0, h0_ = 0.0;  // the height's reading (set_height_reading)
  Vec3 opening_;
  Mat3 Rref_;
  bool has_ref_ = false, engaged_ = false;
  // options
  double k_ = 10.0, ctol_ = 1e-9, dtol_ = 5e-8, threshold_ = 1e-3, damping_ = 1e-10;
  bool discrete_ = true, weighted_ = false;
  int iterations_ = 4;
  Vec6 sqrt_w_;
  // the step
  Vec q_, lo_, hi_, c0_, error_;
  Vec prev_, rest_;  // the previous speeds (has_prev_), the bounds' slowest speeds
  bool has_prev_ = false, moving_ = false, no_growth_met_ = true;
  Vec6 u_;
  double T_ = 0.0, unorm_ = 0.0, tol_ = 0.0, no_growth_scale_ = NaN;
  mutable int reason_ = R_NONE;
  bool warm_ = false, warm_lower_[NMAX] = {}, warm_upper_[NMAX] = {};
  Mat6x Je_;           // the end effector's world-aligned Jacobian at q
  Mat6x jacobian_r_;   // F_r's body Jacobian at the last kinematics (q, then q⁺)
  std::vector<pinocchio::JointIndex> chain_;   // F_r's supporting joints, root first
  std::vector<pinocchio::JointIndex> joints_;  // every joint, in the model's order
  // the wrapper's (bind): Python objects the one-call step uses
  long version_ = -1;  // the constraint's version whose opening was sent
  nb::object fallback_, constraint_, solution_type_, layout_, conditions_;
  nb::object key_version_ = nb::str("version"), key_record_ = nb::str("_record"),
             key_layout_ = nb::str("_layout"), key_qdot_ = nb::str("qdot"),
             key_status_ = nb::str("status"), key_conditions_ = nb::str("conditions"),
             key_dict_ = nb::str("__dict__"), empty_ = nb::steal(PyTuple_New(0));
  Mat A0_;
  Vec3 d_;
  Mat3 Rerr_;
};

int step_kernel_traverse(PyObject* self, visitproc visit, void* arg) {
  Py_VISIT(Py_TYPE(self));
  if (!nb::inst_ready(self)) return 0;
  return nb::inst_ptr<StepKernel>(self)->traverse(visit, arg);
}

int step_kernel_clear(PyObject* self) {
  nb::inst_ptr<StepKernel>(self)->clear();
  return 0;
}

PyType_Slot step_kernel_slots[] = {{Py_tp_traverse, (void*)step_kernel_traverse},
                                   {Py_tp_clear, (void*)step_kernel_clear},
                                   {0, nullptr}};

// The solver's solve as a CPython builtin bound to its kernel: solve(q, twist, dt,
// previous=None) is StepKernel::call behind the interpreter's own fast call, not nanobind's
// dispatch (whose code a first step after other work would fetch again: a few µs).
PyObject* step_kernel_solve(PyObject* self, PyObject* const* args, Py_ssize_t nargs,
                            PyObject* kwnames) {
  static const char* const names[4] = {"q", "twist", "dt", "previous"};
  PyObject* arg[4] = {nullptr, nullptr, nullptr, nullptr};
  if (nargs > 4) {
    PyErr_SetString(PyExc_TypeError, "solve() takes q, twist, dt and previous");
    return nullptr;
  }
  for (Py_ssize_t i = 0; i < nargs; ++i) arg[i] = args[i];
  const Py_ssize_t nk = kwnames ? PyTuple_GET_SIZE(kwnames) : 0;
  for (Py_ssize_t j = 0; j < nk; ++j) {
    PyObject* key = PyTuple_GET_ITEM(kwnames, j);
    int at = -1;
    for (int i = 0; i < 4; ++i)
      if (PyUnicode_CompareWithASCIIString(key, names[i]) == 0) at = i;
    if (at < 0 || arg[at] != nullptr) {
      PyErr_Format(PyExc_TypeError, "solve() got an unexpected or repeated argument %R", key);
      return nullptr;
    }
    arg[at] = args[nargs + j];
  }
  if (!arg[0] || !arg[1] || !arg[2]) {
    PyErr_SetString(PyExc_TypeError, "solve() takes q, twist and dt");
    return nullptr;
  }
  try {
    return nb::inst_ptr<StepKernel>(self)
        ->call(arg[0], arg[1], arg[2], arg[3] ? arg[3] : Py_None)
        .release()
        .ptr();
  } catch (nb::python_error& e) {
    e.restore();
  } catch (const std::exception& e) {
    PyErr_SetString(PyExc_RuntimeError, e.what());
  }
  return nullptr;
}

PyMethodDef step_kernel_solve_def = {
    "solve", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)(void)>(step_kernel_solve)),
    METH_FASTCALL | METH_KEYWORDS,
    "solve(q, twist, dt, previous=None): the whole step, a KernelSolution (cjik.solvers.kernel)"};

NB_MODULE(_step, m) {
  if (_import_array() < 0) throw nb::python_error();
  m.doc() = "cjik's compiled step kernel (see cjik.solvers.kernel)";
  m.attr("PINOCCHIO_VERSION") = CJIK_PINOCCHIO_BUILT;
  m.attr("NMAX") = NMAX;
  nb::class_<StepKernel>(m, "StepKernel", nb::type_slots(step_kernel_slots))
      .def(nb::init<const std::string&, int, int,
                    nb::ndarray<const double, nb::shape<4, 4>, nb::c_contig, nb::device::cpu>,
                    nb::ndarray<const double, nb::shape<-1, 6>, nb::c_contig, nb::device::cpu>,
                    nb::ndarray<const double, nb::shape<-1>, nb::c_contig, nb::device::cpu>,
                    nb::ndarray<const double, nb::shape<-1>, nb::c_contig, nb::device::cpu>,
                    nb::ndarray<const double, nb::shape<-1>, nb::c_contig, nb::device::cpu>,
                    nb::ndarray<const double, nb::shape<-1>, nb::c_contig, nb::device::cpu>, int,
                    double, double, double, double, bool>())
      .def_prop_ro("record_size", &StepKernel::record_size)
      .def("set_opening", &StepKernel::set_opening)
      .def("set_options", &StepKernel::set_options)
      .def("set_height_reading", &StepKernel::set_height_reading)
      .def_prop_ro("version", [](const StepKernel& k) { return k.opening_version(); })
      .def("bind", &StepKernel::bind)
      // the solver's solve: ``call`` as a builtin bound to this kernel (step_kernel_solve)
      .def("solve_function", [](nb::handle self) {
        if (!nb::inst_ready(self)) throw std::logic_error("kernel not ready");
        return nb::steal(PyCFunction_New(&step_kernel_solve_def, self.ptr()));
      })
      .def("evaluate", &StepKernel::evaluate);
}
