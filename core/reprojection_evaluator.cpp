#include "core/reprojection_evaluator.h"

#include <algorithm>

#include <Eigen/QR>

#include "core/internal/projection_jacobian.h"

namespace calibd {

void ReprojectionEvaluator::Linearize(const CalibrationData& data,
                                      const CameraIntrinsics& intrinsics,
                                      const std::vector<Pose>& poses, Mode mode) {
  mode_ = mode;
  model_ = intrinsics.model;
  for (auto* a : {&x_, &y_, &u_, &v_}) a->clear();
  for (int c = 0; c < 6; ++c) {
    qu_[c].clear();
    qv_[c].clear();
  }
  view_begin_.clear();
  const auto params = intrinsics.ToArray();
  Eigen::Matrix<double, 2, internal::kNumJacobianCols> jac;
  for (size_t vi = 0; vi < data.views.size(); ++vi) {
    const auto& view = data.views[vi];
    const Pose& pose = poses[vi];
    const Eigen::Matrix3d r = RotationFromAngleAxis(pose.rvec);
    view_begin_.push_back(x_.size());
    const int n = view.NumPoints();
    Eigen::MatrixXd j_pose(2 * n, 6);
    for (int k = 0; k < n; ++k) {
      const Eigen::Vector3d p_in_cam = r * view.p_in_board[k] + pose.tvec_mm;
      x_.push_back(p_in_cam.x() / p_in_cam.z());
      y_.push_back(p_in_cam.y() / p_in_cam.z());
      u_.push_back(view.corners_px[k].x());
      v_.push_back(view.corners_px[k].y());
      if (mode == Mode::kPosesEliminated) {
        double uv[2];
        internal::ProjectWithJacobian(intrinsics.model, params.data(), pose.rvec.data(),
                                      pose.tvec_mm.data(), view.p_in_board[k], uv, &jac);
        j_pose.block<2, 6>(2 * k, 0) = jac.rightCols<6>();
      }
    }
    if (mode == Mode::kPosesEliminated) {
      // Orthonormal basis of the pose Jacobian's column space.
      const Eigen::HouseholderQR<Eigen::MatrixXd> qr(j_pose);
      const Eigen::MatrixXd q = qr.householderQ() * Eigen::MatrixXd::Identity(2 * n, 6);
      for (int k = 0; k < n; ++k) {
        for (int c = 0; c < 6; ++c) {
          qu_[c].push_back(q(2 * k, c));
          qv_[c].push_back(q(2 * k + 1, c));
        }
      }
    }
  }
  view_begin_.push_back(x_.size());
}

double ReprojectionEvaluator::ViewSseImpl(size_t view, const double* params) const {
  const double fx = params[CameraIntrinsics::kFx], fy = params[CameraIntrinsics::kFy];
  const double skew = params[CameraIntrinsics::kSkew];
  const double cx = params[CameraIntrinsics::kCx], cy = params[CameraIntrinsics::kCy];
  const double k1 = params[CameraIntrinsics::kK1], k2 = params[CameraIntrinsics::kK2];
  const double k3 = params[CameraIntrinsics::kK3];
  const double p1 = params[CameraIntrinsics::kP1], p2 = params[CameraIntrinsics::kP2];
  const size_t begin = view_begin_[view], end = view_begin_[view + 1];
  const double* __restrict xs = x_.data();
  const double* __restrict ys = y_.data();
  const double* __restrict us = u_.data();
  const double* __restrict vs = v_.data();
  // Four independent partial sums: the order of additions is fixed (so results stay
  // bit-reproducible) and the compiler may keep them in vector lanes.
  constexpr int kLanes = 4;
  double sse[kLanes] = {0, 0, 0, 0};
  double q[6][kLanes] = {};
  const bool eliminate = mode_ == Mode::kPosesEliminated;
  // The per-corner residual: opencv5's arithmetic written out, so it inlines and vectorizes
  // (reprojection_evaluator_test checks it agrees with DistortAndApplyCameraMatrix); the other
  // models through the template. One loop body for both, chosen once per view.
  auto opencv5_residual = [&](size_t i, double* du, double* dv) {
    const double x = xs[i], y = ys[i];
    const double xx = x * x, yy = y * y, xy = x * y, r2 = xx + yy;
    const double radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
    const double xd = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xx);
    const double yd = y * radial + p1 * (r2 + 2.0 * yy) + 2.0 * p2 * xy;
    *du = fx * xd + skew * yd + cx - us[i];
    *dv = fy * yd + cy - vs[i];
  };
  const LensModel model = model_;
  auto model_residual = [&](size_t i, double* du, double* dv) {
    double uv[2];
    DistortAndApplyCameraMatrix(model, params, xs[i], ys[i], uv);
    *du = uv[0] - us[i];
    *dv = uv[1] - vs[i];
  };
  auto accumulate = [&](const auto& residual) {
    size_t i = begin;
    for (; i + kLanes <= end; i += kLanes) {
      double du[kLanes], dv[kLanes];
      for (int l = 0; l < kLanes; ++l) residual(i + l, &du[l], &dv[l]);
      for (int l = 0; l < kLanes; ++l) sse[l] += du[l] * du[l] + dv[l] * dv[l];
      if (eliminate) {
        for (int c = 0; c < 6; ++c) {
          for (int l = 0; l < kLanes; ++l) {
            q[c][l] += qu_[c][i + l] * du[l] + qv_[c][i + l] * dv[l];
          }
        }
      }
    }
    for (; i < end; ++i) {
      double du, dv;
      residual(i, &du, &dv);
      sse[0] += du * du + dv * dv;
      if (eliminate) {
        for (int c = 0; c < 6; ++c) q[c][0] += qu_[c][i] * du + qv_[c][i] * dv;
      }
    }
  };
  if (model == LensModel::kOpenCv5) {
    accumulate(opencv5_residual);
  } else {
    accumulate(model_residual);
  }
  double total = (sse[0] + sse[1]) + (sse[2] + sse[3]);
  if (eliminate) {
    for (int c = 0; c < 6; ++c) {
      const double qc = (q[c][0] + q[c][1]) + (q[c][2] + q[c][3]);
      total -= qc * qc;
    }
    total = std::max(total, 0.0);  // a projection cannot make it negative; guard the rounding
  }
  return total;
}

double ReprojectionEvaluator::Sse(const double* params) const {
  double sse = 0.0;
  for (size_t v = 0; v + 1 < view_begin_.size(); ++v) sse += ViewSseImpl(v, params);
  return sse;
}

std::vector<double> ReprojectionEvaluator::ViewSse(const double* params) const {
  std::vector<double> out;
  for (size_t v = 0; v + 1 < view_begin_.size(); ++v) out.push_back(ViewSseImpl(v, params));
  return out;
}

}  // namespace calibd
