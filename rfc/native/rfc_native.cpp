// rfc_native: a small C ABI over Pinocchio's C++ algorithms, built against the `pin`
// wheel's own headers and libpinocchio_default (rfc/native/build.py compiles it).
//
// Every function is `extern "C"`, takes a model handle as an intptr_t (so numba can pass
// it as a plain integer) and double* buffers, writes its results row-major (numpy's C
// order) and returns 0, or a negative code: no C++ exception crosses the boundary
// (rfc_last_error gives the message of the last one). The caller (rfc/native/__init__.py)
// checks the buffers' sizes; the C side trusts them.
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <exception>
#include <string>

#include <pinocchio/multibody.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/regressor.hpp>
#include <pinocchio/serialization.hpp>

namespace {

using pinocchio::Data;
using pinocchio::Model;
using Vec = Eigen::VectorXd;
using CVecMap = Eigen::Map<const Vec>;
using RowMat = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;
using RowMatMap = Eigen::Map<RowMat>;
constexpr auto LWA = pinocchio::LOCAL_WORLD_ALIGNED;

// The argument types matter: libpinocchio_default instantiates each algorithm for one set of
// argument types only (the `extern template` declarations of src/algorithm/*.hxx under
// PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION): aba for Eigen::Ref<const VectorXd>, computeFrameJacobian
// for (VectorXd, Matrix6x), computeJointTorqueRegressor for VectorXd. Called with an Eigen::Map,
// the header instantiates a private copy of the whole algorithm in this library instead (slower
// to compile, and not the wheel's code): hence the owning VectorXd buffers below, into which the
// inputs are copied (a few doubles), and Ref views for aba (docs/quirks.md).
using CRef = Eigen::Ref<const Vec>;
using Matrix6x = pinocchio::Data::Matrix6x;

struct Handle {
  Model model;
  Data data;
  Data data2;          // rfc_regressors' second regressor (so both stay readable in place, column-major)
  Matrix6x J;          // computeFrameJacobian's output (column-major)
  Vec q, v, a;         // the inputs, copied (the argument type of the wheel's instantiations)
  explicit Handle(const Model &m) : model(m), data(m), data2(m), J(6, m.nv), q(m.nq), v(m.nv), a(m.nv) {
    J.setZero();
  }
};

thread_local std::string last_error;

inline Handle *H(intptr_t h) { return reinterpret_cast<Handle *>(h); }

inline bool frame_ok(const Handle *p, int64_t fid) {
  return fid >= 0 && fid < static_cast<int64_t>(p->model.nframes);
}

#define RFC_TRY try {
#define RFC_CATCH                                   \
  }                                                 \
  catch (const std::exception &e) {                 \
    last_error = e.what();                          \
    return -1;                                      \
  }                                                 \
  catch (...) {                                     \
    last_error = "unknown C++ exception";           \
    return -1;                                      \
  }

// The plant's tip state: forwardKinematics(q, v), updateFramePlacement(fid),
// getFrameVelocity(fid, LOCAL_WORLD_ALIGNED).linear (what PinocchioPlant.tip_state does).
inline void tip_state_impl(Handle *p, const double *q, const double *v, int64_t fid, double *pos,
                           double *vel) {
  pinocchio::forwardKinematics(p->model, p->data, CRef(CVecMap(q, p->model.nq)), CRef(CVecMap(v, p->model.nv)));
  const auto &oMf = pinocchio::updateFramePlacement(p->model, p->data, fid);
  const pinocchio::Motion mv = pinocchio::getFrameVelocity(p->model, p->data, fid, LWA);
  Eigen::Map<Eigen::Vector3d> pos_out(pos), vel_out(vel);
  pos_out = oMf.translation();
  vel_out = mv.linear();
}

}  // namespace

extern "C" {

// The version of this ABI (rfc/native/__init__.py refuses a library of another one).
int rfc_abi_version() { return 1; }

const char *rfc_last_error() { return last_error.c_str(); }

// A model handle from Pinocchio's text serialization (pinocchio.Model.saveToString()); 0 on
// failure (see rfc_last_error).
intptr_t rfc_model_from_string(const char *text, int64_t len) {
  try {
    Model m;
    m.loadFromString(std::string(text, static_cast<size_t>(len)));
    return reinterpret_cast<intptr_t>(new Handle(m));
  } catch (const std::exception &e) {
    last_error = e.what();
  } catch (...) {
    last_error = "unknown C++ exception";
  }
  return 0;
}

void rfc_model_free(intptr_t h) { delete H(h); }

// nq, nv, njoints, nframes into out[0..3].
int rfc_model_sizes(intptr_t h, int64_t *out) {
  const Model &m = H(h)->model;
  out[0] = m.nq;
  out[1] = m.nv;
  out[2] = m.njoints;
  out[3] = m.nframes;
  return 0;
}

// The handle's model serialized again (the check that both sides hold the same model):
// writes at most cap bytes into buf, returns the full length (call again with a larger buf
// when it is > cap), or -1.
int64_t rfc_model_to_string(intptr_t h, char *buf, int64_t cap) {
  RFC_TRY
  const std::string s = H(h)->model.saveToString();
  const int64_t n = static_cast<int64_t>(s.size());
  std::memcpy(buf, s.data(), static_cast<size_t>(n < cap ? n : cap));
  return n;
  RFC_CATCH
}

// Frame fid's name into buf (at most cap bytes, NUL-terminated); its parent joint, or -2 for
// a bad fid.
int rfc_frame_name(intptr_t h, int64_t fid, char *buf, int64_t cap) {
  const Handle *p = H(h);
  if (!frame_ok(p, fid) || cap < 1) return -2;
  const std::string &s = p->model.frames[static_cast<size_t>(fid)].name;
  const size_t n = s.size() < static_cast<size_t>(cap - 1) ? s.size() : static_cast<size_t>(cap - 1);
  std::memcpy(buf, s.data(), n);
  buf[n] = '\0';
  return static_cast<int>(p->model.frames[static_cast<size_t>(fid)].parentJoint);
}

// Tip position pos[3] (m) and linear velocity vel[3] (m/s), world frame, of frame fid at (q, v).
int rfc_tip_state(intptr_t h, const double *q, const double *v, int64_t fid, double *pos, double *vel) {
  Handle *p = H(h);
  if (!frame_ok(p, fid)) return -2;
  RFC_TRY
  tip_state_impl(p, q, v, fid, pos, vel);
  return 0;
  RFC_CATCH
}

// ddq[nv] = aba(q, v, tau).
int rfc_aba(intptr_t h, const double *q, const double *v, const double *tau, double *ddq) {
  Handle *p = H(h);
  RFC_TRY
  const int nq = p->model.nq, nv = p->model.nv;
  Eigen::Map<Vec> out(ddq, nv);
  const CRef rq(CVecMap(q, nq)), rv(CVecMap(v, nv)), rt(CVecMap(tau, nv));
  out = pinocchio::aba(p->model, p->data, rq, rv, rt, pinocchio::Convention::LOCAL);
  return 0;
  RFC_CATCH
}

// J[6 x nv] (row-major) = computeFrameJacobian(q, fid, LOCAL_WORLD_ALIGNED); and, when oMf is not
// NULL, the frame's pose as a 4x4 homogeneous matrix (row-major) that the same call updated.
// computeFrameJacobian(q, fid, LWA) into J (6 x nv, row-major) and, unless oMf is NULL, the frame's
// placement (4 x 4, row-major); shared by rfc_frame_jacobian and rfc_sense (frame id checked by the caller).
static void frame_jacobian_impl(Handle *p, const double *q, int64_t fid, double *J, double *oMf) {
  p->q = CVecMap(q, p->model.nq);
  pinocchio::computeFrameJacobian(p->model, p->data, p->q, fid, LWA, p->J);
  RowMatMap J_out(J, 6, p->model.nv);
  J_out = p->J;
  if (oMf) {
    Eigen::Map<Eigen::Matrix<double, 4, 4, Eigen::RowMajor>> H_out(oMf);
    H_out = p->data.oMf[static_cast<size_t>(fid)].toHomogeneousMatrix();
  }
}

int rfc_frame_jacobian(intptr_t h, const double *q, int64_t fid, double *J, double *oMf) {
  Handle *p = H(h);
  if (!frame_ok(p, fid)) return -2;
  RFC_TRY
  frame_jacobian_impl(p, q, fid, J, oMf);
  return 0;
  RFC_CATCH
}

// Y[nv x 10 (njoints - 1)] (row-major) = computeJointTorqueRegressor(q, v, a).
int rfc_regressor(intptr_t h, const double *q, const double *v, const double *a, double *Y) {
  Handle *p = H(h);
  RFC_TRY
  const int nq = p->model.nq, nv = p->model.nv;
  p->q = CVecMap(q, nq);
  p->v = CVecMap(v, nv);
  p->a = CVecMap(a, nv);
  const auto &R = pinocchio::computeJointTorqueRegressor(p->model, p->data, p->q, p->v, p->a);
  RowMatMap Y_out(Y, R.rows(), R.cols());
  Y_out = R;
  return 0;
  RFC_CATCH
}

// ---- the compiled loop's fused calls (rfc/compiled.py's loop_kernel): fewer crossings a step ----

// The Pinocchio calls of a step before the law, in one crossing: rfc_tip_state on the plant (hp) and
// rfc_frame_jacobian on the known model (hk), with the same calls in the same order.
int rfc_sense(intptr_t hp, intptr_t hk, const double *q, const double *v, int64_t tip, int64_t fid, double *pos,
              double *vel, double *J, double *oMf) {
  Handle *P = H(hp), *K = H(hk);
  if (!frame_ok(P, tip) || !frame_ok(K, fid)) return -2;
  RFC_TRY
  tip_state_impl(P, q, v, tip, pos, vel);
  frame_jacobian_impl(K, q, fid, J, oMf);
  return 0;
  RFC_CATCH
}

// The law's two regressors in one crossing: computeJointTorqueRegressor(q, va, a) on the handle's Data and
// computeJointTorqueRegressor(q, vb, a) on its second Data (each algorithm rewrites its Data's regressor in
// place: the results do not depend on which Data). With Y1 and Y2 not NULL both are copied out, row-major
// nv x 10 (njoints - 1) as rfc_regressor; with NULL they stay in the handle, column-major, at the addresses
// rfc_regressor_buffers gives (the compiled loop reads them there: no copy).
int rfc_regressors(intptr_t hk, const double *q, const double *va, const double *vb, const double *a, double *Y1,
                   double *Y2) {
  Handle *p = H(hk);
  RFC_TRY
  const int nq = p->model.nq, nv = p->model.nv;
  p->q = CVecMap(q, nq);
  p->a = CVecMap(a, nv);
  p->v = CVecMap(va, nv);
  const auto &R1 = pinocchio::computeJointTorqueRegressor(p->model, p->data, p->q, p->v, p->a);
  p->v = CVecMap(vb, nv);
  const auto &R2 = pinocchio::computeJointTorqueRegressor(p->model, p->data2, p->q, p->v, p->a);
  if (Y1) RowMatMap(Y1, R1.rows(), R1.cols()) = R1;
  if (Y2) RowMatMap(Y2, R2.rows(), R2.cols()) = R2;
  return 0;
  RFC_CATCH
}

// The addresses of rfc_regressors' two regressors in the handle (column-major, nv x 10 (njoints - 1),
// valid as long as the handle); their size into size[0..1] (rows, cols).
int rfc_regressor_buffers(intptr_t hk, double **Y1, double **Y2, int64_t *size) {
  Handle *p = H(hk);
  *Y1 = p->data.jointTorqueRegressor.data();
  *Y2 = p->data2.jointTorqueRegressor.data();
  size[0] = p->data.jointTorqueRegressor.rows();
  size[1] = p->data.jointTorqueRegressor.cols();
  return 0;
}

// The plant's step and the next step's sense in one crossing: ddq = aba(q, v, tau) (rfc_aba), then
// rfc/plants.py's _euler in place (v <- v + dt ddq, q <- q + dt v, the same operations in the same order:
// no FMA contraction in ISO C++ without -march), and, when the state is finite and every |v| <= vmax,
// rfc_sense at the new (q, v). Returns 0, 1 when the step diverged (q, v hold the bad state; no sense),
// or a negative code.
int rfc_advance_sense(intptr_t hp, intptr_t hk, double *q, double *v, const double *tau, double dt, double vmax,
                      double *ddq, int64_t tip, int64_t fid, double *pos, double *vel, double *J, double *oMf) {
  Handle *P = H(hp);
  {
    RFC_TRY
    const int nq = P->model.nq, nv = P->model.nv;
    Eigen::Map<Vec> out(ddq, nv);
    const CRef rq(CVecMap(q, nq)), rv(CVecMap(v, nv)), rt(CVecMap(tau, nv));
    out = pinocchio::aba(P->model, P->data, rq, rv, rt, pinocchio::Convention::LOCAL);
    RFC_CATCH
  }
  const int nq = P->model.nq, nv = P->model.nv;
  bool ok = true;
  for (int i = 0; i < nv; ++i) {
    v[i] = v[i] + dt * ddq[i];
    if (!(std::abs(v[i]) <= vmax)) ok = false;
  }
  for (int i = 0; i < nq; ++i) {
    q[i] = q[i] + dt * v[i];
    if (!std::isfinite(q[i])) ok = false;
  }
  if (!ok) return 1;
  return rfc_sense(hp, hk, q, v, tip, fid, pos, vel, J, oMf);
}

// The floor of one step timed inside C++ (scripts/bench.py's time_floor_block): reps timed
// repetitions (steady_clock, ns into out_ns[reps]) of the seven Pinocchio calls of one step,
// on the handles' own Data: on the plant forwardKinematics(q, v), updateFramePlacement(tip),
// getFrameVelocity(tip, LWA), aba(q, v, tau); on the known model computeFrameJacobian(q,
// flange, LWA) and computeJointTorqueRegressor(q, v, a) twice. Results are not copied out
// (only the calls are timed), but a checksum of them goes to *sink so none is optimised away.
int rfc_floor_block(intptr_t hp, intptr_t hk, int64_t tip, int64_t flange, const double *q, const double *v,
                    const double *tau, const double *a, int64_t reps, double *out_ns, double *sink) {
  Handle *P = H(hp), *K = H(hk);
  if (!frame_ok(P, tip) || !frame_ok(K, flange)) return -2;
  if (P->model.nv != K->model.nv || P->model.nq != K->model.nq) return -3;
  RFC_TRY
  const int nq = P->model.nq, nv = P->model.nv;
  const CRef qm(CVecMap(q, nq)), vm(CVecMap(v, nv)), taum(CVecMap(tau, nv)), am(CVecMap(a, nv));
  double acc = 0.0;
  using clock = std::chrono::steady_clock;
  for (int64_t k = 0; k < reps; ++k) {
    const auto t0 = clock::now();  // the calls as rfc_tip_state, rfc_aba, rfc_frame_jacobian, rfc_regressor make them
    pinocchio::forwardKinematics(P->model, P->data, qm, vm);
    pinocchio::updateFramePlacement(P->model, P->data, tip);
    const pinocchio::Motion mv = pinocchio::getFrameVelocity(P->model, P->data, tip, LWA);
    pinocchio::aba(P->model, P->data, qm, vm, taum, pinocchio::Convention::LOCAL);
    K->q = qm;
    pinocchio::computeFrameJacobian(K->model, K->data, K->q, flange, LWA, K->J);
    K->v = vm;
    K->a = am;
    pinocchio::computeJointTorqueRegressor(K->model, K->data, K->q, K->v, K->a);
    pinocchio::computeJointTorqueRegressor(K->model, K->data, K->q, K->v, K->a);
    const auto t1 = clock::now();
    out_ns[k] = static_cast<double>(std::chrono::duration_cast<std::chrono::nanoseconds>(t1 - t0).count());
    acc += mv.linear()[0] + P->data.ddq[0] + K->J(0, 0) + K->data.jointTorqueRegressor(0, 0);
  }
  *sink = acc;
  return 0;
  RFC_CATCH
}

}  // extern "C"

// ---------------------------------------------------------------------------------------------
// The monitor's mass matrices in one call (issue #19, the summary's cost; added by overhead19).
#include <pinocchio/algorithm/crba.hpp>

extern "C" {

// M[n x nv x nv] (row-major, one matrix after the other) = crba(q_i) for each of the n rows of
// q[n x nq] (row-major), on the handle's own Data, LOCAL convention (the Python binding's
// default). Only the upper triangle is meaningful, as from pinocchio.crba: the C++ CRBA fills
// that alone (rfc.monitor.kinetic_energies reads only it).
int rfc_crba_batch(intptr_t h, const double *q, int64_t n, double *M) {
  Handle *p = H(h);
  RFC_TRY
  const int nq = p->model.nq, nv = p->model.nv;
  for (int64_t i = 0; i < n; ++i) {
    const CRef rq(CVecMap(q + i * nq, nq));
    const auto &Mi = pinocchio::crba(p->model, p->data, rq, pinocchio::Convention::LOCAL);
    RowMatMap out(M + i * nv * nv, nv, nv);
    out = Mi;
  }
  return 0;
  RFC_CATCH
}

}  // extern "C"
