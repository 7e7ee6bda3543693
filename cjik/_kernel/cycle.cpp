// The compiled part of Teleop's cycle (cjik/teleop/cycle.py wraps it; cjik/teleop/controller.py
// is the readable reference whose numbers it reproduces). Per cycle, at the measured q:
//
//   lead     the reference pose X_ref moved by the last cycle's twist over dt
//              p_ref ← p_ref + v dt,  R_ref ← exp3(ω dt) R_ref
//            and capped to lead the measured pose X by at most max_lead (anti-windup)
//              ‖p_ref − p‖ ≤ lead_p,  ‖log3(R_ref Rᵀ)‖ ≤ lead_o
//            then the pose law with the operator's twist fed forward (eq. 21-22)
//              ū_p = v_op + K_p (p_ref − p),  ū_o = ω_op + R K_o e_qv,  e_q = quat(Rᵀ R_ref), e_qs ≥ 0
//            and, at q, the opening's distance from the link axis ‖[d_x, d_y]‖, d = R_rᵀ(p_r − o),
//            its depth along the inserted link's segment s · (ᵃo − a), s = (b − a)/‖b − a‖,
//            and σ_min(J_r) at q (as at q⁺ below)
//   rescale  the reference a fraction s of the way from X (X ⊕ s (X_ref ⊖ X)) and ū again for
//            the twist s · twist (the slow-downs' common factor)
//   next     at q⁺ = q + θ̇T: σ_min(J_r) — the smallest singular value of J_e on null(A),
//            A = Λ J_0a^B, rank of A at 1e-9 max(1, σ_max(A))
//            (cjik.linalg.constrained_singular_values), from the eigenvalues of the Gram
//            matrix — the depth
//            at q⁺, and the range-end slow-down (q⁺'s room to the end each joint moves
//            towards, in fractions of its range: clip((f − halt)/(slow − halt), 0, 1)), its
//            smallest factor and that joint
//
//   ramp     the operator's twist s towards its command c at the acceleration limits, each
//            part's change limited in norm (a straight command stays straight):
//              s ← s + [clip(c_v − s_v, a_v dt); clip(c_ω − s_ω, a_ω dt)]
//            returns the time the limits still need to close the gap, max(‖Δv‖/a_v, ‖Δω‖/a_ω)
//
// The calls are CPython builtins bound to the kernel (METH_FASTCALL, NumPy's C API for the
// arrays): a few hundred nanoseconds of call overhead each.

#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>

#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#define NPY_TARGET_VERSION NPY_1_24_API_VERSION
#include <numpy/arrayobject.h>

#include "numpy_vector.hpp"  // vector_data, writable_vector_data

#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/multibody/data.hpp>
#include <pinocchio/multibody/model.hpp>
#include <pinocchio/spatial/explog.hpp>

#include <Eigen/Eigenvalues>
#include <Eigen/SVD>

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

namespace nb = nanobind;

void cjik_load_model(pinocchio::Model& model, const std::string& text);  // model_text.cpp

namespace {

constexpr int NMAX = 16;
using Mat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, 0, NMAX, NMAX>;
using Vec = Eigen::Matrix<double, Eigen::Dynamic, 1, 0, NMAX, 1>;
using Mat6x = Eigen::Matrix<double, 6, Eigen::Dynamic, 0, 6, NMAX>;
using Mat3 = Eigen::Matrix3d;
using Vec3 = Eigen::Vector3d;
using Vec6 = Eigen::Matrix<double, 6, 1>;
constexpr double NaN = std::numeric_limits<double>::quiet_NaN();
constexpr double INF = std::numeric_limits<double>::infinity();
constexpr double RANK_RTOL = 1e-9;  // cjik.linalg.constrained_singular_values' rtol

// outputs (cycle.py reads them by these offsets)
enum Lead : int { L_U = 0, L_DISTANCE = 6, L_DEPTH = 7, L_SIGMA = 8, L_COUNT = 9 };
enum Next : int { N_SIGMA, N_DEPTH, N_RANGE_SCALE, N_RANGE_JOINT, N_COUNT };

bool as_double(PyObject* o, double& x) {
  x = PyFloat_AsDouble(o);
  return !(x == -1.0 && PyErr_Occurred());
}

template <class M>
Mat3 mat3(const M& a) {
  Mat3 R;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) R(i, j) = a(i, j);
  return R;
}

class CycleKernel {
 public:
  CycleKernel(const std::string& model_text, int ee_frame, int frame,
              nb::ndarray<const double, nb::shape<4, 4>, nb::c_contig, nb::device::cpu> placement,
              nb::ndarray<const double, nb::shape<-1, 6>, nb::c_contig, nb::device::cpu> Lambda,
              nb::ndarray<const double, nb::shape<3, 3>, nb::c_contig, nb::device::cpu> Kp,
              nb::ndarray<const double, nb::shape<3, 3>, nb::c_contig, nb::device::cpu> Ko,
              double lead_p, double lead_o,
              nb::ndarray<const double, nb::shape<3>, nb::c_contig, nb::device::cpu> seg_start,
              nb::ndarray<const double, nb::shape<3>, nb::c_contig, nb::device::cpu> seg_end,
              bool has_segment,
              nb::ndarray<const double, nb::shape<-1>, nb::c_contig, nb::device::cpu> lower,
              nb::ndarray<const double, nb::shape<-1>, nb::c_contig, nb::device::cpu> upper,
              double range_slow, double range_halt)
      : ee_(ee_frame), fr_(frame), lead_p_(lead_p), lead_o_(lead_o),
        has_segment_(has_segment), range_slow_(range_slow), range_halt_(range_halt) {
    cjik_load_model(model_, model_text);
    data_ = pinocchio::Data(model_);
    next_ = pinocchio::Data(model_);
    n_ = model_.nv;
    if (model_.nq != n_ || n_ > NMAX || (int)lower.shape(0) != n_ || (int)upper.shape(0) != n_)
      throw std::invalid_argument("cycle kernel: unsupported model or limits of the wrong size");
    if (ee_ < 0 || ee_ >= (int)model_.nframes || fr_ < 0 || fr_ >= (int)model_.nframes)
      throw std::invalid_argument("cycle kernel: frame index out of range");
    Eigen::Matrix4d P;
    for (int i = 0; i < 4; ++i)
      for (int j = 0; j < 4; ++j) P(i, j) = placement(i, j);
    placement_ = pinocchio::SE3(P);
    r_ = (int)Lambda.shape(0);
    Lambda_.resize(r_, 6);
    for (int i = 0; i < r_; ++i)
      for (int j = 0; j < 6; ++j) Lambda_(i, j) = Lambda(i, j);
    Kp_ = mat3(Kp);
    Ko_ = mat3(Ko);
    for (int i = 0; i < 3; ++i) seg_a_[i] = seg_start(i), seg_b_[i] = seg_end(i);
    if (has_segment_) seg_dir_ = (seg_b_ - seg_a_).normalized();
    lower_.resize(n_);
    upper_.resize(n_);
    span_.resize(n_);
    for (int i = 0; i < n_; ++i) {
      lower_[i] = lower(i), upper_[i] = upper(i);
      const double s = upper_[i] - lower_[i];
      span_[i] = std::isfinite(s) ? s : INF;
    }
    ref_ = pinocchio::SE3::Identity();
    pose_ = pinocchio::SE3::Identity();
    opening_.setConstant(NaN);
  }

  int nv() const { return n_; }

  void set_opening(nb::ndarray<const double, nb::shape<3>, nb::c_contig, nb::device::cpu> o) {
    for (int i = 0; i < 3; ++i) opening_[i] = o(i);
  }

  void set_reference(nb::ndarray<const double, nb::shape<4, 4>, nb::c_contig, nb::device::cpu> T) {
    Eigen::Matrix4d M;
    for (int i = 0; i < 4; ++i)
      for (int j = 0; j < 4; ++j) M(i, j) = T(i, j);
    ref_ = pinocchio::SE3(M);
  }

  nb::ndarray<nb::numpy, double, nb::shape<4, 4>> reference() const {
    auto* out = new double[16];
    const Eigen::Matrix4d M = ref_.toHomogeneousMatrix();
    for (int i = 0; i < 4; ++i)
      for (int j = 0; j < 4; ++j) out[4 * i + j] = M(i, j);
    nb::capsule owner(out, [](void* p) noexcept { delete[] static_cast<double*>(p); });
    return nb::ndarray<nb::numpy, double, nb::shape<4, 4>>(out, {4, 4}, owner);
  }

  // lead(q, v_last, dt, twist, out): module comment
  void lead(const double* q, const double* v_last, double dt, const double* twist, double* out) {
    Vec x = Eigen::Map<const Vec>(q, n_);
    pinocchio::computeJointJacobians(model_, data_, x);  // (forward kinematics included)
    pose_ = pinocchio::updateFramePlacement(model_, data_, ee_);
    const pinocchio::SE3& oMa = pinocchio::updateFramePlacement(model_, data_, fr_);
    out[L_SIGMA] = sigma_min(data_);
    // the reference moved by the last cycle's twist, then capped
    Vec3 v(v_last[0], v_last[1], v_last[2]), w(v_last[3], v_last[4], v_last[5]);
    Vec3 t = ref_.translation() + v * dt;
    Mat3 R = pinocchio::exp3(Vec3(w * dt)) * ref_.rotation();
    const Vec3 dp = t - pose_.translation();
    const double nrm = dp.norm();
    if (nrm > lead_p_) t = pose_.translation() + dp * (lead_p_ / nrm);
    const Vec3 dr = pinocchio::log3(Mat3(R * pose_.rotation().transpose()));
    const double a = dr.norm();
    if (a > lead_o_) R = pinocchio::exp3(Vec3(dr * (lead_o_ / a))) * pose_.rotation();
    ref_ = pinocchio::SE3(R, t);
    law(twist, 1.0, out);
    // the opening at q: distance from the link axis, depth along the segment
    const pinocchio::SE3 oMr = oMa * placement_;
    const Vec3 d = oMr.rotation().transpose() * (oMr.translation() - opening_);
    out[L_DISTANCE] = std::hypot(d[0], d[1]);
    out[L_DEPTH] = has_segment_ ? seg_dir_.dot(oMa.actInv(opening_) - seg_a_) : NaN;
  }

  // rescale(s, twist, out): the reference s of the way from the pose, ū for s · twist
  void rescale(double s, const double* twist, double* out) {
    const Mat3& Ra = pose_.rotation();
    const Vec3 e = pinocchio::log3(Mat3(ref_.rotation() * Ra.transpose()));
    const Mat3 R = pinocchio::exp3(Vec3(s * e)) * Ra;
    const Vec3 t = pose_.translation() + s * (ref_.translation() - pose_.translation());
    ref_ = pinocchio::SE3(R, t);
    law(twist, s, out);
  }

  // next(q, qdot, T, out): module comment
  void next(const double* q, const double* qdot, double T, double* out) {
    Vec x(n_), xd = Eigen::Map<const Vec>(qdot, n_);
    for (int i = 0; i < n_; ++i) x[i] = q[i] + qdot[i] * T;
    pinocchio::computeJointJacobians(model_, next_, x);  // (forward kinematics included)
    pinocchio::updateFramePlacement(model_, next_, ee_);
    pinocchio::updateFramePlacement(model_, next_, fr_);
    out[N_SIGMA] = sigma_min(next_);
    out[N_DEPTH] = has_segment_ ? seg_dir_.dot(next_.oMf[fr_].actInv(opening_) - seg_a_) : NaN;
    // range ends: q⁺'s room to the end each joint moves towards, in fractions of its range
    double worst = 1.0;
    int joint = -1;
    const double width = range_slow_ - range_halt_;
    for (int i = 0; i < n_; ++i) {
      double room = INF;
      if (xd[i] > 0) room = upper_[i] - x[i];
      else if (xd[i] < 0) room = x[i] - lower_[i];
      const double f = std::isfinite(span_[i]) ? room / span_[i] : INF;
      double s = (f - range_halt_) / width;
      s = std::isnan(s) ? 1.0 : std::min(std::max(s, 0.0), 1.0);
      if (s < worst) worst = s, joint = i;
    }
    out[N_RANGE_SCALE] = worst;
    out[N_RANGE_JOINT] = joint;
  }

 private:
  // σ_min(J_r): the smallest singular value of J_e on null(A), A = Λ J_0a^B (joint Jacobians
  // and the two frames' placements of d computed); 0 when null(A) is empty
  double sigma_min(pinocchio::Data& d) const {
    Mat6x Je(6, n_), Jb(6, n_);
    Je.setZero();
    Jb.setZero();
    pinocchio::getFrameJacobian(model_, d, ee_, pinocchio::LOCAL_WORLD_ALIGNED, Je);
    pinocchio::getFrameJacobian(model_, d, fr_, pinocchio::LOCAL, Jb);
    const Mat A = Lambda_ * Jb;  // r × n
    Eigen::JacobiSVD<Mat> svd_a(A, Eigen::ComputeFullV);
    const auto& sa = svd_a.singularValues();
    int rank = 0;
    const double tol = RANK_RTOL * std::max(1.0, sa.size() ? sa[0] : 0.0);
    for (int i = 0; i < sa.size(); ++i) rank += sa[i] > tol ? 1 : 0;
    const int k = n_ - rank;
    if (k <= 0) return 0.0;
    const Mat B = Je * svd_a.matrixV().rightCols(k);
    // σ_min² as the smallest eigenvalue of the smaller Gram matrix (B Bᵀ, 6×6, or BᵀB):
    // an error of ε σ_max² in σ_min², far inside what the slow-down's thresholds resolve
    const Mat G = k >= 6 ? Mat(B * B.transpose()) : Mat(B.transpose() * B);
    Eigen::SelfAdjointEigenSolver<Mat> eig(G, Eigen::EigenvaluesOnly);
    return std::sqrt(std::max(0.0, eig.eigenvalues()[0]));
  }

  // ū = s·[v; ω] + [K_p (p_ref − p); R K_o e_qv] (eq. 21-22), e_q = quat(Rᵀ R_ref), e_qs ≥ 0
  void law(const double* twist, double s, double* out) const {
    const Mat3& R = pose_.rotation();
    const Vec3 ep = ref_.translation() - pose_.translation();
    Eigen::Quaterniond e(Mat3(R.transpose() * ref_.rotation()));
    e.normalize();
    Vec3 ev = e.vec();
    if (e.w() < 0) ev = -ev;
    const Vec3 up = Kp_ * ep, uo = R * (Ko_ * ev);
    for (int i = 0; i < 3; ++i) {
      out[L_U + i] = s * twist[i] + up[i];
      out[L_U + 3 + i] = s * twist[3 + i] + uo[i];
    }
  }

  pinocchio::Model model_;
  pinocchio::Data data_, next_;
  int n_ = 0, r_ = 0, ee_, fr_;
  pinocchio::SE3 placement_, ref_, pose_;
  Eigen::Matrix<double, Eigen::Dynamic, 6, 0, 6, 6> Lambda_;
  Mat3 Kp_, Ko_;
  double lead_p_, lead_o_;
  Vec3 seg_a_, seg_b_, seg_dir_ = Vec3::Zero(), opening_;
  bool has_segment_;
  Vec lower_, upper_, span_;
  double range_slow_, range_halt_;
};

template <int N>
bool take_args(const char* name, PyObject* const* args, Py_ssize_t nargs) {
  if (nargs != N) {
    PyErr_Format(PyExc_TypeError, "%s() takes %d arguments", name, N);
    return false;
  }
  return true;
}

PyObject* bad(const char* what) {
  PyErr_SetString(PyExc_ValueError, what);
  return nullptr;
}

PyObject* cycle_lead(PyObject* self, PyObject* const* args, Py_ssize_t nargs) {
  if (!take_args<5>("lead", args, nargs)) return nullptr;
  auto* k = nb::inst_ptr<CycleKernel>(self);
  const int n = k->nv();
  const double* q = vector_data(args[0], n);
  const double* v = vector_data(args[1], 6);
  const double* tw = vector_data(args[3], 6);
  double* out = writable_vector_data(args[4], L_COUNT);
  double dt;
  if (!as_double(args[2], dt)) return nullptr;
  if (!q || !v || !tw || !out) return bad("lead(q, v_last, dt, twist, out): float64 vectors");
  k->lead(q, v, dt, tw, out);
  Py_RETURN_NONE;
}

PyObject* cycle_rescale(PyObject* self, PyObject* const* args, Py_ssize_t nargs) {
  if (!take_args<3>("rescale", args, nargs)) return nullptr;
  auto* k = nb::inst_ptr<CycleKernel>(self);
  double s;
  if (!as_double(args[0], s)) return nullptr;
  const double* tw = vector_data(args[1], 6);
  double* out = writable_vector_data(args[2], L_COUNT);
  if (!tw || !out) return bad("rescale(s, twist, out): float64 vectors");
  k->rescale(s, tw, out);
  Py_RETURN_NONE;
}

PyObject* cycle_next(PyObject* self, PyObject* const* args, Py_ssize_t nargs) {
  if (!take_args<4>("next", args, nargs)) return nullptr;
  auto* k = nb::inst_ptr<CycleKernel>(self);
  const int n = k->nv();
  const double* q = vector_data(args[0], n);
  const double* qd = vector_data(args[1], n);
  double* out = writable_vector_data(args[3], N_COUNT);
  double T;
  if (!as_double(args[2], T)) return nullptr;
  if (!q || !qd || !out) return bad("next(q, qdot, T, out): float64 vectors");
  k->next(q, qd, T, out);
  Py_RETURN_NONE;
}

// ramp(target, smooth, a_linear, a_angular, dt) -> the time still needed [s]; smooth in place
PyObject* cycle_ramp(PyObject*, PyObject* const* args, Py_ssize_t nargs) {
  if (!take_args<5>("ramp", args, nargs)) return nullptr;
  const double* c = vector_data(args[0], 6);
  double* s = writable_vector_data(args[1], 6);
  double al, aa, dt;
  if (!as_double(args[2], al) || !as_double(args[3], aa) || !as_double(args[4], dt))
    return nullptr;
  if (!c || !s) return bad("ramp(target, smooth, a_linear, a_angular, dt): float64 6-vectors");
  const double cap[2] = {al * dt, aa * dt}, rate[2] = {al, aa};
  double need = 0.0;
  for (int part = 0; part < 2; ++part) {
    const int o = 3 * part;
    double d[3], n2 = 0.0;
    for (int i = 0; i < 3; ++i) d[i] = c[o + i] - s[o + i], n2 += d[i] * d[i];
    const double norm = std::sqrt(n2);
    const double f = norm > cap[part] ? cap[part] / norm : 1.0;
    double lag2 = 0.0;
    for (int i = 0; i < 3; ++i) {
      s[o + i] += d[i] * f;
      const double l = c[o + i] - s[o + i];
      lag2 += l * l;
    }
    need = std::max(need, std::sqrt(lag2) / rate[part]);
  }
  return PyFloat_FromDouble(need);
}

PyMethodDef ramp_def = {"ramp", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)(void)>(cycle_ramp)),
                        METH_FASTCALL, "ramp(target, smooth, a_linear, a_angular, dt): smooth in place; the time still needed"};

PyMethodDef lead_def = {"lead", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)(void)>(cycle_lead)),
                        METH_FASTCALL, "lead(q, v_last, dt, twist, out)"};
PyMethodDef rescale_def = {"rescale", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)(void)>(cycle_rescale)),
                           METH_FASTCALL, "rescale(s, twist, out)"};
PyMethodDef next_def = {"next", reinterpret_cast<PyCFunction>(reinterpret_cast<void (*)(void)>(cycle_next)),
                        METH_FASTCALL, "next(q, qdot, T, out)"};

nb::object bound(nb::handle self, PyMethodDef* def) {
  if (!nb::inst_ready(self)) throw std::logic_error("cycle kernel not ready");
  return nb::steal(PyCFunction_New(def, self.ptr()));
}

}  // namespace

NB_MODULE(_cycle, m) {
  if (_import_array() < 0) throw nb::python_error();
  m.doc() = "the compiled part of cjik's teleoperation cycle (see cjik.teleop.cycle)";
  m.attr("PINOCCHIO_VERSION") = CJIK_PINOCCHIO_BUILT;
  m.attr("LEAD_SIZE") = (int)L_COUNT;
  m.attr("NEXT_SIZE") = (int)N_COUNT;
  m.attr("ramp") = nb::steal(PyCFunction_New(&ramp_def, nullptr));
  nb::class_<CycleKernel>(m, "CycleKernel")
      .def(nb::init<const std::string&, int, int,
                    nb::ndarray<const double, nb::shape<4, 4>, nb::c_contig, nb::device::cpu>,
                    nb::ndarray<const double, nb::shape<-1, 6>, nb::c_contig, nb::device::cpu>,
                    nb::ndarray<const double, nb::shape<3, 3>, nb::c_contig, nb::device::cpu>,
                    nb::ndarray<const double, nb::shape<3, 3>, nb::c_contig, nb::device::cpu>,
                    double, double,
                    nb::ndarray<const double, nb::shape<3>, nb::c_contig, nb::device::cpu>,
                    nb::ndarray<const double, nb::shape<3>, nb::c_contig, nb::device::cpu>, bool,
                    nb::ndarray<const double, nb::shape<-1>, nb::c_contig, nb::device::cpu>,
                    nb::ndarray<const double, nb::shape<-1>, nb::c_contig, nb::device::cpu>,
                    double, double>())
      .def("set_opening", &CycleKernel::set_opening)
      .def("set_reference", &CycleKernel::set_reference)
      .def("reference", &CycleKernel::reference)
      .def("lead_function", [](nb::handle self) { return bound(self, &lead_def); })
      .def("rescale_function", [](nb::handle self) { return bound(self, &rescale_def); })
      .def("next_function", [](nb::handle self) { return bound(self, &next_def); });
}
