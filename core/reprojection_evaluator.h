// Fast evaluation of the calibration objective (sum of squared reprojection residuals, px^2)
// for candidate intrinsics: the inner loop of every QPSO method.
//
// Two forms:
//  - Fixed poses (the seed paper's eq. 17 with R, T held): each board point's normalized
//    coordinates x = X/Z, y = Y/Z are precomputed once, so a candidate costs only the
//    distortion and the camera matrix per corner (no rotation, no division).
//  - Poses eliminated (variable projection, linearized): at a linearization point
//    (intrinsics0, poses0) with poses0 optimal for intrinsics0, each view's pose Jacobian J_v
//    (2n x 6) is factored once, J_v = Q_v R_v. For candidate intrinsics the view's residual r_v
//    is evaluated at poses0 and the best pose correction is projected out:
//        SSE_v ~ |r_v|^2 - |Q_v^T r_v|^2   (Gauss-Newton on the pose, Jacobian frozen).
//    Its gradient and Gauss-Newton Hessian at intrinsics0 equal those of the exact profile
//    min_poses SSE, so re-linearizing at the incumbent converges to the joint least-squares
//    optimum. Cost: 12 extra multiply-adds per corner.
//
// Sse() is const and allocation-free, safe to call from many threads at once.
#pragma once

#include <array>
#include <vector>

#include "core/calibration_data.h"
#include "core/camera_model.h"

namespace calibd {

class ReprojectionEvaluator {
 public:
  enum class Mode { kFixedPoses, kPosesEliminated };

  // Precomputes everything for `data` seen at `poses` (one per view). In kPosesEliminated the
  // pose Jacobians are taken at (intrinsics, poses); kFixedPoses ignores `intrinsics`.
  void Linearize(const CalibrationData& data, const CameraIntrinsics& intrinsics,
                 const std::vector<Pose>& poses, Mode mode);

  // SSE (px^2) for packed intrinsics `params` (CameraIntrinsics::kNumParams entries) of the
  // model of the intrinsics given to Linearize (kFixedPoses too).
  double Sse(const double* params) const;
  // Per-view SSE, same approximation as Sse().
  std::vector<double> ViewSse(const double* params) const;

  int NumPoints() const { return static_cast<int>(x_.size()); }
  Mode mode() const { return mode_; }

 private:
  double ViewSseImpl(size_t view, const double* params) const;

  Mode mode_ = Mode::kFixedPoses;
  LensModel model_ = LensModel::kOpenCv5;  // the intrinsics' given to Linearize
  // Structure of arrays, so the inner loop vectorizes: per point, normalized coordinates
  // under the linearization pose, the observed corner (px), and (kPosesEliminated) rows 2k
  // and 2k+1 of the view's Q, column by column.
  std::vector<double> x_, y_, u_, v_;
  std::array<std::vector<double>, 6> qu_, qv_;
  std::vector<size_t> view_begin_;  // index of each view's first point, plus the end
};

}  // namespace calibd
