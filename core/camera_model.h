// The camera model: OpenCV's pinhole with Brown-Conrady distortion ("plumb_bob", 5
// coefficients) plus a skew term, the model of the seed paper (Wang & Hu 2018, eqs. 4-6).
//
// Conventions (see ARCHITECTURE.md, "Conventions"):
//  - Camera axes: x right, y down, z forward (optical axis).
//  - Pixel coordinates: (0, 0) is the centre of the top-left pixel, as OpenCV's corner
//    detectors report them; u grows to the right, v grows downwards.
//  - A view's pose is cam_from_board: p_in_cam = R(rvec) * p_in_board + tvec_mm, with rvec an
//    angle-axis vector (radians, OpenCV's Rodrigues convention) and board points in mm.
//
// Projection of p_in_cam = (X, Y, Z):
//   x = X / Z, y = Y / Z, r2 = x^2 + y^2
//   radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
//   xd = x radial + 2 p1 x y + p2 (r2 + 2 x^2)
//   yd = y radial + p1 (r2 + 2 y^2) + 2 p2 x y
//   u = fx xd + skew yd + cx,  v = fy yd + cy
// The paper's names: alpha = fx, beta = fy, gamma = skew, u0 = cx, v0 = cy.
#pragma once

#include <array>
#include <cmath>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

namespace calibd {

struct ImageSize {
  int width = 0;   // px
  int height = 0;  // px
  bool operator==(const ImageSize&) const = default;
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(ImageSize, width, height)

// Intrinsic parameters. The packed order used by every optimizer in core/ is
// kParamNames: [fx, fy, skew, cx, cy, k1, k2, p1, p2, k3].
struct CameraIntrinsics {
  static constexpr int kNumParams = 10;
  static constexpr std::array<const char*, kNumParams> kParamNames = {
      "fx", "fy", "skew", "cx", "cy", "k1", "k2", "p1", "p2", "k3"};
  // Indices into the packed vector.
  enum Index { kFx = 0, kFy, kSkew, kCx, kCy, kK1, kK2, kP1, kP2, kK3 };

  double fx_px = 0.0;                   // focal length along u (paper: alpha), px
  double fy_px = 0.0;                   // focal length along v (paper: beta), px
  double skew_px = 0.0;                 // u-shear per unit yd (paper: gamma), px
  double cx_px = 0.0;                   // principal point u (paper: u0), px
  double cy_px = 0.0;                   // principal point v (paper: v0), px
  double k1 = 0.0, k2 = 0.0, k3 = 0.0;  // radial distortion, dimensionless
  double p1 = 0.0, p2 = 0.0;            // tangential distortion, dimensionless

  std::array<double, kNumParams> ToArray() const;
  static CameraIntrinsics FromArray(const double* params);
  // [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]
  cv::Matx33d CameraMatrix() const;
  // OpenCV order: [k1, k2, p1, p2, k3]
  std::array<double, 5> Distortion() const;
  static CameraIntrinsics FromOpenCv(const cv::Matx33d& camera_matrix,
                                     const std::vector<double>& distortion);
};

// cam_from_board.
struct Pose {
  Eigen::Vector3d rvec = Eigen::Vector3d::Zero();     // angle-axis, rad
  Eigen::Vector3d tvec_mm = Eigen::Vector3d::Zero();  // mm
};

// Rotates p by the angle-axis vector aa (Rodrigues), exact to first order near aa = 0 so that
// derivatives stay right there (as Ceres's AngleAxisRotatePoint). Works with any scalar type
// that supports the arithmetic below (double, Eigen::AutoDiffScalar, ceres::Jet).
template <typename T>
void AngleAxisRotatePoint(const T aa[3], const T p[3], T out[3]) {
  using std::cos;
  using std::sin;
  using std::sqrt;
  const T theta2 = aa[0] * aa[0] + aa[1] * aa[1] + aa[2] * aa[2];
  if (theta2 > T(1e-30)) {
    const T theta = sqrt(theta2);
    const T c = cos(theta), s = sin(theta);
    const T w[3] = {aa[0] / theta, aa[1] / theta, aa[2] / theta};
    const T w_cross_p[3] = {w[1] * p[2] - w[2] * p[1], w[2] * p[0] - w[0] * p[2],
                            w[0] * p[1] - w[1] * p[0]};
    const T w_dot_p = w[0] * p[0] + w[1] * p[1] + w[2] * p[2];
    const T k = (T(1.0) - c) * w_dot_p;
    for (int i = 0; i < 3; ++i) out[i] = p[i] * c + w_cross_p[i] * s + w[i] * k;
  } else {
    // First-order expansion: R ~ I + [aa]x.
    out[0] = p[0] + aa[1] * p[2] - aa[2] * p[1];
    out[1] = p[1] + aa[2] * p[0] - aa[0] * p[2];
    out[2] = p[2] + aa[0] * p[1] - aa[1] * p[0];
  }
}

// Applies distortion and the camera matrix to normalized coordinates (x, y) = (X/Z, Y/Z).
// `params` is the packed intrinsic vector (kParamNames order).
template <typename T>
void DistortAndApplyCameraMatrix(const T* params, const T& x, const T& y, T uv[2]) {
  const T r2 = x * x + y * y;
  const T radial =
      T(1.0) + r2 * (params[CameraIntrinsics::kK1] +
                     r2 * (params[CameraIntrinsics::kK2] + r2 * params[CameraIntrinsics::kK3]));
  const T p1 = params[CameraIntrinsics::kP1], p2 = params[CameraIntrinsics::kP2];
  const T xd = x * radial + T(2.0) * p1 * x * y + p2 * (r2 + T(2.0) * x * x);
  const T yd = y * radial + p1 * (r2 + T(2.0) * y * y) + T(2.0) * p2 * x * y;
  uv[0] = params[CameraIntrinsics::kFx] * xd + params[CameraIntrinsics::kSkew] * yd +
          params[CameraIntrinsics::kCx];
  uv[1] = params[CameraIntrinsics::kFy] * yd + params[CameraIntrinsics::kCy];
}

// Projects a board point through pose (rvec, tvec) and intrinsics `params` to pixels.
template <typename T>
void ProjectBoardPoint(const T* params, const T rvec[3], const T tvec[3], const T p_in_board[3],
                       T uv[2]) {
  T p_in_cam[3];
  AngleAxisRotatePoint(rvec, p_in_board, p_in_cam);
  p_in_cam[0] += tvec[0];
  p_in_cam[1] += tvec[1];
  p_in_cam[2] += tvec[2];
  const T x = p_in_cam[0] / p_in_cam[2];
  const T y = p_in_cam[1] / p_in_cam[2];
  DistortAndApplyCameraMatrix(params, x, y, uv);
}

// Convenience double-precision forms.
Eigen::Vector2d Project(const CameraIntrinsics& intrinsics, const Eigen::Vector3d& p_in_cam);
Eigen::Vector2d ProjectBoardPoint(const CameraIntrinsics& intrinsics, const Pose& cam_from_board,
                                  const Eigen::Vector3d& p_in_board);

// Inverts distortion and the camera matrix: finds normalized (x, y) such that the projection
// of (x, y, 1) is `uv_px`. Gauss-Newton from the undistorted guess; returns false when it
// does not converge to 1e-9 px within 50 iterations (far outside the model's valid region).
bool Unproject(const CameraIntrinsics& intrinsics, const Eigen::Vector2d& uv_px,
               Eigen::Vector2d* xy_normalized);

Eigen::Matrix3d RotationFromAngleAxis(const Eigen::Vector3d& rvec);
Eigen::Vector3d AngleAxisFromRotation(const Eigen::Matrix3d& rotation);

void to_json(nlohmann::json& j, const CameraIntrinsics& intrinsics);
void from_json(const nlohmann::json& j, CameraIntrinsics& intrinsics);

}  // namespace calibd
