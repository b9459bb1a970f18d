// The camera models: OpenCV's pinhole with its distortion models, plus a skew term, and
// OpenCV's fisheye (Kannala-Brandt, equidistant). The default, `opencv5`, is Brown-Conrady
// ("plumb_bob", 5 coefficients), the model of the seed paper (Wang & Hu 2018, eqs. 4-6).
//
// Conventions (see ARCHITECTURE.md, "Conventions"):
//  - Camera axes: x right, y down, z forward (optical axis).
//  - Pixel coordinates: (0, 0) is the centre of the top-left pixel, as OpenCV's corner
//    detectors report them; u grows to the right, v grows downwards.
//  - A view's pose is cam_from_board: p_in_cam = R(rvec) * p_in_board + tvec_mm, with rvec an
//    angle-axis vector (radians, OpenCV's Rodrigues convention) and board points in mm.
//
// Projection of p_in_cam = (X, Y, Z), x = X / Z, y = Y / Z, r2 = x^2 + y^2. The pinhole
// family (opencv5, rational, thin_prism) is OpenCV's cv::projectPoints formula:
//   radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
//   xd = x radial + 2 p1 x y + p2 (r2 + 2 x^2) + s1 r2 + s2 r2^2
//   yd = y radial + p1 (r2 + 2 y^2) + 2 p2 x y + s3 r2 + s4 r2^2
// opencv5 estimates k1 k2 p1 p2 k3 (k4..s4 are 0 and not evaluated), rational adds k4 k5 k6,
// thin_prism adds s1..s4 (OpenCV's CALIB_RATIONAL_MODEL and CALIB_THIN_PRISM_MODEL). The
// fisheye model is cv::fisheye's:
//   r = sqrt(r2), theta = atan(r), theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6
//   + k4 theta^8), xd = x theta_d / r, yd = y theta_d / r
// with its k1..k4 in the k1 k2 k3 k4 slots and p1 p2 at 0. Every model then applies
//   u = fx xd + skew yd + cx,  v = fy yd + cy
// (cv::fisheye's alpha is skew / fx). The paper's names: alpha = fx, beta = fy, gamma = skew,
// u0 = cx, v0 = cy.
#pragma once

#include <array>
#include <cmath>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>
#include <nlohmann/json.hpp>
#include <opencv2/core.hpp>

#include "core/internal/enum_names.h"

namespace calibd {

// The lens model a calibration fits; see the file comment for each one's formula.
enum class LensModel { kOpenCv5, kRational, kThinPrism, kFisheye };
inline constexpr internal::EnumName<LensModel> kLensModelNames[] = {
    {LensModel::kOpenCv5, "opencv5"},
    {LensModel::kRational, "rational"},
    {LensModel::kThinPrism, "thin_prism"},
    {LensModel::kFisheye, "fisheye"}};
CALIBD_ENUM_JSON(LensModel, kLensModelNames)
const char* LensModelName(LensModel model);
// "opencv5" | "rational" | "thin_prism" | "fisheye"; nullopt for anything else.
std::optional<LensModel> ParseLensModel(std::string_view name);
// Number of distortion coefficients in OpenCV's order for the model: 5, 8, 12, 4.
int NumDistortionCoefficients(LensModel model);
// Number of leading packed parameters the model's projection reads (the rest are 0): 10 for
// opencv5, 13 for rational, 17 for thin_prism, 11 for fisheye (whose k4 is packed index 10).
int NumPackedParams(LensModel model);
// Whether packed parameter `index` belongs to the model (fisheye: not p1, p2).
bool ModelHasParam(LensModel model, int index);

struct ImageSize {
  int width = 0;   // px
  int height = 0;  // px
  bool operator==(const ImageSize&) const = default;
};
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(ImageSize, width, height)

// Intrinsic parameters. The packed order used by every optimizer in core/ is kParamNames:
// [fx, fy, skew, cx, cy, k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4] (the first ten are
// opencv5's, unchanged). Parameters outside the model (ModelHasParam) are 0.
struct CameraIntrinsics {
  static constexpr int kNumParams = 17;
  static constexpr int kNumOpenCv5Params = 10;
  static constexpr std::array<const char*, kNumParams> kParamNames = {
      "fx", "fy", "skew", "cx", "cy", "k1", "k2", "p1", "p2",
      "k3", "k4", "k5",   "k6", "s1", "s2", "s3", "s4"};
  // Indices into the packed vector.
  enum Index {
    kFx = 0,
    kFy,
    kSkew,
    kCx,
    kCy,
    kK1,
    kK2,
    kP1,
    kP2,
    kK3,
    kK4,
    kK5,
    kK6,
    kS1,
    kS2,
    kS3,
    kS4
  };

  LensModel model = LensModel::kOpenCv5;

  double fx_px = 0.0;                   // focal length along u (paper: alpha), px
  double fy_px = 0.0;                   // focal length along v (paper: beta), px
  double skew_px = 0.0;                 // u-shear per unit yd (paper: gamma), px
  double cx_px = 0.0;                   // principal point u (paper: u0), px
  double cy_px = 0.0;                   // principal point v (paper: v0), px
  double k1 = 0.0, k2 = 0.0, k3 = 0.0;  // radial distortion, dimensionless
  double p1 = 0.0, p2 = 0.0;            // tangential distortion, dimensionless
  // rational: the denominator's radial terms; fisheye: k4 is its theta^8 term.
  double k4 = 0.0, k5 = 0.0, k6 = 0.0;
  double s1 = 0.0, s2 = 0.0, s3 = 0.0, s4 = 0.0;  // thin prism, dimensionless

  std::array<double, kNumParams> ToArray() const;
  static CameraIntrinsics FromArray(LensModel model, const double* params);
  // [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]
  cv::Matx33d CameraMatrix() const;
  // OpenCV's order for the model: opencv5 [k1 k2 p1 p2 k3], rational [.. k4 k5 k6],
  // thin_prism [.. s1 s2 s3 s4], fisheye [k1 k2 k3 k4] (cv::fisheye's D).
  std::vector<double> Distortion() const;
  // From OpenCV's camera matrix and distortion vector in the model's order (missing trailing
  // coefficients read as 0, as OpenCV does).
  static CameraIntrinsics FromOpenCv(LensModel model, const cv::Matx33d& camera_matrix,
                                     const std::vector<double>& distortion);
  // Two lines for a terminal, each ending in a newline: "fx .. fy .. skew .. cx .. cy ..", then
  // opencv5's "k1 .. k2 .. p1 .. p2 .. k3 .." or "model NAME, distortion (OpenCV's order): ..".
  std::string Text() const;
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
// `params` is the packed intrinsic vector (kParamNames order). opencv5 evaluates exactly the
// five-coefficient formula (the other slots are not read).
template <typename T>
void DistortAndApplyCameraMatrix(LensModel model, const T* params, const T& x, const T& y,
                                 T uv[2]) {
  using std::atan2;
  using std::sqrt;
  using I = CameraIntrinsics;
  T xd, yd;
  const T r2 = x * x + y * y;
  if (model == LensModel::kFisheye) {
    // theta_d / r, with its series near the axis, where atan(r) / r has a removable
    // singularity (and the derivative of sqrt at 0 does not exist).
    T scale;
    if (r2 > T(1e-16)) {
      const T r = sqrt(r2);
      const T theta = atan2(r, T(1.0));  // atan(r); Eigen's AutoDiffScalar has only atan2
      const T t2 = theta * theta;
      const T theta_d =
          theta *
          (T(1.0) + t2 * (params[I::kK1] +
                          t2 * (params[I::kK2] + t2 * (params[I::kK3] + t2 * params[I::kK4]))));
      scale = theta_d / r;
    } else {
      scale = T(1.0) + r2 * (params[I::kK1] - T(1.0 / 3.0));
    }
    xd = x * scale;
    yd = y * scale;
  } else {
    T radial = T(1.0) + r2 * (params[I::kK1] + r2 * (params[I::kK2] + r2 * params[I::kK3]));
    const T p1 = params[I::kP1], p2 = params[I::kP2];
    if (model == LensModel::kOpenCv5) {
      xd = x * radial + T(2.0) * p1 * x * y + p2 * (r2 + T(2.0) * x * x);
      yd = y * radial + p1 * (r2 + T(2.0) * y * y) + T(2.0) * p2 * x * y;
    } else {
      radial /= T(1.0) + r2 * (params[I::kK4] + r2 * (params[I::kK5] + r2 * params[I::kK6]));
      xd = x * radial + T(2.0) * p1 * x * y + p2 * (r2 + T(2.0) * x * x);
      yd = y * radial + p1 * (r2 + T(2.0) * y * y) + T(2.0) * p2 * x * y;
      if (model == LensModel::kThinPrism) {
        xd += r2 * (params[I::kS1] + r2 * params[I::kS2]);
        yd += r2 * (params[I::kS3] + r2 * params[I::kS4]);
      }
    }
  }
  uv[0] = params[I::kFx] * xd + params[I::kSkew] * yd + params[I::kCx];
  uv[1] = params[I::kFy] * yd + params[I::kCy];
}

// Projects a board point through pose (rvec, tvec) and intrinsics `params` to pixels.
template <typename T>
void ProjectBoardPoint(LensModel model, const T* params, const T rvec[3], const T tvec[3],
                       const T p_in_board[3], T uv[2]) {
  T p_in_cam[3];
  AngleAxisRotatePoint(rvec, p_in_board, p_in_cam);
  p_in_cam[0] += tvec[0];
  p_in_cam[1] += tvec[1];
  p_in_cam[2] += tvec[2];
  const T x = p_in_cam[0] / p_in_cam[2];
  const T y = p_in_cam[1] / p_in_cam[2];
  DistortAndApplyCameraMatrix(model, params, x, y, uv);
}

// Convenience double-precision forms.
Eigen::Vector2d Project(const CameraIntrinsics& intrinsics, const Eigen::Vector3d& p_in_cam);
Eigen::Vector2d ProjectBoardPoint(const CameraIntrinsics& intrinsics, const Pose& cam_from_board,
                                  const Eigen::Vector3d& p_in_board);

// Inverts distortion and the camera matrix: finds normalized (x, y) such that the projection
// of (x, y, 1) is `uv_px`. Pinhole family: Gauss-Newton from the undistorted guess; fisheye:
// Newton on theta_d(theta), then x = tan(theta) xd / theta_d. Returns false when it does not
// converge to 1e-6 px (far outside the model's valid region; a fisheye ray at or beyond 90
// degrees from the axis has no normalized coordinates).
bool Unproject(const CameraIntrinsics& intrinsics, const Eigen::Vector2d& uv_px,
               Eigen::Vector2d* xy_normalized);

// Where a model's mapping is valid, along the image's radius: the radial mapping from the
// undistorted radius (pinhole: r = |(x, y)|; fisheye: theta) to the distorted one must be
// increasing, and a rational model's denominator positive. Evaluated on the radial part
// alone (the tangential and thin prism terms are small next to it), from the axis out to the
// image's farthest corner.
struct ModelValidity {
  bool valid = true;             // throughout the image
  double image_radius_px = 0.0;  // from (cx, cy) to the farthest image corner, along u (fx)
  double valid_radius_px = 0.0;  // the mapping is valid up to this distorted radius, px
  std::string problem;           // empty when valid, else e.g. "rational: the radial mapping
                                 // folds back at r = 812 px (inside the image, which reaches
                                 // 1018 px)"
};
ModelValidity CheckModelValidity(const CameraIntrinsics& intrinsics, const ImageSize& size);

Eigen::Matrix3d RotationFromAngleAxis(const Eigen::Vector3d& rvec);
Eigen::Vector3d AngleAxisFromRotation(const Eigen::Matrix3d& rotation);

void to_json(nlohmann::json& j, const CameraIntrinsics& intrinsics);
void from_json(const nlohmann::json& j, CameraIntrinsics& intrinsics);

}  // namespace calibd
