// Residual and Jacobian of one board point's projection, by forward-mode automatic
// differentiation (Eigen's AutoDiffScalar) of the same template that computes the projection,
// so the derivatives can never disagree with the model. The derivative's width follows the
// model (NumPackedParams + 6: 16 for opencv5, as before the packed vector grew), so a model
// with fewer parameters pays nothing for the others.
#pragma once

#include <Eigen/Core>
#include <unsupported/Eigen/AutoDiff>

#include "core/camera_model.h"

namespace calibd::internal {

// Derivative layout: 17 intrinsics (packed order) then rvec (3) then tvec (3). Columns of
// packed parameters beyond the model's NumPackedParams are 0.
constexpr int kNumJacobianCols = CameraIntrinsics::kNumParams + 6;

template <int kNumIntrinsics>
void ProjectWithJacobianOfWidth(LensModel model, const double* params, const double* rvec,
                                const double* tvec, const Eigen::Vector3d& p_in_board, double uv[2],
                                Eigen::Matrix<double, 2, kNumJacobianCols>* jac) {
  constexpr int kWidth = kNumIntrinsics + 6;
  using Jet = Eigen::AutoDiffScalar<Eigen::Matrix<double, kWidth, 1>>;
  // Only the model's leading parameters are read by its projection (NumPackedParams), so the
  // slots past them are left unset: initializing them would cost opencv5 seven jets a point.
  Jet jp[CameraIntrinsics::kNumParams];
  for (int i = 0; i < kNumIntrinsics; ++i) jp[i] = Jet(params[i], kWidth, i);
  Jet jr[3], jt[3], jx[3];
  for (int i = 0; i < 3; ++i) {
    jr[i] = Jet(rvec[i], kWidth, kNumIntrinsics + i);
    jt[i] = Jet(tvec[i], kWidth, kNumIntrinsics + 3 + i);
    jx[i] = Jet(p_in_board[i]);
    jx[i].derivatives().setZero();
  }
  Jet out[2];
  ProjectBoardPoint(model, jp, jr, jt, jx, out);
  uv[0] = out[0].value();
  uv[1] = out[1].value();
  if constexpr (kNumIntrinsics < CameraIntrinsics::kNumParams) {
    jac->template middleCols<CameraIntrinsics::kNumParams - kNumIntrinsics>(kNumIntrinsics)
        .setZero();
  }
  for (int row = 0; row < 2; ++row) {
    const auto& d = out[row].derivatives();
    jac->template block<1, kNumIntrinsics>(row, 0) = d.template head<kNumIntrinsics>().transpose();
    jac->template block<1, 6>(row, CameraIntrinsics::kNumParams) = d.template tail<6>().transpose();
  }
}

// uv = projection; jac (2 x 23) = d uv / d (intrinsics, rvec, tvec). The width is chosen from
// the model, which must be the one whose NumPackedParams it is (a projection of `model` never
// reads past them).
inline void ProjectWithJacobian(LensModel model, const double* params, const double* rvec,
                                const double* tvec, const Eigen::Vector3d& p_in_board, double uv[2],
                                Eigen::Matrix<double, 2, kNumJacobianCols>* jac) {
  switch (model) {
    case LensModel::kOpenCv5:
      ProjectWithJacobianOfWidth<10>(model, params, rvec, tvec, p_in_board, uv, jac);
      return;
    case LensModel::kFisheye:
      ProjectWithJacobianOfWidth<11>(model, params, rvec, tvec, p_in_board, uv, jac);
      return;
    case LensModel::kRational:
      ProjectWithJacobianOfWidth<13>(model, params, rvec, tvec, p_in_board, uv, jac);
      return;
    case LensModel::kThinPrism:
      ProjectWithJacobianOfWidth<17>(model, params, rvec, tvec, p_in_board, uv, jac);
      return;
  }
}

}  // namespace calibd::internal
