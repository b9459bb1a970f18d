#include "core/levenberg_marquardt.h"

#include <chrono>
#include <cmath>
#include <cstdio>
#include <limits>

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <opencv2/calib3d.hpp>

#include "core/internal/projection_jacobian.h"

namespace calibd {
namespace {

using Mat6 = Eigen::Matrix<double, 6, 6>;
using Vec6 = Eigen::Matrix<double, 6, 1>;
using Clock = std::chrono::steady_clock;

// Normal equations J^T J and J^T r, blocked into intrinsics (theta) and one pose per view.
struct NormalEquations {
  Eigen::MatrixXd u;                                        // nf x nf
  Eigen::VectorXd g_theta;                                  // nf
  std::vector<Mat6> v;                                      // per view
  std::vector<Vec6> g_pose;                                 // per view
  std::vector<Eigen::Matrix<double, Eigen::Dynamic, 6>> w;  // per view, nf x 6
  double sse = 0.0;                                         // of the corners' residuals
  double cost = 0.0;  // sse plus the regularization's squared residuals: what LM minimises
};

// The packed indices of the rational family's radial coefficients k1..k6.
bool IsRationalRadial(int param) {
  using I = CameraIntrinsics;
  return param == I::kK1 || param == I::kK2 || (param >= I::kK3 && param <= I::kK6);
}

bool BuildNormalEquations(const CalibrationData& data, const std::vector<int>& free,
                          const CameraIntrinsics& intrinsics, const std::vector<Pose>& poses,
                          double rational_regularization_px, NormalEquations* ne) {
  const int nf = static_cast<int>(free.size());
  const auto params = intrinsics.ToArray();
  const size_t num_views = data.views.size();
  ne->u.setZero(nf, nf);
  ne->g_theta.setZero(nf);
  ne->v.assign(num_views, Mat6::Zero());
  ne->g_pose.assign(num_views, Vec6::Zero());
  ne->w.assign(num_views, Eigen::Matrix<double, Eigen::Dynamic, 6>::Zero(nf, 6));
  ne->sse = 0.0;
  Eigen::Matrix<double, 2, internal::kNumJacobianCols> jac;
  Eigen::Matrix<double, 2, Eigen::Dynamic> j_theta(2, nf);
  for (size_t vi = 0; vi < num_views; ++vi) {
    const auto& view = data.views[vi];
    const Pose& pose = poses[vi];
    for (int k = 0; k < view.NumPoints(); ++k) {
      double uv[2];
      internal::ProjectWithJacobian(intrinsics.model, params.data(), pose.rvec.data(),
                                    pose.tvec_mm.data(), view.p_in_board[k], uv, &jac);
      const Eigen::Vector2d r(uv[0] - view.corners_px[k].x(), uv[1] - view.corners_px[k].y());
      if (!r.allFinite()) return false;
      ne->sse += r.squaredNorm();
      for (int f = 0; f < nf; ++f) j_theta.col(f) = jac.col(free[f]);
      const Eigen::Matrix<double, 2, 6> j_pose = jac.rightCols<6>();
      ne->u.noalias() += j_theta.transpose() * j_theta;
      ne->g_theta.noalias() += j_theta.transpose() * r;
      ne->v[vi].noalias() += j_pose.transpose() * j_pose;
      ne->g_pose[vi].noalias() += j_pose.transpose() * r;
      ne->w[vi].noalias() += j_theta.transpose() * j_pose;
    }
  }
  ne->cost = ne->sse;
  if (rational_regularization_px > 0.0 &&
      (intrinsics.model == LensModel::kRational || intrinsics.model == LensModel::kThinPrism)) {
    // Residual w * c for each free coefficient c: J = w, so J^T J = w^2 and J^T r = w^2 c.
    const double w2 = rational_regularization_px * rational_regularization_px;
    for (int f = 0; f < nf; ++f) {
      if (!IsRationalRadial(free[f])) continue;
      const double c = params[free[f]];
      ne->u(f, f) += w2;
      ne->g_theta(f) += w2 * c;
      ne->cost += w2 * c * c;
    }
  }
  return std::isfinite(ne->cost);
}

// Marquardt damping: scale the diagonal, with a floor so that a parameter with no gradient
// still gets a well-posed step.
template <typename M>
M Damped(const M& a, double lambda) {
  M d = a;
  for (int i = 0; i < a.rows(); ++i) d(i, i) += lambda * std::max(a(i, i), 1e-9);
  return d;
}

bool PointsInFront(const CalibrationData& data, const std::vector<Pose>& poses) {
  for (size_t vi = 0; vi < data.views.size(); ++vi) {
    const Eigen::Matrix3d r = RotationFromAngleAxis(poses[vi].rvec);
    for (const auto& p : data.views[vi].p_in_board) {
      if ((r * p + poses[vi].tvec_mm).z() <= 0.0) return false;
    }
  }
  return true;
}

}  // namespace

IntrinsicsMask IntrinsicsMask::Standard8() {
  IntrinsicsMask m;
  for (int i : {CameraIntrinsics::kFx, CameraIntrinsics::kFy, CameraIntrinsics::kCx,
                CameraIntrinsics::kCy, CameraIntrinsics::kK1, CameraIntrinsics::kK2,
                CameraIntrinsics::kP1, CameraIntrinsics::kP2}) {
    m.free[i] = true;
  }
  return m;
}

IntrinsicsMask IntrinsicsMask::Paper9() {
  IntrinsicsMask m = Standard8();
  m.free[CameraIntrinsics::kSkew] = true;
  return m;
}

IntrinsicsMask IntrinsicsMask::Pinhole(bool with_skew) {
  IntrinsicsMask m;
  for (int i : {CameraIntrinsics::kFx, CameraIntrinsics::kFy, CameraIntrinsics::kCx,
                CameraIntrinsics::kCy}) {
    m.free[i] = true;
  }
  m.free[CameraIntrinsics::kSkew] = with_skew;
  return m;
}

IntrinsicsMask IntrinsicsMask::None() { return IntrinsicsMask{}; }

IntrinsicsMask IntrinsicsMask::ForModel(LensModel model, bool with_skew, bool with_k3) {
  IntrinsicsMask m = Pinhole(with_skew);
  if (model == LensModel::kOpenCv5) {
    m = Standard8();
    m.free[CameraIntrinsics::kSkew] = with_skew;
    m.free[CameraIntrinsics::kK3] = with_k3;
    return m;
  }
  for (int i = CameraIntrinsics::kK1; i < CameraIntrinsics::kNumParams; ++i) {
    m.free[i] = ModelHasParam(model, i);
  }
  return m;
}

int IntrinsicsMask::NumFree() const {
  int n = 0;
  for (bool f : free) n += f ? 1 : 0;
  return n;
}

std::vector<int> IntrinsicsMask::FreeIndices() const {
  std::vector<int> idx;
  for (int i = 0; i < CameraIntrinsics::kNumParams; ++i) {
    if (free[i]) idx.push_back(i);
  }
  return idx;
}

std::vector<std::string> IntrinsicsMask::FreeNames() const {
  std::vector<std::string> names;
  for (int i : FreeIndices()) names.emplace_back(CameraIntrinsics::kParamNames[i]);
  return names;
}

std::vector<std::string> LmOptions::Validate() const {
  std::vector<std::string> e;
  if (max_iterations <= 0) {
    e.push_back("lm.max_iterations = " + std::to_string(max_iterations) + ": must be > 0");
  }
  if (!(function_tolerance > 0.0 && function_tolerance < 1.0)) {
    e.push_back("lm.function_tolerance = " + std::to_string(function_tolerance) +
                ": must be in (0, 1)");
  }
  if (!(parameter_tolerance >= 0.0)) {
    e.push_back("lm.parameter_tolerance = " + std::to_string(parameter_tolerance) +
                ": must be >= 0");
  }
  if (!(initial_lambda > 0.0)) {
    e.push_back("lm.initial_lambda = " + std::to_string(initial_lambda) + ": must be > 0");
  }
  if (!(rational_regularization_px >= 0.0 && std::isfinite(rational_regularization_px))) {
    e.push_back("lm.rational_regularization_px = " + std::to_string(rational_regularization_px) +
                ": must be finite and >= 0");
  }
  return e;
}

double LmSummary::FinalRmsPx() const {
  return num_points > 0 ? std::sqrt(final_sse_px2 / num_points) : 0.0;
}

std::string LmSummary::BriefReport() const {
  char buf[256];
  std::snprintf(buf, sizeof(buf),
                "LM: %s after %d iterations, SSE %.6g -> %.6g px^2 (%d corners, RMS %.4f px)",
                internal::NameOf(kLmTerminationNames, termination), iterations, initial_sse_px2,
                final_sse_px2, num_points, FinalRmsPx());
  return buf;
}

double ViewSse(const CalibrationView& view, const CameraIntrinsics& intrinsics, const Pose& pose) {
  const auto params = intrinsics.ToArray();
  double sse = 0.0;
  for (int k = 0; k < view.NumPoints(); ++k) {
    double uv[2];
    ProjectBoardPoint(intrinsics.model, params.data(), pose.rvec.data(), pose.tvec_mm.data(),
                      view.p_in_board[k].data(), uv);
    const double du = uv[0] - view.corners_px[k].x(), dv = uv[1] - view.corners_px[k].y();
    sse += du * du + dv * dv;
  }
  return sse;
}

double TotalSse(const CalibrationData& data, const CameraIntrinsics& intrinsics,
                const std::vector<Pose>& poses) {
  double sse = 0.0;
  for (size_t i = 0; i < data.views.size(); ++i)
    sse += ViewSse(data.views[i], intrinsics, poses[i]);
  return sse;
}

LmSummary RefineLm(const CalibrationData& data, const IntrinsicsMask& mask,
                   const LmOptions& options, CameraIntrinsics* intrinsics, std::vector<Pose>* poses,
                   std::stop_token stop, const LmCallback& callback) {
  const auto start_time = Clock::now();
  LmSummary summary;
  summary.num_points = data.NumPoints();
  auto fail = [&](LmTermination t, std::string error) {
    summary.termination = t;
    summary.error = std::move(error);
    summary.wall_s = std::chrono::duration<double>(Clock::now() - start_time).count();
    return summary;
  };
  std::vector<std::string> errors = options.Validate();
  for (auto& e : data.Validate()) errors.push_back(std::move(e));
  for (int i : mask.FreeIndices()) {
    if (!ModelHasParam(intrinsics->model, i)) {
      errors.push_back(std::string("mask: ") + CameraIntrinsics::kParamNames[i] +
                       " is not a parameter of the " + LensModelName(intrinsics->model) + " model");
    }
  }
  if (poses->size() != data.views.size()) {
    errors.push_back("poses: " + std::to_string(poses->size()) + " given for " +
                     std::to_string(data.views.size()) + " views");
  }
  if (!errors.empty()) {
    std::string text;
    for (const auto& e : errors) text += (text.empty() ? "" : "; ") + e;
    return fail(LmTermination::kInvalidInput, text);
  }

  const std::vector<int> free = mask.FreeIndices();
  const int nf = static_cast<int>(free.size());
  const bool with_poses = options.optimize_poses;
  NormalEquations ne;
  const double reg = options.rational_regularization_px;
  if (!PointsInFront(data, *poses) ||
      !BuildNormalEquations(data, free, *intrinsics, *poses, reg, &ne)) {
    return fail(LmTermination::kNumericalFailure,
                "the start puts board points behind the camera or gives a non-finite cost");
  }
  summary.initial_sse_px2 = summary.final_sse_px2 = ne.sse;
  summary.num_evaluations = 1;
  if (nf == 0 && !with_poses) {
    summary.termination = LmTermination::kConverged;
    summary.usable = true;
    return summary;
  }

  double lambda = options.initial_lambda;
  summary.termination = LmTermination::kMaxIterations;
  const size_t num_views = data.views.size();
  std::vector<Mat6> v_inv(num_views);
  while (summary.iterations < options.max_iterations) {
    if (stop.stop_requested()) {
      summary.termination = LmTermination::kCancelled;
      break;
    }
    // Solve the damped system with the poses eliminated (Schur complement on the intrinsics).
    Eigen::VectorXd d_theta = Eigen::VectorXd::Zero(nf);
    std::vector<Vec6> d_pose(num_views, Vec6::Zero());
    bool solved = true;
    if (with_poses) {
      Eigen::MatrixXd s = Damped(ne.u, lambda);
      Eigen::VectorXd rhs = -ne.g_theta;
      for (size_t vi = 0; vi < num_views; ++vi) {
        Eigen::FullPivLU<Mat6> lu(Damped(ne.v[vi], lambda));
        if (!lu.isInvertible()) {
          solved = false;
          break;
        }
        v_inv[vi] = lu.inverse();
        if (nf > 0) {
          const Eigen::MatrixXd wv = ne.w[vi] * v_inv[vi];
          s.noalias() -= wv * ne.w[vi].transpose();
          rhs.noalias() += wv * ne.g_pose[vi];
        }
      }
      if (solved && nf > 0) {
        Eigen::LDLT<Eigen::MatrixXd> ldlt(s);
        d_theta = ldlt.solve(rhs);
        solved = ldlt.info() == Eigen::Success && d_theta.allFinite();
      }
      if (solved) {
        for (size_t vi = 0; vi < num_views; ++vi) {
          Vec6 b = -ne.g_pose[vi];
          if (nf > 0) b.noalias() -= ne.w[vi].transpose() * d_theta;
          d_pose[vi] = v_inv[vi] * b;
        }
      }
    } else {
      Eigen::LDLT<Eigen::MatrixXd> ldlt(Damped(ne.u, lambda));
      d_theta = ldlt.solve(-ne.g_theta);
      solved = ldlt.info() == Eigen::Success && d_theta.allFinite();
    }
    ++summary.iterations;
    if (!solved) {
      lambda *= 10.0;
      if (lambda > 1e16)
        return fail(LmTermination::kNumericalFailure, "damped normal equations are singular");
      continue;
    }

    // Trial point.
    auto trial_params = intrinsics->ToArray();
    double step2 = d_theta.squaredNorm(), norm2 = 0.0;
    for (int f = 0; f < nf; ++f) {
      norm2 += trial_params[free[f]] * trial_params[free[f]];
      trial_params[free[f]] += d_theta[f];
    }
    const CameraIntrinsics trial_intrinsics =
        CameraIntrinsics::FromArray(intrinsics->model, trial_params.data());
    std::vector<Pose> trial_poses = *poses;
    if (with_poses) {
      for (size_t vi = 0; vi < num_views; ++vi) {
        trial_poses[vi].rvec += d_pose[vi].head<3>();
        trial_poses[vi].tvec_mm += d_pose[vi].tail<3>();
        step2 += d_pose[vi].squaredNorm();
        norm2 += (*poses)[vi].rvec.squaredNorm() + (*poses)[vi].tvec_mm.squaredNorm();
      }
    }
    NormalEquations trial_ne;
    ++summary.num_evaluations;
    const bool ok = PointsInFront(data, trial_poses) &&
                    BuildNormalEquations(data, free, trial_intrinsics, trial_poses, reg, &trial_ne);
    if (ok && trial_ne.cost <= ne.cost) {
      const double decrease = (ne.cost - trial_ne.cost) / std::max(ne.cost, 1e-300);
      *intrinsics = trial_intrinsics;
      *poses = std::move(trial_poses);
      ne = std::move(trial_ne);
      summary.final_sse_px2 = ne.sse;
      lambda = std::max(lambda / 10.0, 1e-15);
      if (callback) callback(summary.iterations, ne.sse);
      if (decrease < options.function_tolerance ||
          std::sqrt(step2) <=
              options.parameter_tolerance * (std::sqrt(norm2) + options.parameter_tolerance)) {
        summary.termination = LmTermination::kConverged;
        break;
      }
    } else {
      lambda *= 10.0;
      if (lambda > 1e16) {
        // No damping makes the cost go down: we are at a minimum to machine precision.
        summary.termination = LmTermination::kConverged;
        break;
      }
    }
  }
  summary.usable = summary.termination == LmTermination::kConverged ||
                   summary.termination == LmTermination::kMaxIterations ||
                   summary.termination == LmTermination::kCancelled;
  summary.wall_s = std::chrono::duration<double>(Clock::now() - start_time).count();
  return summary;
}

LmSummary RefinePoses(const CalibrationData& data, const CameraIntrinsics& intrinsics,
                      const LmOptions& options, std::vector<Pose>* poses) {
  CameraIntrinsics copy = intrinsics;
  LmOptions o = options;
  o.optimize_poses = true;
  return RefineLm(data, IntrinsicsMask::None(), o, &copy, poses);
}

bool ReducedNormalEquations(const CalibrationData& data, const IntrinsicsMask& mask,
                            const CameraIntrinsics& intrinsics, const std::vector<Pose>& poses,
                            Eigen::MatrixXd* h, Eigen::VectorXd* g, double* sse_px2) {
  NormalEquations ne;
  if (poses.size() != data.views.size() ||
      !BuildNormalEquations(data, mask.FreeIndices(), intrinsics, poses, 0.0, &ne)) {
    return false;
  }
  *h = ne.u;
  *g = ne.g_theta;
  for (size_t vi = 0; vi < data.views.size(); ++vi) {
    Eigen::FullPivLU<Mat6> lu(ne.v[vi]);
    if (!lu.isInvertible()) return false;
    const Eigen::MatrixXd wv = ne.w[vi] * lu.inverse();
    h->noalias() -= wv * ne.w[vi].transpose();
    g->noalias() -= wv * ne.g_pose[vi];
  }
  *sse_px2 = ne.sse;
  return true;
}

bool InitialPoses(const CalibrationData& data, const CameraIntrinsics& intrinsics,
                  std::vector<Pose>* poses) {
  poses->clear();
  for (const auto& view : data.views) {
    std::vector<cv::Point3d> object;
    std::vector<cv::Point2d> image;
    for (int k = 0; k < view.NumPoints(); ++k) {
      Eigen::Vector2d xy;
      if (!Unproject(intrinsics, view.corners_px[k], &xy)) continue;
      object.emplace_back(view.p_in_board[k].x(), view.p_in_board[k].y(), view.p_in_board[k].z());
      image.emplace_back(xy.x(), xy.y());
    }
    if (object.size() < 4) return false;
    cv::Vec3d rvec, tvec;
    if (!cv::solvePnP(object, image, cv::Matx33d::eye(), cv::noArray(), rvec, tvec, false,
                      cv::SOLVEPNP_ITERATIVE)) {
      return false;
    }
    Pose p;
    p.rvec = Eigen::Vector3d(rvec[0], rvec[1], rvec[2]);
    p.tvec_mm = Eigen::Vector3d(tvec[0], tvec[1], tvec[2]);
    if (!p.rvec.allFinite() || !p.tvec_mm.allFinite()) return false;
    poses->push_back(p);
  }
  return true;
}

}  // namespace calibd
